"""The scripted helper (the person who answers the robot's call for help) walks around walls and
furniture to the robot, in pybullet's world: A* on the layout's occupancy grid (follower.sim.people)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from follower.config import load_profile  # noqa: E402
from follower.sim.people import (  # noqa: E402
    PERSON_RADIUS,
    GoTo,
    PersonState,
    StepContext,
    WaypointWalker,
    advance,
    plan_path,
    seg_distance,
    segment_blocked,
)
from follower.sim.world import SimWorld  # noqa: E402

# an 8 m x 6 m room split by a wall from the floor to y = 1.4 (a 1.6 m gap at the top), and a
# table in the gap's way; the robot east of the wall, the helper west of it
WALLED = {
    "walls": [[-4, -3, 4, -3], [4, -3, 4, 3], [4, 3, -4, 3], [-4, 3, -4, -3], [0, -3, 0, 1.4]],
    "boxes": [{"center": [-0.9, 1.9], "size": [0.8, 0.6], "height": 0.75}],
    "robot": {"x": 1.5, "y": -1.5, "theta": 0.0},
}
# an L corridor 1.6 m wide: east along y in [-0.8, 0.8], then north along x in [4.2, 5.8]
L_CORRIDOR = {
    "walls": [[-1, -0.8, 5.8, -0.8], [5.8, -0.8, 5.8, 6], [-1, 0.8, 4.2, 0.8], [4.2, 0.8, 4.2, 6], [-1, -0.8, -1, 0.8], [4.2, 6, 5.8, 6]],
    "robot": {"x": 5.0, "y": 4.5, "theta": -math.pi / 2},
}


@pytest.fixture(scope="module")
def prof():
    return load_profile("sim", ["perception=oracle", "sim.render_depth=false"])


def _legs_clear(path, segs, clearance):
    return all(not segment_blocked(np.asarray(a), np.asarray(b), segs, clearance) for a, b in zip(path[:-1], path[1:]))


def test_plan_goes_around_the_wall_and_the_table():
    from follower.sim.scenario import load_scenario

    segs = load_scenario(WALLED).segments()
    start, goal = np.array([-2.0, -1.5]), np.array([2.45, -1.5])
    assert segment_blocked(start, goal, segs, PERSON_RADIUS)  # the straight line is through the wall
    path = plan_path(start, goal, segs, PERSON_RADIUS)
    assert path is not None and len(path) >= 3
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
    assert _legs_clear(path, segs, PERSON_RADIUS)
    # through the gap above the wall, between its end and the table
    assert any(p[1] > 1.4 for p in path)
    length = sum(np.linalg.norm(np.asarray(b) - np.asarray(a)) for a, b in zip(path[:-1], path[1:]))
    assert length < 12.0  # not a detour round the room
    # closed off: no path
    closed = np.vstack([segs, [[0, 1.4, 0, 3.0]]])
    assert plan_path(start, goal, closed, PERSON_RADIUS) is None


def _walk(goto: GoTo, start, segs, robot_xy, seconds: float, dt: float = 1 / 15):
    s = PersonState(float(start[0]), float(start[1]), 0.0)
    track = []
    for k in range(int(seconds / dt)):
        speed, yaw = goto.step(s, dt, StepContext(k * dt, segs, np.asarray(robot_xy, dtype=float)))
        s = advance(s, speed, yaw, dt, segs)
        track.append((s.x, s.y))
        if goto.done:
            break
    return s, np.array(track)


@pytest.mark.parametrize("layout, start, goal, straight_sticks",
                         [(WALLED, (-2.0, -1.5), (2.45, -1.5), True), (L_CORRIDOR, (0.0, 0.0), (5.0, 3.55), False)])
def test_a_straight_walker_sticks_where_the_planned_one_arrives(layout, start, goal, straight_sticks):
    """Walking straight at the goal, the old script was pinned on the wall it met head on; round
    the L's inner corner a straight walker now slides along the walls (``advance``) and gets
    there too, the planned walk in a shorter way."""
    from follower.sim.scenario import load_scenario

    segs = load_scenario(layout).segments()
    robot = (layout["robot"]["x"], layout["robot"]["y"])
    stuck, straight = _walk(GoTo(goal, 0.0, speed=0.8, plan=False), start, segs, robot, 40.0)
    if straight_sticks:
        assert math.dist((stuck.x, stuck.y), goal) > 1.0  # pinned at the wall
    s, track = _walk(GoTo(goal, 0.0, speed=0.8), start, segs, robot, 40.0)
    assert math.dist((s.x, s.y), goal) < 0.06
    d = np.array([seg_distance(p, segs)[0].min() for p in track])
    assert d.min() >= PERSON_RADIUS  # never pressed into a wall (advance() would have frozen it there)
    assert np.linalg.norm(np.diff(track, axis=0), axis=1).sum() < 16.0
    if not straight_sticks:
        assert math.dist((stuck.x, stuck.y), goal) < 0.06 and len(track) < len(straight)  # there too, but slower


@pytest.mark.parametrize("slide", [True, False])
def test_a_walk_grazing_an_inner_corner_slides_past_it(slide, monkeypatch):
    """The helper's planned leg passes a centimetre inside its radius of an inner corner (the grid's
    clearance is the radius, the leg between two cells cuts it): it slides past the corner and
    arrives (dev layout 5002, to a centimetre). ``slide=False``: a step that comes too near a
    wall is refused whole, as before, and the helper stands on the corner for good."""
    import follower.sim.people as people

    if not slide:
        def refuse(s, speed, yaw, dt, segments):
            nxt = np.array([s.x + speed * dt * math.cos(yaw), s.y + speed * dt * math.sin(yaw)])
            if seg_distance(nxt, segments)[0].min() < PERSON_RADIUS:
                return PersonState(s.x, s.y, yaw, 0.0, s.phase)
            return PersonState(float(nxt[0]), float(nxt[1]), yaw, speed, s.phase)

        monkeypatch.setattr(people, "advance", refuse)
    segs = np.array([[0.0, 0.0, 3.0, 0.0], [0.0, -5.0, 0.0, 0.0]])  # the corner at the origin, walls east and south
    goal = (-1.64, -1.54)
    goto = GoTo(goal, 0.0)
    goto.path = [np.array([-1.33, -0.84]), np.array(goal)]  # the plan's corners, as A* gave them
    s = PersonState(0.0025, 0.2645, math.atan2(-0.21, -0.24))
    for k in range(int(20 / (1 / 15))):
        speed, yaw = goto.step(s, 1 / 15, StepContext(k / 15, segs, np.array([-1.9, -2.45])))
        s = people.advance(s, speed, yaw, 1 / 15, segs)
        assert seg_distance(np.array([s.x, s.y]), segs)[0].min() >= PERSON_RADIUS
        if goto.done:
            break
    if slide:
        assert goto.done and math.dist((s.x, s.y), goal) < 0.06
    else:
        assert not goto.done and math.dist((s.x, s.y), (0.0, 0.0)) < 0.25, "the scene does not test the slide"


@pytest.mark.parametrize("rejoin", [True, False])
def test_a_walker_rejoins_its_path_round_the_wall_after_answering_the_robot(rejoin, monkeypatch):
    """The helper was the target: after the touch it goes back to its walk, from the far side of
    the wall; straight to its next waypoint it would stay pressed on the wall for ever. ``rejoin``
    plans the way back at once; without it (someone who stepped aside off the straight way, 1014)
    the walker finds the wall in its way within ``RECHECK_S`` and plans round it. The control:
    without a plan it stays on the wall."""
    from follower.sim.scenario import load_scenario

    segs = load_scenario(WALLED).segments()
    robot = (WALLED["robot"]["x"], WALLED["robot"]["y"])

    def walk(rejoin: bool):
        w = WaypointWalker([(-2.0, -1.5), (-2.0, -2.2)], speed=0.5)
        w.index = 1  # on its way to the second waypoint when it was called away
        s = PersonState(2.4, -1.5, 0.0)  # where it touched the robot's head, east of the wall
        if rejoin:
            w.rejoin(np.array([s.x, s.y]), segs)
        track = []
        for k in range(int(40.0 / (1 / 15))):
            speed, yaw = w.step(s, 1 / 15, StepContext(k / 15, segs, np.asarray(robot, dtype=float)))
            s = advance(s, speed, yaw, 1 / 15, segs)
            track.append((s.x, s.y))
            if w.done:
                break
        return w, np.array(track)

    w, track = walk(rejoin)
    assert w.done and np.max(track[:, 1]) > 1.4  # round the top of the wall, to the end of its walk
    assert min(seg_distance(p, segs)[0].min() for p in track) >= PERSON_RADIUS
    import follower.sim.people as people

    monkeypatch.setattr(people, "plan_path", lambda *a, **k: None)  # no way round: straight at the wall
    stuck, _ = walk(rejoin=False)
    assert not stuck.done


def _ask_and_wait(w: SimWorld, prof, pid: int, seconds: float = 40.0) -> np.ndarray:
    """The robot asks for help; step the world until its head is touched. The helper's track
    (asserting that the touch came)."""
    w.say(prof.recovery.speech_text)
    track = []
    for _ in range(int(seconds / prof.dt)):
        w.step(prof.dt)
        track.append(tuple(w.person(pid).xy))
        if w.consume_head_touch():
            return np.array(track)
    raise AssertionError(f"the helper never arrived: at {track[-1]}")


def test_helper_answers_the_call_from_behind_a_wall(prof):
    """In the world: the robot asks for help; the target, on the far side of a wall, walks round
    it (and round the table), stands in front of the robot facing it and touches its head."""
    with SimWorld(prof, WALLED, seed=0) as w:
        pid = w.spawn_person(-2.0, -1.5, 0.0, is_target=True)
        w.target_id = pid
        track = _ask_and_wait(w, prof, pid)
        st = w.person(pid).state
        x, y, th = w.robot_pose()
        assert math.dist((st.x, st.y), (x + 0.95 * math.cos(th), y + 0.95 * math.sin(th))) < 0.1
        assert abs(math.remainder(st.yaw - (th + math.pi), 2 * math.pi)) < 0.2  # facing the robot
        assert np.max(track[:, 1]) > 1.4  # went round the top of the wall
        d = np.array([seg_distance(p, w.segments)[0].min() for p in track])
        assert d.min() >= PERSON_RADIUS


@pytest.mark.parametrize("again_after_s", [0.5, 3.0])
def test_asked_again_on_its_way_the_helper_still_goes_back_to_its_walk(prof, again_after_s):
    """The robot asks a second time while the helper is still coming (before or after it set
    off): after the touch the helper walks on to the end of its path, not stands for good."""
    with SimWorld(prof, WALLED, seed=0) as w:
        walk = WaypointWalker([(-2.0, -1.5), (-2.0, -2.2), (-3.0, -2.2)], speed=0.5)
        pid = w.spawn_person(-2.0, -1.5, 0.0, is_target=True, behaviour=walk)
        w.target_id = pid
        w.say(prof.recovery.speech_text)
        for _ in range(int(again_after_s / prof.dt)):
            w.step(prof.dt)
        _ask_and_wait(w, prof, pid)
        assert w.person(pid).behaviour is walk
        for _ in range(int(40.0 / prof.dt)):
            w.step(prof.dt)
            if walk.done:
                break
        assert walk.done and math.dist(w.person(pid).xy, (-3.0, -2.2)) < 0.2


def test_helper_stands_where_the_robot_can_see_it_when_the_robot_faces_a_wall(prof):
    with SimWorld(prof, dict(WALLED, robot={"x": 3.3, "y": 0.0, "theta": 0.0}), seed=0) as w:  # a wall 0.7 m ahead
        pid = w.spawn_person(-2.0, -1.5, 0.0, is_target=True)
        _ask_and_wait(w, prof, pid)
        st = w.person(pid).state
        d, _ = seg_distance(np.array([st.x, st.y]), w.segments)
        assert d.min() >= PERSON_RADIUS
        assert not segment_blocked(np.array([3.3, 0.0]), np.array([st.x, st.y]), w.segments, 0.05)
        assert math.dist((st.x, st.y), (3.3, 0.0)) == pytest.approx(0.95, abs=0.1)


# two rooms joined by a 0.87 m door in the wall x = 0 (y in [0, 0.87]); the robot stands just
# inside the east room beside the door, facing north: its base leaves no person-wide gap in the
# door, so the spot in front of it cannot be reached from the west room (generated layout 3014)
DOORWAY = {
    "walls": [[-4, -3, 4, -3], [4, -3, 4, 4], [4, 4, -4, 4], [-4, 4, -4, -3], [0, -3, 0, 0.0], [0, 0.87, 0, 4]],
    "robot": {"x": 0.41, "y": 0.685, "theta": 1.39},
}


def test_helper_comes_where_it_can_reach_when_the_robot_blocks_the_door(prof):
    """The spot in front of the robot is behind the robot's own base for a helper in the other
    room: the helper goes to one it can walk to (beside the robot, where the head's look around
    sees it), rather than walking at the wall for ever (as it did, never touching the head)."""
    with SimWorld(prof, DOORWAY, seed=0) as w:
        pid = w.spawn_person(-2.0, -1.0, 0.0, is_target=True)
        w.target_id = pid
        _ask_and_wait(w, prof, pid)
        st = w.person(pid).state
        x, y, th = w.robot_pose()
        assert math.dist((st.x, st.y), (x, y)) == pytest.approx(0.95, abs=0.1)
        assert not segment_blocked(np.array([x, y]), np.array([st.x, st.y]), w.segments, 0.05)
        bearing = math.remainder(math.atan2(st.y - y, st.x - x) - th, 2 * math.pi)
        assert 0.5 < abs(bearing) <= 1.8 + math.radians(28)  # beside: out of a straight head's view, in the look's


def test_helper_never_stands_behind_a_bystander_in_front_of_the_robot(prof):
    """1005: a bystander stood 0.6 m in front of the robot and the helper touched from 0.95 m,
    straight behind them: hidden from camera and lasers, reaching through someone. The helper
    stands where nobody is between them and the robot, in view of its camera or its look round."""
    with SimWorld(prof, dict(WALLED, robot={"x": 2.0, "y": -1.5, "theta": 0.0}), seed=0) as w:
        bystander = w.spawn_person(2.62, -1.5, math.pi)
        pid = w.spawn_person(3.6, 1.5, 0.0, is_target=True)
        w.target_id = pid
        _ask_and_wait(w, prof, pid)
        st, by = w.person(pid).state, w.person(bystander).state
        d, _ = seg_distance(np.array([by.x, by.y]), np.array([[2.0, -1.5, st.x, st.y]]))
        assert d[0] >= 2 * PERSON_RADIUS  # nobody between them and the robot
        assert math.dist((st.x, st.y), (2.0, -1.5)) <= 1.25  # within reach all the same


# generated layout 1010: a corridor 2.16 m wide along y = 0; the robot, turned by its search,
# faces the wall 1 m away, and a walker looping across the corridor stands 0.4 m in front of it
CORRIDOR_1010 = {
    "walls": [[-1.5, 1.082, 9, 1.082], [-1.5, -1.082, 9, -1.082], [-1.5, 1.082, -1.5, -1.082], [9, 1.082, 9, -1.082]],
    "robot": {"x": 3.378, "y": 0.038, "theta": 1.213},
}


def test_helper_touches_when_every_spot_in_front_is_taken_or_against_the_wall(prof):
    """1010: with every spot in view either against the wall or behind the bystander, the helper
    was sent to the plain spot 0.95 m ahead, 0.15 m from the wall, stopped short of it by the
    wall and never touched (334 s waiting, the run cut at 400 s). It goes to a spot it can stand
    on and, within reach, touches the head."""
    with SimWorld(prof, CORRIDOR_1010, seed=0) as w:
        w.spawn_person(3.675, 0.094, math.pi)  # the bystander, standing in front of the robot
        pid = w.spawn_person(7.0, 0.5, math.pi, is_target=True)
        w.target_id = pid
        _ask_and_wait(w, prof, pid, seconds=30.0)
        st = w.person(pid).state
        x, y, _ = w.robot_pose()
        assert math.dist((st.x, st.y), (x, y)) <= 1.25  # touched from within reach
        assert seg_distance(np.array([st.x, st.y]), w.segments)[0].min() >= PERSON_RADIUS
