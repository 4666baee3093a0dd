"""The base's range sensors (lasers, sonars, bumpers) in the simulator, and the safety layer's
obstacle rule: never into walls or furniture, whatever the controller asks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from follower.config import load_profile
from follower.control.proportional import ProportionalController
from follower.control.safety import ECHO_MARGIN_M, MARGIN_M, SafetyFilter, obstacle_points
from follower.perception.echoes import unseen_now
from follower.geometry import BASE_RADIUS
from follower.sim.world import SimWorld
from follower.types import LASER_RANGE_M, LASERS, SONAR_CONE, SONARS, Command, ObstacleScan, RobotState, laser_segment_angles

HALF_WALL = 0.05  # the simulator's walls are 0.1 m thick boxes around their segment
ROOM = {  # a 6 m x 4 m room (wall centre lines), centred on the origin
    "walls": [[-3, -2, 3, -2], [3, -2, 3, 2], [3, 2, -3, 2], [-3, 2, -3, -2]],
    "robot": {"x": 0.0, "y": 0.0, "theta": 0.0},
}


@pytest.fixture(scope="module")
def prof():
    return load_profile("sim", ["perception=oracle"])


def _room_range(o: np.ndarray, d: np.ndarray) -> float:
    """Distance along unit ``d`` from ``o`` (inside ROOM) to the inner face of its walls."""
    t = []
    for k, half in ((0, 3.0 - HALF_WALL), (1, 2.0 - HALF_WALL)):
        if abs(d[k]) > 1e-12:
            t.append(((half if d[k] > 0 else -half) - o[k]) / d[k])
    return min(t)


def _expected_lasers(x: float, y: float, th: float) -> np.ndarray:
    out = []
    for ox, oy, _z, yaw in LASERS.values():
        o = np.array([x + ox * math.cos(th) - oy * math.sin(th), y + ox * math.sin(th) + oy * math.cos(th)])
        for a in laser_segment_angles():
            d = np.array([math.cos(th + yaw + a), math.sin(th + yaw + a)])
            r = _room_range(o, d)
            out.append(r if r <= LASER_RANGE_M[1] else math.inf)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_laser_and_sonar_readings_match_ray_casts_to_known_walls(prof, seed):
    rng = np.random.default_rng(seed)
    with SimWorld(prof, ROOM, seed=seed) as w:
        for _ in range(5):
            x, y, th = rng.uniform(-2.4, 2.4), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)
            w.set_robot_pose(x, y, th)
            scan = w.robot_state().obstacles
            assert isinstance(scan, ObstacleScan)
            want = _expected_lasers(x, y, th)
            got = scan.laser_ranges
            assert np.array_equal(np.isinf(got), np.isinf(want)), (got, want)
            fin = np.isfinite(want)
            assert np.abs(got[fin] - want[fin]).max() < 0.01
            # the points are the same readings in the base frame
            for i, (ox, oy, _z, yaw) in enumerate(LASERS.values()):
                side = list(LASERS)[i]
                pts = scan.laser(side)
                r = got[i * 15 : (i + 1) * 15]
                ang = yaw + laser_segment_angles()
                ok = np.isfinite(r)
                assert np.allclose(pts[ok, 0], ox + r[ok] * np.cos(ang[ok]), atol=1e-6)
                assert np.all(np.isnan(pts[~ok]))
            # sonar: the nearest wall within its cone
            for (ox, oy, _z, yaw), reading in zip(SONARS.values(), (scan.sonar_front, scan.sonar_back)):
                o = np.array([x + ox * math.cos(th) - oy * math.sin(th), y + ox * math.sin(th) + oy * math.cos(th)])
                cone = [_room_range(o, np.array([math.cos(th + yaw + a), math.sin(th + yaw + a)])) for a in np.linspace(-SONAR_CONE / 2, SONAR_CONE / 2, 9)]
                assert reading == pytest.approx(min(cone), abs=0.01)
            assert scan.bumpers == (False, False, False)


def test_sensors_see_walls_furniture_and_peoples_legs(prof):
    """As on Pepper: the lasers (3.4 cm above the floor) and sonars see legs, not only walls."""
    sc = dict(ROOM, boxes=[{"center": [1.5, 0.0], "size": [0.6, 0.6], "height": 0.45}])
    with SimWorld(prof, sc, seed=0) as w:
        front = w.robot_state().obstacles.laser("Front")
        # the box's near face at x = 1.2 from the centre, seen by the laser's middle segments
        assert np.nanmin(front[:, 0]) == pytest.approx(1.2, abs=0.01)
        pid = w.spawn_person(0.8, 0.0, math.pi)
        behind = w.spawn_person(-0.9, 0.0, 0.0)
        w.set_robot_pose(0.0, 0.0, 0.0)
        scan = w.robot_state().obstacles
        legs = scan.laser("Front")
        near = legs[np.isfinite(legs[:, 0]) & (legs[:, 0] < 1.0)]
        # the shins' front, some 0.1-0.2 m before the body's centre, both within the hip width
        assert len(near) >= 2 and np.all((near[:, 0] > 0.6) & (near[:, 0] < 0.72)) and np.all(np.abs(near[:, 1]) < 0.15)
        assert scan.sonar_front < 0.8 - SONARS["Front"][0]
        # the back sonar (only it looks back) hears the person behind: ~0.9 m less their depth
        assert 0.55 < scan.sonar_back + abs(SONARS["Back"][0]) < 0.9
        w.set_present(pid, False)
        w.set_present(behind, False)
        w.set_robot_pose(0.0, 0.0, 0.0)
        again = w.robot_state().obstacles
        assert np.allclose(front, again.laser("Front"), equal_nan=True)  # gone: the box again
        assert again.sonar_back > 2.5


def test_bumpers_and_contacts_when_pressed_against_a_wall(prof):
    with SimWorld(prof, ROOM, seed=0) as w:
        w.set_robot_pose(3.0 - HALF_WALL - BASE_RADIUS + 0.01, 1.0, 0.3)  # 1 cm into the wall, facing it
        scan = w.robot_state().obstacles
        assert scan.bumpers[1] and not scan.bumpers[2]  # the wall is ahead and to the right
        assert len(w.obstacle_contacts()) == 1
        w.set_robot_pose(3.0 - HALF_WALL - BASE_RADIUS - 0.02, 1.0, 0.3)
        assert not any(w.robot_state().obstacles.bumpers) and w.obstacle_contacts() == []


def _drive(w: SimWorld, filt: SafetyFilter, cmd: Command, seconds: float, dt: float) -> list[tuple[str, ...]]:
    rules = []
    for _ in range(int(seconds / dt)):
        r = filt.filter(cmd, w.robot_state(), None, 0.0)
        rules.append(r.rules)
        w.set_command(r.command)
        w.step(dt)
    return rules


@pytest.mark.parametrize(
    "cmd, face",
    [
        (Command(10.0, 0.0, 0.0), (3.0 - HALF_WALL, None)),  # full speed ahead toward x = 2.95
        (Command(0.0, 10.0, 0.0), (None, 2.0 - HALF_WALL)),  # full speed to the left, wall at y = 1.95
        (Command(0.0, -10.0, 0.0), (None, -(2.0 - HALF_WALL))),
        (Command(-10.0, 0.0, 0.0), (-(3.0 - HALF_WALL), None)),  # backwards: the back sonar
    ],
)
def test_full_speed_command_stops_at_the_clearance(prof, cmd, face):
    """Stops 0.15 m from a wall the lasers see; backing up, where only the sonar hears it and
    nothing tells a wall from a person, at the person's minimum distance (from the base centre)
    and the margin for someone who may be walking up."""
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    backwards = cmd.vx < 0
    want = prof.distances.min_m + MARGIN_M + ECHO_MARGIN_M - BASE_RADIUS if backwards else prof.safety.obstacle_clearance_m
    with SimWorld(prof, ROOM, seed=0) as w:
        rules = _drive(w, filt, cmd, 12.0, prof.dt)
        x, y, _ = w.robot_pose()
        gap = (abs(face[0] - x) if face[0] is not None else abs(face[1] - y)) - BASE_RADIUS
        assert gap == pytest.approx(want, abs=0.05), gap
        assert w.contact_steps == 0
        assert ("min_distance" if backwards else "obstacle") in rules[-1]
        st = w.robot_state()
        toward = abs(st.vx) if face[0] is not None else abs(st.vy)  # the speed into the wall
        along = abs(st.vy) if face[0] is not None else abs(st.vx)  # at most a slow slide along it
        assert toward < 0.01 and along < 0.05, (st.vx, st.vy)
        # it had driven at full speed on the way
        assert any(not r for r in rules[:10])


def test_blocked_command_slides_along_the_wall(prof):
    """Diagonally into a wall: the base keeps going along it instead of stopping dead."""
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, ROOM, seed=0) as w:
        w.set_robot_pose(-2.0, 1.2, 0.0)
        _drive(w, filt, Command(0.3, 0.3, 0.0), 6.0, prof.dt)
        x, y, _ = w.robot_pose()
        assert x > -2.0 + 1.2  # moved on along the wall
        assert 2.0 - HALF_WALL - y - BASE_RADIUS >= prof.safety.obstacle_clearance_m - 0.03
        assert w.contact_steps == 0


def test_rule_is_inactive_without_sensors_and_when_clear(prof):
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    cmd = Command(0.4, 0.1, 0.2)
    assert filt.filter(cmd, RobotState(0.0), None, 0.0).command.vx == pytest.approx(0.4)
    empty = ObstacleScan(0.0, np.full((45, 2), np.nan), np.full(45, np.inf))
    r = filt.filter(cmd, RobotState(0.0, obstacles=empty), None, 0.0)
    assert r.rules == () and r.command.vy == pytest.approx(0.1)


def test_rule_geometry(prof, monkeypatch):
    """The rule's geometry on synthetic scans: one scan each, so no floor was ever seen free and
    the unseen-floor rule (tested in a pybullet world below) is left out."""
    from follower.perception.free_space import FreeSpace

    monkeypatch.setattr(FreeSpace, "unseen_near", lambda self, state, walls: np.zeros((0, 2)))
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    c = prof.safety.obstacle_clearance_m

    def scan_with(points, bumpers=(False, False, False)):
        pts = np.full((45, 2), np.nan)
        if len(points):
            pts[: len(points)] = points
        return RobotState(0.0, obstacles=ObstacleScan(0.0, pts, np.hypot(pts[:, 0], pts[:, 1]), bumpers=bumpers))

    # a wall point dead ahead just at the clearance: no motion toward it, sideways is free
    st = scan_with([[BASE_RADIUS + c, 0.0]])
    r = filt.filter(Command(0.4, 0.0, 0.0), st, None, 0.0)
    assert r.command.vx == pytest.approx(0.0, abs=1e-9) and r.rules == ("obstacle",)
    r = filt.filter(Command(0.4, 0.2, 0.0), st, None, 0.0)  # diagonal: slides, the clearance a bit less
    assert r.command.vx < 0.07 and r.command.vy == pytest.approx(0.2)
    assert filt.filter(Command(-0.4, 0.0, 0.0), st, None, 0.0).command.vx == pytest.approx(-0.4)  # away
    # a door jamb beside the base, 6 cm off its rim: passing it is allowed
    st = scan_with([[0.05, BASE_RADIUS + 0.06], [0.05, -(BASE_RADIUS + 0.06)]])
    assert filt.filter(Command(0.3, 0.0, 0.0), st, None, 0.0).command.vx == pytest.approx(0.3)
    # farther points allow more speed, and the allowed speed brakes in time: v*tau + v^2/2a = room
    v1 = filt.filter(Command(0.5, 0.0, 0.0), scan_with([[0.8, 0.0]]), None, 0.0).command.vx
    v2 = filt.filter(Command(0.5, 0.0, 0.0), scan_with([[0.6, 0.0]]), None, 0.0).command.vx
    room = 0.6 - BASE_RADIUS - c
    assert 0.0 < v2 < v1 and v2 * prof.safety.obstacle_latency_s + v2**2 / (2 * prof.limits.max_acc) == pytest.approx(room)
    # a pressed back bumper: no backing up, forward is fine
    st = scan_with([], bumpers=(False, False, True))
    assert filt.filter(Command(-0.3, 0.0, 0.0), st, None, 0.0).command.vx == pytest.approx(0.0, abs=1e-9)
    assert filt.filter(Command(0.3, 0.0, 0.0), st, None, 0.0).command.vx == pytest.approx(0.3)
    assert len(obstacle_points(st.obstacles)) == 7


SCENARIOS = ["1", "2", "3"]


def _free_poses(w: SimWorld, rng: np.random.Generator, n: int) -> list[tuple[float, float, float]]:
    from follower.sim.people import seg_distance

    segs = w.segments
    lo, hi = segs.reshape(-1, 2).min(axis=0), segs.reshape(-1, 2).max(axis=0)
    out = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        d, _ = seg_distance(q, segs)
        if d.min() > BASE_RADIUS + HALF_WALL + 0.2 and w._inside(q):
            out.append((float(q[0]), float(q[1]), float(rng.uniform(-math.pi, math.pi))))
    return out


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_adversarial_commands_never_touch_walls_or_furniture(prof, scenario):
    """Full speed ahead, sideways (both ways), backwards and diagonally, from random free poses
    in each shipped scenario, through the safety layer: no pybullet contact ever."""
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    rng = np.random.default_rng(int(scenario))
    cmds = [Command(10, 0, 0), Command(0, 10, 0), Command(0, -10, 0), Command(-10, 0, 0), Command(10, 10, 0.3), Command(10, -10, -0.6)]
    with SimWorld(prof, scenario, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        for pose in _free_poses(w, rng, 6):
            for cmd in cmds:
                w.set_robot_pose(*pose)
                w._vel[:] = 0.0
                _drive(w, filt, cmd, 5.0, prof.dt)
        assert w.contact_steps == 0


class FullSpeed(ProportionalController):
    """The proportional controller's head and turn (the person stays in view) with the base driven
    at full speed in one direction whatever the person does."""

    def __init__(self, profile, vx: float, vy: float) -> None:
        from follower.types import CameraInfo

        cam = profile.camera
        super().__init__(profile.controller, profile.distances, profile.limits, CameraInfo("top", cam.width, cam.height, cam.rgb_hfov_deg, cam.rgb_vfov_deg))
        self.v = (vx, vy)
        self.name = f"adversary-{vx:+.0f}-{vy:+.0f}"

    def act(self, obs):
        a = np.asarray(super().act(obs), dtype=np.float64).copy()
        a[0], a[1] = self.v
        return a


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_adversarial_controllers_in_the_tree_never_touch_walls(scenario):
    from follower.app import FollowerApp
    from follower.sim.people import seg_distance

    prof = load_profile("sim", ["perception=oracle", "controller.kind=proportional"])
    for v in ((10.0, 0.0), (0.0, 10.0), (0.0, -10.0)):
        app = FollowerApp(prof, scenario=scenario, seed=1)
        app.setup()
        app.components.controller = FullSpeed(prof, *v)
        world = app.world
        closest = math.inf
        try:
            for _ in range(int(40 * prof.control_rate_hz)):
                app.tick()
                app.robot.advance(prof.dt)
                d, _ = seg_distance(np.array(world.robot_pose()[:2]), world.segments)
                closest = min(closest, float(d.min()) - HALF_WALL - BASE_RADIUS)
        finally:
            contacts = world.contact_steps
            app.shutdown()
        assert contacts == 0, (scenario, v, contacts)
        assert closest < 0.3, (scenario, v, closest)  # the adversary did reach a wall


def test_a_wall_end_in_the_lasers_blind_gap_is_remembered(prof):
    """Driving past a wall's end that slides out of the front laser's view into the 30-60 deg gap
    before the left laser: the base still stops short of it (no contact)."""
    # the wall's end 0.22 m off the base's path: its box ends there (walls run on past a free end no more)
    sc = {"walls": [[2.0, 0.22, 2.0, 3.0], [-1, -2, 4, -2], [4, -2, 4, 3.2], [4, 3.2, -1, 3.2], [-1, 3.2, -1, -2]], "robot": {"x": 0.0, "y": 0.0, "theta": 0.0}}
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, sc, seed=0) as w:
        _drive(w, filt, Command(10.0, 0.0, 0.0), 8.0, prof.dt)
        assert w.contact_steps == 0
        x, y, _ = w.robot_pose()
        assert x > 2.0 and y < -0.02  # it slid round the wall's end, then stopped at the far wall
    # without the memory the same drive hits the wall's end
    blind = SafetyFilter(prof.safety, prof.distances, prof.limits)
    blind._remembered = lambda state, scan, still: (np.zeros((0, 2)),) * 3
    with SimWorld(prof, sc, seed=0) as w:
        _drive(w, blind, Command(10.0, 0.0, 0.0), 8.0, prof.dt)
        assert w.contact_steps > 0


@pytest.mark.parametrize("end_y, first_s", [(0.28, 2.5), (0.27, 3.0)])
def test_a_wall_end_in_the_blind_gap_is_remembered_while_the_base_waits(prof, end_y, first_s):
    """A door jamb's corner slides into the front-right gap, the base waits 4 s (the person it
    follows stopped), then drives on: the corner, last seen by a laser 4-5 s before, still stops
    the base's rim from running into it, and the base slides past (generated layout 1033: it was
    forgotten after 3 s and touched, 388 contact steps). Also a point's angle is taken from the
    laser that would see it, not from the base's centre: close by they differ by 30 deg."""
    sc = {"walls": [[2.0, -end_y, 2.0, -3.0], [-1, -4, 5, -4], [5, -4, 5, 3.2], [5, 3.2, -1, 3.2], [-1, 3.2, -1, -4]],
          "robot": {"x": 0.8, "y": 0.0, "theta": 0.0}}
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, sc, seed=0) as w:
        _drive(w, filt, Command(0.3, 0.0, 0.0), first_s, prof.dt)
        _drive(w, filt, Command(0.0, 0.0, 0.0), 4.0, prof.dt)
        _drive(w, filt, Command(0.3, 0.0, 0.0), 3.0, prof.dt)
        assert w.contact_steps == 0
        assert w.robot_pose()[0] > 2.2  # past the jamb, not stopped against it


def test_a_still_echo_at_the_target_is_remembered_only_once_seen_there_again(prof):
    """Echoes at the target that did not move are remembered (a door jamb it walks past is in the
    lasers' view only then) once a scan ``BESIDE_TARGET_S`` older saw them there too: the jamb
    is; the target's own leg, taken for still in one scan while it walks on, is not (generated
    layout 1030: such a leg, remembered in a gap of the lasers, held the base 50 s)."""
    from follower.control.safety import BESIDE_TARGET_S
    from follower.types import LASER_SEGMENTS

    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)

    def held(t: float, base_xy: tuple[float, float], robot_x: float) -> bool:
        pts = np.full((3 * LASER_SEGMENTS, 2), np.nan)
        pts[7] = base_xy
        scan = ObstacleScan(t, pts, np.hypot(pts[:, 0], pts[:, 1]))
        mask = np.zeros(len(pts), dtype=bool)
        mask[7] = True
        return bool(filt._held_beside_target(RobotState(t, x=robot_x, obstacles=scan), scan, mask)[7])

    dt = prof.dt
    # the base drives on at 0.3 m/s; a jamb at x = 2.0 (odometry), seen every tick beside the target
    ticks = range(int(1.5 / dt))
    jamb = [held(k * dt, (2.0 - 0.3 * k * dt, 0.4), 0.3 * k * dt) for k in ticks]
    first = next(k for k, h in enumerate(jamb) if h)
    assert first * dt == pytest.approx(BESIDE_TARGET_S, abs=dt + 1e-9)
    assert all(jamb[first:])
    # the target's leg, 0.45 m/s ahead, taken for still in every other scan: never held
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    leg = [held(k * dt, (1.0 + 0.45 * k * dt - 0.3 * k * dt, -0.1), 0.3 * k * dt) for k in ticks if k % 2 == 0]
    assert not any(leg)


def test_unseen_floor_counts_as_wall_only_beside_walls(prof):
    """``FreeSpace`` in a room: before a ray crossed anything, unseen floor beside the wall ahead
    counts as wall, open unseen floor (nothing echoed near) does not; after a turn in place, whose
    rays crossed all the floor round the base, what still counts lies in the wall or on its face
    (its first cell), never on the floor in front of it."""
    from follower.perception.free_space import CELL_M, QUERY_M, FreeSpace

    with SimWorld(prof, ROOM, seed=0) as w:
        w.set_robot_pose(2.35, 0.0, 0.5)  # 0.6 m from the wall's face at x = 2.95, at 29 deg to it
        fs = FreeSpace()
        st = w.robot_state()
        walls = obstacle_points(st.obstacles)
        assert not len(fs.unseen_near(st, walls))  # nothing marked yet
        fs.update(st)
        first = fs.unseen_near(st, walls)
        assert len(first)  # the floor by the wall, in the front-right gap, not yet crossed
        assert not len(fs.unseen_near(st, np.zeros((0, 2))))  # no echo near: open floor is free
        for _ in range(int(2 * math.pi / 0.5 / prof.dt) + 10):
            w.set_command(Command(0.0, 0.0, 0.5))
            w.step(prof.dt)
            st = w.robot_state()
            fs.update(st)
        pts = fs.unseen_near(st, obstacle_points(st.obstacles))
        c, s = math.cos(st.theta), math.sin(st.theta)
        x = st.x + c * pts[:, 0] - s * pts[:, 1]
        assert len(pts) and np.all(x > 3.0 - HALF_WALL - 1.5 * CELL_M), x.min()
        assert np.all(np.hypot(pts[:, 0], pts[:, 1]) <= QUERY_M)


@pytest.mark.parametrize("aged_by", ["travel", "time"])
def test_a_base_waiting_in_a_doorway_drives_on_through_it(prof, aged_by, monkeypatch):
    """The base stops in a 0.9 m doorway (the person it follows stopped beyond it), waits 12 s,
    then drives on: it goes through without touching the jambs. The floor beside it, which lies
    in the lasers' blind gaps, was seen free on the way in and stays so while the base stands
    (aged by travel). ``time``: the floor's sightings aged by the clock instead, as if the base
    drove on at 0.5 m/s; the unseen floor beside the jambs then counts as wall and the base,
    walled in, never leaves the doorway."""
    from follower.perception import free_space

    if aged_by == "time":
        real = free_space.FreeSpace.update

        def by_time(self, state):
            fresh = state.obstacles is not None and (self._t is None or state.obstacles.t > self._t)
            real(self, state)
            self._travel += 0.5 * prof.dt if fresh else 0.0

        monkeypatch.setattr(free_space.FreeSpace, "update", by_time)
    door = 0.45  # half the doorway, between the jambs' centre lines
    sc = {"walls": [[2.0, door, 2.0, 3.0], [2.0, -door, 2.0, -3.0], [-1, -3, 5, -3], [5, -3, 5, 3], [5, 3, -1, 3], [-1, 3, -1, -3]],
          "robot": {"x": 0.8, "y": 0.0, "theta": 0.0}}
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, sc, seed=0) as w:
        _drive(w, filt, Command(0.3, 0.0, 0.0), 3.8, prof.dt)
        assert 1.7 < w.robot_pose()[0] < 2.2, w.robot_pose()  # in the doorway
        _drive(w, filt, Command(0.0, 0.0, 0.0), 12.0, prof.dt)
        _drive(w, filt, Command(0.3, 0.0, 0.0), 4.0, prof.dt)
        x = w.robot_pose()[0]
        assert w.contact_steps == 0
    if aged_by == "travel":
        assert x > 2.6, x  # through the doorway
    else:
        assert x < 2.3, f"the scene does not test the rule: the base drove on to x = {x:.2f}"


def test_free_now_tells_seen_free_space_from_walls_people_and_the_unseen(prof):
    """``free_now`` (what GoToLastSeen asks of the place a person was last seen): free only where a
    laser's rays pass beyond the point; not at or behind a wall, not at a person's legs, not in
    the lasers' blind gaps or behind the base."""
    from follower.perception.echoes import free_now

    with SimWorld(prof, ROOM, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(0.0, 0.0, 0.0)  # the wall ahead is 2.95 m off (the front laser reaches 3 m)
        st = w.robot_state()
        pts = np.array([[1.0, 0.0], [2.0, 0.1], [2.96, 0.0], [3.3, 0.0], [0.3, 0.0], [0.0, 1.0], [0.0, -1.0],
                        [0.45, 0.45], [-1.0, 0.0]])
        assert free_now(st, pts).tolist() == [True, True, False, False, True, True, True, False, False]
        pid = w.spawn_person(1.2, 0.0, math.pi)  # someone standing 1.2 m ahead: their legs cut the rays
        w.step(prof.dt)
        st = w.robot_state()
        near_legs = np.array([[1.2 - 0.2, 0.0], [1.2, 0.0], [1.2 + 0.2, 0.0], [0.6, 0.0]])
        assert free_now(st, near_legs).tolist() == [False, False, False, True]
        w.remove_person(pid)


def test_an_echo_on_a_lasers_outermost_ray_is_judged_wherever_the_base_stands():
    """A point on a laser's first or last ray, kept in the odometry frame and brought back (what
    HelperLegs and the safety memory do), is inside the field whatever the base's pose: free where
    the ray passes beyond it, taken where the ray ends at it. 1010, 1001: about half such points
    read as outside the fields, neither free nor seen; a walker's step on the edge ray, long gone,
    was taken for the helper standing there."""
    from follower.perception.echoes import fields_now, to_base, to_odom

    rng = np.random.default_rng(3)
    seg = laser_segment_angles()
    judged = {"free": 0, "taken": 0}
    for _ in range(60):
        x, y, th = rng.uniform(-6.0, 6.0), rng.uniform(-6.0, 6.0), rng.uniform(-math.pi, math.pi)
        for i, (ox, oy, _z, yaw) in enumerate(LASERS.values()):
            for j in (0, len(seg) - 1):
                r = rng.uniform(0.4, 2.5)
                p = np.array([[ox + r * math.cos(yaw + seg[j]), oy + r * math.sin(yaw + seg[j])]])
                for ends_there in (False, True):
                    ranges = np.full(3 * len(seg), math.inf)
                    pts = np.full((3 * len(seg), 2), np.nan)
                    if ends_there:
                        ranges[i * len(seg) + j], pts[i * len(seg) + j] = r, p[0]
                    st = RobotState(t=1.0, x=x, y=y, theta=th, obstacles=ObstacleScan(1.0, pts, ranges))
                    free, seen = fields_now(st, to_base(st, to_odom(st, p)))
                    assert seen[0] and free[0] != ends_there, (x, y, th, i, j, ends_there)
                    judged["taken" if ends_there else "free"] += 1
    assert judged == {"free": 360, "taken": 360}


def _violations(w: SimWorld, pid: int, min_m: float) -> list[float]:
    """Gaps (m) of the ticks the base moved toward the person closer than ``min_m`` (as eval suite counts)."""
    st = w.robot_state()
    c, s = math.cos(st.theta), math.sin(st.theta)
    v = np.array([c * st.vx - s * st.vy, s * st.vx + c * st.vy])
    x, y, _ = w.robot_pose()
    to = w.person(pid).xy - np.array([x, y])
    gap = w.distance_to(pid)
    return [gap] if gap < min_m and float(v @ to) / max(float(np.linalg.norm(to)), 1e-9) > 0.02 else []


@pytest.mark.parametrize(
    "start, path, cmd",
    [
        # backing up at full speed while someone walks up from behind: only the back sonar hears them
        ((1.5, 0.0), [(-2.5, 0.0), (2.6, 0.0)], Command(-10.0, 0.0, 0.0)),
        # driving ahead at full speed while someone crosses in front, unseen by the camera: the front
        # laser sees legs where the floor was free
        ((-2.0, 0.0), [(0.6, -1.8), (0.6, 1.8)], Command(10.0, 0.0, 0.0)),
    ],
    ids=["walker-behind", "crosser-ahead"],
)
def test_people_only_the_range_sensors_sense_are_kept_at_the_minimum_distance(prof, start, path, cmd):
    from follower.sim.people import WaypointWalker

    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, dict(ROOM, robot={"x": start[0], "y": start[1], "theta": 0.0}), seed=0) as w:
        pid = w.spawn_person(*path[0], yaw=math.atan2(path[1][1] - path[0][1], path[1][0] - path[0][0]),
                             behaviour=WaypointWalker(path, 0.5))
        bad, rules, closest = [], set(), math.inf
        for _ in range(int(10.0 / prof.dt)):
            r = filt.filter(cmd, w.robot_state(), None, 0.0, others=[])  # the camera sees nobody
            rules |= set(r.rules)
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
            closest = min(closest, w.distance_to(pid))
        assert not bad, f"moved toward the person at {min(bad):.2f} m ({len(bad)} ticks)"
        assert "min_distance" in rules and w.contact_steps == 0
        assert closest < prof.distances.min_m + 0.3  # it did come near them (the test tested something)


@pytest.mark.parametrize("walker_echoes", [True, False], ids=["walker-echoes", "default"])
def test_a_walker_closing_in_beside_the_base(prof, walker_echoes):
    """1028: driving ahead while someone walks along beside the base and closes in from its left.
    Across the left laser's rays they move less than their own width between the scans compared,
    so most of their echoes lie where their legs just were and read as still: a wall, kept at the
    walls' clearance. With ``safety.walker_echoes`` an echo beside one that just moved is theirs
    and the base keeps the minimum distance; without it (the default, README: measured on the
    generated suite and not kept) it closes on them inside it."""
    from follower.sim.people import WaypointWalker

    cfg = prof.safety.model_copy(update={"walker_echoes": walker_echoes})
    filt = SafetyFilter(cfg, prof.distances, prof.limits)
    path = [(-2.2, 1.0), (2.5, 0.2)]
    with SimWorld(prof, dict(ROOM, robot={"x": -2.5, "y": 0.0, "theta": 0.0}), seed=0) as w:
        pid = w.spawn_person(*path[0], yaw=math.atan2(path[1][1] - path[0][1], path[1][0] - path[0][0]),
                             behaviour=WaypointWalker(path, 0.5))
        bad, closest = [], math.inf
        for _ in range(int(8.0 / prof.dt)):
            r = filt.filter(Command(10.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[])  # the camera sees nobody
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
            closest = min(closest, w.distance_to(pid))
        assert w.contact_steps == 0
    if walker_echoes:
        assert not bad, f"moved toward the walker at {min(bad):.2f} m ({len(bad)} ticks)"
        assert closest < prof.distances.min_m + 0.3  # it did come near them
    else:
        assert len(bad) > 5  # the gap the rule closes (22 ticks when measured)


@pytest.mark.parametrize("unseen_walkers", [True, False], ids=["unseen-walkers", "off"])
def test_a_walker_who_stepped_into_a_blind_gap_is_kept_at_the_minimum_distance(prof, unseen_walkers):
    """1011: someone walks past the waiting base and steps into the front-right gap between the
    lasers, where nothing senses them, and stands there; the base then drives ahead at full speed.
    With ``safety.unseen_walkers`` every unseen place near the base they could have walked to
    counts as them (for ``UNSEEN_S``): the base closes on none inside the minimum distance. Without
    it their echoes are forgotten a second after they vanish and the base drives at them as at
    empty floor, then past them as past a wall (the right laser sees their legs standing)."""
    from follower.perception.echoes import UNSEEN_S
    from follower.sim.people import WaypointWalker

    cfg = prof.safety.model_copy(update={"unseen_walkers": unseen_walkers})
    filt = SafetyFilter(cfg, prof.distances, prof.limits)
    path = [(-1.8, 0.0), (-2.05, -0.45)]  # 0.7 m ahead, then into the front-right gap, 0.64 m off
    with SimWorld(prof, dict(ROOM, robot={"x": -2.5, "y": 0.0, "theta": 0.0}), seed=0) as w:
        pid = w.spawn_person(*path[0], yaw=math.atan2(path[1][1] - path[0][1], path[1][0] - path[0][0]),
                             behaviour=WaypointWalker(path, 0.4))
        bad, rules, unsensed = [], set(), 0
        for k in range(int((1.0 + UNSEEN_S) / prof.dt)):  # they stop at 1.3 s; 2.5 s on, full speed ahead
            cmd = Command(10.0 if k * prof.dt >= 2.5 else 0.0, 0.0, 0.0)
            r = filt.filter(cmd, w.robot_state(), None, 0.0, others=[])  # the camera sees nobody
            rules |= set(r.rules)
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
            unsensed += bool(unseen_now(w.robot_state(), w.to_base(w.person(pid).xy)[None])[0])
        travelled = w.robot_pose()[0] + 2.5
        assert w.contact_steps == 0
    assert unsensed > 15  # they stood where no sensor looks (the test tests that)
    if unseen_walkers:
        assert not bad, f"moved toward the walker at {min(bad):.2f} m ({len(bad)} ticks)"
        assert "unseen_walker" in rules and travelled < 0.1
    else:
        assert len(bad) > 5 and travelled > 0.3  # the gap the rule closes (10 ticks when measured)


def test_unseen_walkers_are_looked_for_only_where_no_sensor_looks_and_they_could_have_walked():
    """Where a walker last seen 0.8 m ahead-right may be: out of every laser's field and the back
    sonar's cone, within ``WALK_MPS`` per second of that place, and only in the gap they could
    walk to unseen (not the front-left gap or the rear: the way there is floor the lasers see
    free); nowhere once seen again."""
    from follower.perception.echoes import LEGS_M, UNSEEN_S, WALK_MPS, UnseenWalkers

    def state(t, sonar_back=math.inf):
        return RobotState(t=t, obstacles=ObstacleScan(t=t, laser_points=np.full((45, 2), np.nan), laser_ranges=np.full(45, np.inf),
                                                      sonar_back=sonar_back))

    assert unseen_now(state(0.0), np.array([[0.45, -0.45], [0.45, 0.45], [-0.5, 0.45]])).all()  # both front gaps, the rear
    assert not unseen_now(state(0.0), np.array([[0.8, 0.0], [0.0, -0.8], [0.0, 0.8]])).any()  # the three lasers' fields
    assert not unseen_now(state(0.0), np.array([[-0.8, 0.0]])).any()  # the back sonar hears nothing there
    assert unseen_now(state(0.0, sonar_back=0.5), np.array([[-0.8, 0.0]])).all()  # ... unless it hears something nearer
    walkers = UnseenWalkers()
    last = np.array([[0.75, -0.3]])  # moving echo in the front laser's field
    assert not len(walkers.update(state(0.0), last, []))  # seen now: where they are is known
    counts = []
    for t in (0.3, 1.0, 2.0):
        maybe = walkers.update(state(t), np.zeros((0, 2)), [])
        assert len(maybe) and unseen_now(state(t), maybe).all()
        assert np.hypot(*(maybe - last).T).max() <= LEGS_M / 2 + WALK_MPS * t + 1e-9
        bearing = np.degrees(np.arctan2(maybe[:, 1], maybe[:, 0]))
        assert ((bearing > -80.0) & (bearing < -25.0)).all()  # the front-right gap: anywhere else is through a laser's view
        counts.append(len(maybe))
    assert counts[0] < counts[1] <= counts[2]  # they could be farther by now
    assert (walkers.update(state(2.1), np.array([[0.9, 0.3]]), [])[:, 1] < 0.0).any()  # someone else, where they cannot be
    left = walkers.update(state(2.2), np.array([[0.9, -0.4]]), [])  # seen again, out of the gap: in view
    assert len(left) and (left[:, 1] > 0.0).all()  # only the other one, gone into the front-left gap, is looked for
    gone = UnseenWalkers()
    gone.update(state(0.0), last, [])
    assert len(gone.update(state(1.0), np.zeros((0, 2)), []))
    assert not len(gone.update(state(1.0 + UNSEEN_S), np.zeros((0, 2)), []))  # forgotten after UNSEEN_S
    cam = UnseenWalkers()
    cam.update(state(0.0), last, [])
    assert not len(cam.update(state(0.5), np.zeros((0, 2)), [(0.6, -0.6)]))  # the camera sees someone they could be
    far = UnseenWalkers()
    far.update(state(0.0), np.array([[2.0, -0.6]]), [])  # last seen 2 m off: no danger yet
    assert not len(far.update(state(1.0), np.zeros((0, 2)), []))


def test_walls_do_not_move_however_the_base_does(prof):
    """The moving-echo test must not take walls, a box or their corners for people while the base
    drives and turns (a wall stays put in the odometry frame)."""
    from follower.perception.echoes import MovingEchoes

    sc = dict(ROOM, boxes=[{"center": [1.5, 0.8], "size": [0.6, 0.6], "height": 0.45}], walls=ROOM["walls"] + [[-1.0, -2.0, -1.0, -0.6]])
    moving = MovingEchoes()
    flagged = seen = 0
    with SimWorld(prof, sc, seed=0) as w:
        for k in range(int(12.0 / prof.dt)):
            st = w.robot_state()
            m = moving.moving(st)
            flagged += int(m.sum())
            seen += int(np.isfinite(st.obstacles.laser_points[:, 0]).sum())
            w.set_command(Command(0.3 if (k // 40) % 2 == 0 else -0.2, 0.15, 0.8 if k % 60 < 30 else -0.8))
            w.step(prof.dt)
    assert seen > 3000 and flagged == 0, (flagged, seen)


@pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): judged against the newest scan 0.3 s old, a walker coming along the rays "
    "is seen moving on 54 % (0.25 m/s) and 71 % (0.4 m/s) of the ticks they walk. Judged against every "
    "scan of the last second it is over 90 %, but the generated suite got worse with it (PPO, all 50: "
    "violations 36 -> 79, wrong-person ticks 198 -> 536, in range 0.821 -> 0.850; README), so it was not kept"))
@pytest.mark.parametrize("speed", [0.25, 0.4])
def test_a_walker_coming_straight_at_the_base_is_seen_moving(prof, speed):
    """A walker coming at the base along a laser's rays moves less in 0.3 s than the free-space
    margin, and their legs shadow where they step next: against the newest scan 0.3 s old their
    echoes look still, a wall (1044: walking at the base at 0.46 m/s, closed on to 0.38 m). They
    should be seen moving on most ticks while they walk, and still once they have stood a while."""
    from follower.perception.echoes import HISTORY_S, MovingEchoes
    from follower.sim.people import WaypointWalker

    moving = MovingEchoes()
    with SimWorld(prof, ROOM, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        w.spawn_person(2.3, 0.0, yaw=math.pi, behaviour=WaypointWalker([(2.3, 0.0), (0.9, 0.0)], speed))
        walking, seen_moving, standing_moving = 0, 0, 0
        t_stop = (2.3 - 0.9) / speed
        while w.robot_state().t < t_stop + 2 * HISTORY_S + 0.5:
            st = w.robot_state()
            m = moving.moving(st)
            pts = st.obstacles.laser_points
            legs = np.isfinite(pts[:, 0]) & (np.hypot(pts[:, 0] - w.to_base(w.people[-1].xy)[0], pts[:, 1]) < 0.35)
            if legs.any() and HISTORY_S <= st.t <= t_stop - 0.1:
                walking += 1
                seen_moving += int((m & legs).any())
            elif legs.any() and st.t > t_stop + HISTORY_S + 0.2:
                standing_moving += int((m & legs).any())
            w.step(prof.dt)
    assert walking > 10 and standing_moving == 0
    assert seen_moving >= 0.9 * walking, (seen_moving, walking)


def test_a_wall_a_walker_passed_is_a_wall_again_once_they_are_gone(prof):
    """Echoes beside a walker's moving ones are theirs (``EchoSorter(walker=True)``): a wall they
    walk along, a hand's breadth off it, is theirs while they pass, and only then. Those taken for people through a walker's
    echoes do not pass the label on (else a wall would stay a person for as long as it is seen)."""
    from follower.perception.echoes import WALKER_S, EchoSorter
    from follower.sim.people import WaypointWalker

    sorter = EchoSorter(walker=True)
    with SimWorld(prof, dict(ROOM, robot={"x": 0.0, "y": 0.9, "theta": 0.0}), seed=0) as w:
        # the base 1.1 m from the wall y = 2 (surface 1.05 m), facing along it; the walker between
        w.spawn_person(-2.5, 1.72, yaw=0.0, behaviour=WaypointWalker([(-2.5, 1.72), (2.5, 1.72)], 0.5))
        wall_person, wall_seen, during, after = 0, 0, [], []
        for k in range(int(12.0 / prof.dt)):
            st = w.robot_state()
            _t, person, still = sorter.split(st, None, [])
            pts = st.obstacles.laser_points
            walker = w.to_base(w.people[-1].xy)
            on_wall = np.isfinite(pts[:, 0]) & (np.abs(pts[:, 1] + st.y - 1.95) < 0.03)  # theta 0: the base frame is the world's, shifted
            far = np.hypot(pts[:, 0] - walker[0], pts[:, 1] - walker[1]) > 0.6  # not the walker's legs
            wall_person += int((person & on_wall & far).sum())
            wall_seen += int((on_wall & far).sum())
            if st.t > 10.0 + 2 * WALKER_S:  # the walker has stood at the path's end for a while
                after.append(int((person & on_wall).sum()))
            elif st.t > 2.0:
                during.append(int((person & on_wall).sum()))
            w.step(prof.dt)
        assert wall_seen > 500 and after
        assert sum(during) > 0  # the wall beside them was theirs while they passed (the test tests something)
        assert sum(after) == 0, after
        assert wall_person < 0.05 * wall_seen, (wall_person, wall_seen)


def test_a_bystander_seen_standing_is_kept_at_the_minimum_distance_while_the_lasers_see_them_there(prof):
    """The camera saw a bystander standing beside the base, then lost them from view (1007, 1027,
    1028: seen 2 to 6 s before, driven at within the minimum distance; their legs, standing, are
    walls to the lasers, kept only the walls' clearance). Their place is kept while no laser
    sees through it: a command sideways into them stops at the minimum distance 6 s on, and the
    person rule lets go once the lasers see through their place. Without the sighting the base closes to the walls' clearance."""
    from follower.control.safety import PEOPLE_MEMORY_S

    def run(seen: bool) -> tuple[list[float], SafetyFilter, SimWorld, int]:
        filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
        w = SimWorld(prof, ROOM, seed=0)
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(0.0, 0.0, 0.0)
        pid = w.spawn_person(0.0, 0.85, -math.pi / 2)
        t = 0.0
        while t < 1.0:  # seen standing, front surface 0.73 m to the left
            filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[(0.0, 0.73)] if seen else [])
            w.step(prof.dt)
            t += prof.dt
        while t < 1.0 + PEOPLE_MEMORY_S + 4.0:  # out of the camera's view, the base waits
            filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[])
            w.step(prof.dt)
            t += prof.dt
        bad = []
        for _ in range(int(3.0 / prof.dt)):  # then sideways into them
            r = filt.filter(Command(0.0, 0.3, 0.0), w.robot_state(), None, 0.0, others=[])
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
        return bad, filt, w, pid

    bad, _, w, _ = run(seen=False)
    w.close()
    assert bad, "unseen, the base should have closed on them: the test does not test the memory"
    bad, filt, w, pid = run(seen=True)
    try:
        assert not bad, f"moved toward the bystander at {min(bad):.2f} m ({len(bad)} ticks)"
        assert w.distance_to(pid) < prof.distances.min_m + 0.15  # it did come up to the limit
        w.remove_person(pid)  # they walk off; the base (slid a little forward-left, their place in the
        # front-left gap) is put back square to it, in the left laser's view: it sees through it
        x, y, _ = w.robot_pose()
        w.set_robot_pose(0.0, y, 0.0)
        for _ in range(3):
            w.step(prof.dt)
            r = filt.filter(Command(0.0, 0.3, 0.0), w.robot_state(), None, 0.0, others=[])
        assert "min_distance" not in r.rules  # (their legs' echoes stay walls to the obstacle rule a while)
    finally:
        w.close()


@pytest.mark.parametrize("rule,later", [(True, False), (False, False), (True, True)], ids=["rule", "without-the-rule", "rule-later"])
def test_a_bystander_behind_the_base_seen_only_by_a_side_laser_is_kept_at_the_minimum_distance(prof, rule, later, monkeypatch):
    """1012: a bystander the camera never saw stood behind the base, where no sensor looks; a side
    laser had seen their legs (standing, a wall to it) as the base turned. Backed into at 0.4 m/s,
    given the walls' clearance. A small thing remembered behind the base, apart from the walls, is
    now held at the minimum distance; without that rule the same run closes on them. Also when
    the base backs off after waiting ``MEMORY_S`` (1012: last seen more than the gaps' memory
    before; the wall memory, ``WALL_MEMORY_S``, still holds them)."""
    import follower.control.safety as safety

    wait_s = safety.MEMORY_S if later else 0.0

    if not rule:
        monkeypatch.setattr(safety, "THING_M", -1.0)
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, ROOM, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(0.0, 0.0, 0.0)
        pid = w.spawn_person(0.0, -0.8, math.pi / 2)  # standing abeam to the right, in the right laser's view
        for _ in range(int(1.0 / prof.dt)):
            filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[])
            w.step(prof.dt)
        turn = 0.0
        while turn < math.pi / 4:  # the base turns left in place: they end up at -135 deg, out of every view
            r = filt.filter(Command(0.0, 0.0, 0.5), w.robot_state(), None, 0.0, others=[])
            w.set_command(r.command)
            w.step(prof.dt)
            turn = w.robot_pose()[2]
        for _ in range(int(wait_s / prof.dt)):
            r = filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[])
            w.set_command(r.command)
            w.step(prof.dt)
        bad, closest = [], math.inf
        for _ in range(int(3.0 / prof.dt)):  # then full speed back, straight at them
            at = w.to_base(w.person(pid).xy)
            at = 10.0 * at / np.linalg.norm(at)
            r = filt.filter(Command(float(at[0]), float(at[1]), 0.0), w.robot_state(), None, 0.0, others=[])
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
            closest = min(closest, w.distance_to(pid))
        if rule:
            assert not bad, f"moved toward the bystander at {min(bad):.2f} m ({len(bad)} ticks)"
            assert closest < prof.distances.min_m + 0.3  # it did back toward them, up to the limit
        else:
            assert bad, "without the rule the base should have closed on them: the test does not test it"


def test_a_bystander_standing_beside_the_base_is_kept_at_the_minimum_distance_while_giving_way(prof):
    """1012: giving way to the target, pressed against the base's right, the base moved on at
    (0.2, 0.03) m/s past a bystander standing 0.48 m off its left, out of the camera's view, and
    closed on them; their legs, still, are a wall to the lasers, and the walls' clearance lets
    such a command go on closing on them (the follow branch's: the camera sees who is ahead, its
    people are its own rules'). GiveWay's commands (``small_as_people``) keep people's distance from a
    thing standing apart in a laser's view: the part of the command toward them is taken away;
    driven aslant toward them, the base stops at the minimum distance."""
    a = math.radians(75)

    def scene(w: SimWorld, filt: SafetyFilter, at_m: float) -> int:
        """The base turns once round in place (its lasers see the floor about it free), then the
        bystander walks up and stands ``at_m`` off its centre."""
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(0.0, 0.0, 0.0)
        turned, last = 0.0, 0.0
        while turned < 2 * math.pi:
            r = filt.filter(Command(0.0, 0.0, 1.0), w.robot_state(), None, 0.0)
            w.set_command(r.command)
            w.step(prof.dt)
            th = w.robot_pose()[2]
            turned += abs(math.remainder(th - last, 2 * math.pi))
            last = th
        w.set_command(Command())
        for _ in range(int(1.0 / prof.dt)):  # (it brakes)
            w.step(prof.dt)
        w.set_robot_pose(0.0, 0.0, 0.0)
        return w.spawn_person(at_m * math.cos(a), at_m * math.sin(a), a + math.pi)

    u = np.array([math.cos(a), math.sin(a)])
    cmd = Command(0.2, 0.03, 0.0)
    for giving_way in (False, True):
        filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
        with SimWorld(prof, ROOM, seed=0) as w:
            scene(w, filt, 0.6)  # gap 0.48 m, in the left laser's view
            for _ in range(int(2.5 / prof.dt)):  # standing: no longer an echo that moved (HISTORY_S, ECHO_MEMORY_S)
                r = filt.filter(cmd, w.robot_state(), None, 0.0, small_as_people=giving_way)
                w.step(prof.dt)
        sent = np.array([r.command.vx, r.command.vy])
        if giving_way:
            assert "min_distance" in r.rules and sent @ u < 1e-6, (r.rules, sent)
        else:
            assert "min_distance" not in r.rules and sent @ u > 0.01, (r.rules, sent)  # still closing on them
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, ROOM, seed=0) as w:
        pid = scene(w, filt, 0.8)  # farther: room to come up to the limit
        for _ in range(int(1.0 / prof.dt)):
            filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, small_as_people=True)
            w.step(prof.dt)
        bad, closest = [], math.inf
        for _ in range(int(4.0 / prof.dt)):
            to = w.to_base(w.person(pid).xy)
            b = math.atan2(to[1], to[0]) - math.radians(60)  # 60 deg off them, as GiveWay moves
            r = filt.filter(Command(0.2 * math.cos(b), 0.2 * math.sin(b), 0.0), w.robot_state(), None, 0.0, small_as_people=True)
            w.set_command(r.command)
            w.step(prof.dt)
            bad += _violations(w, pid, prof.distances.min_m)
            closest = min(closest, w.distance_to(pid))
        assert w.contact_steps == 0
    assert not bad, f"moved toward the bystander at {min(bad):.2f} m ({len(bad)} ticks)"
    assert closest < prof.distances.min_m + 0.3  # it did drive toward them, up to the limit


@pytest.mark.parametrize("giving_way", [False, True], ids=["following", "giving-way"])
def test_a_wall_behind_the_base_is_backed_up_to_at_the_walls_clearance(prof, giving_way):
    """The rules above are for small things: a wall the front laser saw before the base turned its
    back to it is long, and the base still backs up to it at the walls' clearance, GiveWay's
    commands (``small_as_people``) too."""
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, ROOM, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(1.6, 0.0, 0.0)  # facing the wall at x = 3 (surface 1.35 m ahead)
        for _ in range(int(0.5 / prof.dt)):
            filt.filter(Command(0.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[], small_as_people=giving_way)
            w.step(prof.dt)
        while abs(w.robot_pose()[2]) < math.pi - 0.05:  # turn its back to the wall
            r = filt.filter(Command(0.0, 0.0, 1.0), w.robot_state(), None, 0.0, others=[], small_as_people=giving_way)
            w.set_command(r.command)
            w.step(prof.dt)
        for _ in range(int(6.0 / prof.dt)):
            r = filt.filter(Command(-10.0, 0.0, 0.0), w.robot_state(), None, 0.0, others=[], small_as_people=giving_way)
            w.set_command(r.command)
            w.step(prof.dt)
        gap = 3.0 - HALF_WALL - w.robot_pose()[0] - BASE_RADIUS
        assert w.contact_steps == 0
        assert gap < prof.safety.obstacle_clearance_m + 0.1, f"held {gap:.2f} m off the wall behind it"


def test_furniture_beside_where_someone_walked_up_is_not_taken_for_them(prof):
    """``Arrivals``: an echo near where someone walked to is them only if its own point was free
    floor before (1030: a wall 0.35 m off, near where someone had walked, was given way to,
    toward the person). A walker stops next to a box corner 0.36 m from the base's centre: the
    corner is never "pressed"; once they step in to 0.4 m, their own legs are."""
    from follower.perception.echoes import Arrivals

    sc = dict(ROOM, boxes=[{"center": [0.56, 0.35], "size": [0.4, 0.6], "height": 0.75}])  # its corner (0.36, 0.05)
    with SimWorld(prof, sc, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        w.set_robot_pose(0.0, 0.0, 0.0)
        pid = w.spawn_person(2.0, -0.25, yaw=math.pi)
        arrivals, pressed = Arrivals(), []
        for i in range(int(6.0 / prof.dt)):  # walks up at 0.5 m/s and stands beside the corner, gap 0.55 m
            w.teleport_person(pid, max(0.62, 2.0 - 0.5 * i * prof.dt), -0.25, math.pi)
            w.step(prof.dt)
            arrivals.feed(w.robot_state())
            pressed.append(arrivals.pressed(w.robot_state(), 0.42))
        assert all(p is None for p in pressed), "the box corner was taken for someone pressed against the base"
        for _ in range(int(1.0 / prof.dt)):  # a step in: their legs 0.4 m from the base's centre
            w.teleport_person(pid, 0.5, -0.2, math.pi)
            w.step(prof.dt)
            arrivals.feed(w.robot_state())
        p = arrivals.pressed(w.robot_state(), 0.42)
        assert p is not None and np.all(p[:, 1] < 0.0), p  # theirs (right of the base), not the corner's


@pytest.mark.parametrize("walls_continued", [True, False])
def test_a_doorways_jamb_end_approached_at_the_front_lasers_edge_is_not_touched(prof, walls_continued):
    """8403 (first run, 55e8515's defaults): following the target through a 1.04 m doorway while
    turning left toward it, the base pressed its side on the left jamb's end for 22.6 s. No laser
    ever saw that end: it stayed just outside the front laser's field as the base approached, then
    slid through the front-left blind gap, and the front sonar's cone missed it too. The same
    command from the same place, here without anyone about: the wall the left laser sees, continued
    into the unseen floor (``FreeSpace``), holds the base off the jamb while it turns and slides
    on into the doorway; without the continuation it touches (32 contact steps)."""
    if not walls_continued:
        prof = prof.model_copy(update={"safety": prof.safety.model_copy(update={"wall_continuation_m": 0.0})})
    walls = [[0.0, 0.0, 5.615, 0.0], [5.615, 0.0, 5.615, 4.706], [5.615, 4.706, 4.137, 4.706], [3.101, 4.706, 0.0, 4.706],
             [0.0, 4.706, 0.0, 0.0], [4.829, 4.706, 4.829, 7.791], [4.829, 7.791, 1.291, 7.791], [1.291, 7.791, 1.291, 4.706]]
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, {"walls": walls, "robot": {"x": 3.43, "y": 4.2, "theta": 1.45}}, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        for _ in range(int(4.0 / prof.dt)):
            r = filt.filter(Command(0.31, 0.0, 0.28), w.robot_state(), None, 0.0, others=[])
            w.set_command(r.command)
            w.step(prof.dt)
        assert w.robot_pose()[1] > 4.6  # it did drive into the doorway
        assert (w.contact_steps == 0) == walls_continued, w.contact_steps


def test_a_wall_continued_past_the_edge_of_the_free_space_grid_stops_there():
    """``FreeSpace`` keeps a 12 m grid that follows the base: a laser echo up to 3 m off lies close
    to the grid's edge, and a wall's continuation from it runs past the edge (an index error
    stopped a suite run on generated layout 1002). Continued cells are those inside the grid."""
    from follower.perception.free_space import CELL_M, WINDOW_CELLS, FreeSpace

    fs = FreeSpace()
    fs.update(RobotState(0.0, obstacles=ObstacleScan(0.0, np.full((45, 2), np.nan), np.full(45, np.inf))))
    pts = np.full((45, 2), np.nan)
    pts[:15] = np.linspace([2.7, -0.45], [3.0, 0.0], 15)  # the front laser: a wall whose end is 5.99 m from the grid's centre
    fs.update(RobotState(0.1, x=2.99, obstacles=ObstacleScan(0.1, pts, np.hypot(pts[:, 0], pts[:, 1]))))
    marked = np.argwhere(np.isfinite(fs._line))
    assert len(marked) and np.all(marked < WINDOW_CELLS)
    assert (fs._origin[0] + (marked[:, 0].max() + 0.5) * CELL_M) < 6.0  # up to the grid's edge, not wrapped round


@pytest.mark.parametrize("kept_off", ["guessed", "full"])
def test_a_box_whose_face_runs_into_a_blind_gap_is_driven_past_unslowed(prof, kept_off, monkeypatch):
    """The other side of continuing walls into unseen floor (above): generated layout 1031, the
    first 3 s. A box's face, seen by the right laser up to its field's edge, 0.26 m short of the
    box's corner, is continued through the front-right gap to where the front laser's rays cross
    — 0.7 m past the corner, beside the base's straight path. The guessed continuation is only
    kept off the base's rim (``SIDE_CLEARANCE_M``), so the base drives by at the asked speed and
    never touches the box (0.29 m/s at the slowest); held off by the full clearance (``full``, as a
    wall seen) it is slowed to 0.24 m/s, and in the suite that run lost a quarter of its time in range."""
    if kept_off == "full":
        real = SafetyFilter.obstacle_clearances
        monkeypatch.setattr(SafetyFilter, "obstacle_clearances", lambda self, points, u, guessed=None: real(self, points, u))
    sc = {"walls": [[0.0, 0.0, 4.986, 0.0]], "boxes": [{"center": [1.827, 1.316], "size": [0.788, 0.834], "height": 0.731}],
          "robot": {"x": 0.9, "y": 2.711, "theta": 0.0}}
    filt = SafetyFilter(prof.safety, prof.distances, prof.limits)
    with SimWorld(prof, sc, seed=0) as w:
        for person in w.people:
            w.set_present(person.person_id, False)
        ahead = []
        for _ in range(int(3.0 / prof.dt)):
            r = filt.filter(Command(0.3, 0.0, 0.0), w.robot_state(), None, 0.0)
            ahead.append(r.command.vx)
            w.set_command(r.command)
            w.step(prof.dt)
        assert w.contact_steps == 0
        assert (min(ahead) > 0.95 * 0.3) == (kept_off == "guessed"), min(ahead)
