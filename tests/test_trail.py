"""Trail following in pybullet: round the inner corner of an L corridor, the straight line from the
robot to the person crosses the wall; FollowTrail steers the base along the person's trail."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from follower.app import FollowerApp  # noqa: E402
from follower.behaviors import keys  # noqa: E402
from follower.behaviors.trail import GRAZE_CLEARANCE_M, FollowTrail, Goal  # noqa: E402
from follower.config import load_profile  # noqa: E402
from follower.geometry import BASE_RADIUS  # noqa: E402

# 1.6 m wide: east to x = 6, then north; the inner corner's wall faces meet at (5.15, 0.75) (the
# walls are 0.1 m thick around the corridor's edges at x = 5.2, y = 0.8)
L_CORRIDOR = {
    "name": "L",
    "corridors": [{"path": [[-1.5, 0], [6, 0], [6, 6]], "width": 1.6}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"path": [[1.0, 0.0], [6.0, 0.0], [6.0, 4.5]], "speed": 0.4, "start_delay_s": 1.0},
}
INNER_CORNER = np.array([5.15, 0.75])


def _seg_dist(p, a, b) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _follow(trail: bool) -> dict:
    # the hold stands still (no GoToLastSeen): driving on to the last sighting once the person is
    # out of view, the robot without the trail also gets round the corner, later
    prof = load_profile("sim", ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false",
                                f"controller.follow_trail={str(trail).lower()}", "recovery.go_to_last_seen=false"])
    app = FollowerApp(prof, scenario=L_CORRIDOR, seed=0)
    app.setup()
    out = {"via_trail": 0, "via_round_corner": 0, "corner": [], "contacts": 0, "path": []}

    def note(a) -> None:
        w = a.world
        x, y, _ = w.robot_pose()
        tgt = w.person(w.target_id).state
        # the straight line robot -> person passes the inner corner too close for the base to drive it
        out["corner"].append(_seg_dist(INNER_CORNER, np.array([x, y]), np.array([tgt.x, tgt.y])))
        goal = a.blackboard(keys.GOAL)
        via = goal is not None and goal.via_trail
        out["via_trail"] += int(via)
        out["via_round_corner"] += int(via and tgt.y > INNER_CORNER[1] and y < INNER_CORNER[1])
        out["contacts"] = w.contact_steps
        out["path"].append((x, y))

    app.on_tick.append(note)
    out["metrics"] = app.run(fast=True).as_dict()
    return out


@pytest.fixture(scope="module")
def runs():
    return {trail: _follow(trail) for trail in (True, False)}


def test_robot_follows_the_trail_round_the_inner_corner_without_touching_a_wall(runs):
    r = runs[True]
    m = r["metrics"]
    assert m["completed"]
    # the base steered for the trail while the person was round the corner and it was not
    assert r["via_round_corner"] > 10
    assert r["contacts"] == 0
    # ... and kept clear of the corner: never nearer than its radius + 10 cm
    assert min(math.dist(p, INNER_CORNER) for p in r["path"]) > 0.25 + 0.1
    assert m["in_range_fraction"] >= 0.95 and m["lost_events"] == 0
    x, y = r["path"][-1]
    assert y > 2.5 and abs(x - 6.0) < 0.5  # round the corner, up the north leg, behind the person


def test_without_the_trail_the_base_slides_round_the_inner_corner(runs):
    """The same walk going straight for the person: the straight line passes the inner corner
    nearer than the base's radius plus the obstacle rule's clearance, and the rule slides the
    base round it, nearer the corner than the trail takes it. (At 39ac565, before the obstacle
    memory kept what the lasers saw longer and forgot only what they see through, the base
    ended pinned there.)"""
    r = runs[False]
    assert r["via_trail"] == 0
    assert sum(d < 0.25 + 0.15 for d in r["corner"]) > 10
    assert r["contacts"] == 0
    closest = min(math.dist(p, INNER_CORNER) for p in r["path"])
    assert closest < min(math.dist(p, INNER_CORNER) for p in runs[True]["path"]) - 0.1


def test_goal_is_the_person_while_the_line_is_clear():
    """No laser sees anything (open space): the goal is the person, as before the leaf existed."""
    import py_trees
    from py_trees.common import Access

    from follower.types import ObstacleScan, RobotState, TargetPose

    keys.clear_namespace()
    leaf = FollowTrail()
    w = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for k in (keys.ROBOT_STATE, keys.TARGET_POSE):
        w.register_key(key=k, access=Access.WRITE)
    empty = ObstacleScan(0.0, np.full((45, 2), np.nan), np.full(45, np.inf))
    w.set(keys.ROBOT_STATE, RobotState(0.0, obstacles=empty))
    pose = TargetPose(True, distance=math.hypot(2.0, 0.5), x=2.0, y=0.5)
    w.set(keys.TARGET_POSE, pose)
    leaf.tick_once()
    goal = leaf.bb.get(keys.GOAL)
    assert isinstance(goal, Goal) and not goal.via_trail
    assert (goal.x, goal.y, goal.distance) == pytest.approx((2.0, 0.5, pose.distance))
    keys.clear_namespace()


# 1.2 m wide: the inner corner at (5.4, 0.6); from the east leg nothing up the north leg is in view
NARROW_L = {
    "name": "narrow L",
    "corridors": [{"path": [[-1.5, 0], [6, 0], [6, 6]], "width": 1.2}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"path": [[1.0, 0.0], [6.0, 0.0], [6.0, 5.5]], "speed": 0.4, "start_delay_s": 1.0},
}


def _lose_round_the_corner(go: bool) -> dict:
    """Follow until the person has turned the corner, then put them 2.5 m up the north leg (out
    of view from the east leg) and watch 8 s: which leaves ran, and where the base went."""
    from py_trees.common import Status

    prof = load_profile("sim", ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false",
                                f"recovery.go_to_last_seen={str(go).lower()}"])
    app = FollowerApp(prof, scenario=NARROW_L, seed=0)
    app.setup()
    try:
        w = app.world
        tid = w.target_id
        out: dict = {"ran": [], "path": [], "tid": []}
        for _ in range(int(40 * prof.control_rate_hz)):
            app.tick()
            if out["ran"] or w.person(tid).xy[1] > 0.5:
                if not out["ran"]:
                    out["hidden_from"] = w.robot_pose()[:2]
                    w.teleport_person(tid, 6.0, 3.0, math.pi / 2)
                out["ran"].append({n for n, s in app.leaf_statuses().items() if s != Status.INVALID})
                out["path"].append(w.robot_pose()[:2])
                out["tid"].append(app.blackboard(keys.TARGET_ID))
                if len(out["ran"]) > 8 * prof.control_rate_hz:
                    break
            app.robot.advance(prof.dt)
        out["contacts"], out["target_id"] = w.contact_steps, tid
        return out
    finally:
        app.shutdown()


@pytest.mark.parametrize("go", [True, False])
def test_target_lost_round_a_corner_is_found_by_going_where_it_was_last_seen(go):
    """The person vanishes round the corner of a narrow L and walks on up the next leg. Going to
    the last sighting (GoToLastSeen, looking on along their way) the robot sees up the leg and
    follows again before any search; standing where it lost them (the hold without it) it turns
    in place behind the wall and does not find them in 8 s."""
    r = _lose_round_the_corner(go)
    assert r["hidden_from"][0] < 5.2  # the base was still in the east leg when they vanished
    assert "PolicyStep" not in r["ran"][1]  # the test's premise: they are out of view
    searched = any("RotateSearch" in ran for ran in r["ran"])
    if go:
        back = next(i for i, ran in enumerate(r["ran"]) if i and "PolicyStep" in ran)
        assert all("GoToLastSeen" in ran for ran in r["ran"][1:back])
        assert back < 3 * 15 and not searched and "PolicyStep" in r["ran"][-1]
        assert all(t == r["target_id"] for t in r["tid"])
        assert r["path"][-1][1] > 2.0  # up the north leg behind them
        assert r["contacts"] == 0
        assert min(math.dist(p, (5.4, 0.6)) for p in r["path"]) > 0.25 + 0.05  # clear of the inner corner
    else:
        assert searched and not any("PolicyStep" in ran for ran in r["ran"][1:])


def test_trail_survives_a_brief_loss_and_restarts_after_a_longer_one():
    """Seen again within ``max_gap_s`` the trail goes on (round a corner the person is still on it);
    seen again later (after a search), it starts afresh where they are now: the old one leads back
    to where they were before."""
    import py_trees
    from py_trees.common import Access

    from follower.types import ObstacleScan, RobotState, TargetPose

    keys.clear_namespace()
    leaf = FollowTrail(max_gap_s=3.0)
    w = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for k in (keys.ROBOT_STATE, keys.TARGET_POSE):
        w.register_key(key=k, access=Access.WRITE)
    empty = ObstacleScan(0.0, np.full((45, 2), np.nan), np.full(45, np.inf))

    def see(t: float, x: float) -> list:
        w.set(keys.ROBOT_STATE, RobotState(t, obstacles=ObstacleScan(t, empty.laser_points, empty.laser_ranges)))
        w.set(keys.TARGET_POSE, TargetPose(True, distance=x, x=x, y=0.0))
        leaf.tick_once()
        return leaf.bb.get(keys.TRAIL)

    for i in range(5):
        see(0.1 * i, 1.0 + 0.2 * i)
    assert len(see(2.5, 2.0)) == 6  # 2 s unseen: the same trail, one point more
    assert see(6.0, 3.0) == [(3.0, 0.0)]  # 3.5 s unseen: a new trail
    keys.clear_namespace()


def _wall(a, b, step: float = 0.05) -> np.ndarray:
    """Laser-like points every ``step`` along the segment a-b (odometry frame)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _trail_goal(trail: list[tuple[float, float]], robot: tuple[float, float], theta: float, walls: np.ndarray, graze: bool = True):
    leaf = FollowTrail(graze=graze)
    leaf._trail = [(0.1 * i, x, y) for i, (x, y) in enumerate(trail)]
    r = np.array(robot, float)
    return leaf._trail_goal(r, np.array(trail[-1], float), walls, theta)


def test_a_person_come_back_through_a_doorway_past_the_base_is_followed_through_it():
    """The person walked up to the base, past it and through a 0.85 m doorway (1004); their walk
    up to the base is the only part in reach at the usual clearance. With ``graze`` the goal is
    through the doorway; without it (the default), a point of that walk, behind the base."""
    walls = np.concatenate([_wall((-2.0, 0.0), (-0.425, 0.0)), _wall((0.425, 0.0), (2.0, 0.0))])
    walk_up = [(0.0, -2.0 + 0.1 * i) for i in range(12)]  # north to 0.35 m short of the base's side
    through = [(0.1, -0.1), (0.1, 0.1), (0.05, 0.3), (0.0, 0.5), (0.0, 0.7)]
    robot = (-0.3, -0.55)
    goal = _trail_goal(walk_up + through, robot, 0.0, walls)
    assert goal is not None and goal.via_trail
    gx, gy = robot[0] + goal.x, robot[1] + goal.y  # theta 0: base frame = odometry frame, shifted
    assert gy > 0.0, f"goal {gx:.2f},{gy:.2f} is not through the doorway"
    old = _trail_goal(walk_up + through, robot, 0.0, walls, graze=False)
    assert old is not None and robot[1] + old.y < robot[1]  # behind the base, on the walk up


def test_a_base_standing_at_the_inner_corner_is_sent_round_it():
    """The base stands 0.43 m from an L's inner corner, the person up the next leg (1038): no
    trail point clears the corner by the usual clearance. With ``graze`` the goal is the trail's
    point round the corner the base reaches grazing; without it, none (straight at the person,
    through the corner)."""
    corner = np.zeros(2)  # the inner corner; the corridors run west (y < 0) and north (x > 0), 1.38 m wide
    walls = np.concatenate([_wall((-3.0, 0.0), corner), _wall(corner, (0.0, 3.0)),
                            _wall((-3.0, -1.38), (1.38, -1.38)), _wall((1.38, -1.38), (1.38, 3.0))])
    trail = [(0.23, -0.38), (0.33, -0.33), (0.43, -0.30), (0.43, -0.20), (0.48, -0.09), (0.44, 0.01),
             (0.48, 0.13), (0.50, 0.24), (0.51, 0.34), (0.54, 0.45), (0.58, 0.55), (0.60, 0.64)]
    robot, theta = (-0.14, -0.41), 0.92
    goal = _trail_goal(trail, robot, theta, walls)
    assert goal is not None and goal.via_trail
    c, s = math.cos(theta), math.sin(theta)
    g = np.array([robot[0] + c * goal.x - s * goal.y, robot[1] + s * goal.x + c * goal.y])
    assert g[0] > 0.3 and g[1] < 0.0, f"goal {g.round(2)} is not on the way round the corner"
    # its line keeps the base's rim off the corner (the obstacle rule slides it past)
    assert _seg_dist(corner, np.array(robot), g) >= BASE_RADIUS + GRAZE_CLEARANCE_M - 1e-6
    assert _trail_goal(trail, robot, theta, walls, graze=False) is None
