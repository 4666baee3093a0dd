"""Rendering a scripted scene in the simulator into a :class:`TrackingSequence`, and the cache of them."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from follower.config import Profile
from follower.eval.tracking.detections import noisy_detections
from follower.eval.tracking.scenes import script_scene
from follower.eval.tracking.sequence import (
    FORMAT_VERSION,
    FPS,
    KINDS,
    SEQ_SECONDS,
    TrackingSequence,
    save_sequence,
)
from follower.types import Command


def _la_tag(lookalike_fraction: float) -> str:
    return f"_la{int(round(lookalike_fraction * 100)):03d}" if lookalike_fraction > 0 else ""


def generate_sequence(
    index: int,
    seed: int,
    profile: Profile | None = None,
    kind: str | None = None,
    seconds: float = SEQ_SECONDS,
    lookalike_fraction: float = 0.0,
) -> TrackingSequence:
    """Run one scripted sequence in the simulator (``kind`` defaults to the index's in KINDS)."""
    from follower.sim.world import SimWorld  # lazy: pybullet

    profile = profile or Profile()
    profile = profile.model_copy(update={"sim": profile.sim.model_copy(update={"render_depth": False})})
    kind = kind or KINDS[index % len(KINDS)]
    rng = np.random.default_rng([seed, index])
    la_rng = np.random.default_rng([seed, index, 77])
    sc, people, robot = script_scene(kind, rng, lookalike_fraction, la_rng)
    world = SimWorld(profile, sc, seed=int(rng.integers(1 << 30)), distractors=0)
    try:
        ids, heights = [], []
        for p in people:
            h = float(rng.uniform(1.6, 1.85))  # drawn for everyone: the stream stays that of F = 0
            if p.get("target_height"):
                h = heights[0]
            heights.append(h)
            ids.append(world.spawn_person(p["start"][0], p["start"][1], float(p["yaw"]), h, p["shirt"], p["pants"], p["behaviour"]))
        target_id = ids[0]
        world.light_direction = [float(v) for v in rng.uniform([-2, -2, 1], [2, 2, 4])]
        info = world.rgb_info
        n = int(seconds * FPS)
        frames, ts, ego, gt, dets = [], [], [], [], []
        prev = None
        for k in range(n):
            if k > 0:
                now = world.t
                vth, head = 0.0, 0.0
                for a, b, v, hd in robot["turns"]:
                    if a <= now < b:
                        vth, head = v, hd
                if robot["follow_head"]:
                    tb = world.to_base(world.person(target_id).xy)
                    head = float(np.clip(np.arctan2(tb[1], tb[0]), -1.0, 1.0))
                world.set_command(Command(vtheta=vth, head_yaw=head, head_pitch=0.0))
                world.step(1.0 / FPS)
            st = world.robot_state()
            cam = (st.theta + st.head_yaw, st.head_pitch)
            if prev is None:
                ego.append((0.0, 0.0))
            else:
                ego.append((float(np.angle(np.exp(1j * (cam[0] - prev[0])))), cam[1] - prev[1]))
            prev = cam
            rgb, _, _ = world.render(depth=False)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
            frames.append(jpg.tobytes())
            ts.append(k / FPS)
            gts = []
            for tr in world.truth():
                if tr.box is None:
                    continue
                gt.append([k, tr.person_id, *tr.box, tr.visible_fraction, tr.x, tr.y])
                gts.append((tr.person_id, tr.box, tr.visible_fraction))
            dets += noisy_detections(k, gts, rng, info.width, info.height)
    finally:
        world.close()
    return TrackingSequence(
        name=f"seq_{seed}_{index:03d}_{kind}{_la_tag(lookalike_fraction)}",
        kind=kind,
        frames=frames,
        t=np.asarray(ts),
        ego=np.asarray(ego, dtype=np.float64),
        gt=np.asarray(gt, dtype=np.float64).reshape(-1, 9),
        dets=np.asarray(dets, dtype=np.float64).reshape(-1, 6),
        target_id=int(target_id),
        camera=info,
        lookalike_ids=np.array([i for i, p in zip(ids, people) if p.get("lookalike")], dtype=np.int64),
        crossers=sum(bool(p.get("crosser")) for p in people),
    )


def ensure_sequences(
    n: int,
    seed: int,
    folder: Path,
    profile: Profile | None = None,
    log: Callable[[str], None] = print,
    lookalike_fraction: float = 0.0,
) -> list[Path]:
    """Generate (or reuse) ``n`` sequences in ``folder``; returns their paths.

    Files are named by seed, index and (when > 0) look-alike fraction, so runs with different
    fractions share a folder without mixing.
    """
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"seq_{seed}_{i:03d}{_la_tag(lookalike_fraction)}.npz"
        if p.exists():
            try:
                with np.load(p) as z:
                    if int(z["version"]) == FORMAT_VERSION:
                        paths.append(p)
                        continue
            except Exception:  # a corrupt or half-written file: make it again
                pass
        t0 = time.perf_counter()
        seq = generate_sequence(i, seed, profile, lookalike_fraction=lookalike_fraction)
        tmp = p.with_suffix(".tmp.npz")
        save_sequence(seq, tmp)
        tmp.replace(p)
        log(f"sequence {i + 1}/{n} ({seq.kind}) written in {time.perf_counter() - t0:.1f} s")
        paths.append(p)
    return paths
