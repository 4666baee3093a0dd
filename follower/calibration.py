"""RGB -> depth homography: estimation, evaluation and the YAML snippet a profile includes.

A homography maps the image of *one plane* exactly; Pepper's top RGB camera and its depth sensor
are ~8 cm apart, so for a person at another distance the mapped box is off by a parallax shift
that grows like ``|1/Z - 1/Z_cal|``. What matters to the pose estimator is that the shrunken
central window stays on the person's torso, i.e. the shift relative to the person's width in the
image (which shrinks like ``1/Z``), so the calibration plane is chosen to minimise
``max_Z shift(Z) * Z`` over the working range (0.5–3 m): the best single plane is ~1.5–2 m.
We render a checkerboard at several distances, fit on the chosen one (fit RMSE = corner noise,
well under 1 px) and report the RMSE at every distance so the parallax is visible.

Three sources of correspondences:

* ``sim`` (default): a checkerboard body placed in the simulator's own pybullet client (an empty
  room) and rendered by both cameras with the simulator's camera matrices (the depth camera's
  view rendered in colour); corners found with ``cv2.findChessboardCorners`` in both renders.
  Measured (320×240): fit RMSE 0.48 px at 1.75 m; parallax 9.4 px at 1 m, 30 px at 0.5 m, 5.2 px
  at 3 m. In ``follower.eval.distance`` (100 records) the 1.75 m plane gave 2.5 cm mean |error|,
  a 1.0 m plane 3.0 cm (std 1.6), the identity 3.2 cm (std 2.2).
* ``project``: the board's known 3-D corners projected through both cameras (no rendering; exact,
  used by tests and as a cross-check of the renders).
* ``images``: a real robot: pairs of checkerboard images of the top camera and the depth camera's
  IR/grey view (same board pose in each pair). Hold the board ~1.75 m from the head, fronto-
  parallel, at several places across the view: one plane, so the fit RMSE is corner noise.

Pixel convention: continuous (pixel ``i`` spans ``[i, i+1)``), as in ``pose.py``; OpenCV's corner
coordinates (pixel centres at integers) are shifted by +0.5.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from follower.config import Profile
from follower.errors import ConfigError, FollowerError
from follower.geometry import camera_pose
from follower.perception.pose import apply_homography
from follower.types import CameraInfo

DEFAULT_DISTANCES = (0.5, 0.7, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0)
PATTERN = (8, 5)  # inner corners (columns, rows): one even, one odd -> unambiguous orientation
# board position in the depth camera's image, as fractions of the half field of view
POSITIONS = ((0.0, 0.0), (-0.5, -0.45), (0.5, -0.45), (-0.5, 0.45), (0.5, 0.45))
BOARD_FRACTION = 0.38  # board width (squares only) as a fraction of the depth camera's view width


@dataclass
class Correspondences:
    """Matched pixel points: ``rgb[i]`` in the top camera sees the same point as ``depth[i]``."""

    rgb: np.ndarray  # (N, 2)
    depth: np.ndarray  # (N, 2)
    distance: np.ndarray  # (N,) board distance (Z in the depth camera) of each point; NaN if unknown
    views: int = 0
    failed: list[str] = field(default_factory=list)

    def at(self, mask: np.ndarray) -> Correspondences:
        return Correspondences(self.rgb[mask], self.depth[mask], self.distance[mask])

    @classmethod
    def concat(cls, parts: Sequence[Correspondences]) -> Correspondences:
        parts = [p for p in parts if len(p.rgb)]
        if not parts:
            return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
        return cls(
            np.concatenate([p.rgb for p in parts]),
            np.concatenate([p.depth for p in parts]),
            np.concatenate([p.distance for p in parts]),
        )


def camera_infos(profile: Profile) -> tuple[CameraInfo, CameraInfo]:
    c = profile.camera
    return (
        CameraInfo("top", c.width, c.height, c.rgb_hfov_deg, c.rgb_vfov_deg),
        CameraInfo("depth", c.width, c.height, c.depth_hfov_deg, c.depth_vfov_deg),
    )


# ----------------------------------------------------------------------------- fitting


def reprojection_errors(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per-point distance in pixels between ``H(src)`` and ``dst``."""
    return np.linalg.norm(apply_homography(H, src) - dst, axis=1)


def rmse(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    e = reprojection_errors(H, src, dst)
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def fit_homography(src: np.ndarray, dst: np.ndarray, ransac_px: float | None = None) -> tuple[np.ndarray, float]:
    """Least-squares (or RANSAC) homography ``src -> dst`` and its RMSE in pixels."""
    src = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(src) < 4:
        raise FollowerError(f"a homography needs at least 4 correspondences, got {len(src)}")
    method = cv2.RANSAC if ransac_px else 0
    H, _ = cv2.findHomography(src, dst, method, ransac_px or 3.0)
    if H is None:
        raise FollowerError("cv2.findHomography failed (degenerate correspondences: all points on a line?)")
    H = H / H[2, 2]
    return H, rmse(H, src, dst)


# ----------------------------------------------------------------------------- board geometry


def board_layout(distance: float, depth: CameraInfo, pattern: tuple[int, int] = PATTERN) -> tuple[float, tuple[int, int]]:
    """Square size (m) for a board of ``BOARD_FRACTION`` of the view width at ``distance``; squares."""
    view_w = 2.0 * distance * np.tan(np.radians(depth.hfov_deg) / 2.0)
    squares = (pattern[0] + 1, pattern[1] + 1)
    return BOARD_FRACTION * view_w / squares[0], squares


def board_pose(distance: float, pos: tuple[float, float], depth: CameraInfo, head_yaw: float = 0.0, head_pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(centre, R)`` of a board fronto-parallel to the depth camera at Z = ``distance``.

    ``R``'s columns are the board's right, down and normal (pointing away from the camera) axes
    in the base frame: the depth camera's optical axes.
    """
    R, t = camera_pose("depth", head_yaw, head_pitch)
    x = pos[0] * distance * np.tan(np.radians(depth.hfov_deg) / 2.0)
    y = pos[1] * distance * np.tan(np.radians(depth.vfov_deg) / 2.0)
    centre = R @ np.array([x, y, distance]) + t
    return centre, R


def board_corners_3d(distance: float, pos: tuple[float, float], depth: CameraInfo, pattern: tuple[int, int] = PATTERN) -> np.ndarray:
    """Inner corners in the base frame, row-major from the top-left (as OpenCV orders them)."""
    sq, _ = board_layout(distance, depth, pattern)
    centre, R = board_pose(distance, pos, depth)
    cols, rows = pattern
    gx = (np.arange(cols) - (cols - 1) / 2.0) * sq
    gy = (np.arange(rows) - (rows - 1) / 2.0) * sq
    X, Y = np.meshgrid(gx, gy)
    local = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    return local @ R.T + centre


def project(points_base: np.ndarray, camera: str, info: CameraInfo, head_yaw: float = 0.0, head_pitch: float = 0.0) -> np.ndarray:
    """Pinhole projection of base-frame points into ``camera`` (continuous pixel coordinates)."""
    R, t = camera_pose(camera, head_yaw, head_pitch)
    p = (points_base - t) @ R
    return np.stack([info.fx * p[:, 0] / p[:, 2] + info.cx, info.fy * p[:, 1] / p[:, 2] + info.cy], axis=1)


def projected_correspondences(profile: Profile, distances: Sequence[float], positions: Sequence[tuple[float, float]] = POSITIONS) -> Correspondences:
    """Exact correspondences from the board's 3-D corners (no rendering)."""
    rgb_info, depth_info = camera_infos(profile)
    parts = []
    for d in distances:
        for pos in positions:
            P = board_corners_3d(d, pos, depth_info)
            a, b = project(P, "top", rgb_info), project(P, "depth", depth_info)
            ok = _inside(a, rgb_info) & _inside(b, depth_info)
            parts.append(Correspondences(a[ok], b[ok], np.full(int(ok.sum()), float(d))))
    out = Correspondences.concat(parts)
    out.views = len(distances) * len(positions)
    return out


def _inside(px: np.ndarray, info: CameraInfo) -> np.ndarray:
    return (px[:, 0] >= 0) & (px[:, 0] < info.width) & (px[:, 1] >= 0) & (px[:, 1] < info.height)


# ----------------------------------------------------------------------------- rendering (pybullet)


def projection_matrix(info: CameraInfo, near: float = 0.05, far: float = 20.0) -> list[float]:
    """OpenGL projection (pybullet's column-major list) with exactly ``info``'s fx, fy."""
    P = np.array(
        [
            [2.0 * info.fx / info.width, 0.0, 0.0, 0.0],
            [0.0, 2.0 * info.fy / info.height, 0.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return [float(v) for v in P.flatten(order="F")]


def view_matrix(camera: str, head_yaw: float, head_pitch: float, robot_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[float]:
    """pybullet view matrix of ``camera`` with the robot at ``robot_pose`` (world x, y, theta)."""
    import pybullet as p  # lazy: pybullet, only in the simulator

    R, t = camera_pose(camera, head_yaw, head_pitch)
    x, y, th = robot_pose
    c, s = np.cos(th), np.sin(th)
    W = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    eye = W @ t + np.array([x, y, 0.0])
    fwd, down = W @ R[:, 2], W @ R[:, 1]
    return list(p.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), (-down).tolist()))


def render_rgb(client: int, info: CameraInfo, view: Sequence[float], proj: Sequence[float]) -> np.ndarray:
    import pybullet as p  # lazy: pybullet, only in the simulator

    _, _, px, _, _ = p.getCameraImage(
        info.width, info.height, view, proj, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client
    )
    return np.asarray(px, dtype=np.uint8).reshape(info.height, info.width, 4)[:, :, :3]


def _make_board(client: int, distance: float, pos: tuple[float, float], depth: CameraInfo, pattern: tuple[int, int]) -> list[int]:
    """A white board with black squares (one body each), fronto-parallel to the depth camera."""
    import pybullet as p  # lazy: pybullet, only in the simulator

    sq, (nx, ny) = board_layout(distance, depth, pattern)
    centre, R = board_pose(distance, pos, depth)
    # body frame: columns of R are (right, down, forward); pybullet wants a quaternion
    quat = _quat_from_matrix(R)
    thick = 0.002
    bodies = []
    white = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[(nx + 2) * sq / 2, (ny + 2) * sq / 2, thick], rgbaColor=[1, 1, 1, 1], physicsClientId=client
    )
    back = centre + R[:, 2] * (2 * thick)
    bodies.append(p.createMultiBody(0, -1, white, back.tolist(), quat, physicsClientId=client))
    black = p.createVisualShape(p.GEOM_BOX, halfExtents=[sq / 2, sq / 2, thick], rgbaColor=[0, 0, 0, 1], physicsClientId=client)
    cells = []
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                local = np.array([(i - (nx - 1) / 2) * sq, (j - (ny - 1) / 2) * sq, 0.0])
                cells.append((R @ local + centre).tolist())
    for c in cells:
        bodies.append(p.createMultiBody(0, -1, black, c, quat, physicsClientId=client))
    return bodies


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    return [float(v) for v in Rotation.from_matrix(R).as_quat()]  # x, y, z, w like pybullet


def find_corners(image: np.ndarray, pattern: tuple[int, int] = PATTERN) -> np.ndarray | None:
    """Sub-pixel inner corners (continuous pixel coordinates), ordered from the top-left, or None."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if gray.dtype != np.uint8:
        g = gray.astype(np.float64)
        g = (g - np.nanmin(g)) / max(np.nanmax(g) - np.nanmin(g), 1e-9)
        gray = (np.nan_to_num(g) * 255).astype(np.uint8)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    corners = cv2.cornerSubPix(gray, corners, (3, 3), (-1, -1), crit).reshape(-1, 2).astype(np.float64)
    return _canonical_order(corners, pattern) + 0.5


def _canonical_order(c: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """OpenCV may start from either end of the board; start from the top-left corner always."""
    cols, rows = pattern
    g = c.reshape(rows, cols, 2)
    if g[0, -1, 0] < g[0, 0, 0]:  # first row runs right-to-left
        g = g[:, ::-1]
    if g[-1, 0, 1] < g[0, 0, 1]:  # first column runs bottom-to-top
        g = g[::-1]
    if abs(g[0, -1, 0] - g[0, 0, 0]) < abs(g[-1, 0, 0] - g[0, 0, 0]):  # transposed (can't for non-square)
        raise FollowerError("checkerboard corners came back transposed; use a pattern with unequal sides")
    return g.reshape(-1, 2)


def _calibration_world(profile: Profile) -> Any:
    """The project's simulator with an empty room (so the cameras render exactly as in a run)."""
    try:
        # lazy: guarded, None without the simulator
        from follower.sim.world import SimWorld
    except ImportError:
        return None
    world = SimWorld(profile, scenario={"name": "calibration"}, seed=0, distractors=0)
    world.set_robot_pose(0.0, 0.0, 0.0)
    return world


def rendered_correspondences(
    profile: Profile,
    distances: Sequence[float],
    positions: Sequence[tuple[float, float]] = POSITIONS,
    pattern: tuple[int, int] = PATTERN,
    save_dir: Path | None = None,
) -> Correspondences:
    """Render the board with both cameras and match the corners found in the two renders.

    The board lives in the simulator's own pybullet client and both views are rendered with the
    simulator's camera matrices (``SimWorld.view_proj``), so the homography fits the renders a run
    sees; without the simulator a bare DIRECT client with :func:`view_matrix` and
    :func:`projection_matrix` stands in.
    """
    import pybullet as p  # lazy: pybullet, only in the simulator

    rgb_info, depth_info = camera_infos(profile)
    world = _calibration_world(profile)
    if world is not None:
        client = world.client
        vp_rgb = world.view_proj(rgb_info, "top")
        vp_depth = world.view_proj(depth_info, "depth")
    else:
        client = p.connect(p.DIRECT)
        vp_rgb = (view_matrix("top", 0.0, 0.0), projection_matrix(rgb_info))
        vp_depth = (view_matrix("depth", 0.0, 0.0), projection_matrix(depth_info))
    parts: list[Correspondences] = []
    failed: list[str] = []
    try:
        for d in distances:
            for pos in positions:
                bodies = _make_board(client, d, pos, depth_info, pattern)
                img_a = render_rgb(client, rgb_info, *vp_rgb)
                img_b = render_rgb(client, depth_info, *vp_depth)
                for b in bodies:
                    p.removeBody(b, physicsClientId=client)
                if save_dir is not None:
                    _save_pair(save_dir, f"board_{d:.2f}m_{pos[0]:+.2f}_{pos[1]:+.2f}", img_a, img_b)
                a, b = find_corners(img_a, pattern), find_corners(img_b, pattern)
                if a is None or b is None:
                    failed.append(f"{d:.2f} m at {pos}: board not found in the {'RGB' if a is None else 'depth'} camera's view")
                    continue
                parts.append(Correspondences(a, b, np.full(len(a), float(d))))
    finally:
        if world is not None:
            world.close()
        else:
            p.disconnect(client)
    out = Correspondences.concat(parts)
    out.views, out.failed = len(parts), failed
    return out


def _save_pair(folder: Path, stem: str, a: np.ndarray, b: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{stem}_rgb.png"), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / f"{stem}_depthcam.png"), cv2.cvtColor(b, cv2.COLOR_RGB2BGR))


def image_correspondences(pairs: Sequence[tuple[Path, Path]], pattern: tuple[int, int] = PATTERN) -> Correspondences:
    """Real robot: ``(top camera image, depth camera IR/grey image)`` pairs of the same board pose."""
    parts, failed = [], []
    for a_path, b_path in pairs:
        imgs = []
        for path in (a_path, b_path):
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ConfigError(f"cannot read calibration image {path}")
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            imgs.append(img)
        a, b = find_corners(imgs[0], pattern), find_corners(imgs[1], pattern)
        if a is None or b is None:
            failed.append(f"{a_path.name if a is None else b_path.name}: checkerboard {pattern} not found")
            continue
        parts.append(Correspondences(a, b, np.full(len(a), np.nan)))
    out = Correspondences.concat(parts)
    out.views, out.failed = len(parts), failed
    return out


def find_image_pairs(folder: Path) -> list[tuple[Path, Path]]:
    """``<name>_rgb.png`` with ``<name>_depthcam.png`` (or ``_ir.png``) in ``folder``."""
    pairs = []
    for a in sorted(folder.glob("*_rgb.png")):
        stem = a.name[: -len("_rgb.png")]
        for suffix in ("_depthcam.png", "_ir.png", "_depth.png"):
            b = folder / f"{stem}{suffix}"
            if b.exists():
                pairs.append((a, b))
                break
    if not pairs:
        raise ConfigError(f"no calibration pairs in {folder} (expected NAME_rgb.png with NAME_ir.png or NAME_depthcam.png)")
    return pairs


# ----------------------------------------------------------------------------- plane choice and report


def per_distance_rmse(H: np.ndarray, corr: Correspondences) -> dict[str, float]:
    out = {}
    for d in np.unique(corr.distance[np.isfinite(corr.distance)]):
        m = corr.distance == d
        out[f"{d:.2f}"] = round(rmse(H, corr.rgb[m], corr.depth[m]), 3)
    return out


def choose_fit_distances(corr: Correspondences) -> tuple[list[float], np.ndarray, float]:
    """The calibration plane(s) minimising the worst parallax error relative to a person's size.

    Candidates are the rendered distances, one at a time (one plane: the fit RMSE is corner noise
    only); the score is ``max_d rmse(d) * d`` (shift in pixels times distance: proportional to the shift as a
    fraction of the person's width in the image).
    """
    ds = sorted(float(d) for d in np.unique(corr.distance[np.isfinite(corr.distance)]))
    cands = [[d] for d in ds]
    best: tuple[float, list[float], np.ndarray] | None = None
    for cand in cands:
        m = np.isin(corr.distance, cand)
        H, _ = fit_homography(corr.rgb[m], corr.depth[m])
        score = max(v * float(k) for k, v in per_distance_rmse(H, corr).items())
        if best is None or score < best[0]:
            best = (score, cand, H)
    assert best is not None
    return best[1], best[2], best[0]


def homography_yaml(H: np.ndarray, comment: str = "") -> str:
    rows = ",\n".join("    [" + ", ".join(f"{v:.6e}" for v in r) + "]" for r in np.asarray(H))
    head = "".join(f"# {line}\n" for line in comment.splitlines()) if comment else ""
    return f"{head}pose:\n  homography: [\n{rows}\n  ]\n"


def calibrate_homography(
    profile: Profile,
    out: Path,
    source: str = "sim",
    images: Path | None = None,
    distances: Sequence[float] = DEFAULT_DISTANCES,
    fit_distances: Sequence[float] | None = None,
    pattern: tuple[int, int] = PATTERN,
    save_images: bool = False,
) -> dict[str, Any]:
    """Estimate the RGB->depth homography, write ``out`` (a profile YAML snippet) and a JSON report.

    ``source``: ``sim`` (rendered board), ``project`` (exact projection) or ``images`` (a folder of
    real checkerboard pairs, see :func:`find_image_pairs`). ``fit_distances``: the board distances
    used for the fit (sim/project); ``None`` picks them with :func:`choose_fit_distances`.
    Returns ``rmse_px`` (of the fit), ``per_distance_rmse_px``, ``homography`` and counts.
    """
    out = Path(out)
    if source == "images":
        if images is None:
            raise ConfigError("calibrate homography --source images needs --images FOLDER")
        corr = image_correspondences(find_image_pairs(Path(images)), pattern)
        fit = corr
        chosen: list[float] = []
    elif source in ("sim", "project"):
        if any(not 0.4 <= d <= 8.0 for d in distances):
            raise ConfigError(f"calibration distances must be within the depth sensor's 0.4..8 m, got {list(distances)}")
        if source == "sim":
            corr = rendered_correspondences(profile, distances, pattern=pattern, save_dir=out.parent / "calib_images" if save_images else None)
        else:
            corr = projected_correspondences(profile, distances)
        if fit_distances is None:
            chosen, _, _ = choose_fit_distances(corr)
        else:
            chosen = [float(d) for d in fit_distances]
        fit = corr.at(np.isin(corr.distance, chosen))
    else:
        raise ConfigError(f"unknown calibration source '{source}' (use sim, project or images)")
    if len(fit.rgb) < 4:
        raise FollowerError(f"too few correspondences for a homography ({len(fit.rgb)}): {'; '.join(corr.failed) or 'none found'}")
    H, fit_rmse = fit_homography(fit.rgb, fit.depth)
    per_d = per_distance_rmse(H, corr)
    report: dict[str, Any] = {
        "source": source,
        "profile": profile.name,
        "resolution": [profile.camera.width, profile.camera.height],
        "rmse_px": round(fit_rmse, 4),
        "fit_distances_m": chosen,
        "per_distance_rmse_px": per_d,
        "max_rmse_times_distance": round(max((v * float(k) for k, v in per_d.items()), default=float("nan")), 3),
        "points": int(len(fit.rgb)),
        "views": corr.views,
        "failed_views": corr.failed,
        "homography": [[float(v) for v in r] for r in H],
    }
    comment = (
        f"RGB->depth homography calibrated by follower ({source}, profile {profile.name}, "
        f"{profile.camera.width}x{profile.camera.height}); fit RMSE {fit_rmse:.3f} px"
        + (f" on boards at {chosen} m" if chosen else "")
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(homography_yaml(H, comment), encoding="utf-8")
    out.with_suffix(".json").write_text(json.dumps(report, indent=2), encoding="utf-8")
    return report
