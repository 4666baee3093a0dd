"""Target position from the RGB box and the depth image (the paper's 3-D pose module).

The RGB box is mapped into the depth image with a 3×3 homography (the two cameras are ~8 cm
apart, so a single homography is exact for one plane only; ``calibration.py`` picks that plane so
the error stays small over 0.5–3 m), shrunk to its central part (the paper trims 80 % in width
and height) so that background and limb pixels drop out, and the median of the valid depth
pixels inside is the depth of the person's front surface (by default the median of the *nearest*
surface holding a good share of the window, :func:`nearest_cluster_median`, so a wall seen through
a gap in the body cannot pull it away; ``statistic: median`` is the paper's plain median). The box centre is back-projected with
that depth (depth = Z along the optical axis, as Pepper's sensor and pybullet give) and moved into
the base frame with the head's current angles.

Pixel convention: continuous coordinates, pixel ``i`` spans ``[i, i+1)``, so the image centre is
``(W/2, H/2)`` as in :class:`follower.types.CameraInfo`; boxes are ``(x1, y1, x2, y2)``.
"""

from __future__ import annotations

import numpy as np

from follower.config import DepthSensorConfig, PoseConfig
from follower.hw.geometry import camera_pose
from follower.types import CameraInfo, TargetPose

Box = tuple[float, float, float, float]


def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map ``(N, 2)`` pixel points with ``H``; points mapped to infinity come back as NaN."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    hom = pts @ H[:, :2].T + H[:, 2]
    w = hom[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = hom[:, :2] / w
    out[(np.abs(w[:, 0]) < 1e-12) | (w[:, 0] < 0)] = np.nan
    return out


def map_box(H: np.ndarray, box: Box) -> Box | None:
    """The bounding box of the four mapped corners, or ``None`` if the mapping degenerates."""
    x1, y1, x2, y2 = box
    corners = np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]], dtype=np.float64)
    m = apply_homography(H, corners)
    if not np.all(np.isfinite(m)):
        return None
    return float(m[:, 0].min()), float(m[:, 1].min()), float(m[:, 0].max()), float(m[:, 1].max())


def shrink_box(box: Box, shrink: float) -> Box:
    """Keep the central ``(1 - shrink)`` of the box in width and in height."""
    x1, y1, x2, y2 = box
    cx, cy = (x1 + x2) / 2.0, (y1 + y2) / 2.0
    hw, hh = (x2 - x1) * (1.0 - shrink) / 2.0, (y2 - y1) * (1.0 - shrink) / 2.0
    return cx - hw, cy - hh, cx + hw, cy + hh


def box_pixels(box: Box, width: int, height: int) -> tuple[int, int, int, int] | None:
    """Integer pixel window ``[c0, c1) x [r0, r1)`` covered by ``box``, at least one pixel, clipped."""
    x1, y1, x2, y2 = box
    c0 = int(np.floor(x1))
    r0 = int(np.floor(y1))
    c1 = max(c0 + 1, int(np.ceil(x2)))
    r1 = max(r0 + 1, int(np.ceil(y2)))
    c0, c1 = max(c0, 0), min(c1, width)
    r0, r1 = max(r0, 0), min(r1, height)
    if c1 <= c0 or r1 <= r0:
        return None
    return c0, r0, c1, r1


def nearest_cluster_median(values: np.ndarray, gap_m: float, min_fraction: float, min_count: int = 1) -> float:
    """Median of the nearest surface holding at least ``min_fraction`` of the values.

    Sorted depths are split where consecutive values jump by more than ``gap_m`` (a separate
    surface: the wall seen between the arms or through the body's outline); the nearest cluster
    big enough is the person. With a single surface in the window this *is* the plain median.
    """
    v = np.sort(values)
    n = v.size
    cuts = np.flatnonzero(np.diff(v) > gap_m) + 1
    if cuts.size == 0:
        return float(v[(n - 1) // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))
    starts = np.concatenate(([0], cuts))
    ends = np.concatenate((cuts, [n]))
    sizes = ends - starts
    need = max(min_count, int(np.ceil(min_fraction * n)))
    ok = np.flatnonzero(sizes >= need)
    k = int(ok[0]) if ok.size else int(np.argmax(sizes))
    return float(np.median(v[starts[k] : ends[k]]))


def valid_depths(patch: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    """The depth values that count as measurements: finite, > 0 and inside the sensor's range."""
    p = patch.ravel()
    with np.errstate(invalid="ignore"):
        ok = (p > 0.0) & (p >= min_range_m) & (p <= max_range_m)  # NaN compares False
    return p[ok]


class PoseEstimator:
    """RGB box + depth image + head angles -> :class:`TargetPose` in the base frame.

    ``estimate`` runs every control tick: a few vectorised numpy operations on a small window
    (tens of microseconds for 320×240).
    """

    def __init__(self, cfg: PoseConfig, depth_cfg: DepthSensorConfig, rgb: CameraInfo, depth: CameraInfo):
        self.cfg = cfg
        self.depth_cfg = depth_cfg
        self.rgb = rgb
        self.depth = depth
        self.H = np.asarray(cfg.homography, dtype=np.float64)
        if abs(self.H[2, 2]) > 1e-12:
            self.H = self.H / self.H[2, 2]

    def depth_window(self, box: Box, shape: tuple[int, int]) -> tuple[Box, tuple[int, int, int, int]] | None:
        """The mapped, clipped and shrunk box in the depth image, and its integer pixel window."""
        h, w = shape
        x1, y1, x2, y2 = box
        # the box cannot extend past the RGB image it was detected in
        x1, x2 = max(x1, 0.0), min(x2, float(self.rgb.width))
        y1, y2 = max(y1, 0.0), min(y2, float(self.rgb.height))
        if not (x2 > x1 and y2 > y1):
            return None
        mapped = map_box(self.H, (x1, y1, x2, y2))
        if mapped is None:
            return None
        mx1, my1, mx2, my2 = mapped
        mx1, mx2 = max(mx1, 0.0), min(mx2, float(w))
        my1, my2 = max(my1, 0.0), min(my2, float(h))
        if not (mx2 > mx1 and my2 > my1):
            return None
        small = shrink_box((mx1, my1, mx2, my2), self.cfg.shrink)
        win = box_pixels(small, w, h)
        if win is None:
            return None
        return small, win

    def estimate(
        self,
        box: Box | None,
        depth_image: np.ndarray,
        head_yaw: float,
        head_pitch: float,
    ) -> TargetPose:
        """Position of the person in ``box`` (RGB pixels); invalid, with a reason, if unmeasurable."""
        if box is None:
            return TargetPose.invalid("no target box")
        if depth_image is None or depth_image.ndim != 2:
            return TargetPose.invalid("no depth image")
        if not all(np.isfinite(box)):
            return TargetPose.invalid("target box is not finite")
        found = self.depth_window(tuple(float(v) for v in box), depth_image.shape)  # type: ignore[arg-type]
        if found is None:
            return TargetPose.invalid("target box maps outside the depth image")
        small, (c0, r0, c1, r1) = found
        vals = valid_depths(depth_image[r0:r1, c0:c1], self.depth_cfg.min_range_m, self.depth_cfg.max_range_m)
        n = int(vals.size)
        if n < self.cfg.min_valid_pixels:
            total = (r1 - r0) * (c1 - c0)
            return TargetPose.invalid(
                f"only {n} of {total} depth pixels valid in the target's central box (closer than "
                f"{self.depth_cfg.min_range_m:g} m, cut by the image edge, or no depth return)",
                valid_pixels=n,
            )
        if getattr(self.cfg, "statistic", "nearest_cluster") == "median":
            z = float(np.median(vals))
        else:
            z = nearest_cluster_median(
                vals, getattr(self.cfg, "cluster_gap_m", 0.25), getattr(self.cfg, "cluster_min_fraction", 0.2), self.cfg.min_valid_pixels
            )
        # back-project the window centre; scale intrinsics if the image is not the nominal size
        h, w = depth_image.shape
        sx, sy = w / self.depth.width, h / self.depth.height
        u = (small[0] + small[2]) / 2.0
        v = (small[1] + small[3]) / 2.0
        p_opt = np.array([(u - self.depth.cx * sx) / (self.depth.fx * sx) * z, (v - self.depth.cy * sy) / (self.depth.fy * sy) * z, z])
        R, t = camera_pose("depth", float(head_yaw), float(head_pitch))
        x, y, zb = R @ p_opt + t
        return TargetPose(
            valid=True,
            distance=float(np.hypot(x, y)),
            x=float(x),
            y=float(y),
            z=float(zb),
            valid_pixels=n,
        )
