"""Pipeline speed: per-stage milliseconds and end-to-end ticks per second at 320x240.

Frames are rendered by the simulator first (not timed), then played to the real tree through a
Robot that serves them, so the timing covers exactly what runs per tick on a robot: detector,
tracker (+ re-id), pose, policy, safety layer and the tree itself. Then the full closed loop in
the simulator (rendering included) is run to report its real-time factor.

    python bench/pipeline.py [--frames 150] [--json out/bench/pipeline.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from follower.app import FollowerApp, make_components  # noqa: E402
from follower.config import load_profile  # noqa: E402
from follower.hw.base import Camera, Robot, SpeechHandle  # noqa: E402
from follower.sim.people import RandomWalker  # noqa: E402
from follower.sim.world import SimWorld  # noqa: E402
from follower.tree import build_tree  # noqa: E402
from follower.types import Frame  # noqa: E402

ROOM = {"name": "bench-room", "walls": [[-2, -5, 9, -5], [9, -5, 9, 5], [9, 5, -2, 5], [-2, 5, -2, -5]], "robot": {"x": 0, "y": 0}}


class _Cam(Camera):
    def __init__(self, info, owner, kind):
        self.info, self.owner, self.kind = info, owner, kind

    def read_latest(self, max_age_s=None):
        return self.owner.frame(self.kind)


class _Done(SpeechHandle):
    def done(self):
        return True


class FramePlayer(Robot):
    """A robot that replays pre-rendered frames (one per tick); commands are accepted and dropped."""

    def __init__(self, profile, frames, rgb_info, depth_info):
        self.limits = profile.limits
        self.frames = frames
        self.i = 0
        self._rgb = _Cam(rgb_info, self, "rgb")
        self._depth = _Cam(depth_info, self, "depth")

    def frame(self, kind):
        rgb, depth, yaw, pitch = self.frames[self.i % len(self.frames)]
        t = self.now()
        return Frame(rgb if kind == "rgb" else depth, t, self.i, kind, yaw, pitch)

    def connect(self):
        pass

    def disconnect(self):
        pass

    @property
    def rgb(self):
        return self._rgb

    @property
    def depth(self):
        return self._depth

    def now(self):
        return self.i / 15.0

    def _send(self, cmd):
        pass

    def stop(self):
        pass

    def state(self):
        from follower.types import RobotState

        return RobotState(t=self.now())

    def say(self, text):
        return _Done()

    def head_touched(self):
        return False


def render_frames(profile, people: int, n: int, seed: int = 0):
    w = SimWorld(profile, ROOM, seed=seed)
    rng = np.random.default_rng(seed)
    w.spawn_person(1.3, 0.0, np.pi, behaviour=None)
    for k in range(people - 1):
        w.spawn_person(2.0 + 0.8 * k, -1.5 + 0.9 * k, float(rng.uniform(-np.pi, np.pi)), behaviour=RandomWalker(np.random.default_rng(seed + k)))
    frames = []
    for _ in range(n):
        w.step(1 / 15)
        rgb, depth, _ = w.render()
        st = w.robot_state()
        frames.append((rgb, depth, st.head_yaw, st.head_pitch))
    info = (w.rgb_info, w.depth_info)
    w.close()
    return frames, info


class Timed:
    """Wraps a component method and accumulates its time."""

    def __init__(self, obj, method):
        self.obj, self.method = obj, method
        self.ms: list[float] = []
        orig = getattr(obj, method)

        def wrapped(*a, **k):
            t = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                self.ms.append((time.perf_counter() - t) * 1000)

        setattr(obj, method, wrapped)


def bench_pipeline(profile, people: int, n_frames: int) -> dict:
    frames, (rgb_info, depth_info) = render_frames(profile, people, n_frames)
    robot = FramePlayer(profile, frames, rgb_info, depth_info)
    comps = make_components(profile, robot)
    tree = build_tree(profile)
    tree.setup(timeout=15, components=comps)
    stages = {
        "detector": Timed(comps.detector, "detect"),
        "tracker": Timed(comps.tracker, "update"),
        "pose": Timed(comps.pose, "estimate"),
        "policy": Timed(comps.controller, "act"),
    }
    for _ in range(10):  # warm-up: sessions, caches
        tree.tick()
        robot.i += 1
    for s in stages.values():
        s.ms.clear()
    tick_ms = []
    for _ in range(n_frames):
        t = time.perf_counter()
        tree.tick()
        tick_ms.append((time.perf_counter() - t) * 1000)
        robot.i += 1
    tree.shutdown()
    out = {f"{k}_ms": float(np.mean(v.ms)) if v.ms else 0.0 for k, v in stages.items()}
    out["pose_calls_per_tick"] = len(stages["pose"].ms) / n_frames
    out["tick_ms"] = float(np.mean(tick_ms))
    out["tick_ms_p95"] = float(np.percentile(tick_ms, 95))
    out["ticks_per_s"] = 1000.0 / out["tick_ms"]
    return out


class WallClockPlayer(FramePlayer):
    """Pre-rendered frames served as a camera would: frame k is captured at k / fps of the wall clock."""

    def __init__(self, profile, frames, rgb_info, depth_info, fps: float):
        super().__init__(profile, frames, rgb_info, depth_info)
        self.fps = fps
        self.t0 = time.monotonic()

    def now(self):
        return time.monotonic() - self.t0

    def frame(self, kind):
        k = int(self.now() * self.fps)
        rgb, depth, yaw, pitch = self.frames[k % len(self.frames)]
        return Frame(rgb if kind == "rgb" else depth, k / self.fps, k, kind, yaw, pitch)


class PaddedDetector:
    """The real detector, padded with a sleep to ``ms`` per call: a stand-in for a slow real CNN."""

    def __init__(self, inner, ms: float):
        self.inner, self.s = inner, ms / 1000.0
        self.name = f"{getattr(inner, 'name', 'detector')}+pad{ms:g}ms"

    def detect(self, image):
        t = time.perf_counter()
        out = self.inner.detect(image)
        left = self.s - (time.perf_counter() - t)
        if left > 0:
            time.sleep(left)
        return out

    def close(self):
        self.inner.close()


def bench_slow_detector(profile, n_ticks: int, detector_ms: float = 40.0, use_async: bool = True) -> dict:
    """The tree paced at control_rate_hz on the wall clock with a ``detector_ms`` detector, inline or async.

    frame_to_command_ms: when a tick's command is out, how old the camera frame is that the boxes
    behind it were detected on (the tracker's detection time for async, the frame's capture otherwise).
    """
    prof = load_profile(profile, ["perception=camera", "controller.kind=ppo", f"detector.async={str(use_async).lower()}"])
    frames, (rgb_info, depth_info) = render_frames(prof, 2, 60)
    robot = WallClockPlayer(prof, frames, rgb_info, depth_info, prof.camera.fps)
    comps = make_components(prof, robot)
    det = comps.detector
    if use_async:
        det.inner = PaddedDetector(det.inner, detector_ms)
    else:
        comps.detector = PaddedDetector(det, detector_ms)
    tree = build_tree(prof)
    tree.setup(timeout=15, components=comps)
    period = 1.0 / prof.control_rate_hz
    lat, ticks = [], 0
    for _ in range(10):
        tree.tick()
    t_start = time.monotonic()
    next_t = t_start
    for _ in range(n_ticks):
        tree.tick()
        ticks += 1
        now = robot.now()
        if use_async:
            age = comps.tracker.detection_age_s(now)
        else:  # the frame time of the tracker's last update: the frame just detected
            last = getattr(comps.tracker, "_last_t", None)
            age = float("inf") if last is None else now - last
        if np.isfinite(age):
            lat.append(age * 1000.0)
        next_t += period
        sleep = next_t - time.monotonic()
        if sleep > 0:
            time.sleep(sleep)
        else:
            next_t = time.monotonic()  # late: do not try to catch up
    wall = time.monotonic() - t_start
    tree.shutdown()
    close = getattr(comps.detector, "close", None)
    if callable(close):
        close()
    return {
        "ticks_per_s": ticks / wall,
        "frame_to_command_ms_p50": float(np.percentile(lat, 50)) if lat else None,
        "frame_to_command_ms_p95": float(np.percentile(lat, 95)) if lat else None,
        "detector_ms": detector_ms,
        "async": use_async,
    }


def bench_closed_loop(profile, seconds: float) -> dict:
    app = FollowerApp(profile, scenario="1", seed=0)
    app.setup()
    m = app.run(seconds, fast=True).as_dict()
    return {"sim_time_s": m["sim_time_s"], "wall_time_s": m["wall_time_s"], "sim_real_time_factor": m["real_time_factor"], "in_range_fraction": m["in_range_fraction"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="sim")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--loop-seconds", type=float, default=30.0)
    ap.add_argument("--slow-ticks", type=int, default=150, help="ticks of the 40 ms detector runs (paced at control_rate_hz)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--rerun-seconds", type=float, default=10.0, help="closed-loop seconds per run of the --rerun-save comparison (0: skip)")
    args = ap.parse_args()
    profile = load_profile(args.profile, ["perception=camera", "controller.kind=ppo"])
    console = Console()
    res = {}
    for n in (1, 5):
        with console.status(f"perception + control, {n} people in view"):
            res[n] = bench_pipeline(profile, n, args.frames)
    with console.status("closed loop in the simulator (rendering included)"):
        loop = bench_closed_loop(profile, args.loop_seconds)
    viz = None  # the loop rate with --rerun-save on and off (bench/viz_overhead.py; needs the viz extra)
    if args.rerun_seconds > 0 and importlib.util.find_spec("rerun") is not None:
        from viz_overhead import overhead, table as viz_table

        with console.status("closed loop with and without --rerun-save"):
            viz = overhead(profile, args.rerun_seconds, repeats=3, with_mcap=False)
    slow = {}
    for use_async in (False, True):
        with console.status(f"a 40 ms detector, {'async' if use_async else 'inline'}, paced at control_rate_hz"):
            slow["async" if use_async else "inline"] = bench_slow_detector(args.profile, args.slow_ticks, 40.0, use_async)
    table = Table(title=f"pipeline at 320x240, {os.cpu_count()} CPU cores, control rate {profile.control_rate_hz:g} Hz")
    table.add_column("stage")
    table.add_column("1 person (ms)", justify="right")
    table.add_column("5 people (ms)", justify="right")
    for k in ("detector_ms", "tracker_ms", "pose_ms", "policy_ms", "tick_ms", "tick_ms_p95"):
        table.add_row(k.replace("_ms", "").replace("_p95", " p95"), f"{res[1][k]:.2f}", f"{res[5][k]:.2f}")
    table.add_row("ticks per second", f"{res[1]['ticks_per_s']:.1f}", f"{res[5]['ticks_per_s']:.1f}")
    console.print(table)
    console.print(
        f"closed loop (render + perception + control): {loop['sim_time_s']:.1f} s simulated in {loop['wall_time_s']:.1f} s "
        f"-> real-time factor {loop['sim_real_time_factor']:.2f}x (in range {loop['in_range_fraction']:.0%})"
    )
    for k, v in slow.items():
        console.print(
            f"40 ms detector, {k}: {v['ticks_per_s']:.1f} ticks/s (target {profile.control_rate_hz:g}), "
            f"frame to command p50 {v['frame_to_command_ms_p50']:.0f} ms, p95 {v['frame_to_command_ms_p95']:.0f} ms"
        )
    if viz is not None:
        console.print(viz_table(viz))
    out = {
        "rerun_save": viz,
        "ticks_per_s_detector_40ms": slow["async"]["ticks_per_s"],
        "p95_frame_to_command_ms": slow["async"]["frame_to_command_ms_p95"],
        "detector_40ms": slow,
        "ticks_per_s_1_person": res[1]["ticks_per_s"],
        "ticks_per_s_5_people": res[5]["ticks_per_s"],
        "sim_real_time_factor": loop["sim_real_time_factor"],
        "stages_1_person": res[1],
        "stages_5_people": res[5],
        "closed_loop": loop,
        "cpu_count": os.cpu_count(),
        "control_rate_hz": profile.control_rate_hz,
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
