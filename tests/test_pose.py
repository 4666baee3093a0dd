"""Pose estimation: homography mapping, the shrunken-box median, the base-frame position, blindness."""

from __future__ import annotations

import json

import numpy as np
import pytest

from follower.calibration import (
    calibrate_homography,
    camera_infos,
    fit_homography,
    projected_correspondences,
)
from follower.config import DepthSensorConfig, PoseConfig, Profile, profile_from_dict
from follower.geometry import camera_pose
from follower.perception.pose import (
    PoseEstimator,
    apply_homography,
    map_box,
    nearest_cluster_median,
    shrink_box,
)
from follower.types import CameraInfo, Frame

PAPER_H = [
    [8.7795e-01, 2.7578e-02, 2.8110e01],
    [2.4932e-03, 8.5721e-01, -6.3316e00],
    [-1.9371e-04, 4.2107e-05, 1.0],
]
IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
RGB = CameraInfo("top", 320, 240, 56.3, 43.7)
DEPTH = CameraInfo("depth", 320, 240, 58.0, 45.0)


def estimator(homography=IDENTITY, **kw) -> PoseEstimator:
    return PoseEstimator(PoseConfig(homography=homography, **kw), DepthSensorConfig(), RGB, DEPTH)


# ----------------------------------------------------------------------------- homography


def test_homography_maps_known_correspondences():
    import cv2

    H = np.array(PAPER_H)
    rng = np.random.default_rng(0)
    src = rng.uniform([0, 0], [320, 240], size=(50, 2))
    ref = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
    np.testing.assert_allclose(apply_homography(H, src), ref, atol=1e-9)
    # a point mapped by hand: (u, v, 1) -> H @ (u, v, 1), divided by w
    u, v = 160.0, 120.0
    w = H[2, 0] * u + H[2, 1] * v + 1.0
    expect = ((H[0, 0] * u + H[0, 1] * v + H[0, 2]) / w, (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / w)
    np.testing.assert_allclose(apply_homography(H, np.array([[u, v]]))[0], expect)
    # the box maps to the bounding box of its four mapped corners
    box = (100.0, 20.0, 200.0, 230.0)
    corners = np.array([[100, 20], [200, 20], [100, 230], [200, 230]], float)
    mc = apply_homography(H, corners)
    np.testing.assert_allclose(map_box(H, box), (*mc.min(axis=0), *mc.max(axis=0)))
    # fitting recovers H from exact correspondences
    H_fit, err = fit_homography(src, ref)
    assert err < 1e-4
    np.testing.assert_allclose(H_fit, H, rtol=1e-4, atol=1e-6)


def test_projected_calibration_is_exact_on_its_plane_and_reports_parallax(tmp_path):
    prof = Profile()
    rep = calibrate_homography(prof, tmp_path / "h.yaml", source="project", distances=(0.7, 1.75, 3.0), fit_distances=[1.75])
    assert rep["rmse_px"] < 1e-3
    per = rep["per_distance_rmse_px"]
    assert per["1.75"] < 1e-3 and per["0.70"] > 5.0 and per["3.00"] > 2.0  # ~8 cm baseline: parallax
    # the snippet is a valid profile fragment and carries the matrix
    import yaml

    data = yaml.safe_load((tmp_path / "h.yaml").read_text())
    p2 = profile_from_dict(data)
    np.testing.assert_allclose(p2.pose.homography, rep["homography"], rtol=1e-5)
    assert json.loads((tmp_path / "h.json").read_text())["rmse_px"] == rep["rmse_px"]
    # the homography maps the board's corners seen by the RGB camera onto the depth camera's
    corr = projected_correspondences(prof, [1.75])
    assert np.abs(apply_homography(np.array(rep["homography"]), corr.rgb) - corr.depth).max() < 0.01


def test_sim_calibration_rmse_below_one_pixel(tmp_path):
    rep = calibrate_homography(Profile(), tmp_path / "h.yaml", source="sim", distances=(1.0, 1.75), save_images=True)
    assert rep["fit_distances_m"] == [1.75]
    assert rep["rmse_px"] <= 1.0
    assert rep["views"] >= 8
    # the real-robot routine on the same images (pairs of RGB / depth-camera views of a board)
    rep2 = calibrate_homography(Profile(), tmp_path / "h2.yaml", source="images", images=tmp_path / "calib_images")
    assert rep2["rmse_px"] < 10.0  # boards at two distances: parallax included
    assert rep2["points"] > rep["points"]


# ----------------------------------------------------------------------------- shrunken-box median


def person_depth(z: float = 2.0, box=(100, 30, 200, 230), noise=0.01, seed=0) -> np.ndarray:
    """A flat 'person' at depth z inside ``box``, a wall at 6 m around it."""
    rng = np.random.default_rng(seed)
    d = np.full((240, 320), 6.0, np.float32)
    x1, y1, x2, y2 = box
    d[y1:y2, x1:x2] = z + rng.normal(0, noise, (y2 - y1, x2 - x1))
    return d


def expected_point(u: float, v: float, z: float, yaw=0.0, pitch=0.0) -> np.ndarray:
    p = np.array([(u - DEPTH.cx) / DEPTH.fx * z, (v - DEPTH.cy) / DEPTH.fy * z, z])
    R, t = camera_pose("depth", yaw, pitch)
    return R @ p + t


def test_shrunken_box_median_ignores_holes_and_outliers():
    box = (100.0, 30.0, 200.0, 230.0)
    d = person_depth(2.0)
    est = estimator()
    win = est.depth_window(box, d.shape)
    assert win is not None
    small, (c0, r0, c1, r1) = win
    np.testing.assert_allclose(small, shrink_box(box, 0.8))
    np.testing.assert_allclose(small, (140.0, 110.0, 160.0, 150.0))
    # only the central 20 % x 20 % counts: a frame of 1 m "arms" around it changes nothing
    d[30:230, 100:200][d[30:230, 100:200] > 0] = 1.0
    d[r0:r1, c0:c1] = 2.0 + np.random.default_rng(1).normal(0, 0.01, (r1 - r0, c1 - c0))
    patch = d[r0:r1, c0:c1]
    rng = np.random.default_rng(2)
    m = rng.random(patch.shape)
    patch[m < 0.15] = 0.0  # holes (no return)
    patch[(m >= 0.15) & (m < 0.2)] = np.nan  # holes (NaN)
    patch[(m >= 0.2) & (m < 0.25)] = 0.2  # below the sensor's 0.4 m: invalid, not a distance
    patch[(m >= 0.25) & (m < 0.35)] = 7.0  # background through a gap
    patch[(m >= 0.35) & (m < 0.37)] = 12.0  # beyond the 8 m range
    tp = est.estimate(box, d, 0.0, 0.0)
    assert tp.valid
    good = int(((m >= 0.37)).sum()) + int(((m >= 0.25) & (m < 0.35)).sum())
    assert tp.valid_pixels == good
    expect = expected_point(150.0, 130.0, 2.0)
    assert abs(tp.x - expect[0]) < 0.01 and abs(tp.y - expect[1]) < 0.005 and abs(tp.z - expect[2]) < 0.005
    assert abs(tp.distance - np.hypot(*expect[:2])) < 0.01


def test_nearest_cluster_survives_a_mostly_background_window_where_the_plain_median_fails():
    box = (100.0, 30.0, 200.0, 230.0)
    d = person_depth(1.5)
    small, (c0, r0, c1, r1) = estimator().depth_window(box, d.shape)
    d[r0 : r0 + int(0.6 * (r1 - r0)), c0:c1] = 7.0  # a see-through gap covering 60 % of the window
    near = estimator().estimate(box, d, 0.0, 0.0)
    plain = estimator(statistic="median").estimate(box, d, 0.0, 0.0)
    z_near = near.x - camera_pose("depth", 0, 0)[1][0]
    assert abs(z_near - 1.5) < 0.01
    assert plain.distance > 5.0
    # with one surface the two statistics agree
    vals = np.random.default_rng(3).normal(2.0, 0.02, 501)
    assert nearest_cluster_median(vals, 0.25, 0.15) == pytest.approx(float(np.median(vals)))


def test_homography_moves_the_window():
    box = (100.0, 30.0, 200.0, 230.0)
    H = [[1.0, 0.0, 40.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # depth image is shifted 40 px right
    d = np.full((240, 320), 6.0, np.float32)
    d[30:230, 140:240] = 2.5
    d[30:230, 100:140] = 1.0  # where the unmapped box would look
    tp = estimator(H).estimate(box, d, 0.0, 0.0)
    expect = expected_point(190.0, 130.0, 2.5)
    assert tp.valid and abs(tp.distance - np.hypot(*expect[:2])) < 1e-3


def test_close_person_is_invalid_not_a_distance():
    est = estimator()
    box = (0.0, 0.0, 320.0, 240.0)  # someone filling the view
    d = np.zeros((240, 320), np.float32)  # the sensor is blind below 0.4 m: no return
    tp = est.estimate(box, d, 0.0, 0.0)
    assert not tp.valid and np.isnan(tp.distance) and "0.4 m" in tp.reason
    d[:] = 0.3  # a sensor that reports the too-near values anyway: still not a distance
    tp = est.estimate(box, d, 0.0, 0.0)
    assert not tp.valid and np.isnan(tp.distance)
    # a box outside the image or empty
    assert not est.estimate((400.0, 10.0, 500.0, 200.0), d, 0.0, 0.0).valid
    assert not est.estimate((10.0, 10.0, 10.0, 200.0), d, 0.0, 0.0).valid
    assert not est.estimate(None, d, 0.0, 0.0).valid


def test_estimate_frame_uses_the_frame_head_angles():
    d = person_depth(2.0)
    est = estimator()
    box = (100.0, 30.0, 200.0, 230.0)
    a = est.estimate_frame(box, Frame(d, 0.0, 0, "depth", head_yaw=0.4, head_pitch=0.1))
    b = est.estimate(box, d, 0.4, 0.1)
    assert a == b and a.bearing > 0.2


# ----------------------------------------------------------------------------- against the simulator


@pytest.fixture(scope="module")
def world():
    pytest.importorskip("pybullet")
    from follower.sim.world import SimWorld

    w = SimWorld(Profile(), scenario={"name": "pose_test"}, seed=0, distractors=0)
    yield w
    w.close()


@pytest.fixture(scope="module")
def person(world):
    """One person in the pose-test world, moved about by each test."""
    return world.spawn_person(3.0, 0.0, np.pi)


def _estimator(world) -> PoseEstimator:
    """A pose estimator for the world's profile and cameras."""
    prof = world.profile
    rgb_info, depth_info = camera_infos(prof)
    return PoseEstimator(prof.pose, prof.depth, rgb_info, depth_info)


def _show(world, pid, x, y, yaw_head, pitch_head):
    from follower.eval.distance import _settle_head

    world.teleport_person(pid, x, y, float(np.arctan2(-y, -x)))
    _settle_head(world, yaw_head, pitch_head)
    world.step(0.01)
    rgb, depth, seg = world.render()
    box = next(t.box for t in world.truth() if t.person_id == pid)
    st = world.robot_state()
    return box, depth, st


@pytest.mark.parametrize("head_yaw,head_pitch,bearing,dist", [(0.5, 0.1, 0.55, 1.6), (-0.6, -0.05, -0.5, 2.4), (0.0, 0.0, 0.1, 0.9)])
def test_base_frame_position_matches_sim_truth_with_head_turned(world, person, head_yaw, head_pitch, bearing, dist):
    from follower.eval.distance import front_surface_distance

    est, pid = _estimator(world), person
    x, y = dist * np.cos(bearing), dist * np.sin(bearing)
    box, depth, st = _show(world, pid, x, y, head_yaw, head_pitch)
    assert abs(st.head_yaw - head_yaw) < 1e-3 and abs(st.head_pitch - head_pitch) < 1e-3
    tp = est.estimate(box, depth, st.head_yaw, st.head_pitch)
    assert tp.valid, tp.reason
    truth = front_surface_distance(world, pid)
    assert abs(tp.distance - truth) < 0.06  # the front surface, not the body's axis
    assert abs(tp.bearing - bearing) < np.radians(2.0)  # head yaw/pitch taken into account
    assert 0.6 < tp.z < 1.4  # a point on the torso/hips
    # the estimate sits on the near side of the body, between its surface and its axis
    assert dist - 0.16 < tp.distance < dist - 0.02


def test_person_closer_than_sensor_range_is_invalid_in_sim(world, person):
    est, pid = _estimator(world), person
    box, depth, st = _show(world, pid, 0.42, 0.0, 0.0, 0.0)  # body surface ~0.3 m from the sensor
    assert box is not None
    tp = est.estimate(box, depth, st.head_yaw, st.head_pitch)
    assert not tp.valid and np.isnan(tp.distance)


def test_eval_distance_writes_metrics_and_plot(tmp_path):
    pytest.importorskip("pybullet")
    from follower.eval.distance import eval_distance

    m = eval_distance(4, 3, tmp_path, Profile(), use_detector=False)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("records", "mean_abs_error_cm", "std_error_cm", "max_abs_error_cm", "invalid_count", "box_source"):
        assert key in on_disk
    assert on_disk["records"] == 4 and m["invalid_count"] + m["missed_count"] + m["valid"] == 4
    assert m["box_source"].startswith("truth") and m["missed_count"] == 0
    assert m["valid"] >= 3 and m["mean_abs_error_cm"] < 6.0
    assert (tmp_path / "distance_error_boxplot.png").stat().st_size > 1000


def test_depth_image_of_another_size_gives_the_same_position():
    import cv2

    d = person_depth(2.0, noise=0.0)
    est = estimator(PAPER_H)
    box = (100.0, 30.0, 200.0, 230.0)
    a = est.estimate(box, d, 0.1, 0.05)
    b = est.estimate(box, cv2.resize(d, (640, 480), interpolation=cv2.INTER_NEAREST), 0.1, 0.05)
    assert a.valid and b.valid
    np.testing.assert_allclose((a.x, a.y, a.z), (b.x, b.y, b.z), atol=1e-6)
