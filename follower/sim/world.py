"""The simulated world: a Pepper-like robot, walking people and a scenario's walls, in pybullet.

Everything moves kinematically and time advances only through :meth:`SimWorld.step`, so a run is
reproducible from its seed and can go faster than real time. pybullet renders the two cameras
(TinyRenderer, no display needed); the robot is built from primitive shapes, people are
pybullet_data's humanoid posed with a walking gait.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import shutil
import subprocess
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from follower import geometry
from follower.config import Profile
from follower.geometry import BODY_HALF_DEPTH, wrap_angle
from follower.sim.people import (
    PEOPLE_KEEP_M,
    PERSON_RADIUS,
    ROBOT_KEEP_PASSING_M,
    ROBOT_RADIUS,
    Behaviour,
    GoTo,
    PersonState,
    RandomWalker,
    Static,
    StepContext,
    WaypointWalker,
    advance,
    random_clothes,
    reachable,
    seg_distance,
    segment_blocked,
)
from follower.sim.scenario import PersonSpec, Scenario, load_scenario
from follower.types import (
    LASER_RANGE_M,
    LASERS,
    SONAR_CONE,
    SONAR_RANGE_M,
    SONARS,
    CameraInfo,
    Command,
    ObstacleScan,
    PersonTruth,
    RobotState,
    laser_segment_angles,
)

log = logging.getLogger(__name__)

PERSON_URDF = Path(__file__).parent / "assets" / "person.urdf"  # pybullet_data's humanoid, solid torso
HUMANOID_HEIGHT = 1.619  # height of that humanoid at globalScaling 0.25
HUMANOID_BASE_Z = 0.881
SHIRT_LINKS = (0, 1, 3, 4, 6, 7)
SKIN_LINKS = (2, 5, 8)
PANTS_LINKS = (9, 10, 12, 13)
SHOE_LINKS = (11, 14)
NEAR, FAR = 0.05, 12.0
OBSTACLE_GROUP = 8  # pybullet collision group of walls and furniture
PERSON_GROUP = 16  # ... and of people: the range sensors see both (not the robot itself)
WALL_HALF_M = 0.05  # walls are boxes this thick either side of their line


def _meets_another_end(walls, k: int, end: int, tol: float = 0.01) -> bool:
    """Whether end ``end`` (0 or 1) of wall ``k`` is also an end of another, non-collinear wall
    (a corner the two boxes must close between them)."""
    x1, y1, x2, y2 = walls[k]
    p = np.array([x1, y1] if end == 0 else [x2, y2], dtype=float)
    u = np.array([x2 - x1, y2 - y1], dtype=float)
    u /= max(float(np.hypot(*u)), 1e-12)
    for j, (a1, b1, a2, b2) in enumerate(walls):
        if j == k:
            continue
        v = np.array([a2 - a1, b2 - b1], dtype=float)
        n = float(np.hypot(*v))
        if n < 1e-6 or abs(float(u @ v) / n) > 0.99:
            continue  # a wall along the same line does not make a corner
        if min(np.hypot(*(p - (a1, b1))), np.hypot(*(p - (a2, b2)))) <= tol:
            return True
    return False


HELD_M = 0.25  # a walker who got no further than this ...
SQUEEZE_AFTER_S = 2.0  # ... in this long squeezes past the base or whoever is in the way ...
SQUEEZE_FOR_S = 3.0  # ... for this long
SQUEEZE_ROBOT_M = ROBOT_RADIUS + PERSON_RADIUS + 0.02  # ... its centre this near the base's (bodies all but touching)
SQUEEZE_PEOPLE_M = 0.3  # ... and this near another's (turned sideways)
TOUCH_REACH_M = 1.2  # the scripted helper touches the head from this near the base's centre ...
HELD_UP_S = 2.0  # ... once it has stood this long short of its spot (someone or something in the way)


@contextlib.contextmanager
def quiet_stdout():
    """pybullet prints its build time and URDF warnings from C straight to fds 1 and 2."""
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                _libc_fflush()  # C's stdio buffers still hold the text: drop it into /dev/null
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def _libc_fflush() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@dataclass
class Person:
    person_id: int
    body: int
    height: float
    shirt: tuple[float, float, float]
    pants: tuple[float, float, float]
    state: PersonState
    behaviour: Behaviour
    present: bool = True
    is_target: bool = False

    @property
    def clothing(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        return self.shirt, self.pants

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.state.x, self.state.y])


class SimWorld:
    """The pybullet world. See the module docstring; all quantities SI, world frame z up."""

    def __init__(
        self,
        profile: Profile,
        scenario: str | Path | dict | Scenario = "1",
        seed: int = 0,
        gui: bool = False,
        distractors: int | None = None,
    ) -> None:
        with quiet_stdout():  # pybullet prints its build time on import
            import pybullet as p  # lazy: only the sim backend needs pybullet
            import pybullet_data  # lazy: with pybullet, only the sim backend

        self.p = p
        self.profile = profile
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._depth_rng = np.random.default_rng(seed + 7919)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.t = 0.0
        self.steps = 0
        self.segments = self.scenario.segments()
        cam = profile.camera
        self.rgb_info = CameraInfo("top", cam.width, cam.height, cam.rgb_hfov_deg, cam.rgb_vfov_deg)
        self.depth_info = CameraInfo("depth", cam.width, cam.height, cam.depth_hfov_deg, cam.depth_vfov_deg)
        self.light_direction = [1.0, 1.0, 3.0]
        self._build_static()
        self._build_robot()
        self.people: list[Person] = []
        self.target_id: int | None = None
        if self.scenario.target is not None:
            self.target_id = self._spawn_spec(self.scenario.target, is_target=True)
        for spec in self.scenario.people:
            self._spawn_spec(spec)
        n_extra = profile.sim.distractors if distractors is None else distractors
        for _ in range(n_extra):
            self._spawn_distractor()
        self._cmd = Command()
        self._vel = np.zeros(3)
        self._head = np.zeros(2)
        self._head_target = np.zeros(2)
        self._touch_pending = False
        self.spoken: list[str] = []
        self._responder: dict | None = None
        self._held: dict[int, deque[tuple[float, np.ndarray]]] = {}  # per person walking: where, over SQUEEZE_AFTER_S
        self._squeeze_until: dict[int, float] = {}  # ... and until when they squeeze past
        self._render_cache: list | None = None  # [step, rgb, depth | None, seg]
        self._z_top: tuple[int, np.ndarray] | None = None  # (step, top camera's z-depth)
        self._pix_grid: tuple[np.ndarray, np.ndarray] | None = None  # pixel-centre offsets, for reprojection
        self.people_paused = False  # a host (the virtual Pepper) may hold people until its client is ready
        self._pose_robot()
        for person in self.people:
            self._pose_person(person)

    # ------------------------------------------------------------------ building
    def _box(self, center, half, color, z0=0.0) -> int:
        p = self.p
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[*color, 1.0], physicsClientId=self.client)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        return p.createMultiBody(0, col, vis, [center[0], center[1], z0 + half[2]], physicsClientId=self.client)

    def _build_static(self) -> None:
        sc = self.scenario
        segs = self.segments if len(self.segments) else np.zeros((1, 4))
        lo = segs.reshape(-1, 2).min(axis=0) - 5.0
        hi = segs.reshape(-1, 2).max(axis=0) + 5.0
        c = (lo + hi) / 2
        half = (hi - lo) / 2
        self.floor = self._box((c[0], c[1]), [half[0], half[1], 0.01], sc.floor_color, z0=-0.02)
        self.static_bodies = [self.floor]
        for k, (x1, y1, x2, y2) in enumerate(sc.walls):
            length = float(np.hypot(x2 - x1, y2 - y1))
            if length < 1e-6:
                continue
            p = self.p
            # a wall is WALL_HALF_M thick either side of its line; it runs on past an end only
            # where another wall's end meets it there (closing the corner), not at a door jamb
            # or free end (1031: 5 cm past each jamb made a 0.8 m doorway 0.7 m wide)
            u = np.array([x2 - x1, y2 - y1]) / length
            ext = [WALL_HALF_M if _meets_another_end(sc.walls, k, e) else 0.0 for e in (0, 1)]
            centre = (np.array([x1, y1]) + np.array([x2, y2])) / 2 + u * (ext[1] - ext[0]) / 2
            half_ext = [length / 2 + (ext[0] + ext[1]) / 2, WALL_HALF_M, sc.wall_height / 2]
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_ext, rgbaColor=[*sc.wall_color, 1.0], physicsClientId=self.client)
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_ext, physicsClientId=self.client)
            q = p.getQuaternionFromEuler([0, 0, float(np.arctan2(y2 - y1, x2 - x1))])
            self.static_bodies.append(
                p.createMultiBody(0, col, vis, [float(centre[0]), float(centre[1]), sc.wall_height / 2], q, physicsClientId=self.client)
            )
        for b in sc.boxes:
            self.static_bodies.append(self._box(b.center, [b.size[0] / 2, b.size[1] / 2, b.height / 2], b.color))
        # walls and furniture (and people, PERSON_GROUP): what the base's lasers and sonars see;
        # the robot carries neither group, so the ray casts do not hit it
        self.obstacle_bodies = [b for b in self.static_bodies if b != self.floor]
        for b in self.obstacle_bodies:
            self.p.setCollisionFilterGroupMask(b, -1, OBSTACLE_GROUP, 0xFFFF, physicsClientId=self.client)
        self.contact_steps = 0  # steps in which the robot's base touched a wall or furniture
        self._scan_cache: tuple[int, ObstacleScan] | None = None

    def _build_robot(self) -> None:
        """A Pepper-like robot from primitives: a skirt-shaped base, torso, yaw and pitch head joints."""
        p, cid = self.p, self.client
        white, grey, black = [0.93, 0.93, 0.93, 1], [0.7, 0.7, 0.72, 1], [0.1, 0.1, 0.1, 1]
        base_vis = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_CYLINDER, p.GEOM_CYLINDER],
            radii=[geometry.BASE_RADIUS, 0.17],
            lengths=[0.3, 0.45],
            visualFramePositions=[[0, 0, 0.15], [0, 0, 0.52]],
            rgbaColors=[white, white],
            physicsClientId=cid,
        )
        torso_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.1, 0.15, 0.12], rgbaColor=white, physicsClientId=cid)
        head_vis = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_SPHERE, p.GEOM_SPHERE, p.GEOM_SPHERE],
            radii=[0.11, 0.02, 0.02],
            visualFramePositions=[[0.0, 0, 0.09], [0.09, 0.035, 0.07], [0.09, -0.035, 0.07]],
            rgbaColors=[white, black, black],
            physicsClientId=cid,
        )
        neck_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=0.04, length=0.04, rgbaColor=grey, physicsClientId=cid)
        # the base's footprint as a collision shape: contacts with walls and furniture are counted
        base_col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=geometry.BASE_RADIUS, height=0.3, collisionFramePosition=[0, 0, 0.15], physicsClientId=cid
        )
        self.robot = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            basePosition=[0, 0, 0],
            linkMasses=[0, 0, 0],
            linkCollisionShapeIndices=[-1, -1, -1],
            linkVisualShapeIndices=[torso_vis, neck_vis, head_vis],
            linkPositions=[[-0.02, 0, 0.86], [geometry.NECK[0] + 0.02, 0, geometry.NECK[2] - 0.86], [0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 3,
            linkInertialFramePositions=[[0, 0, 0]] * 3,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3,
            linkParentIndices=[0, 1, 2],
            linkJointTypes=[p.JOINT_FIXED, p.JOINT_REVOLUTE, p.JOINT_REVOLUTE],
            linkJointAxis=[[0, 0, 1], [0, 0, 1], [0, 1, 0]],
            physicsClientId=cid,
        )
        sx, sy, sth = self.scenario.robot
        self._pose = np.array([sx, sy, sth], dtype=np.float64)

    def _load_humanoid(self, height: float) -> int:
        p = self.p
        with quiet_stdout():
            body = p.loadURDF(
                str(PERSON_URDF),
                [0, 0, -10],
                globalScaling=0.25 * height / HUMANOID_HEIGHT,
                useFixedBase=True,
                physicsClientId=self.client,
            )
        for link in range(-1, p.getNumJoints(body, physicsClientId=self.client)):  # legs in the lasers' plane
            p.setCollisionFilterGroupMask(body, link, PERSON_GROUP, 0xFFFF, physicsClientId=self.client)
        return body

    def _color_person(self, body: int, shirt, pants) -> None:
        p = self.p
        skin = [0.87, 0.72, 0.6, 1.0]
        for link in range(-1, 15):
            if link in SHIRT_LINKS:
                col = [*shirt, 1.0]
            elif link in PANTS_LINKS:
                col = [*pants, 1.0]
            elif link in SHOE_LINKS:
                col = [0.12, 0.1, 0.1, 1.0]
            else:
                col = skin
            p.changeVisualShape(body, link, rgbaColor=col, physicsClientId=self.client)

    def spawn_person(
        self,
        x: float,
        y: float,
        yaw: float = 0.0,
        height: float = 1.75,
        shirt: tuple[float, float, float] | None = None,
        pants: tuple[float, float, float] | None = None,
        behaviour: Behaviour | None = None,
        is_target: bool = False,
    ) -> int:
        """Add a person; returns its id (also the pybullet body id seen in the segmentation)."""
        s0, p0 = random_clothes(self.rng)
        shirt = shirt or s0
        pants = pants or p0
        body = self._load_humanoid(height)
        self._color_person(body, shirt, pants)
        person = Person(
            person_id=body,
            body=body,
            height=height,
            shirt=shirt,
            pants=pants,
            state=PersonState(float(x), float(y), float(yaw)),
            behaviour=behaviour or Static(),
            is_target=is_target,
        )
        self.people.append(person)
        self._pose_person(person)
        return person.person_id

    def _spawn_spec(self, spec: PersonSpec, is_target: bool = False) -> int:
        start = spec.start or spec.path[0]
        yaw = spec.yaw
        if spec.start is None and len(spec.path) > 1:
            yaw = float(np.arctan2(spec.path[1][1] - spec.path[0][1], spec.path[1][0] - spec.path[0][0]))
        rng = np.random.default_rng(spec.seed if spec.seed is not None else int(self.rng.integers(1 << 30)))
        beh: Behaviour
        if spec.behaviour == "waypoints":
            beh = WaypointWalker(spec.path, spec.speed, spec.out_and_back, spec.loop, spec.start_delay_s)
        elif spec.behaviour == "random":
            beh = RandomWalker(rng, max_speed=spec.speed)
        else:
            beh = Static()
        return self.spawn_person(start[0], start[1], yaw, spec.height, spec.shirt, spec.pants, beh, is_target)

    def _free_point(self, clearance: float = 0.6) -> tuple[float, float]:
        segs = self.segments
        pts = segs.reshape(-1, 2) if len(segs) else np.zeros((1, 2))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        for _ in range(200):
            q = self.rng.uniform(lo, hi)
            d, _ = seg_distance(q, segs)
            far_robot = np.linalg.norm(q - self._pose[:2]) > 1.5
            inside = self._inside(q)
            if (not len(d) or d.min() > clearance) and far_robot and inside:
                return float(q[0]), float(q[1])
        return float(self._pose[0] + 3.0), float(self._pose[1])

    def _inside(self, q: np.ndarray) -> bool:
        """Crude inside test: a wall in at least three of four directions within 15 m."""
        if len(self.segments) == 0:
            return True
        hits = 0
        for ang in (0.0, np.pi / 2, np.pi, 3 * np.pi / 2):
            d = np.array([np.cos(ang), np.sin(ang)])
            a, b = self.segments[:, :2], self.segments[:, 2:]
            e = b - a
            den = d[0] * e[:, 1] - d[1] * e[:, 0]
            ok = np.abs(den) > 1e-9
            w = a - q
            tt = np.where(ok, (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / np.where(ok, den, 1), -1)
            uu = np.where(ok, (w[:, 0] * d[1] - w[:, 1] * d[0]) / np.where(ok, den, 1), -1)
            if np.any(ok & (tt > 0) & (tt < 15) & (uu >= 0) & (uu <= 1)):
                hits += 1
        return hits >= 4

    def _spawn_distractor(self) -> int:
        x, y = self._free_point()
        rng = np.random.default_rng(int(self.rng.integers(1 << 30)))
        return self.spawn_person(x, y, float(self.rng.uniform(-np.pi, np.pi)), float(self.rng.uniform(1.55, 1.9)), behaviour=RandomWalker(rng))

    def person(self, person_id: int) -> Person:
        for person in self.people:
            if person.person_id == person_id:
                return person
        raise KeyError(person_id)

    def person_body(self, person_id: int) -> int:
        return self.person(person_id).body

    def set_present(self, person_id: int, present: bool) -> None:
        """Take a person out of the world (and back) keeping identity and clothing."""
        person = self.person(person_id)
        person.present = present
        self._pose_person(person)

    def remove_person(self, person_id: int) -> None:
        self.set_present(person_id, False)

    def teleport_person(self, person_id: int, x: float, y: float, yaw: float | None = None) -> None:
        person = self.person(person_id)
        s = person.state
        person.state = PersonState(float(x), float(y), s.yaw if yaw is None else float(yaw), 0.0, s.phase)
        self._pose_person(person)

    # ------------------------------------------------------------------ robot I/O
    def set_command(self, cmd: Command) -> None:
        self._cmd = cmd
        lim = self.profile.limits
        self._head_target = np.array(
            [np.clip(cmd.head_yaw, lim.head_yaw_min, lim.head_yaw_max), np.clip(cmd.head_pitch, lim.head_pitch_min, lim.head_pitch_max)]
        )

    def robot_pose(self) -> tuple[float, float, float]:
        return float(self._pose[0]), float(self._pose[1]), float(self._pose[2])

    def set_robot_pose(self, x: float, y: float, theta: float) -> None:
        self._pose = np.array([x, y, theta], dtype=np.float64)
        self._pose_robot()

    def robot_state(self) -> RobotState:
        return RobotState(
            t=self.t,
            vx=float(self._vel[0]),
            vy=float(self._vel[1]),
            vtheta=float(self._vel[2]),
            head_yaw=float(self._head[0]),
            head_pitch=float(self._head[1]),
            x=float(self._pose[0]),
            y=float(self._pose[1]),
            theta=float(self._pose[2]),
            obstacles=self.scan(),
        )

    def touch_head(self) -> None:
        self._touch_pending = True

    def consume_head_touch(self) -> bool:
        touched, self._touch_pending = self._touch_pending, False
        return touched

    def say(self, text: str) -> None:
        self.spoken.append(text)
        log.info("robot says: %s", text)
        if self.profile.sim.speech_tts and shutil.which("espeak-ng"):
            subprocess.Popen(["espeak-ng", text], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if self.profile.sim.touch_responder and text == self.profile.recovery.speech_text:
            self._start_responder()

    def _start_responder(self, delay_s: float = 1.0) -> None:
        """A scripted person answers the request: walks in front of the robot and touches its head."""
        candidates = [p for p in self.people if p.present]
        if not candidates:
            return
        person = next((p for p in candidates if p.is_target), candidates[0])
        goal, face = self._responder_spot(person.xy)
        old = person.behaviour
        if self._responder is not None and self._responder["id"] == person.person_id:
            # asked again before the last answer was over: what to go back to is still the walk
            # (5004: the helper, on its way, took its GoTo for its walk and stood for good after)
            old = self._responder["old"]
        self._responder = {
            "id": person.person_id,
            "old": old,
            "start_t": self.t + delay_s,
            "goal": goal,
            "face": face,
            "touch_t": None,
        }

    def _responder_spot(self, helper: tuple[float, float] | None = None, reach: float = 0.95) -> tuple[tuple[float, float], float]:
        """Where the helper stands: ``reach`` in front of the robot, facing it, where the camera
        sees them; if a wall, furniture or another person is there (a robot facing a wall, a
        bystander in front) or the helper cannot walk there from ``helper`` (the robot itself
        blocks the doorway between them), a spot a little nearer or further, or a little to the
        side, still in view, else one round the robot. Nobody stands between the spot and the
        robot's base: a hand cannot reach a head past someone else (1005: the helper stood 0.3 m
        behind a bystander, hidden from camera and lasers, and touched through them). Failing
        every such spot, one clear of walls the helper can walk to, someone between or not (1010:
        a bystander 0.3 m from the base ruled out every spot, and the plain one ahead, 0.15 m
        from the wall, could not be stood on: the helper never got there to touch)."""
        x, y, th = self._pose
        others = [p.xy for p in self.people if p.present and (helper is None or np.linalg.norm(p.xy - np.asarray(helper)) > 1e-6)]
        front = [(r, a) for a in (0, 15, -15) for r in (reach, 0.8, 1.2)]  # all inside the camera's 56 deg
        around = [(reach, a) for a in (30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180)]
        free, clear = [], []  # clear of walls; ... and of people between the spot and the base
        for r, da in front + around:
            a = th + np.radians(da)
            u = np.array([np.cos(a), np.sin(a)])
            p = np.array([x, y]) + r * u
            d, _ = seg_distance(p, self.segments)
            if len(d) and d.min() < PERSON_RADIUS + 0.1:
                continue
            if len(self.segments) and segment_blocked(np.array([x, y]), p, self.segments, 0.06):
                continue
            free.append((p, a))
            line = np.array([[*(np.array([x, y]) + ROBOT_RADIUS * u), *p]])  # from the base's edge
            if not any(seg_distance(np.asarray(q), line)[0][0] < 2 * PERSON_RADIUS for q in others):
                clear.append((p, a))
        for spots in (clear, free):
            if spots and helper is not None:
                ok = reachable(helper, [p for p, _a in spots], self.segments, discs=[(np.array([x, y]), ROBOT_RADIUS)])
                spots = [s for s, k in zip(spots, ok) if k]
            if spots:
                p, a = spots[0]
                return (float(p[0]), float(p[1])), float(wrap_angle(a + np.pi))
        if clear or free:  # none the helper can walk to (as far as the plan knows)
            p, a = (clear or free)[0]
            return (float(p[0]), float(p[1])), float(wrap_angle(a + np.pi))
        return (x + reach * np.cos(th), y + reach * np.sin(th)), float(wrap_angle(th + np.pi))

    def _run_responder(self) -> None:
        r = self._responder
        if r is None or self.t < r["start_t"]:
            return
        person = self.person(r["id"])
        if not isinstance(person.behaviour, GoTo) and r["touch_t"] is None:
            # come from where you are, around walls and furniture (GoTo plans the path)
            person.behaviour = GoTo(r["goal"], r["face"], speed=0.8)
        if isinstance(person.behaviour, GoTo) and r["touch_t"] is None:
            # there, or held up within reach (someone in the way): a hand reaches out all the same
            moved = np.linalg.norm(person.xy - r.setdefault("last_xy", person.xy)) > 0.05
            if moved:
                r["last_xy"], r["still_t"] = person.xy, self.t
            held_up = self.t - r.setdefault("still_t", self.t) > HELD_UP_S and \
                np.linalg.norm(person.xy - self._pose[:2]) <= TOUCH_REACH_M
            if person.behaviour.done or held_up:
                r["touch_t"] = self.t + 1.0
        if r["touch_t"] is not None and self.t >= r["touch_t"]:
            self.touch_head()
            if isinstance(r["old"], WaypointWalker):  # back to its walk, round the walls
                r["old"].rejoin(person.xy, self.segments)
                person.behaviour = r["old"]
            else:
                person.behaviour = Static()
            self._responder = None

    # ------------------------------------------------------------------ stepping
    def step(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds: robot (accel-limited), head, people."""
        lim = self.profile.limits
        cmd = self._cmd
        target = np.array(
            [
                np.clip(cmd.vx, -lim.max_vx, lim.max_vx),
                np.clip(cmd.vy, -lim.max_vy, lim.max_vy),
                np.clip(cmd.vtheta, -lim.max_vtheta, lim.max_vtheta),
            ]
        )
        if not np.all(np.isfinite(target)):
            target = np.zeros(3)
        acc = np.array([lim.max_acc, lim.max_acc, lim.max_acc_theta]) * dt
        self._vel = self._vel + np.clip(target - self._vel, -acc, acc)
        x, y, th = self._pose
        c, s = np.cos(th), np.sin(th)
        nx = x + (self._vel[0] * c - self._vel[1] * s) * dt
        ny = y + (self._vel[0] * s + self._vel[1] * c) * dt
        pos = self._collide(np.array([nx, ny]))
        self._pose = np.array([pos[0], pos[1], wrap_angle(th + self._vel[2] * dt)])
        hs = lim.head_speed * dt
        if np.all(np.isfinite(self._head_target)):
            self._head = self._head + np.clip(self._head_target - self._head, -hs, hs)
        self._run_responder()
        ctx = StepContext(self.t, self.segments, self._pose[:2].copy())
        for person in self.people:
            if not person.present or self.people_paused:
                continue
            speed, yaw = person.behaviour.step(person.state, dt, ctx)
            # held up for SQUEEZE_AFTER_S (no way round in a narrow corridor): squeeze past
            pid = person.person_id
            track = self._held.setdefault(pid, deque())
            if speed <= 0.05:
                track.clear()  # standing by choice
            else:
                track.append((self.t, person.xy))
                while track and track[0][0] < self.t - SQUEEZE_AFTER_S:
                    track.popleft()
                if self.t - track[0][0] > SQUEEZE_AFTER_S - 2 * dt and np.linalg.norm(person.xy - track[0][1]) < HELD_M:
                    self._squeeze_until[pid] = self.t + SQUEEZE_FOR_S  # walking, and got nowhere
            squeeze = self.t < self._squeeze_until.get(pid, -1.0)
            keep_robot, keep_people = (SQUEEZE_ROBOT_M, SQUEEZE_PEOPLE_M) if squeeze else (ROBOT_KEEP_PASSING_M, PEOPLE_KEEP_M)
            discs = [(self._pose[:2], keep_robot)] + [(q.xy, keep_people) for q in self.people if q is not person and q.present]
            person.state = advance(person.state, speed, yaw, dt, self.segments, discs)
            self._pose_person(person)
        self._pose_robot()
        if self.obstacle_contacts():
            self.contact_steps += 1
        self.t += dt
        self.steps += 1

    def _collide(self, q: np.ndarray) -> np.ndarray:
        """Push the base out of walls and furniture so it slides along them."""
        r = geometry.BASE_RADIUS
        for _ in range(3):
            d, closest = seg_distance(q, self.segments)
            if not len(d) or d.min() >= r:
                break
            i = int(np.argmin(d))
            n = q - closest[i]
            norm = np.linalg.norm(n)
            q = q + (n / norm if norm > 1e-9 else np.array([1.0, 0.0])) * (r - d[i] + 1e-4)
        return q

    # ------------------------------------------------------------------ base range sensors
    def obstacle_contacts(self) -> list[int]:
        """Walls and furniture the robot's base touches now (pybullet closest points at distance 0)."""
        p, cid = self.p, self.client
        return [b for b in self.obstacle_bodies if p.getClosestPoints(self.robot, b, 0.0, -1, -1, physicsClientId=cid)]

    def scan(self) -> ObstacleScan:
        """Pepper's base lasers, sonars and bumpers now, by pybullet ray casts (``rayTestBatch``)
        against walls, furniture and people (their legs at the lasers' height); cached per step. See :class:`follower.types.ObstacleScan`."""
        c = self._scan_cache
        if c is not None and c[0] == self.steps:
            return c[1]
        p, cid = self.p, self.client
        x, y, th = self._pose
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        origins, dirs, zs, lens = [], [], [], []
        seg = laser_segment_angles()
        sonar_rays = np.linspace(-SONAR_CONE / 2, SONAR_CONE / 2, 9)
        for mounts, rays, reach in ((LASERS, seg, LASER_RANGE_M[1]), (SONARS, sonar_rays, SONAR_RANGE_M[1])):
            for ox, oy, oz, yaw in mounts.values():
                for a in rays:
                    origins.append((ox, oy))
                    dirs.append((np.cos(yaw + a), np.sin(yaw + a)))
                    zs.append(oz)
                    lens.append(reach)
        n_laser = len(LASERS) * len(seg)  # the lasers' rays first, then the sonars'
        o_b = np.asarray(origins)
        d_b = np.asarray(dirs)
        L = np.asarray(lens)[:, None]
        o_w = o_b @ rot.T + np.array([x, y])
        e_w = (o_b + d_b * L) @ rot.T + np.array([x, y])
        z = np.asarray(zs)[:, None]
        hits = p.rayTestBatch(
            np.hstack([o_w, z]).tolist(), np.hstack([e_w, z]).tolist(), collisionFilterMask=OBSTACLE_GROUP | PERSON_GROUP, physicsClientId=cid
        )
        frac = np.array([h[2] if h[0] >= 0 else np.inf for h in hits])
        rng = frac * L[:, 0]
        laser_r = rng[:n_laser]
        laser_r = np.where(np.isfinite(laser_r), np.maximum(laser_r, LASER_RANGE_M[0]), np.inf)
        pts = o_b[:n_laser] + d_b[:n_laser] * np.where(np.isfinite(laser_r), laser_r, np.nan)[:, None]
        sonar = rng[n_laser:].reshape(len(SONARS), -1).min(axis=1)
        sonar = np.where(np.isfinite(sonar), np.maximum(sonar, SONAR_RANGE_M[0]), np.inf)
        # bumpers: where the base's collision cylinder touches something, by sector
        bump = [False, False, False]
        for b in self.obstacle_bodies + [person.body for person in self.people]:
            for cp in p.getClosestPoints(self.robot, b, 0.005, -1, physicsClientId=cid):
                bx, by = self.to_base(np.array(cp[5][:2]))
                ang = float(np.arctan2(by, bx))
                bump[2 if abs(ang) > np.pi / 2 else (0 if ang >= 0 else 1)] = True
        out = ObstacleScan(self.t, pts, laser_r, float(sonar[0]), float(sonar[1]), (bump[0], bump[1], bump[2]))
        self._scan_cache = (self.steps, out)
        return out

    # ------------------------------------------------------------------ posing bodies
    def _pose_robot(self) -> None:
        p = self.p
        self._scan_cache = None
        x, y, th = self._pose
        p.resetBasePositionAndOrientation(self.robot, [x, y, 0], p.getQuaternionFromEuler([0, 0, th]), physicsClientId=self.client)
        p.resetJointState(self.robot, 1, float(self._head[0]), physicsClientId=self.client)
        p.resetJointState(self.robot, 2, float(self._head[1]), physicsClientId=self.client)

    def _pose_person(self, person: Person) -> None:
        p = self.p
        s = person.state
        k = person.height / HUMANOID_HEIGHT
        z = HUMANOID_BASE_Z * k if person.present else -20.0
        p.resetBasePositionAndOrientation(
            person.body, [s.x, s.y, z], p.getQuaternionFromEuler([np.pi / 2, 0, s.yaw]), physicsClientId=self.client
        )
        amp = min(1.0, s.speed / 0.4)
        swing = 0.45 * amp * np.sin(s.phase)
        knee = -0.5 * amp * max(0.0, np.sin(s.phase + np.pi / 2))
        knee2 = -0.5 * amp * max(0.0, np.sin(s.phase + 3 * np.pi / 2))
        q = p.getQuaternionFromEuler
        cid = self.client
        p.resetJointStateMultiDof(person.body, 9, targetValue=q([0, 0, swing]), physicsClientId=cid)
        p.resetJointStateMultiDof(person.body, 12, targetValue=q([0, 0, -swing]), physicsClientId=cid)
        p.resetJointState(person.body, 10, knee, physicsClientId=cid)
        p.resetJointState(person.body, 13, knee2, physicsClientId=cid)
        p.resetJointStateMultiDof(person.body, 3, targetValue=q([0.12, 0, -0.6 * swing]), physicsClientId=cid)
        p.resetJointStateMultiDof(person.body, 6, targetValue=q([-0.12, 0, 0.6 * swing]), physicsClientId=cid)

    # ------------------------------------------------------------------ cameras
    def camera_world_pose(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` of a camera's optical frame in the world, for the current head angles."""
        R_bc, t_bc = geometry.camera_pose(camera, float(self._head[0]), float(self._head[1]))
        x, y, th = self._pose
        Rwb = geometry.rot_z(th)
        return Rwb @ R_bc, Rwb @ t_bc + np.array([x, y, 0.0])

    def view_proj(self, info: CameraInfo, camera: str) -> tuple[list, list]:
        p = self.p
        R, t = self.camera_world_pose(camera)
        forward, down = R[:, 2], R[:, 1]
        view = p.computeViewMatrix(t.tolist(), (t + forward).tolist(), (-down).tolist(), physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(info.vfov_deg, info.width / info.height, NEAR, FAR, physicsClientId=self.client)
        return view, proj

    def _render_camera(self, info: CameraInfo, camera: str, seg: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        p = self.p
        view, proj = self.view_proj(info, camera)
        flags = 0 if seg else p.ER_NO_SEGMENTATION_MASK
        w, h, rgba, zbuf, segm = p.getCameraImage(
            info.width,
            info.height,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=self.light_direction,
            flags=flags,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
        z = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        depth = FAR * NEAR / (FAR - (FAR - NEAR) * z)
        segm_a = np.asarray(segm, dtype=np.int32).reshape(h, w) if seg else None
        return rgb, depth.astype(np.float32), segm_a

    def render_rgb(self) -> tuple[np.ndarray, np.ndarray]:
        rgb, z_top, seg = self._render_camera(self.rgb_info, "top", True)
        self._z_top = (self.steps, z_top)  # the z-buffer, for a reprojected depth image
        return rgb, seg  # type: ignore[return-value]

    def render_depth(self) -> np.ndarray:
        """Depth camera image in metres with the sensor model applied (0 = no measurement).

        ``sim.depth_source: reproject`` reuses the top camera's z-buffer of this step (see
        :meth:`reproject_depth`) instead of a second TinyRenderer pass.
        """
        z = self._z_top
        if self.profile.sim.depth_source == "reproject" and z is not None and z[0] == self.steps:
            depth = self.reproject_depth(z[1])
        else:
            _, depth, _ = self._render_camera(self.depth_info, "depth", False)
        return self.apply_depth_model(depth)

    def reproject_depth(self, z_top: np.ndarray) -> np.ndarray:
        """The 3-D sensor's view (z-depth, m; 0 = none) made from the top camera's z-buffer.

        Every top-camera pixel is lifted to 3-D with its depth, moved into the depth camera's
        optical frame (the real offset between forehead and eye for the current head angles) and
        projected with the depth camera's intrinsics; the nearest point wins each pixel. What
        the depth camera sees but the top camera does not (strips beside a person's silhouette,
        the image margins outside the top camera's narrower field of view) has no value, like
        the shadows of a structured-light sensor. One z-buffer pass instead of a second render:
        the closed loop's largest cost.
        """
        src, dst = self.rgb_info, self.depth_info
        h, w = z_top.shape
        grid = self._pix_grid
        if grid is None or grid[0].shape != z_top.shape:
            jj, ii = np.meshgrid(np.arange(w, dtype=np.float32) + 0.5 - w / 2.0, np.arange(h, dtype=np.float32) + 0.5 - h / 2.0)
            grid = self._pix_grid = (jj, ii)
        # pybullet's projection has square pixels set by the vertical field of view
        fs = h / 2.0 / np.tan(np.radians(src.vfov_deg) / 2.0)
        fd = dst.height / 2.0 / np.tan(np.radians(dst.vfov_deg) / 2.0)
        ok = z_top < FAR * 0.999
        z = z_top[ok]
        x, y = grid[0][ok] * z / fs, grid[1][ok] * z / fs
        yaw, pitch = float(self._head[0]), float(self._head[1])
        Rs, ts = geometry.camera_pose("top", yaw, pitch)
        Rd, td = geometry.camera_pose("depth", yaw, pitch)
        R, t = (Rd.T @ Rs).astype(np.float32), (Rd.T @ (ts - td)).astype(np.float32)
        # component-wise (a BLAS matmul on an (N, 3) array spins up threads for nothing)
        qx, qy, zq = (R[k, 0] * x + R[k, 1] * y + R[k, 2] * z + t[k] for k in range(3))
        front = zq > NEAR
        zq = zq[front]
        u = np.floor(qx[front] / zq * fd + dst.width / 2.0).astype(np.int64)
        v = np.floor(qy[front] / zq * fd + dst.height / 2.0).astype(np.int64)
        inside = (u >= 0) & (u < dst.width) & (v >= 0) & (v < dst.height)
        lin, zq = v[inside] * dst.width + u[inside], zq[inside]
        # nearest point per pixel: sort by (pixel, depth), keep the first of each pixel
        order = np.argsort(lin * 1_000_000 + np.minimum(zq * 1e4, 999_999).astype(np.int64), kind="stable")
        lin, zq = lin[order], zq[order]
        first = np.ones(len(lin), dtype=bool)
        first[1:] = lin[1:] != lin[:-1]
        out = np.zeros(dst.height * dst.width, dtype=np.float32)
        out[lin[first]] = zq[first]
        out = out.reshape(dst.height, dst.width)
        # close the one-pixel gaps left by rounding (a surface seen more obliquely from the eye)
        valid = out > 0
        hole = ~valid & (cv2.boxFilter(valid.astype(np.float32), -1, (3, 3), normalize=False) >= 6)
        if hole.any():
            near = cv2.erode(np.where(valid, out, np.float32(np.inf)), np.ones((3, 3), np.uint8))
            out[hole] = near[hole]
        return out

    def apply_depth_model(self, depth: np.ndarray) -> np.ndarray:
        cfg = self.profile.depth
        if not cfg.enabled:
            return depth
        out = depth.copy()
        rng = self._depth_rng
        out += rng.standard_normal(out.shape).astype(np.float32) * (cfg.noise_std_at_1m * out * out)
        # missing pixels at depth discontinuities (structured-light shadows)
        gx = np.zeros_like(depth)
        gx[:, 1:] = np.abs(np.diff(depth, axis=1))
        gy = np.zeros_like(depth)
        gy[1:, :] = np.abs(np.diff(depth, axis=0))
        edge = np.maximum(gx, gy) > 0.08 * np.maximum(depth, 0.1)
        edge |= np.roll(edge, 1, axis=1)
        drop = edge & (rng.random(depth.shape) < cfg.edge_dropout)
        out[drop] = 0.0
        out[(depth < cfg.min_range_m) | (out < cfg.min_range_m) | (out > cfg.max_range_m)] = 0.0
        return out

    def render(self, depth: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(rgb, depth, seg) for the current step, cached so truth() and the cameras share one render.

        ``depth=False`` skips the depth camera (returns ``None`` for it unless it was already
        rendered this step): the two TinyRenderer passes dominate a simulated tick, and the
        segmentation truth needs only the top camera.
        """
        c = self._render_cache
        if c is None or c[0] != self.steps:
            rgb, seg = self.render_rgb()
            c = self._render_cache = [self.steps, rgb, None, seg]
        if depth and c[2] is None:
            c[2] = self.render_depth() if self.profile.sim.render_depth else np.zeros(c[3].shape, np.float32)
        return c[1], c[2], c[3]

    # ------------------------------------------------------------------ ground truth
    def distance_to(self, person_id: int) -> float:
        """Horizontal distance from the robot's base centre to the person's front surface, m.

        This is what a depth camera measures and what the distance limits are about: the gap to
        the body, taken as the distance to the person's centre less ``BODY_HALF_DEPTH``.
        """
        person = self.person(person_id)
        return float(np.linalg.norm(person.xy - self._pose[:2])) - BODY_HALF_DEPTH

    def to_base(self, xy: np.ndarray) -> np.ndarray:
        x, y, th = self._pose
        d = np.asarray(xy, dtype=np.float64) - np.array([x, y])
        c, s = np.cos(th), np.sin(th)
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def project_full_box(self, person: Person) -> tuple[float, float, float, float] | None:
        """The person's whole-body box in the top camera (ignoring occlusion and image borders)."""
        R, t = self.camera_world_pose("top")
        info = self.rgb_info
        pts = []
        for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            for z in (0.0, person.height):
                pts.append([person.state.x + 0.22 * np.cos(ang), person.state.y + 0.22 * np.sin(ang), z])
        opt = (np.asarray(pts) - t) @ R
        if np.any(opt[:, 2] < 0.05):
            return None
        u = info.fx * opt[:, 0] / opt[:, 2] + info.cx
        v = info.fy * opt[:, 1] / opt[:, 2] + info.cy
        return float(u.min()), float(v.min()), float(u.max()), float(v.max())

    def truth(self) -> list[PersonTruth]:
        """Ground truth for every present person; boxes from the top camera's segmentation."""
        _, _, seg = self.render(depth=False)
        out = []
        for person in self.people:
            if not person.present:
                continue
            mask = seg == person.body
            npx = int(mask.sum())
            box = None
            if npx > 0:
                ys, xs = np.nonzero(mask)
                box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
            full = self.project_full_box(person)
            full_area = 0.0
            if full is not None:
                full_area = max(1.0, (full[2] - full[0]) * (full[3] - full[1]))
            out.append(
                PersonTruth(
                    person_id=person.person_id,
                    x=person.state.x,
                    y=person.state.y,
                    yaw=person.state.yaw,
                    height=person.height,
                    box=box,
                    visible_fraction=min(1.0, npx / (0.42 * full_area)) if full_area else 0.0,
                    base_xy=tuple(self.to_base(person.xy)),  # type: ignore[arg-type]
                    is_target=person.is_target,
                    extra={"pixels": npx, "full_box": full, "distance": self.distance_to(person.person_id)},
                )
            )
        return out

    def min_person_distance(self) -> float:
        ds = [self.distance_to(p.person_id) for p in self.people if p.present]
        return min(ds) if ds else float("inf")

    def close(self) -> None:
        if self.client is not None:
            try:
                self.p.disconnect(physicsClientId=self.client)
            except Exception:  # already gone
                pass
            self.client = None  # type: ignore[assignment]

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
