"""Target position from the RGB box and the depth image (the paper's 3-D pose module).

The RGB box is mapped into the depth image with a 3×3 homography (the two cameras are ~8 cm
apart, so a single homography is exact for one plane only; ``calibration.py`` picks that plane so
the error stays small over 0.5–3 m), shrunk to its central part (the paper trims 80 % in width
and height) so that background and limb pixels drop out, and the median of the valid depth
pixels inside is the depth of the person's front surface. By default it is the median of the
*nearest* surface holding a good share of the window (:func:`nearest_cluster_median`), so a wall
seen past the body's outline or between the arms and the torso cannot pull it away;
``statistic: median`` is the paper's plain median. The window centre is back-projected with that
depth (depth = Z along the optical axis, as Pepper's sensor and pybullet give) and moved into the
base frame with the head's angles (take those recorded with the depth frame: ``estimate_frame``).

Pixel convention: continuous coordinates, pixel ``i`` spans ``[i, i+1)``, so the image centre is
``(W/2, H/2)`` as in :class:`follower.types.CameraInfo`; boxes are ``(x1, y1, x2, y2)``.
"""

from __future__ import annotations

import math

import numpy as np

from follower.config import DepthSensorConfig, PoseConfig
from follower.geometry import camera_pose
from follower.types import CameraInfo, Frame, TargetPose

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
    """The bounding box of the four mapped corners, or ``None`` if the mapping degenerates.

    Plain float arithmetic: for four points it is several times faster than numpy.
    """
    x1, y1, x2, y2 = box
    (a, b, c), (d, e, f), (g, h, i) = H.tolist() if isinstance(H, np.ndarray) else H
    us, vs = [], []
    for x, y in ((x1, y1), (x2, y1), (x1, y2), (x2, y2)):
        w = g * x + h * y + i
        if not w > 1e-12:  # behind the camera, at infinity, or NaN
            return None
        us.append((a * x + b * y + c) / w)
        vs.append((d * x + e * y + f) / w)
    return min(us), min(vs), max(us), max(vs)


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


def nearest_cluster_median(
    values: np.ndarray, gap_m: float, min_fraction: float, min_count: int = 1, noise_std_at_1m: float = 0.0
) -> float:
    """Median of the nearest surface holding at least ``min_fraction`` of the values.

    Sorted depths are split where consecutive values jump by more than ``gap_m`` (a separate
    surface: the wall seen between the arms or through the body's outline), widened to 8 noise
    sigmas where the sensor is noisier than that (sigma = ``noise_std_at_1m`` * d^2), so noise
    alone never splits a surface; the nearest cluster big enough is the person. With a single
    surface in the window this *is* the plain median.
    """
    v = np.sort(values)
    n = v.size
    gaps = np.diff(v)
    if noise_std_at_1m > 0.0:
        cuts = np.flatnonzero(gaps > np.maximum(gap_m, 8.0 * noise_std_at_1m * v[1:] ** 2)) + 1
    else:
        cuts = np.flatnonzero(gaps > gap_m) + 1
    if cuts.size == 0:
        return _sorted_median(v)
    starts = np.concatenate(([0], cuts))
    ends = np.concatenate((cuts, [n]))
    sizes = ends - starts
    need = max(min_count, int(np.ceil(min_fraction * n)))
    ok = np.flatnonzero(sizes >= need)
    k = int(ok[0]) if ok.size else int(np.argmax(sizes))
    return _sorted_median(v[starts[k] : ends[k]])


def _sorted_median(v: np.ndarray) -> float:
    n = v.size
    return float(v[n // 2]) if n % 2 else 0.5 * (float(v[n // 2 - 1]) + float(v[n // 2]))


def fast_median(values: np.ndarray) -> float:
    """``np.median`` without its overhead (partition only), for the per-tick path."""
    n = values.size
    if n % 2:
        return float(np.partition(values, n // 2)[n // 2])
    part = np.partition(values, (n // 2 - 1, n // 2))
    return 0.5 * (float(part[n // 2 - 1]) + float(part[n // 2]))


def valid_depths(patch: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    """The depth values that count as measurements: finite, > 0 and inside the sensor's range."""
    p = patch.ravel()
    ok = (p >= max(min_range_m, 1e-6)) & (p <= max_range_m)  # NaN compares False; 0 = no return
    return p[ok]


class PoseEstimator:
    """RGB box + depth image + head angles -> :class:`TargetPose` in the base frame.

    ``estimate`` runs every control tick: a few vectorised numpy operations on a small window
    (about 0.1 ms of CPU at 320×240). The homography maps RGB pixels at ``rgb``'s size to depth
    pixels at ``depth``'s size; depth images of another size are handled by scaling.
    """

    def __init__(self, cfg: PoseConfig, depth_cfg: DepthSensorConfig, rgb: CameraInfo, depth: CameraInfo):
        self.cfg = cfg
        self.depth_cfg = depth_cfg
        self.rgb = rgb
        self.depth = depth
        self.H = np.asarray(cfg.homography, dtype=np.float64)
        if abs(self.H[2, 2]) > 1e-12:
            self.H = self.H / self.H[2, 2]
        self._h = self.H.tolist()

    def depth_window(self, box: Box, shape: tuple[int, int]) -> tuple[Box, tuple[int, int, int, int]] | None:
        """The mapped, clipped and shrunk box in the depth image, and its integer pixel window."""
        h, w = shape
        x1, y1, x2, y2 = box
        # the box cannot extend past the RGB image it was detected in
        x1, x2 = max(x1, 0.0), min(x2, float(self.rgb.width))
        y1, y2 = max(y1, 0.0), min(y2, float(self.rgb.height))
        if not (x2 > x1 and y2 > y1):
            return None
        mapped = map_box(self._h, (x1, y1, x2, y2))
        if mapped is None:
            return None
        sx, sy = w / self.depth.width, h / self.depth.height
        mx1, my1, mx2, my2 = mapped[0] * sx, mapped[1] * sy, mapped[2] * sx, mapped[3] * sy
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
        bx = tuple(float(v) for v in box)
        if not all(math.isfinite(v) for v in bx):
            return TargetPose.invalid("target box is not finite")
        found = self.depth_window(bx, depth_image.shape)  # type: ignore[arg-type]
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
        if self.cfg.statistic == "median":
            z = fast_median(vals)
        else:
            z = nearest_cluster_median(
                vals,
                self.cfg.cluster_gap_m,
                self.cfg.cluster_min_fraction,
                self.cfg.min_valid_pixels,
                self.depth_cfg.noise_std_at_1m,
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

    def estimate_frame(self, box: Box | None, depth_frame: Frame) -> TargetPose:
        """Same, with the head angles recorded when the depth frame was captured (preferred)."""
        return self.estimate(box, depth_frame.image, depth_frame.head_yaw, depth_frame.head_pitch)
