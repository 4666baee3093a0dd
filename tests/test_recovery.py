"""Recovery on the real simulator (oracle perception): which leaf runs when, and where it looks."""

import json
import math

import numpy as np
import pytest
from py_trees.common import Status

from follower.app import FollowerApp
from follower.behaviors import keys
from follower.config import load_profile

ROOM = {
    "name": "room",
    "walls": [[-6, -6, 6, -6], [6, -6, 6, 6], [6, 6, -6, 6], [-6, 6, -6, -6]],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"behaviour": "static", "start": [1.2, 0.0], "yaw": math.pi},
}


def make_app(overrides=()):
    prof = load_profile(
        "sim", ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false", "sim.render_depth=false", *overrides]
    )
    app = FollowerApp(prof, scenario=ROOM, seed=0)
    app.setup()
    return app


def step(app, seconds, before=None):
    """Tick and advance; per tick the leaves that ran, the search phase and the command sent."""
    out = []
    for _ in range(int(round(seconds * app.profile.control_rate_hz))):
        if before is not None:
            before()
        app.tick()
        ran = {n: s for n, s in app.leaf_statuses().items() if s != Status.INVALID}
        out.append((ran, app.blackboard(keys.SEARCH_PHASE), app.blackboard(keys.COMMAND), app.blackboard(keys.TARGET_ID)))
        app.robot.advance(app.profile.dt)
    return out


def place(world, person_id, bearing, dist):
    """Put a person at ``bearing`` from the camera's gaze, ``dist`` m from the base, facing the robot."""
    x, y, th = world.robot_pose()
    g = th + world.robot_state().head_yaw + bearing
    px, py = x + dist * math.cos(g), y + dist * math.sin(g)
    world.teleport_person(person_id, px, py, math.atan2(y - py, x - px))


def test_short_loss_holds_still_without_searching():
    app = make_app()
    try:
        world = app.world
        assert step(app, 1.0)[-1][0].get("PolicyStep") == Status.SUCCESS
        yaw0 = world.robot_state().head_yaw
        world.remove_person(world.target_id)
        ran = step(app, 2.5)  # < lost_timeout_s (3 s): to where it was (GoToLastSeen), then still
        assert all("RotateSearch" not in r for r, *_ in ran)
        assert ran[-1][0].get("GoToLastSeen") == Status.FAILURE and ran[-1][0].get("LookWhereLastSeen") == Status.SUCCESS
        st = world.robot_state()
        assert abs(st.vtheta) < 1e-6 and abs(st.vx) < 1e-6
        assert abs(st.head_yaw - yaw0) < 0.2  # no head sweep either
    finally:
        app.shutdown()


@pytest.mark.parametrize("side,go", [(1, False), (-1, False), (1, True), (-1, True)])
def test_brief_loss_looks_where_the_target_left_the_image(side, go):
    """A person last seen at the image border who steps just outside it: the head turns after them
    and following resumes before any search; a held head would lose them. The base stays put, or
    with GoToLastSeen turns toward where they were."""
    app = make_app([f"recovery.go_to_last_seen={str(go).lower()}"])
    try:
        world = app.world
        tid = world.target_id
        step(app, 1.0)
        x, y, th = world.robot_pose()
        gaze = th + world.robot_state().head_yaw
        half_fov = math.radians(app.profile.camera.rgb_hfov_deg) / 2

        def at(bearing):
            g = gaze + bearing
            px, py = x + 1.3 * math.cos(g), y + 1.3 * math.sin(g)
            world.teleport_person(tid, px, py, math.atan2(y - py, x - px))

        at(side * (half_fov - 0.12))  # at the border: seen there for one tick
        step(app, 1 / app.profile.control_rate_hz)
        at(side * (half_fov + 0.3))  # now outside the image the camera had
        ran = step(app, 2.0)  # < lost_timeout_s (3 s)
        hold = "GoToLastSeen" if go else "LookWhereLastSeen"
        waits = [r for r in ran if r[0].get(hold) in (Status.SUCCESS, Status.RUNNING)]
        assert waits, "the target was not lost at all: the test does not test the hold"
        assert all("RotateSearch" not in r for r, *_ in ran)
        if go:  # toward where they were: turning their way
            assert all(side * cmd.vtheta > 0.1 for r, _, cmd, _ in waits)
        else:
            assert all(abs(cmd.vx) < 1e-9 and abs(cmd.vtheta) < 1e-9 for r, _, cmd, _ in waits)  # base still
        assert side * waits[-1][2].head_yaw > 0.3  # the head went after them
        assert ran[-1][0].get("PolicyStep") == Status.SUCCESS and ran[-1][3] == tid  # and found them
    finally:
        app.shutdown()


@pytest.mark.parametrize("side,head_first", [(1, True), (-1, True), (1, False), (-1, False)])
def test_long_loss_searches_toward_the_last_seen_side(side, head_first):
    app = make_app(["recovery.lost_timeout_s=1.0", f"recovery.head_first={str(head_first).lower()}"])
    try:
        world = app.world
        tid = world.target_id
        step(app, 1.0)
        for b in (0.2, 0.3, 0.4):  # the target steps out of the image on one side ...
            place(world, tid, side * b, 1.3)
            step(app, 1 / 15)
        world.remove_person(tid)  # ... and is gone
        ran = step(app, 0.6)
        assert all("RotateSearch" not in r for r, *_ in ran)
        ran = step(app, 1.6)
        assert any(r.get("RotateSearch") == Status.RUNNING for r, *_ in ran)
        yaws = [cmd.head_yaw for r, _, cmd, _ in ran if "RotateSearch" in r]
        first_side = next(np.sign(y) for y in yaws if abs(y) > 0.5)
        assert first_side == side  # the head looks toward where the target went first
        if not head_first:
            turns = [cmd.vtheta for r, _, cmd, _ in ran if "RotateSearch" in r and abs(cmd.vtheta) > 1e-3]
            assert turns and np.sign(turns[0]) == side  # the base turns the same way
            assert np.sign(world.robot_state().vtheta) == side
    finally:
        app.shutdown()


def _lose_until_asked(app):
    """Follow 1 s, take the target away, tick 3.5 s: the search (2 s) fails and the robot asks."""
    step(app, 1.0)
    old = app.world.target_id
    app.world.remove_person(old)
    ran = step(app, 3.5)
    assert app.world.spoken == [app.profile.recovery.speech_text]
    return old, ran


def test_search_timeout_speaks_without_blocking_and_touch_retargets_most_central():
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=2.0"])
    try:
        world = app.world
        old, ran = _lose_until_asked(app)
        assert any(r.get("RotateSearch") == Status.FAILURE for r, *_ in ran)
        assert world.spoken == [app.profile.recovery.speech_text]
        spoke = [r for r, *_ in ran if r.get("Speak") == Status.SUCCESS]
        assert spoke and spoke[0].get("WaitForHeadTouch") == Status.RUNNING  # same tick: speech never blocks
        st = world.robot_state()
        assert abs(st.head_yaw) < 0.05 and abs(st.vtheta) < 1e-6  # waiting: base still, head forward
        # two people step in front; nobody is taken before the touch, the central one after it
        x, y, th = world.robot_pose()
        fwd, left = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        off = world.spawn_person(*(np.array([x, y]) + 1.5 * fwd + 0.6 * left), yaw=th + math.pi)
        central = world.spawn_person(*(np.array([x, y]) + 1.2 * fwd - 0.05 * left), yaw=th + math.pi)
        step(app, 0.5)
        assert app.blackboard(keys.TARGET) is None and app.blackboard(keys.TARGET_ID) == old
        world.touch_head()
        ran = step(app, 0.5)
        assert app.blackboard(keys.TARGET_ID) == central != off
        assert ran[-1][0].get("PolicyStep") == Status.SUCCESS
    finally:
        app.shutdown()


def test_touched_by_someone_beside_it_the_robot_looks_around_and_takes_them():
    """Whoever touched the head may stand beside the robot (it blocked a doorway): the head looks
    to either side until someone within reach is seen, and that person becomes the target."""
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=2.0", "sim.render_depth=true"])  # depth: who is near
    try:
        world = app.world
        _lose_until_asked(app)
        x, y, th = world.robot_pose()
        side = 1.75  # rad left of the base's heading: outside the camera's view with the head ahead
        helper = world.spawn_person(x + 0.9 * math.cos(th + side), y + 0.9 * math.sin(th + side), yaw=th + side + math.pi)
        far = 0.75  # someone across the room, whom the look sees first (head at +0.9): not taken
        world.spawn_person(x + 4.0 * math.cos(th + far), y + 4.0 * math.sin(th + far), yaw=th + far + math.pi)
        step(app, 0.5)
        assert app.blackboard(keys.TARGET) is None  # not seen, not taken
        world.touch_head()
        ran = step(app, 6.0)
        assert app.blackboard(keys.TARGET_ID) == helper
        assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
        assert world.robot_state().head_yaw > 0.5 or abs(world.robot_pose()[2] - th) > 0.5  # turned to them
    finally:
        app.shutdown()


@pytest.mark.parametrize("walker_speed", [0.4, 0.7])
def test_a_person_walking_past_in_front_is_not_taken_for_the_one_who_touched(walker_speed):
    """The helper touches the head standing beside the robot while someone walks to and fro
    0.7 m in front of it (within reach, most central): whoever answered stands still, so the
    head looks round for a standing person within reach and the helper becomes the target."""
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=2.0", "sim.render_depth=true"])
    try:
        from follower.sim.people import WaypointWalker

        world = app.world
        _lose_until_asked(app)
        x, y, th = world.robot_pose()
        fwd, left = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        side = 1.75
        helper = world.spawn_person(x + 0.9 * math.cos(th + side), y + 0.9 * math.sin(th + side), yaw=th + side + math.pi)
        ends = [tuple(np.array([x, y]) + 0.7 * fwd + s * left) for s in (0.8, -0.8)]
        walker = world.spawn_person(*ends[0], yaw=th - math.pi / 2, behaviour=WaypointWalker(ends, walker_speed, loop=True, turn_pause_s=0.0))
        step(app, 1.5)
        assert app.blackboard(keys.TARGET) is None
        world.touch_head()
        ran = step(app, 8.0)
        assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
        assert app.blackboard(keys.TARGET_ID) == helper != walker
    finally:
        app.shutdown()


def _around(world):
    """``at(bearing, dist)``: the odometry-frame point at that bearing from the base's heading."""
    x, y, th = world.robot_pose()
    return lambda bearing, dist: (x + dist * math.cos(th + bearing), y + dist * math.sin(th + bearing))


def _asked_with_depth(*overrides):
    """An app (depth on, to tell who is near) that has lost its target and asked for help; the
    base's heading then, and ``at`` for points around it."""
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=2.0", "sim.render_depth=true", *overrides])
    _lose_until_asked(app)
    return app, app.world.robot_pose()[2], _around(app.world)


def _walk_to(app, pid, goal, speed, limit_s=20.0):
    """Person ``pid`` walks to ``goal`` and stops there facing the robot; the ticks on the way."""
    from follower.sim.people import GoTo

    x, y, _ = app.world.robot_pose()
    walk = GoTo(goal, math.atan2(y - goal[1], x - goal[0]), speed=speed)
    app.world.person(pid).behaviour = walk
    ran = []
    for _ in range(int(limit_s / 0.25)):
        ran += step(app, 0.25)
        if walk.done:
            return ran
    raise AssertionError(f"{pid} never got to {goal}: the test does not test what it says")


def _touch_takes(app, ran, helper, other):
    """Touch the head and tick 6 s: Retarget ran and took ``helper``, not ``other``."""
    app.world.touch_head()
    ran = ran + step(app, 6.0)
    assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
    assert app.blackboard(keys.TARGET_ID) == helper != other


def _walk_up_touch_and_leave(app, helper, spot, leave_to):
    """The helper walks to ``spot``, stands 1 s, touches the head and walks off to ``leave_to``
    (the sim's scripted helper does the same); ticks through it all, then 6 s more."""
    from follower.sim.people import GoTo

    ran = _walk_to(app, helper, spot, 0.8) + step(app, 1.0)
    app.world.touch_head()
    app.world.person(helper).behaviour = GoTo(leave_to, 0.0, speed=0.5)
    return ran + step(app, 6.0)


@pytest.mark.parametrize("case", ["bystander_beside_the_helper", pytest.param("bystander_behind_the_other_way", marks=pytest.mark.slow),
                                  pytest.param("helper_hidden_behind_a_bystander", marks=pytest.mark.slow)])
def test_the_one_who_walked_up_and_touched_is_taken_not_a_bystander_standing_near(case):
    """Nobody in view at the touch; a bystander stands within reach, still, all along, and the
    helper walks up beside the robot, touches and walks off. 1006: the bystander 0.3 m from the
    helper was taken (standing, within reach, seen first); 1010: the look round turned left first
    and took a bystander behind-left while the helper had come from the right; 1005: the helper
    stood behind a bystander standing in front. The lasers saw the helper walk up (the head
    follows their legs), or the camera did: the helper is taken."""
    app, th, at = _asked_with_depth()
    try:
        world = app.world
        if case == "bystander_beside_the_helper":
            stand, spot, start = (0.9, 0.7), (1.2, 1.0), (0.5, 3.5)
        elif case == "bystander_behind_the_other_way":
            stand, spot, start = (2.3, 1.2), (-1.1, 0.9), (-0.6, 3.5)
        else:  # 1005: the bystander stands 0.6 m in front, the helper touches from behind them
            stand, spot, start = (0.0, 0.62), (0.08, 0.95), (0.4, 3.5)
        bystander = world.spawn_person(*at(*stand), yaw=th + stand[0] + math.pi)
        helper = world.spawn_person(*at(*start), yaw=th + start[0] + math.pi)
        step(app, 0.5)
        ran = _walk_up_touch_and_leave(app, helper, at(*spot), at(spot[0] + 0.3, 3.0))
        assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
        assert app.blackboard(keys.TARGET_ID) == helper != bystander
    finally:
        app.shutdown()


@pytest.mark.parametrize("stand", [(0.25, 0.8), (-0.2, 1.1)])
def test_a_bystander_standing_in_front_all_along_is_not_taken_for_a_helper_who_touched_from_the_side(stand):
    """1006: a bystander stood 0.8 m in front, in view, from before the request; the helper, the
    front taken, walked up from out of view to 1 m at +55 deg (the lasers' front-left gap, so
    neither camera nor lasers saw the walk-up), touched and walked off; the bystander, standing
    within reach, was taken at once (481 wrong ticks). Someone who stood there all along while
    the robot asked is the last guess, not the first: the head looks round and takes the helper."""
    app, th, at = _asked_with_depth()
    try:
        world = app.world
        bystander = world.spawn_person(*at(*stand), yaw=th + stand[0] + math.pi)
        helper = world.spawn_person(*at(0.96, 4.0), yaw=th + 0.96 + math.pi)
        step(app, 7.0)  # the bystander is seen standing there for longer than any walk-up
        assert app.blackboard(keys.TARGET) is None
        ran = _walk_up_touch_and_leave(app, helper, at(0.96, 0.96), at(1.3, 3.0))
        assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
        assert app.blackboard(keys.TARGET_ID) == helper != bystander
    finally:
        app.shutdown()


# (helper from, helper to, walker from, walker to, seconds the walker stands before the touch):
# (bearing from the base's heading, distance)
TWO_WHO_STOPPED = {
    # 1005: the helper walked up in front, in view, and stopped; a random walker then stopped within
    # reach beside the robot, out of view. To the lasers both walked up and stopped, the walker
    # last, and the head turned to the walker's legs. The camera saw the helper: their track says who.
    "camera_saw_the_helper": ((0.05, 3.0), (0.05, 0.95), (1.3, 2.6), (1.3, 0.8), 0.6),
    # 1036: both out of view; the walker paused 1.4 m off at the end of its loop after the helper
    # stopped 0.9 m beside the robot. The hand reached the head: the nearer, not the newest stop.
    "both_out_of_view": ((1.2, 3.0), (1.2, 0.9), (-1.3, 3.2), (-1.3, 1.4), 1.2),
}


def test_the_helper_who_walked_past_a_bystander_to_the_front_is_taken():
    """1001: a bystander stood 0.63 m off behind-left all along; the helper walked past them and
    stopped 0.94 m in front, in view but seen only from 0.8 m (no walk-up by the camera). One echo
    of the bystander's legs moved 1 s before the touch: to the lasers it walked up and stopped,
    nearer than the helper, the head turned to it and the bystander was taken (401 wrong ticks).
    Someone standing there before the walk-up began is not who walked up."""
    from follower.sim.people import WaypointWalker

    app, th, at = _asked_with_depth()
    try:
        world = app.world
        bystander = world.spawn_person(*at(2.19, 0.63), yaw=th + 2.19 + math.pi)
        # the helper's walk in 1001 (bearing, distance), passing behind the bystander and round the
        # base (there 0.56 m from its centre; people now keep 0.75 m)
        path = [at(b, d) for b, d in ((1.86, 2.42), (2.03, 1.13), (1.9, 0.9), (1.66, 0.8), (1.29, 0.8), (0.82, 0.8),
                                      (0.41, 0.85), (0.13, 0.9), (0.0, 0.94))]
        helper = world.spawn_person(*path[0], yaw=th)
        # the bystander stands there well before the helper's walk-up window begins (spawned 0.3 s
        # before it, it passed only because an echo of theirs on a laser's outermost ray read as
        # out of the field, hence never "moved", and counted as standing there before)
        step(app, 1.5)
        walk = WaypointWalker(path, 0.8, loop=False, turn_pause_s=0.0)
        world.person(helper).behaviour = walk
        ran = []
        for _ in range(40):
            ran += step(app, 0.25)
            if walk.done:
                break
        assert walk.done and math.dist(world.person(helper).xy, world.person(bystander).xy) > 0.5
        # the lasers lose the bystander's legs for a moment and see them again (in 1001 one leg's
        # echo "moved" 0.6 s before the touch): free space, then an echo that stays, stood for more than
        # STOOD_S as a helper who stopped to touch
        ran += step(app, 0.2)
        world.set_present(bystander, False)
        ran += step(app, 0.4)
        world.set_present(bystander, True)
        ran += step(app, 1.2)
        _touch_takes(app, ran, helper, bystander)
    finally:
        app.shutdown()


def test_the_helper_who_walked_up_long_before_touching_is_no_bystander():
    """1001: asked, the target walked up from 2.9 m to 0.95 m in front and stood 5.6 s before it
    touched. In the ``APPROACH_S`` before the touch it had only stood: it counted as a bystander
    there all along, and a walker walking away within reach at the touch was taken. Whoever walked
    up since the request is no bystander; with the walker going, the helper is taken."""
    from follower.sim.people import WaypointWalker

    app, th, at = _asked_with_depth()
    try:
        world = app.world
        helper = world.spawn_person(*at(0.0, 2.9), yaw=th + math.pi)
        walker = world.spawn_person(*at(0.9, 1.9), yaw=th - 2.0)
        step(app, 0.5)
        ran = _walk_to(app, helper, at(0.0, 0.95), 0.8) + step(app, 4.6)
        # the walker crosses in front of the base and walks away, within reach at the touch
        walk = WaypointWalker([at(0.9, 1.9), at(0.35, 0.95), at(0.35, 3.0)], 0.8, loop=False, turn_pause_s=0.0)
        world.person(walker).behaviour = walk
        ran += step(app, 2.0)
        x, y, _ = world.robot_pose()
        assert math.dist(world.person(walker).xy, (x, y)) < 1.4 and not walk.done
        _touch_takes(app, ran, helper, walker)
    finally:
        app.shutdown()


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c == "both_out_of_view" else c for c in TWO_WHO_STOPPED])
def test_of_two_who_walked_up_and_stopped_the_helper_is_taken(case):
    h0, h1, w0, w1, wait = TWO_WHO_STOPPED[case]
    app, th, at = _asked_with_depth()
    try:
        world = app.world
        helper = world.spawn_person(*at(*h0), yaw=th + h0[0] + math.pi)
        walker = world.spawn_person(*at(*w0), yaw=th + w0[0] + math.pi)
        step(app, 0.5)
        ran = _walk_to(app, helper, at(*h1), 0.8)
        ran += _walk_to(app, walker, at(*w1), 1.2, limit_s=5.0)  # stops after the helper did
        ran += step(app, wait)
        _touch_takes(app, ran, helper, walker)
    finally:
        app.shutdown()


def test_legs_that_walked_past_before_the_touch_are_not_the_helper():
    """HelperLegs on the real lasers: someone who walked past within reach and went on is not
    where the touch came from (their echoes are gone), a bystander who never moved is not either;
    with nobody else walking up, no place is given and the look round decides."""
    from follower.perception.echoes import HelperLegs
    from follower.sim.people import GoTo

    app = make_app(["sim.render_depth=false"])
    try:
        world = app.world
        world.remove_person(world.target_id)
        x, y, th = world.robot_pose()
        world.spawn_person(x + 0.8 * math.cos(th + 1.3), y + 0.8 * math.sin(th + 1.3))  # stands all along
        passer = world.spawn_person(x + 1.0 * math.cos(th) - 2.0 * math.sin(th), y + 1.0 * math.sin(th) + 2.0 * math.cos(th))
        world.person(passer).behaviour = GoTo((x + 1.0 * math.cos(th) + 3.0 * math.sin(th), y + 1.0 * math.sin(th) - 3.0 * math.cos(th)), 0.0, speed=0.8)
        legs = HelperLegs(1.5)
        seen_walking = False
        for _ in range(int(8.0 / app.profile.dt)):
            legs.feed(world.robot_state())
            seen_walking |= bool(legs._walked)
            app.robot.advance(app.profile.dt)
        assert seen_walking, "the passer's legs were never seen moving: the test does not test them"
        assert legs.touched(world.robot_state()) is None and legs.place is None
    finally:
        app.shutdown()


def test_a_touch_before_the_request_is_no_answer_to_it():
    """A head touch latched while the robot was still searching (someone brushing past) does not
    count once it asks: whoever stands in front is taken only after a touch that follows it."""
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=2.0"])
    try:
        world = app.world
        step(app, 1.0)
        old = world.target_id
        world.remove_person(old)
        step(app, 1.5)  # searching, not asked yet
        assert world.spoken == []
        world.touch_head()
        x, y, th = world.robot_pose()
        step(app, 2.5)
        assert world.spoken == [app.profile.recovery.speech_text]
        x, y, th = world.robot_pose()
        front = world.spawn_person(x + 1.2 * math.cos(th), y + 1.2 * math.sin(th), yaw=th + math.pi)
        ran = step(app, 1.0)
        assert app.blackboard(keys.TARGET_ID) == old and ran[-1][0].get("WaitForHeadTouch") == Status.RUNNING
        world.touch_head()
        step(app, 0.5)
        assert app.blackboard(keys.TARGET_ID) == front
    finally:
        app.shutdown()


def test_search_that_finds_another_person_does_not_lock_onto_them():
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=6.0"])
    try:
        world = app.world
        step(app, 1.0)
        old = world.target_id
        other = world.spawn_person(0.0, 0.0, 0.0)
        place(world, other, math.radians(100), 1.5)  # out of view, where the head sweep will pass
        world.remove_person(old)
        tracker = app.components.tracker
        locks = []
        for name in ("lock", "lock_most_central"):
            orig = getattr(tracker, name)
            setattr(tracker, name, lambda *a, _o=orig, _n=name: (locks.append(_n), _o(*a))[1])
        ran = step(app, 5.0)
        phases = [ph for r, ph, *_ in ran if "RotateSearch" in r]
        assert "dwell" in phases  # it stopped to look at the newcomer ...
        assert phases[-1] != "dwell" and ran[-1][0].get("RotateSearch") == Status.RUNNING  # ... and moved on
        assert all(tid == old for *_, tid in ran)
        assert all(r.get("PolicyStep") is None for r, *_ in ran)
        assert locks == []  # the search never locks anyone
    finally:
        app.shutdown()


def test_drive_to_last_seen_approaches_through_the_safety_layer():
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.drive_to_last_seen=true"])
    try:
        world = app.world
        tid = world.target_id
        step(app, 1.0)
        place(world, tid, 0.0, 2.6)
        step(app, 0.3)
        last = world.person(tid).xy.copy()
        world.remove_person(tid)
        x0 = world.robot_pose()[0]
        ran = step(app, 3.0)
        phases = [ph for r, ph, *_ in ran if "RotateSearch" in r]
        assert phases and phases[0] == "drive"
        assert world.robot_pose()[0] > x0 + 0.3  # drove toward where the target was
        assert np.linalg.norm(last - np.array(world.robot_pose()[:2])) > app.profile.distances.min_m
    finally:
        app.shutdown()


def test_eval_recovery_writes_metrics_and_plot(tmp_path):
    from follower.eval.recovery import eval_recovery

    # the hold stands still (no GoToLastSeen): turning toward the last sighting, the base sees the
    # moved person and the trial never reaches the helper
    prof = load_profile("sim", ["perception=oracle", "controller.kind=proportional", "recovery.lost_timeout_s=0.5",
                                "recovery.search_timeout_s=0.2", "sim.render_depth=false", "recovery.go_to_last_seen=false"])
    m = eval_recovery(1, 3, tmp_path, prof, distractors=1, progress=False, perception="oracle")
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("trials", "first_stage_success_rate", "wrong_person_rate", "median_time_to_reacquire_s",
              "second_stage_success_rate", "perception"):
        assert k in saved
    assert (tmp_path / "recovery.png").stat().st_size > 1000
    assert m["trials"] == 1 and m["perception"] == "oracle" and m["wrong_person_rate"] == 0.0
    rec = m["records"][0]
    assert rec["reached_second_stage"] and rec["second_stage"]  # the scripted helper walked in and touched


def test_a_helper_who_walked_up_while_the_robot_held_on_between_two_requests_is_taken(monkeypatch):
    """1023: asked, the tree held on (a look-alike overlapped the target) and asked again; the
    helper had walked up in front in between and stood 3.5 s before touching. Watched only while
    WaitForHeadTouch ran, the walk-up went unseen, and a walker who came up later, nearer, beside
    the base, was taken from its legs. The watch goes on while the request stands."""
    import follower.tree as tree_mod

    amb: dict = {"s": None}
    monkeypatch.setattr(tree_mod, "ambiguous_s", lambda _bb: amb["s"])
    # held on as among look-alikes, the base stands (GoToLastSeen waits on the tracker's ambiguity,
    # which this test fakes for the tree only)
    app, th, at = _asked_with_depth("recovery.go_to_last_seen=false")
    try:
        world = app.world
        helper = world.spawn_person(*at(0.3, 3.5), yaw=th + 0.3 + math.pi)
        walker = world.spawn_person(*at(-1.2, 2.0), yaw=th - 1.2 + math.pi)
        step(app, 0.5)
        amb["s"] = 0.0  # look-alikes the tracker cannot tell apart: hold on
        ran = _walk_to(app, helper, at(0.0, 0.95), 0.8)
        assert all("WaitForHeadTouch" not in r for r, *_ in ran[5:]), "the tree did not hold on"
        amb["s"] = 10.0  # too long: ask again (no search among look-alikes)
        ran = step(app, 1.0)
        assert world.spoken.count(app.profile.recovery.speech_text) == 2 and any("WaitForHeadTouch" in r for r, *_ in ran)
        ran += _walk_to(app, walker, at(-1.0, 0.8), 1.2)  # beside the base, out of view, nearer
        ran += step(app, 0.5)  # the touch 2.7 s after the helper stopped (1023: 2.9 s)
        _touch_takes(app, ran, helper, walker)
    finally:
        app.shutdown()


def _walk_in(app, pid, frm, to, speed=0.5):
    """Move person ``pid`` from ``frm`` to ``to`` (odometry frame) at ``speed``, a tick at a time, ticking the tree."""
    frm, to = np.asarray(frm, dtype=float), np.asarray(to, dtype=float)
    n = max(1, int(np.linalg.norm(to - frm) / (speed * app.profile.dt)))
    yaw = math.atan2(*(to - frm)[::-1])
    ran = []
    for k in range(1, n + 1):
        p = frm + (to - frm) * k / n
        app.world.teleport_person(pid, float(p[0]), float(p[1]), yaw)
        ran += step(app, app.profile.dt)
    return ran


def _searching(search_timeout_s: float) -> FollowerApp:
    """An app whose target was followed for 1 s and then taken away: after 1 s more the search
    turns the base in place."""
    app = make_app(["recovery.lost_timeout_s=0.5", f"recovery.search_timeout_s={search_timeout_s}"])
    step(app, 1.0)
    app.world.remove_person(app.world.target_id)
    step(app, 1.0)
    return app


def test_someone_who_walked_up_against_the_base_is_given_way_to_and_a_wall_beside_it_is_not():
    """1015, 1045: the target, turned back, walked up to 0.5 m from the base's centre (too close
    for the camera) and stood there while the robot turned in place to search. GiveWay backs the
    base away from them, the head turned to them; a wall as close beside the base, which never
    walked there, is not given way to."""
    app = _searching(20.0)
    try:
        world = app.world
        x, y, th = world.robot_pose()
        a = th + 0.4
        pid = world.spawn_person(x + 2.0 * math.cos(a), y + 2.0 * math.sin(a), yaw=a + math.pi)
        ran = _walk_in(app, pid, (x + 2.0 * math.cos(a), y + 2.0 * math.sin(a)), (x + 0.5 * math.cos(a), y + 0.5 * math.sin(a)))
        ran += step(app, 3.0)
        assert any(r.get("GiveWay") == Status.RUNNING for r, *_ in ran)
        assert world.distance_to(pid) > 0.55 - 0.12 + 0.1  # backed off from 0.5 m (centre) to 0.65 m and more
        assert "GiveWay" not in {n for r, *_ in step(app, 1.0) for n, s in r.items() if s == Status.RUNNING}  # done
    finally:
        app.shutdown()
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=20.0"])
    try:
        world = app.world
        world.remove_person(world.target_id)
        world.set_robot_pose(0.0, 6.0 - 0.05 - 0.36, 0.0)  # the room's wall 0.36 m to the left of the base's centre
        ran = step(app, 4.0)
        assert not any(r.get("GiveWay") == Status.RUNNING for r, *_ in ran)
        assert any(r.get("RotateSearch") == Status.RUNNING for r, *_ in ran)
    finally:
        app.shutdown()


@pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): GiveWay starts for a walker crossing within 0.42 m of the base's centre "
    "(1013, 1021: it moved back and aside, the way they were going). Starting only for someone standing "
    "(no echo moving within 0.4 m for 0.5 s) also kept it from making way for people squeezing slowly "
    "past the base (1000, 1001: in range 0.54 -> 0.47, 0.90 -> 0.68), so that rule was not kept"))
def test_someone_walking_past_against_the_base_is_not_given_way_to():
    """1013, 1021: a walker crossing 0.5 m in front of the base (centres; too close for the
    camera) was given way to; the base moved back and aside, where they were going."""
    app = _searching(60.0)
    try:
        world = app.world
        x, y, th = world.robot_pose()
        ahead, side = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        frm, to = np.array([x, y]) + 0.5 * ahead + 1.5 * side, np.array([x, y]) + 0.5 * ahead - 1.5 * side
        pid = world.spawn_person(*frm, yaw=th - math.pi / 2)
        ran = _walk_in(app, pid, frm, to, speed=0.5)
        assert not any(r.get("GiveWay") == Status.RUNNING for r, *_ in ran)
    finally:
        app.shutdown()


def test_a_target_lost_at_close_range_walking_aside_is_looked_at_where_it_walked_on():
    """1017: the target 0.9 m ahead, walking back toward the base and aside, missed for a frame;
    GoToLastSeen looked 1 m beyond the last sighting along their heading (behind the base's
    side), 1 rad off them, and they were lost for 28 s. With ``recovery.look_ahead=velocity`` the
    gaze goes where they walked on at their own speed since the sighting (at most 1 m on): it
    stays on them and they are found (not the default: README)."""
    from follower.sim.people import WaypointWalker

    app = make_app(["recovery.go_to_last_seen=true", "recovery.look_ahead=velocity"])
    try:
        world = app.world
        tid = world.target_id
        world.teleport_person(tid, 1.4, -0.4, math.pi)
        step(app, 1.0)
        assert app.blackboard(keys.TARGET_ID) == tid
        world.person(tid).behaviour = WaypointWalker([(1.4, -0.4), (0.7, 0.9)], 0.5)
        step(app, 1.3)  # walking toward the base and to its left, seen
        assert app.blackboard(keys.TARGET_ID) == tid
        world.set_present(tid, False)  # missed for a moment ...
        hidden = step(app, 0.2)
        assert any(r.get("GoToLastSeen") == Status.RUNNING for r, *_ in hidden), "the test does not test the hold"
        world.set_present(tid, True)  # ... walking on
        half_fov = math.radians(app.profile.camera.rgb_hfov_deg) / 2
        off = []
        for _ in range(8):
            ran = step(app, 1 / app.profile.control_rate_hz)
            if "GoToLastSeen" in ran[-1][0]:
                to = world.to_base(world.person(tid).xy)
                off.append(abs(math.remainder(math.atan2(to[1], to[0]) - world.robot_state().head_yaw, 2 * math.pi)))
        assert off and max(off) < half_fov - 0.1, (off, half_fov)  # they are in the image the head is turned to
        assert ran[-1][0].get("PolicyStep") == Status.SUCCESS and ran[-1][3] == tid  # and followed again
    finally:
        app.shutdown()


@pytest.mark.parametrize("resume", [True, False])
def test_a_search_taken_away_by_short_holds_goes_on_and_asks_in_time(resume, monkeypatch):
    """1023: the target lost, someone in view as like a look-alike as the target made a short
    ambiguity every few seconds (shorter than ``recovery.ambiguity_timeout_s``: the tree held,
    then searched again). Restarted at every re-entry (the default), the search looks at the last
    sighting again each time, never sweeps the circle nor runs out of time, and the robot never
    asks for help (280 s in 1023). With ``recovery.resume_search`` its own time adds up across the
    holds and the robot asks (and asks again after each later hold, as after any hold)."""
    import follower.tree as tree_mod

    amb: dict = {"s": None}
    monkeypatch.setattr(tree_mod, "ambiguous_s", lambda _bb: amb["s"])
    app = make_app(["recovery.lost_timeout_s=0.5", "recovery.search_timeout_s=4.0", "recovery.go_to_last_seen=false",
                    f"recovery.resume_search={str(resume).lower()}"])
    try:
        step(app, 1.0)
        app.world.remove_person(app.world.target_id)
        ran, clock = [], {"t": 0.0}

        def flicker():  # 2 s searching, then 0.5 s of ambiguity, again and again
            clock["t"] += app.profile.dt
            phase = clock["t"] % 2.5
            amb["s"] = phase - 2.0 if phase >= 2.0 else None

        ran = step(app, 12.0, before=flicker)
        searched = sum(1 for r, *_ in ran if r.get("RotateSearch") == Status.RUNNING) * app.profile.dt
        held = [k for k, (r, *_) in enumerate(ran) if "LookWhereLastSeen" in r]
        assert held and any("RotateSearch" in r for r, *_ in ran[held[-1]:]), "the scene does not interrupt the search"
        if resume:
            assert app.world.spoken and set(app.world.spoken) == {app.profile.recovery.speech_text}
            spoke = next(k for k, (r, *_) in enumerate(ran) if "Speak" in r) * app.profile.dt
            assert spoke < 0.5 + 4.0 + 2 * 0.5 + 1.0, f"asked only after {spoke:.1f} s"
        else:
            assert app.world.spoken == [] and searched > 8.0
    finally:
        app.shutdown()



def test_the_helper_hidden_at_the_touch_by_someone_passing_in_front_is_waited_for():
    """1010 at 220.9 s: the target walked up from 3.3 m, stood 0.96 m in front and touched; in
    the frame of the touch a bystander pacing 0.7 m off hid it, nobody seen then had walked up,
    and the bystander, within reach, was taken (681 wrong-person ticks). Whoever the camera saw walk up
    and stop within reach is still the one who did when hidden at the touch (here by someone who
    stopped in front of them a moment): the robot waits for them (up to a second) rather than take
    whoever else is in view (``recovery.wait_for_hidden_helper``, off by default: README)."""
    app, th, at = _asked_with_depth("recovery.wait_for_hidden_helper=true")
    try:
        world = app.world
        helper = world.spawn_person(*at(0.0, 3.0), yaw=th + math.pi)
        walker = world.spawn_person(*at(1.2, 0.68), yaw=th - math.pi / 2)
        step(app, 0.5)
        ran = _walk_to(app, helper, at(0.0, 1.45), 0.8) + step(app, 1.0)
        ran += _walk_in(app, walker, at(1.2, 0.68), at(0.0, 0.68), speed=0.5) + step(app, 0.6)  # stops in front of the helper
        assert [tr.track_id for tr in app.blackboard(keys.TRACKS)] == [walker], "the helper is not hidden"
        assert not any("GiveWay" in r and r["GiveWay"] == Status.RUNNING for r, *_ in ran), "the walker came too near"
        world.touch_head()
        ran += step(app, 0.4) + _walk_in(app, walker, at(0.0, 0.68), at(-1.2, 0.68), speed=0.5)  # and walks on
        ran += step(app, 3.0)
        assert any(r.get("Retarget") == Status.SUCCESS for r, *_ in ran)
        assert app.blackboard(keys.TARGET_ID) == helper != walker
    finally:
        app.shutdown()


@pytest.mark.parametrize("after", ["stands", "walks_on_within_reach"])
def test_whether_who_walked_up_stands_is_told_by_their_fixes_not_a_noisy_fitted_velocity(after):
    """1023 at 115.9 s: the helper walked up from 2 m and stood 1.1 s at 0.9 m, but two depth
    fixes 0.1 m aside made the velocity fitted to them read 0.22 m/s (over the 0.2 m/s of a walk);
    nobody counted as walked up, and the legs of a bystander pausing nearer were taken. Here the
    fitted velocity reads a walk all along: the one who stands (fixes jittered, two pulled aside)
    walked up; the one who walks on across the front at 0.35 m/s, within reach, did not."""
    from follower.behaviors.recovery import _Approaches
    from follower.types import RobotState, Track

    rng = np.random.default_rng(0)
    st = RobotState(t=0.0)
    ap = _Approaches()
    dt, t = 1.0 / 15.0, 0.0
    x, y = 2.0, 0.0
    while x > 0.9:  # walks up at 0.5 m/s
        x -= 0.5 * dt
        ap.feed([Track(7, (150, 40, 170, 200), xy=(x, y), xy_velocity=(-0.5, 0.0))], st, t)
        t += dt
    for k in range(18):  # 1.2 s more
        if after == "stands":
            jx, jy = rng.normal(0.0, 0.015, 2)
            px, py = x + jx + (0.1 if k in (8, 9) else 0.0), y + jy
        else:
            px, py = x, y + 0.35 * dt * (k + 1)
        tr = Track(7, (150, 40, 170, 200), xy=(px, py), xy_velocity=(0.21, -0.07))
        ap.feed([tr], st, t)
        t += dt
    walked_up = ap.walked_up([tr], st, t - dt)
    assert walked_up == ((7,) if after == "stands" else ())
