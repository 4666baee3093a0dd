"""The behaviour tree on the real simulator: which leaf runs when."""

import numpy as np
from py_trees.common import Status

from follower.app import FollowerApp
from follower.behaviors import keys
from follower.config import load_profile
from follower.geometry import BASE_RADIUS
from follower.sim.people import PERSON_RADIUS
from follower.tree import LEAF_NAMES, build_tree, render

CORRIDOR = {
    "name": "straight",
    "corridors": [{"path": [[-2, 0], [12, 0]], "width": 3.0}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"behaviour": "static", "start": [1.1, 0.0], "yaw": 0.0},
}


def make_app(overrides=(), scenario=CORRIDOR):
    prof = load_profile("sim", ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false", *overrides])
    app = FollowerApp(prof, scenario=scenario, seed=0)
    app.setup()
    return app


def step(app, seconds):
    """Tick and advance; collect which leaves ran (RUNNING or SUCCESS or FAILURE) on each tick."""
    ran = []
    for _ in range(int(round(seconds * app.profile.control_rate_hz))):
        app.tick()
        ran.append({n: s for n, s in app.leaf_statuses().items() if s != Status.INVALID})
        app.robot.advance(app.profile.dt)
    return ran


def test_tree_builds_without_a_robot_and_lists_all_leaves(sim_profile):
    text = render(build_tree(sim_profile), status=False)
    for name in LEAF_NAMES:
        assert name in text


def test_follows_then_recovers_when_target_removed_and_resumes_when_it_reappears():
    app = make_app()
    try:
        world = app.world
        ran = step(app, 2.0)
        assert ran[-1].get("PolicyStep") == Status.SUCCESS
        assert "RotateSearch" not in ran[-1]
        last = np.array(world.person(world.target_id).xy, dtype=float)
        start = np.array(world.robot_pose()[:2])
        world.remove_person(world.target_id)
        # shorter than lost_timeout_s (3 s): no search; the base goes to where the person was
        # (the lasers see the place empty: up to 0.1 m from its rim) and holds still there
        ran = step(app, 2.5)
        assert all("RotateSearch" not in r for r in ran)
        assert ran[0].get("GoToLastSeen") == Status.RUNNING
        assert ran[-1].get("GoToLastSeen") == Status.FAILURE and ran[-1].get("LookWhereLastSeen") == Status.SUCCESS
        here = np.array(world.robot_pose()[:2])
        gap = float(np.linalg.norm(last - here)) - PERSON_RADIUS - BASE_RADIUS  # rim to where the person's front was
        assert np.linalg.norm(here - start) > 0.4 and 0.05 <= gap < 0.3
        assert abs(world.robot_state().vtheta) < 1e-6 and abs(world.robot_state().vx) < 1e-6
        ran = step(app, 1.5)  # now past the timeout: the search runs and turns the robot
        assert any(r.get("RotateSearch") == Status.RUNNING for r in ran)
        assert abs(world.robot_state().vtheta) > 0.1 or abs(world.robot_state().head_yaw) > 0.5
        # put the same person back in front of the robot: following resumes
        x, y, th = world.robot_pose()
        gaze = th + world.robot_state().head_yaw
        world.teleport_person(world.target_id, x + 1.3 * np.cos(gaze), y + 1.3 * np.sin(gaze))
        world.set_present(world.target_id, True)
        ran = step(app, 1.0)
        assert ran[-1].get("PolicyStep") == Status.SUCCESS
        assert app.blackboard(keys.TARGET_ID) == world.target_id
    finally:
        app.shutdown()


def test_person_missed_by_the_camera_where_last_seen_is_approached_no_nearer_than_the_minimum():
    """The camera stops seeing the target (a detector miss) while they stand where they were: the
    lasers see their legs there, so GoToLastSeen takes the place for occupied and the base stops
    ``distances.min_m`` short of it; it never closes inside the minimum distance."""
    app = make_app()
    try:
        world = app.world
        tid = world.target_id
        step(app, 2.0)
        world.teleport_person(tid, *(np.array(world.robot_pose()[:2]) + [1.6, 0.0]))
        step(app, 1.0)
        tracker = app.components.tracker  # the oracle: fed the simulator's truth, less the target from now on
        truth = tracker._truth
        tracker._truth = lambda: [p for p in truth() if p.person_id != tid]
        gaps = []
        for _ in range(int(2.8 * app.profile.control_rate_hz)):
            ran = step(app, 1 / app.profile.control_rate_hz)[0]
            assert "PolicyStep" not in ran
            gaps.append(world.distance_to(tid))
        assert ran.get("GoToLastSeen") is not None  # it went where they were ...
        assert world.distance_to(tid) < 1.6 - 0.25 - 0.4  # ... most of the way ...
        assert min(gaps) >= app.profile.distances.min_m  # ... but never inside the minimum distance
    finally:
        app.shutdown()


def test_stop_sent_on_shutdown():
    app = make_app()
    world = app.world
    step(app, 1.0)
    world.teleport_person(world.target_id, 2.5, 0.0)
    step(app, 0.5)
    assert app.robot.state().vx > 0.05
    app.robot.keep_sent = True
    app.shutdown()
    assert app.robot.sent and not app.robot.sent[-1].moving
