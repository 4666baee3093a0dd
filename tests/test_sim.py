"""The simulated world (real pybullet, DIRECT)."""

import numpy as np
import pytest

from follower.config import Profile
from follower.sim.people import RandomWalker, WaypointWalker
from follower.sim.world import SimWorld
from follower.types import Command

DT = 1 / 15

OPEN_ROOM = {"name": "room", "walls": [[-6, -6, 6, -6], [6, -6, 6, 6], [6, 6, -6, 6], [-6, 6, -6, -6]], "robot": {"x": 0, "y": 0}}


@pytest.fixture
def world():
    w = SimWorld(Profile(), OPEN_ROOM, seed=0)
    yield w
    w.close()


def test_base_velocity_and_acceleration_limits(world):
    lim = world.profile.limits
    world.set_command(Command(vx=5.0, vy=-5.0, vtheta=9.0))
    prev = np.zeros(3)
    for _ in range(60):
        world.step(DT)
        st = world.robot_state()
        v = np.array([st.vx, st.vy, st.vtheta])
        acc = np.abs(v - prev) / DT
        assert acc[0] <= lim.max_acc + 1e-6 and acc[1] <= lim.max_acc + 1e-6
        assert acc[2] <= lim.max_acc_theta + 1e-6
        prev = v
    assert st.vx == pytest.approx(lim.max_vx)
    assert st.vy == pytest.approx(-lim.max_vy)
    assert st.vtheta == pytest.approx(lim.max_vtheta)


def test_head_limits_and_rate(world):
    lim = world.profile.limits
    world.set_command(Command(head_yaw=3.5, head_pitch=-2.0))
    world.step(DT)
    st = world.robot_state()
    assert st.head_yaw == pytest.approx(lim.head_speed * DT)  # rate-limited
    for _ in range(60):
        world.step(DT)
    st = world.robot_state()
    assert st.head_yaw == pytest.approx(lim.head_yaw_max)
    assert st.head_pitch == pytest.approx(lim.head_pitch_min)


def test_nan_command_does_not_move(world):
    world.set_command(Command(vx=float("nan"), vtheta=1.0))
    for _ in range(10):
        world.step(DT)
    x, y, th = world.robot_pose()
    assert (x, y, th) == (0.0, 0.0, 0.0)


def test_cameras_differ_in_pose_and_image(world):
    R1, t1 = world.camera_world_pose("top")
    R2, t2 = world.camera_world_pose("depth")
    assert np.linalg.norm(t1 - t2) > 0.05  # forehead vs left eye
    assert 1.05 < t1[2] < 1.2  # about Pepper's camera height
    pid = world.spawn_person(1.5, 0.0, np.pi)
    rgb, depth, seg = world.render()
    assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    # the same person appears at different image columns in the two cameras (not aligned)
    _, depth_seg = world._render_camera(world.depth_info, "depth", True)[1:]
    cols_rgb = np.nonzero((seg == pid).any(axis=0))[0]
    cols_depth = np.nonzero((depth_seg == pid).any(axis=0))[0]
    assert abs(cols_rgb.mean() - cols_depth.mean()) > 3.0


def test_depth_sensor_model(world):
    pid = world.spawn_person(0.30, 0.0, np.pi)  # closer than 0.4 m to the depth camera... nearly
    world.teleport_person(pid, 0.45, 0.0)
    d = world.render_depth()
    assert (d == 0).any()  # invalid pixels exist (too close / edges)
    assert np.nanmax(d) <= world.profile.depth.max_range_m
    valid = d[d > 0]
    assert valid.min() >= world.profile.depth.min_range_m
    # noise grows with distance: repeat renders of a static scene and compare spread
    world.teleport_person(pid, 3.0, 0.0)
    frames = np.stack([world.render_depth() for _ in range(5)])
    both = (frames > 0).all(axis=0)
    near = both & (frames.mean(axis=0) < 2.0)
    far = both & (frames.mean(axis=0) > 4.0)
    if near.any() and far.any():
        assert frames.std(axis=0)[far].mean() > frames.std(axis=0)[near].mean()


def test_waypoint_walker_visits_its_waypoints(world):
    path = [(1.0, 1.0), (3.0, 1.0), (3.0, 3.0)]
    pid = world.spawn_person(1.0, 1.0, 0.0, behaviour=WaypointWalker(path, speed=0.6))
    person = world.person(pid)
    best = [np.inf] * len(path)
    order = []
    for _ in range(int(15 / DT)):
        world.step(DT)
        for i, wp in enumerate(path):
            d = np.linalg.norm(person.xy - np.array(wp))
            best[i] = min(best[i], d)
            if d < 0.2 and (not order or order[-1] != i):
                order.append(i)
    assert max(best) < 0.2
    assert order == [0, 1, 2]
    assert person.behaviour.done


def _trajectory(seed: int) -> np.ndarray:
    w = SimWorld(Profile(), OPEN_ROOM, seed=seed, distractors=3)
    out = []
    for k in range(90):
        w.set_command(Command(vx=0.3, vtheta=0.4 * np.sin(k / 10)))
        w.step(DT)
        out.append([w.robot_pose()[0]] + [c for p in w.people for c in (p.state.x, p.state.y)])
    w.close()
    return np.array(out)


def test_same_seed_same_trajectory():
    a, b, c = _trajectory(3), _trajectory(3), _trajectory(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_random_walker_stays_out_of_walls(world):
    rng = np.random.default_rng(1)
    world.spawn_person(0.0, 3.0, 0.0, behaviour=RandomWalker(rng))
    from follower.sim.people import seg_distance

    for _ in range(int(60 / DT)):
        world.step(DT)
        d, _ = seg_distance(world.people[-1].xy, world.segments)
        assert d.min() > 0.2


def test_random_walkers_do_not_walk_into_the_robot(world):
    """Five walkers set off straight at the standing robot from 1.5 m: each walk that would close
    inside RandomWalker.ROBOT_KEEP_M of its centre ends there (kinematic people used to walk
    through the base)."""
    from follower.sim.people import RandomWalker

    x, y, _ = world.robot_pose()
    ids = []
    for k in range(5):
        a = 2 * np.pi * k / 5
        walker = RandomWalker(np.random.default_rng(10 + k))
        ids.append(world.spawn_person(x + 1.5 * np.cos(a), y + 1.5 * np.sin(a), a + np.pi, behaviour=walker))
    closest = np.inf
    for _ in range(int(60 / DT)):
        world.step(DT)
        closest = min(closest, min(float(np.hypot(*(world.person(i).xy - np.array([x, y])))) for i in ids))
    assert closest > RandomWalker.ROBOT_KEEP_M - 0.05


def test_robot_does_not_pass_through_walls(world):
    world.set_command(Command(vx=0.5))
    for _ in range(int(20 / DT)):
        world.step(DT)
    x, _, _ = world.robot_pose()
    assert x < 6.0 - 0.2


@pytest.mark.parametrize("head", [(0.0, 0.0), (0.5, -0.2), (-0.4, 0.15)])
def test_reprojected_depth_matches_a_render_from_the_eye(head):
    """``depth_source: reproject`` must give the eye's geometry, not the forehead's."""
    prof = Profile.model_validate({"depth": {"enabled": False}, "sim": {"depth_source": "reproject"}})
    w = SimWorld(prof, OPEN_ROOM, seed=0)
    try:
        yaw, pitch = head
        pid = w.spawn_person(1.3 * np.cos(yaw), 1.3 * np.sin(yaw), yaw + np.pi)
        w.set_command(Command(head_yaw=yaw, head_pitch=pitch))
        for _ in range(30):
            w.step(DT)
        _, reproj, _ = w.render()
        _, rendered, seg_eye = w._render_camera(w.depth_info, "depth", True)
        person = seg_eye == pid
        person[:24], person[-24:], person[:, :32], person[:, -32:] = False, False, False, False
        covered = person & (reproj > 0)  # (the eye sees a little more than the forehead at the borders)
        assert covered.sum() >= 0.97 * person.sum()  # the person is all there...
        err = np.abs(reproj[covered] - rendered[covered])
        assert np.median(err) < 0.003 and np.percentile(err, 90) < 0.01  # ...at the eye's distances
        # and it is not the forehead's image: that one is shifted against the eye's
        _, z_top, _ = w._render_camera(w.rgb_info, "top", False)
        assert np.median(np.abs(z_top[covered] - rendered[covered])) > 2 * np.median(err)
    finally:
        w.close()


def test_depth_camera_runs_at_its_own_rate():
    from follower.hw.sim import SimRobot

    prof = Profile.model_validate({"sim": {"depth_fps": 5.0}})
    robot = SimRobot(prof, scenario="1", seed=0)
    robot.connect()
    try:
        rgb_t, depth_t = [], []
        for _ in range(15):
            robot.advance(DT)
            rgb_t.append(robot.rgb.read_latest().t)
            depth_t.append(robot.depth.read_latest().t)
        assert len(set(rgb_t)) == 15  # a top-camera frame every tick
        assert len(set(depth_t)) == 6  # 5 Hz at 15 Hz control: t = 0 (connect), 0.2, ..., 1.0
        assert max(r - d for r, d in zip(rgb_t, depth_t)) == pytest.approx(2 * DT)
    finally:
        robot.disconnect()


def _walk_to_robot(walls: list, robot_xy: tuple[float, float]) -> list[np.ndarray]:
    """A person walking +x at a robot that stands just off its path; returns its positions."""
    from follower.sim.people import PersonState, StepContext, advance

    segs = np.array(walls, float).reshape(-1, 4)
    walker = WaypointWalker([(0.0, 0.0), (4.0, 0.0)], speed=0.4)
    s, out = PersonState(0.0, 0.0, 0.0), []
    for k in range(int(6 / DT)):
        speed, yaw = walker.step(s, DT, StepContext(k * DT, segs, np.array(robot_xy)))
        s = advance(s, speed, yaw, DT, segs)
        out.append(np.array([s.x, s.y]))
    return out


def test_walker_steps_aside_away_from_the_robot_in_the_open():
    track = _walk_to_robot([], (1.6, -0.15))  # robot a little to the right: pass on the left
    assert max(p[1] for p in track) > 0.3
    assert track[-1][0] > 1.9  # got past it


def test_walker_never_steps_into_a_door_frame_to_pass_the_robot():
    # a doorway 1.2 m wide at x = 1.0; the way away from the robot is the frame at y = +0.6
    frame = [[1.0, 0.6, 1.0, 3.0], [1.0, -0.6, 1.0, -3.0]]
    track = _walk_to_robot(frame, (1.6, -0.15))
    stuck = sum(np.linalg.norm(a - b) < 1e-9 for a, b in zip(track, track[1:]))
    assert stuck < 5  # the old rule pinned the person against the frame for good
    assert track[-1][0] > 1.9  # through the doorway and past the robot


def test_people_walk_round_each_other_and_the_robot_not_through():
    """Two walkers head-on along one line, and a third whose line runs through the robot's centre:
    all get to the end of their walk, none comes nearer another person than two people brushing past,
    nor within a body and 0.1 m of the base (1027: a look-alike walked through the target, 0.1 m apart; a crosser stood
    0.06 m from the base's centre). Without the rule the head-on pair pass 0 m apart."""
    from follower.sim.people import PEOPLE_KEEP_M, ROBOT_KEEP_PASSING_M

    w = SimWorld(Profile(), {**OPEN_ROOM, "robot": {"x": 0.0, "y": 2.0}}, seed=0)
    try:
        a = w.spawn_person(-2.5, 0.0, 0.0, behaviour=WaypointWalker([(-2.5, 0.0), (2.5, 0.0)], speed=0.6))
        b = w.spawn_person(2.5, 0.0, np.pi, behaviour=WaypointWalker([(2.5, 0.0), (-2.5, 0.0)], speed=0.5))
        c = w.spawn_person(-2.5, 2.0, 0.0, behaviour=WaypointWalker([(-2.5, 2.0), (2.5, 2.0)], speed=0.5, turn_pause_s=0.0))
        robot = np.array(w.robot_pose()[:2])
        apart, off_base = np.inf, np.inf
        for _ in range(int(25 / DT)):
            w.step(DT)
            xy = {i: w.person(i).xy for i in (a, b, c)}
            apart = min(apart, *(float(np.linalg.norm(xy[i] - xy[j])) for i, j in ((a, b), (a, c), (b, c))))
            off_base = min(off_base, float(np.linalg.norm(xy[c] - robot)))
        assert apart >= PEOPLE_KEEP_M - 0.02
        assert off_base >= ROBOT_KEEP_PASSING_M - 0.02
        assert all(w.person(i).behaviour.done for i in (a, b, c))
    finally:
        w.close()


def test_held_up_in_a_narrow_corridor_a_walker_squeezes_past_the_robot():
    """Generated layout 1004: a corridor 1.43 m wide, the robot standing 0.2 m off its middle; the
    target walking back could not keep 0.75 m from the base's centre past it, and stood there to the
    400 s cap. Getting nowhere for 2 s, a walker squeezes past (bodies never overlap) and gets on."""
    from follower.sim.people import PERSON_RADIUS, ROBOT_RADIUS

    corridor = {"walls": [[-4, 0.717, 4, 0.717], [-4, -0.717, 4, -0.717], [-4, -0.717, -4, 0.717], [4, -0.717, 4, 0.717]],
                "robot": {"x": 0.0, "y": -0.2}}
    w = SimWorld(Profile(), corridor, seed=0)
    try:
        walk = WaypointWalker([(-3.0, 0.1), (3.0, 0.1)], speed=0.45)
        pid = w.spawn_person(-3.0, 0.1, 0.0, behaviour=walk)
        robot = np.array(w.robot_pose()[:2])
        closest = np.inf
        for _ in range(int(30 / DT)):
            w.step(DT)
            closest = min(closest, float(np.linalg.norm(w.person(pid).xy - robot)))
            if walk.done:
                break
        assert walk.done
        assert PERSON_RADIUS + ROBOT_RADIUS <= closest < 0.75  # squeezed past, never through
    finally:
        w.close()


def test_a_doorway_is_as_wide_as_the_layout_says_and_corners_are_closed():
    """Walls are 0.1 m thick boxes round their lines; they run on past an end only into a corner.
    Before, every end ran 5 cm on, so a 0.8 m doorway was 0.7 m between its jambs and the base
    touched a jamb it had room to pass (generated layout 1031: 7 contact steps)."""
    # a room 4 x 3 with a 0.8 m doorway in the right wall, from y = 1.0 to 1.8
    walls = [[0, 0, 4, 0], [4, 0, 4, 1.0], [4, 1.8, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0]]
    w = SimWorld(Profile(), {"name": "door", "walls": walls, "robot": {"x": 1, "y": 1.5}}, seed=0)
    try:
        p, cid = w.p, w.client
        hits = [p.rayTest((4.0, y, 0.5), (4.0, y + 2.0, 0.5), physicsClientId=cid)[0] for y in (1.4,)]
        down = p.rayTest((4.0, 1.4, 0.5), (4.0, -1.0, 0.5), physicsClientId=cid)[0]
        # along the wall's line from the doorway's middle: the jambs' faces at the layout's ends
        assert abs(hits[0][3][1] - 1.8) < 0.005 and abs(down[3][1] - 1.0) < 0.005
        for a, b in (((3.9, 0.1), (4.2, -0.2)), ((0.1, 2.9), (-0.2, 3.2)), ((0.1, 0.1), (-0.2, -0.2))):
            assert p.rayTest((*a, 0.5), (*b, 0.5), physicsClientId=cid)[0][0] >= 0, f"corner {a} open"
        # the base (radius 0.25) in the doorway's middle, 0.15 m from either jamb line: no contact
        w.set_robot_pose(4.0, 1.4, 0.0)
        assert w.obstacle_contacts() == []
        w.set_robot_pose(4.0, 1.3, 0.0)  # 0.3 m from the jamb at 1.0: still none (the old 5 cm made it 0.25)
        assert w.obstacle_contacts() == []
        w.set_robot_pose(4.0, 1.24, 0.0)
        assert w.obstacle_contacts() != []
    finally:
        w.close()
