"""The paper's distance experiment (Fig. 11) in simulation: estimated vs true distance to a person.

Each record shows one person (heights 1.6–1.9 m, random clothes) at a random gap of 0.5–3 m
(``SimWorld.distance_to`` convention) and a bearing inside the top camera's field of view, facing
the robot within ±45°, with the head turned to a random yaw (±0.5 rad) and pitch (±0.1 rad), in a
room whose walls are within the depth sensor's range. Both cameras are rendered with the depth
sensor model of the profile, the person's box comes from the project detector (the detection with
the best IoU with the truth box; if the detector or its model is unavailable, the segmentation
truth box, said in ``box_source``), and :class:`PoseEstimator` runs on it. ``records`` counts
placements; undetected ones are ``missed_count``, estimator refusals ``invalid_count``; the error
statistics are over the rest.

True distance (the quantity the estimator reports and the safety rule is about: the gap to the
body): the horizontal distance from the robot's base centre to the person's *front surface* along
the horizontal line of sight from the base centre toward the person's vertical axis, at the height
the shrunken depth window looks at, the hips/belly (``TRUTH_HEIGHT_FRACTION`` × height). It is a
pybullet ray test against the person's body, so it follows whatever body the simulator draws (if
the ray misses, ``SimWorld.distance_to`` is used). The mean difference to ``SimWorld.distance_to``
(centre less a fixed *chest* depth of 0.12 m) is reported as ``mean_error_vs_world_distance_cm``.

Measured (sensor model on, solid-torso person model): with truth boxes and a rendered 3-D
sensor the mean error is -0.01 cm, mean |e| 0.79 cm, std 1.07 cm (60 records, seed 0); with the
sim profile's sensor reprojected from the top camera's z-buffer and the project CNN (models/detector.onnx, 16 epochs) 0.89 cm mean |e|,
std 1.18 cm over 25 records and 0.89 / 1.29 cm over 500, none invalid. (On the earlier
sphere-chain humanoid the median sat ~2.4 cm behind the nearest surface point.)
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from follower.config import Profile
from follower.errors import ConfigError, ModelFileError
from follower.geometry import BODY_HALF_DEPTH
from follower.perception.boxes import iou_matrix
from follower.perception.pose import PoseEstimator
from follower.types import Command

TRUTH_HEIGHT_FRACTION = 0.59  # hips/belly of the simulated humanoid: where the central window lands
DISTANCE_RANGE = (0.5, 3.0)
HEAD_YAW_RANGE = (-0.5, 0.5)
HEAD_PITCH_RANGE = (-0.1, 0.1)
PERSON_HALF_WIDTH = 0.25  # keep the body inside the field of view
MIN_IOU = 0.3
FACING_SPREAD = np.pi / 4  # people face the robot within +-45 degrees
POOL = 7  # people of heights 1.6 ... 1.9 m

# a 10 m x 9 m room, the robot near one end: walls within the sensor's range behind the people
ROOM = {
    "name": "distance_eval",
    "walls": [[-1.5, -4.5, 8.0, -4.5], [8.0, -4.5, 8.0, 4.5], [8.0, 4.5, -1.5, 4.5], [-1.5, 4.5, -1.5, -4.5]],
    "robot": {"x": 0.0, "y": 0.0, "theta": 0.0},
}


@dataclass
class DistanceRecord:
    index: int
    true_distance: float
    estimate: float  # NaN when invalid or missed
    error_cm: float  # estimate - truth, NaN when invalid or missed
    valid: bool
    missed: bool
    bearing_deg: float
    head_yaw: float
    head_pitch: float
    person_yaw_deg: float
    height: float
    world_distance: float
    valid_pixels: int
    reason: str = ""


def _make_box_source(profile: Profile) -> tuple[Any, str]:
    """The project detector if it can be built, else None and why (then the truth box is used)."""
    try:
        from follower.perception.detector import make_detector  # lazy: guarded
    except ImportError as e:
        return None, f"truth (segmentation box; detector module unavailable: {e})"
    try:
        det = make_detector(profile.detector, profile.resolve)
    except (ModelFileError, ConfigError, OSError) as e:
        return None, f"truth (segmentation box; detector unavailable: {e})"
    what = profile.detector.kind if profile.detector.kind == "hog" else f"{profile.detector.kind}: {profile.detector.model}"
    return det, f"detector ({what}; box with the best IoU >= {MIN_IOU} with the truth box)"


def front_surface_distance(world: Any, person_id: int, height_fraction: float = TRUTH_HEIGHT_FRACTION) -> float:
    """Horizontal distance from the base centre to the person's body along the line of sight (ray test)."""
    p = world.p
    person = world.person(person_id)
    rx, ry, _ = world.robot_pose()
    px, py = person.state.x, person.state.y
    centre = float(np.hypot(px - rx, py - ry))
    z = height_fraction * person.height
    u = np.array([px - rx, py - ry]) / max(centre, 1e-9)
    far = centre + 1.0
    hit = p.rayTest([rx, ry, z], [rx + u[0] * far, ry + u[1] * far, z], physicsClientId=world.client)[0]
    if hit[0] != person.body:
        # the line of sight at that height misses the body (or hits something first): fall back
        return float("nan")
    return float(np.hypot(hit[3][0] - rx, hit[3][1] - ry))


def _settle_head(world: Any, yaw: float, pitch: float, dt: float = 0.05, max_steps: int = 40) -> None:
    world.set_command(Command(0.0, 0.0, 0.0, yaw, pitch))
    for _ in range(max_steps):
        st = world.robot_state()
        if abs(st.head_yaw - yaw) < 1e-4 and abs(st.head_pitch - pitch) < 1e-4:
            break
        world.step(dt)


def run_records(
    profile: Profile, records: int, seed: int, world: Any = None, use_detector: bool = True
) -> tuple[list[DistanceRecord], str]:
    """Run the experiment; returns the records and the box source used."""
    from follower.sim.world import SimWorld  # lazy: pybullet

    rng = np.random.default_rng(seed)
    own = world is None
    if own:
        world = SimWorld(profile, scenario=ROOM, seed=seed, distractors=0)
    detector, box_source = _make_box_source(profile) if use_detector else (None, "truth (segmentation box, by request)")
    est = PoseEstimator(profile.pose, profile.depth, world.rgb_info, world.depth_info)
    half_fov = np.radians(profile.camera.rgb_hfov_deg) / 2.0
    # a pool of people of different heights (a pybullet body's size is fixed when it is loaded);
    # each record shows one of them, in new clothes, and hides the others
    heights = np.linspace(1.6, 1.9, POOL)
    pool = [world.spawn_person(0.0, 30.0 + 2 * k, 0.0, height=float(h)) for k, h in enumerate(heights)]
    for q in pool:
        world.set_present(q, False)
    pid: int | None = None
    out: list[DistanceRecord] = []
    try:
        for i in range(records):
            gap = float(rng.uniform(*DISTANCE_RANGE))
            k = int(rng.integers(POOL))
            height = float(heights[k])
            head_yaw = float(rng.uniform(*HEAD_YAW_RANGE))
            head_pitch = float(rng.uniform(*HEAD_PITCH_RANGE))
            centre = gap + BODY_HALF_DEPTH
            lim = max(0.0, half_fov - np.arctan2(PERSON_HALF_WIDTH, centre))
            bearing = head_yaw + float(rng.uniform(-lim, lim))
            person_yaw = bearing + np.pi + float(rng.uniform(-FACING_SPREAD, FACING_SPREAD))
            shirt = tuple(float(v) for v in rng.uniform(0.05, 0.95, 3))
            pants = tuple(float(v) for v in rng.uniform(0.05, 0.6, 3))
            if pid is not None:
                world.set_present(pid, False)
            pid = pool[k]
            person = world.person(pid)
            person.shirt, person.pants = shirt, pants
            if hasattr(world, "_color_person"):
                world._color_person(person.body, shirt, pants)
            world.set_present(pid, True)
            world.teleport_person(pid, centre * np.cos(bearing), centre * np.sin(bearing), person_yaw)
            _settle_head(world, head_yaw, head_pitch)
            world.step(0.01)
            rgb, depth, _ = world.render()
            st = world.robot_state()
            truth_box = next((t.box for t in world.truth() if t.person_id == pid), None)
            box = truth_box
            if detector is not None:
                dets = detector.detect(rgb)
                box = None
                if truth_box and dets:
                    ious = iou_matrix([d.box for d in dets], [truth_box])[:, 0]
                    k = int(np.argmax(ious))
                    box = dets[k].box if ious[k] >= MIN_IOU else None
            truth = front_surface_distance(world, pid)
            if not np.isfinite(truth):
                truth = world.distance_to(pid)
            rec = DistanceRecord(
                index=i,
                true_distance=truth,
                estimate=float("nan"),
                error_cm=float("nan"),
                valid=False,
                missed=box is None,
                bearing_deg=float(np.degrees(bearing)),
                head_yaw=st.head_yaw,
                head_pitch=st.head_pitch,
                person_yaw_deg=float(np.degrees(person_yaw)),
                height=height,
                world_distance=world.distance_to(pid),
                valid_pixels=0,
                reason="not detected" if box is None else "",
            )
            if box is not None:
                tp = est.estimate(box, depth, st.head_yaw, st.head_pitch)
                rec.valid, rec.valid_pixels, rec.reason = tp.valid, tp.valid_pixels, tp.reason
                if tp.valid:
                    rec.estimate = tp.distance
                    rec.error_cm = (tp.distance - truth) * 100.0
            out.append(rec)
    finally:
        if detector is not None:
            detector.close()
        if own:
            world.close()
    return out, box_source


def summarize(recs: list[DistanceRecord]) -> dict[str, Any]:
    err = np.array([r.error_cm for r in recs if r.valid])
    wd = np.array([(r.estimate - r.world_distance) * 100.0 for r in recs if r.valid])
    d = np.array([r.true_distance for r in recs if r.valid])
    bins = {}
    edges = np.arange(0.5, 3.01, 0.5)
    for lo, hi in zip(edges[:-1], edges[1:], strict=False):
        m = (d >= lo) & (d < hi if hi < 3.0 else d <= hi)
        if m.any():
            bins[f"{lo:.1f}-{hi:.1f}"] = {
                "n": int(m.sum()),
                "mean_error_cm": round(float(err[m].mean()), 3),
                "mean_abs_error_cm": round(float(np.abs(err[m]).mean()), 3),
            }
    nan = float("nan")
    return {
        "records": len(recs),
        "valid": int(err.size),
        "mean_abs_error_cm": round(float(np.abs(err).mean()), 3) if err.size else nan,
        "mean_error_cm": round(float(err.mean()), 3) if err.size else nan,
        "std_error_cm": round(float(err.std()), 3) if err.size else nan,
        "max_abs_error_cm": round(float(np.abs(err).max()), 3) if err.size else nan,
        "invalid_count": int(sum(1 for r in recs if not r.valid and not r.missed)),
        "missed_count": int(sum(1 for r in recs if r.missed)),
        "mean_error_vs_world_distance_cm": round(float(wd.mean()), 3) if wd.size else nan,
        "per_distance": bins,
    }


def boxplot(recs: list[DistanceRecord], path: Path, title: str) -> None:
    """A box plot of the estimation error like the paper's Fig. 11 (plus one box per distance band)."""
    import matplotlib  # lazy: heavy, only for the plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    err = [r.error_cm for r in recs if r.valid]
    d = np.array([r.true_distance for r in recs if r.valid])
    edges = np.arange(0.5, 3.01, 0.5)
    groups, labels = [err], ["all"]
    for lo, hi in zip(edges[:-1], edges[1:], strict=False):
        g = [e for e, dd in zip(err, d, strict=False) if lo <= dd < hi or (hi >= 3.0 and dd == hi)]
        if g:
            groups.append(g)
            labels.append(f"{lo:.1f}–{hi:.1f} m")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.boxplot(groups, showmeans=True)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.axhline(0.0, color="grey", lw=0.8, ls="--")
    ax.set_ylabel("estimated − true distance (cm)")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def eval_distance(records: int, seed: int, out: Path, profile: Profile, use_detector: bool = True) -> dict[str, Any]:
    """Run the experiment and write ``out/metrics.json``, ``out/records.json`` and ``out/distance_error_boxplot.png``.

    ``use_detector=False`` takes the segmentation truth box (isolates the pose estimator's error).
    """
    if records < 1:
        raise ConfigError(f"--records must be at least 1, got {records}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    recs, box_source = run_records(profile, records, seed, use_detector=use_detector)
    metrics = summarize(recs)
    metrics.update(
        {
            "seed": seed,
            "box_source": box_source,
            "depth_sensor_model": bool(profile.depth.enabled),
            "shrink": profile.pose.shrink,
            "truth": (
                "horizontal distance from the base centre to the person's front surface along the line of "
                f"sight, at {TRUTH_HEIGHT_FRACTION:.2f} x height (pybullet ray test)"
            ),
            "homography": profile.pose.homography,
        }
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2), encoding="utf-8")
    (out / "records.json").write_text(json.dumps([asdict(r) for r in recs], indent=1), encoding="utf-8")
    m = metrics
    boxplot(
        recs,
        out / "distance_error_boxplot.png",
        f"Distance estimation error, {m['valid']} of {m['records']} records "
        f"(mean |e| {m['mean_abs_error_cm']:.2f} cm, std {m['std_error_cm']:.2f} cm)",
    )
    return metrics
