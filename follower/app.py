"""Builds the robot, the components and the tree from a profile, and runs the control loop."""

from __future__ import annotations

import logging
import math
import signal
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from follower import jsonsafe
from follower.behaviors import keys
from follower.components import Components, NoDetector
from follower.config import Profile
from follower.control.base import Controller
from follower.control.ppo import PPOController
from follower.control.proportional import ProportionalController
from follower.control.safety import SafetyFilter, Watchdog
from follower.errors import ConfigError, FollowerError, RobotConnectionError, warn
from follower.eval.identity import RULE as IDENTITY_RULE
from follower.eval.identity import IdentityLog
from follower.hw.base import Robot
from follower.hw.sim import SimRobot
from follower.perception.async_detector import wrap_async
from follower.perception.detector import make_detector
from follower.perception.domain import check_detector_domain
from follower.perception.oracle import OraclePose, OracleTracker
from follower.perception.pose import PoseEstimator
from follower.perception.reid import make_embedder
from follower.perception.tracker import Tracker
from follower.tree import build_tree, leaves
from follower.types import CameraInfo

log = logging.getLogger(__name__)


def make_robot(profile: Profile, scenario: str | None = None, seed: int = 0, gui: bool = False) -> Robot:
    if profile.robot.backend == "sim":
        return SimRobot(profile, scenario or profile.sim.scenario, seed=seed, gui=gui or profile.sim.gui)
    from follower.hw.naoqi import NaoqiRobot  # lazy: qi only for the real robot

    return NaoqiRobot(profile)


def make_controller(profile: Profile, kind: str | None = None) -> Controller:
    kind = kind or profile.controller.kind
    if kind == "proportional":
        cam = profile.camera
        info = CameraInfo("top", cam.width, cam.height, cam.rgb_hfov_deg, cam.rgb_vfov_deg)
        return ProportionalController(profile.controller, profile.distances, profile.limits, info)
    return PPOController.from_profile(profile)


def make_components(profile: Profile, robot: Robot, controller: str | None = None) -> Components:
    """Perception, pose and control for ``profile``; the robot must be connected."""
    rgb_info, depth_info = robot.rgb.info, robot.depth.info
    if profile.perception == "oracle":
        truth = getattr(robot, "truth", None)
        if truth is None:
            raise ConfigError("perception: oracle needs the simulator (robot.backend: sim); use perception: camera")
        tracker: Any = OracleTracker(truth, rgb_info.width)
        pose: Any = OraclePose(tracker)
        detector: Any = NoDetector()
    else:
        check_detector_domain(profile, robot)  # a simulator-only model is not run on a real robot
        detector = make_detector(profile.detector, profile.resolve)
        tracker = Tracker(profile.tracker, make_embedder(profile.tracker, profile.resolve), rgb_info)
        pose = PoseEstimator(profile.pose, profile.depth, rgb_info, depth_info)
        if profile.detector.async_:  # detection in a worker thread, the tracker predicting between results
            # a detect() may wait up to 3/4 of a tick for its own frame: a fast detector then gives this
            # frame's boxes, a slow one the newest finished while the loop keeps its rate
            detector, tracker = wrap_async(detector, tracker, hold_s=profile.safety.max_perception_age_s,
                                           wait_s=0.75 / profile.control_rate_hz)
    return Components(
        profile=profile,
        robot=robot,
        detector=detector,
        tracker=tracker,
        pose=pose,
        controller=make_controller(profile, controller),
        safety=SafetyFilter(profile.safety, profile.distances, profile.limits),
    )


@dataclass
class RunMetrics:
    """Figures of one run (the ``--metrics-out`` JSON)."""

    min_m: float
    max_m: float
    desired_m: float
    ticks: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    distances: list[float] = field(default_factory=list)
    min_any_person_m: float = math.inf
    status_counts: dict[str, Counter] = field(default_factory=lambda: defaultdict(Counter))
    lost_events: int = 0
    tick_ms: list[float] = field(default_factory=list)
    completed: bool | None = None
    target_ids: list[int | None] = field(default_factory=list)
    identity: IdentityLog | None = None  # simulator only: whom the followed box covered, per tick
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = np.asarray(self.distances, dtype=np.float64)
        n = len(d)
        in_range = float(np.mean((d >= self.min_m) & (d <= self.max_m))) if n else 0.0
        ids = [i for i in self.target_ids if i is not None]
        switches = sum(1 for a, b in zip(ids, ids[1:]) if a != b)
        out = {
            "ticks": self.ticks,
            "sim_time_s": round(self.sim_time_s, 3),
            "wall_time_s": round(self.wall_time_s, 3),
            "real_time_factor": round(self.sim_time_s / self.wall_time_s, 3) if self.wall_time_s > 0 else None,
            "in_range_fraction": round(in_range, 4),
            "mean_abs_distance_error_m": round(float(np.mean(np.abs(d - self.desired_m))), 4) if n else None,
            "min_distance_m": round(float(d.min()), 4) if n else None,
            "max_distance_m": round(float(d.max()), 4) if n else None,
            "min_distance_any_person_m": round(self.min_any_person_m, 4) if math.isfinite(self.min_any_person_m) else None,
            "lost_events": self.lost_events,
            "target_id_switches": switches,
            "mean_tick_ms": round(float(np.mean(self.tick_ms)), 3) if self.tick_ms else None,
            "status_counts": {k: dict(v) for k, v in sorted(self.status_counts.items())},
        }
        if self.completed is not None:
            out["completed"] = self.completed
        if self.identity is not None:
            out.update(self.identity.summary())
            out["identity_rule"] = IDENTITY_RULE
        out.update(self.extra)
        return out


def _walk_done(world) -> bool:
    """The target finished a walk that has an end (a scripted detour, e.g. answering the robot's
    call for help, does not count)."""
    beh = world.person(world.target_id).behaviour
    return hasattr(beh, "reached_end") and bool(beh.done)


class _Terminated(Exception):
    pass


def _raise_terminated(signum, frame):  # noqa: ARG001 - signal handler signature
    raise _Terminated()


class FollowerApp:
    """Owns the robot, components and tree for one run; always stops the base on the way out."""

    def __init__(
        self,
        profile: Profile,
        scenario: str | None = None,
        seed: int = 0,
        gui: bool = False,
        controller: str | None = None,
        robot: Robot | None = None,
    ) -> None:
        self.profile = profile
        self.robot = robot or make_robot(profile, scenario, seed, gui)
        self.controller_kind = controller
        keys.clear_namespace()  # the blackboard is process-global: nothing of an earlier app's run
        self.tree = build_tree(profile)
        self.snapshot = py_trees.visitors.SnapshotVisitor()
        self.tree.visitors.append(self.snapshot)
        self.components: Components | None = None
        self.on_tick: list[Any] = []  # callables(app) after each tick: views, recorder

    def setup(self) -> None:
        keys.clear_namespace()  # another app may have ticked since this one was built
        self.robot.connect()
        try:
            self.components = make_components(self.profile, self.robot, self.controller_kind)
            self.tree.setup(timeout=15.0, components=self.components)
        except BaseException:
            self.robot.disconnect()
            raise

    @property
    def world(self):
        return getattr(self.robot, "world", None)

    def blackboard(self, key: str, default=None):
        try:
            return py_trees.blackboard.Blackboard.get(f"{keys.NAMESPACE}/{key}")
        except KeyError:
            return default

    def tick(self) -> None:
        self.tree.tick()

    def leaf_statuses(self) -> dict[str, Status]:
        """Status of each leaf ticked in the last tick (leaves not ticked are left out)."""
        visited = self.snapshot.visited
        return {b.name: visited[b.id] for b in leaves(self.tree) if b.id in visited}

    def run(self, duration_s: float | None = None, fast: bool = False, metrics: RunMetrics | None = None) -> RunMetrics:
        """Tick at the profile's rate until ``duration_s`` (robot clock) or the scenario ends."""
        p = self.profile
        dt = p.dt
        m = metrics or RunMetrics(p.distances.min_m, p.distances.max_m, p.distances.desired_m)
        advance = getattr(self.robot, "advance", None)
        world = self.world
        sim_truth = getattr(self.robot, "sim_truth", None)
        old_term = signal.signal(signal.SIGTERM, _raise_terminated)
        # a real robot keeps moving on its last command if this loop hangs: watch it
        watchdog = Watchdog(self.robot.stop, p.safety.watchdog_s).start() if advance is None else None
        t_wall0 = time.perf_counter()
        t_robot0 = self.robot.now()
        was_seen = True
        end_after: float | None = None
        try:
            while True:
                t_tick = time.perf_counter()
                self.tick()
                if watchdog is not None:
                    watchdog.kick()
                m.tick_ms.append((time.perf_counter() - t_tick) * 1000.0)
                m.ticks += 1
                for name, st in self.leaf_statuses().items():
                    if st != Status.INVALID:
                        m.status_counts[name][st.name] += 1
                seen = self.blackboard(keys.TARGET) is not None
                if was_seen and not seen:
                    m.lost_events += 1
                was_seen = seen
                m.target_ids.append(self.blackboard(keys.TARGET_ID))
                self._warn_if_stale(self.robot.now() - t_robot0)
                if world is not None and world.target_id is not None:
                    if m.identity is None:
                        m.identity = IdentityLog(dt)
                    box = getattr(self.blackboard(keys.TARGET), "box", None)
                    m.identity.add_truth(world.t, box, world.truth(), world.target_id)  # same step as the frame
                    tgt = world.person(world.target_id)
                    if tgt.present:
                        m.distances.append(world.distance_to(world.target_id))
                    m.min_any_person_m = min(m.min_any_person_m, world.min_person_distance())
                elif sim_truth is not None:  # a virtual Pepper over NAOqi: truth for metrics only
                    truth = sim_truth()
                    if truth and truth.get("target_present") and truth.get("target_distance", -1) >= 0:
                        m.distances.append(float(truth["target_distance"]))
                        m.min_any_person_m = min(m.min_any_person_m, float(truth["min_person_distance"]))
                for cb in self.on_tick:
                    cb(self)
                if advance is not None:
                    advance(dt)
                elapsed_robot = self.robot.now() - t_robot0
                if duration_s is not None and elapsed_robot >= duration_s - 1e-9:
                    break
                if duration_s is None and world is not None and world.target_id is not None:
                    if _walk_done(world) and end_after is None:
                        end_after = elapsed_robot + 3.0
                    if end_after is not None and elapsed_robot >= end_after:
                        m.completed = True
                        break
                if advance is None or not fast:
                    wall = time.perf_counter() - t_wall0
                    target = elapsed_robot if advance is not None else m.ticks * dt
                    if target > wall:
                        time.sleep(target - wall)
        except (KeyboardInterrupt, _Terminated) as e:
            log.info("stopping on request")
            m.extra["stopped_by"] = "signal"
            m.extra["ended"] = "signal"
            m.extra["signal"] = "SIGTERM" if isinstance(e, _Terminated) else "SIGINT"
        except BaseException as e:  # a lost robot, a crash in a tick: the figures so far say how it ended
            m.extra["ended"] = "error"
            m.extra["error"] = " ".join(str(e).split()) or type(e).__name__
            raise
        finally:
            if watchdog is not None:
                watchdog.close()
            signal.signal(signal.SIGTERM, old_term)
            m.sim_time_s = self.robot.now() - t_robot0
            m.wall_time_s = time.perf_counter() - t_wall0
            self.shutdown()
        if world is not None and world.target_id is not None and m.completed is None:
            m.completed = _walk_done(world)
        m.extra.setdefault("ended", "ok")
        return m

    _stale_since: float | None = None

    def _warn_if_stale(self, t: float) -> None:
        """Say (at most every 10 s) why the robot stands still when no camera frame is fresh enough."""
        age = self.blackboard(getattr(keys, "PERCEPTION_AGE_S", "perception_age_s"))
        if age is None or not (isinstance(age, (int, float)) and math.isinf(age)):
            self._stale_since = None
            return
        if self._stale_since is None:
            self._stale_since = t
        if t - self._stale_since >= 2.0:
            limit = self.profile.camera.max_frame_age_s
            warn(
                f"not moving: no camera frame newer than camera.max_frame_age_s={limit:g} s for {t - self._stale_since:.0f} s "
                "(frames arrive late or not at all: a slow link or robot?); the base stays stopped until they are fresh",
                key=f"stale-frames-{id(self)}",
                every_s=10.0,
            )

    def shutdown(self) -> None:
        """Stop the base and let go of the robot; tolerant of a robot that is already gone."""
        try:
            self.robot.stop()
        except FollowerError:
            pass
        try:
            self.tree.shutdown()
        except Exception as e:  # a leaf's terminate must not hide the stop below
            log.warning("tree shutdown: %s", e)
        try:
            self.robot.disconnect()
        except FollowerError:
            pass


def write_metrics(metrics: dict, path: Path | None) -> None:
    if path is not None:
        jsonsafe.write(metrics, path)


__all__ = ["FollowerApp", "RunMetrics", "make_components", "make_robot", "write_metrics", "RobotConnectionError"]
