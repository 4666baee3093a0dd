"""Tracker and re-id on short scripted synthetic sequences (people drawn as coloured shapes).

Each scene is a noise background with people drawn far-to-near (so nearer people occlude), an
optional grey wall in front, and detections made from the drawn boxes with jitter; people hidden
by more than 60 % give no detection. The camera is a pinhole with the Pepper top camera's field of
view, so people are placed by bearing and a head turn moves them by ``fx * tan``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from follower.config import TrackerConfig
from follower.errors import ModelFileError
from follower.perception.reid import HistogramEmbedder, OnnxEmbedder, make_embedder
from follower.perception.tracker import EgoMotion, Tracker, iou_matrix
from follower.types import CameraInfo, Detection

W, H = 320, 240
CAM = CameraInfo("top", W, H, 56.3, 43.7)
FPS = 15.0
GAIN = (0.85, 1.15)  # the image's brightness gain, drawn per frame (light, exposure)


@dataclass
class Person:
    shirt: tuple[int, int, int]
    pants: tuple[int, int, int]
    # per frame: bearing (rad, + left) and distance (m); None = not in the scene
    path: list[tuple[float, float] | None] = field(default_factory=list)


def person_box(bearing: float, dist: float, cam_yaw: float) -> tuple[float, float, float, float] | None:
    a = bearing - cam_yaw
    if abs(a) > 1.2:
        return None
    u = CAM.cx - CAM.fx * np.tan(a)
    h = CAM.fy * 1.7 / dist
    w = 0.38 * h
    foot = CAM.cy + CAM.fy * 1.0 / dist
    return (u - w / 2, foot - h, u + w / 2, foot)


def render(people: list[Person], k: int, cam_yaw: float, rng: np.random.Generator, wall: tuple[int, int] | None):
    img = rng.integers(60, 140, size=(H, W, 3), dtype=np.uint8)
    gain = rng.uniform(*GAIN)
    items = []
    for pid, p in enumerate(people):
        if k >= len(p.path) or p.path[k] is None:
            continue
        b = person_box(*p.path[k], cam_yaw)
        if b is not None:
            items.append((p.path[k][1], pid, b))
    items.sort(key=lambda x: -x[0])  # far first
    masks = {}
    for _, pid, b in items:
        p = people[pid]
        x1, y1, x2, y2 = b
        h = y2 - y1
        m = np.zeros((H, W), np.uint8)
        head_r = int(0.09 * h)
        cx = int((x1 + x2) / 2)
        cv2.circle(m, (cx, int(y1 + head_r)), head_r, 1, -1)
        cv2.rectangle(m, (int(x1), int(y1 + 0.18 * h)), (int(x2), int(y1 + 0.55 * h)), 2, -1)
        cv2.rectangle(m, (int(x1 + 0.1 * (x2 - x1)), int(y1 + 0.55 * h)), (int(x2 - 0.1 * (x2 - x1)), int(y2)), 3, -1)
        for val, col in ((1, (200, 160, 130)), (2, p.shirt), (3, p.pants)):
            c = np.clip(np.array(col) * gain, 0, 255).astype(np.uint8)
            img[m == val] = c
        for other in masks.values():
            other[m > 0] = 0
        masks[pid] = (m > 0).astype(np.uint8)
    if wall is not None:
        img[:, wall[0] : wall[1]] = (150, 150, 150)
        for m in masks.values():
            m[:, wall[0] : wall[1]] = 0
    noise = rng.normal(0, 6, size=img.shape)
    img = np.clip(img.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    dets, truth = [], {}
    for _, pid, b in items:
        full = max(1.0, float(np.count_nonzero(_box_mask(b))))
        vis = float(np.count_nonzero(masks[pid] & _box_mask(b))) / full
        x1, y1, x2, y2 = b
        if vis < 0.4 or x2 < 5 or x1 > W - 5:
            continue
        j = rng.normal(0, 1.5, size=4)
        box = (max(0.0, x1 + j[0]), max(0.0, y1 + j[1]), min(W - 1.0, x2 + j[2]), min(H - 1.0, y2 + j[3]))
        dets.append(Detection(box, float(rng.uniform(0.7, 0.95))))
        truth[len(dets) - 1] = pid
    return img, dets, truth


def _box_mask(b):
    m = np.zeros((H, W), np.uint8)
    x1, y1, x2, y2 = (int(max(0, v)) for v in b)
    m[y1 : min(y2, H), x1 : min(x2, W)] = 1
    return m


def run(people, n, cam_yaws=None, wall=None, seed=0, compensate=True, tracker=None, on_frame=None, with_xy=False, looks=True, start=0):
    """Run the tracker; returns per-frame dict person -> track id (matched tracks only) and the tracker.

    ``with_xy``: detections carry the person's odometry-frame position (robot at the origin facing
    +x, as the Track leaf computes it from depth) with 3 cm of noise. ``looks``: the fixed camera
    sees the whole scene, so once the target is lost the tracker is told it has looked around (on
    the robot the search says so when its gaze has swept the circle).
    """
    rng = np.random.default_rng(seed)
    cfg = TrackerConfig(embedder="histogram")
    trk = tracker or Tracker(cfg, HistogramEmbedder(), CAM)
    cam_yaws = cam_yaws if cam_yaws is not None else [0.0] * n
    history = []
    for k in range(start, start + n):
        img, dets, truth = render(people, k, cam_yaws[k - start], rng, wall)
        if with_xy:
            dets = [replace(d, xy=_odom_xy(people[truth[i]].path[k], rng)) for i, d in enumerate(dets)]
        turn = cam_yaws[k - start] - cam_yaws[k - start - 1] if (compensate and k > start) else 0.0
        # with depth, the camera's place too (the robot at the origin): the gates along the line of sight
        ego = EgoMotion(turn, 0.0, origin=(0.0, 0.0)) if with_xy else EgoMotion(turn, 0.0) if (compensate and k > start) else None
        tracks = trk.update(dets, img, k / FPS, ego)
        if looks and trk.target_id is not None and trk.target() is None:
            trk.looked_around()
        ids = {}
        for tr in tracks:
            # match track to truth by IoU with the detections of this frame
            best, bi = 0.0, None
            for di, d in enumerate(dets):
                iou = _iou(tr.box, d.box)
                if iou > best:
                    best, bi = iou, di
            if bi is not None and best > 0.5:
                ids[truth[bi]] = tr.track_id
        history.append(ids)
        if on_frame:
            on_frame(k, trk, ids)
    return history, trk


def _iou(a, b):
    return float(iou_matrix(np.array([a]), np.array([b]))[0, 0])


def _odom_xy(bearing_dist, rng):
    b, d = bearing_dist
    return (d * np.cos(b) + rng.normal(0, 0.03), d * np.sin(b) + rng.normal(0, 0.03))


RED, BLUE, GREEN, YELLOW, BLACK, WHITE = (200, 30, 30), (30, 40, 190), (30, 160, 40), (220, 200, 30), (25, 25, 25), (230, 230, 230)


def linear(b0, b1, d0, d1, n):
    return [(b0 + (b1 - b0) * k / (n - 1), d0 + (d1 - d0) * k / (n - 1)) for k in range(n)]


def test_histogram_embedder_separates_clothing():
    rng = np.random.default_rng(1)
    a = Person(RED, BLUE, [(0.15, 2.5)])
    b = Person(RED, BLACK, [(-0.15, 2.5)])
    img, dets, truth = render([a, b], 0, 0.0, rng, None)
    img2, dets2, truth2 = render([a, b], 0, 0.0, np.random.default_rng(2), None)
    e = HistogramEmbedder()
    f1 = e.embed(img, [d.box for d in dets])
    f2 = e.embed(img2, [d.box for d in dets2])
    assert f1.shape == (2, e.dim) and f1.dtype == np.float32
    assert np.allclose(np.linalg.norm(f1, axis=1), 1.0, atol=1e-5)
    ia = [i for i, p in truth.items() if p == 0][0]
    ib = [i for i, p in truth.items() if p == 1][0]
    ja = [i for i, p in truth2.items() if p == 0][0]
    same = 1 - f1[ia] @ f2[ja]
    diff = 1 - f1[ia] @ f1[ib]
    assert same < 0.1 < 0.3 < diff
    # empty / out-of-image crop gives a zero row, not an error
    assert not np.any(e.embed(img, [(400, 10, 420, 50)]))


def test_onnx_embedder_missing_file_names_the_command(tmp_path):
    with pytest.raises(ModelFileError, match="follower train reid --out models/reid.onnx"):
        OnnxEmbedder(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="bad.onnx"):
        OnnxEmbedder(bad)
    with pytest.raises(ModelFileError):
        make_embedder(TrackerConfig(embedder="cnn", reid_model=str(tmp_path / "x.onnx")), lambda p: tmp_path / p)
    assert isinstance(make_embedder(TrackerConfig(embedder="histogram"), lambda p: tmp_path / p), HistogramEmbedder)


def test_cnn_plus_colour_embedder_weighs_the_part_colours():
    from follower.perception.reid import PartColourEmbedder

    model = Path(__file__).resolve().parent.parent / "models" / "reid.onnx"
    emb = make_embedder(TrackerConfig(embedder="cnn+colour", reid_model=str(model), colour_weight=0.5), lambda p: Path(p))
    assert isinstance(emb, PartColourEmbedder)
    img = np.zeros((240, 320, 3), np.uint8)
    img[40:140, 60:100] = (200, 30, 30)  # red shirt
    img[140:220, 60:100] = (30, 40, 190)  # blue trousers
    img[40:140, 200:240] = (200, 30, 30)  # red shirt
    img[140:220, 200:240] = (25, 25, 25)  # black trousers
    a, b = emb.embed(img, [(60, 40, 100, 220), (200, 40, 240, 220)])
    assert a.shape == (emb.dim,) and abs(float(np.linalg.norm(a)) - 1.0) < 1e-4
    # same shirt, other trousers: the colour half must see the difference the CNN alone may miss
    h = emb.hist.embed(img, [(60, 40, 100, 220), (200, 40, 240, 220)])
    d_colour = 1.0 - float(h[0] @ h[1])
    assert d_colour > 0.2
    assert 1.0 - float(a @ b) >= 0.5 * d_colour - 1e-6


def test_identities_survive_a_crossing():
    n = 45
    a = Person(RED, BLUE, linear(0.35, -0.35, 2.0, 2.0, n))  # near, walks left -> right in image
    b = Person(GREEN, BLACK, linear(-0.35, 0.35, 3.0, 3.0, n))  # far, the other way, hidden by a
    hist, trk = run([a, b], n)
    first = hist[5]
    assert set(first) == {0, 1}
    assert trk.target_id is not None
    target_person = [p for p, tid in first.items() if tid == trk.target_id][0]
    for k in range(5, n):
        for p, tid in hist[k].items():
            assert tid == first[p], f"frame {k}: person {p} has track {tid}, expected {first[p]}"
    assert set(hist[-1]) == {0, 1}
    assert trk.target() is not None and hist[-1][target_person] == trk.target_id


def test_target_survives_one_second_behind_a_wall():
    n = 60
    # walks right (in image) at constant speed; hidden behind the wall ~15 frames (1 s at 15 fps)
    a = Person(YELLOW, BLUE, linear(0.42, -0.42, 2.5, 2.5, n))
    b = Person(GREEN, BLACK, [(-0.3, 3.5)] * n)  # a bystander who never moves
    wall = (140, 185)
    lost = []
    hist, trk = run([a, b], n, wall=wall, on_frame=lambda k, t, ids: lost.append(0 not in ids))
    tid = hist[3].get(0)
    assert tid is not None
    trk_lock_ok = trk.target_id
    assert sum(lost[5:]) >= 10, "the scene should hide the person for about a second"
    assert hist[-1].get(0) == tid
    assert hist[-1].get(1) == hist[5].get(1)
    # the target (the yellow person was locked because it started nearest the centre? check id)
    assert trk_lock_ok in (tid, hist[5].get(1))


def _head_turn_scene():
    n = 24
    # 30 degrees in 4 frames (7.5 deg per frame = 1.96 rad/s at 15 fps, about Pepper's head speed)
    yaw = [0.0] * 8 + [np.radians(7.5) * (i + 1) for i in range(4)] + [np.radians(30.0)] * 12
    a = Person(RED, BLUE, [(0.2, 4.0)] * n)  # static, stays in view: from +11 to -19 degrees
    b = Person(WHITE, BLACK, [(0.35, 5.0)] * n)
    return [a, b], n, yaw


def test_camera_motion_compensation_keeps_static_person_through_fast_turn():
    people, n, yaw = _head_turn_scene()
    hist, trk = run(people, n, cam_yaws=yaw)
    tid = hist[4][0]
    for k in range(4, n):
        assert hist[k].get(0) == tid, f"frame {k}: static person lost or re-numbered ({hist[k]})"
        assert hist[k].get(1) == hist[4][1]


def test_without_compensation_the_turn_breaks_the_track():
    """The same scene without ego-motion: the ~40 px/frame jump leaves the gate (the test above is not vacuous)."""
    people, n, yaw = _head_turn_scene()
    hist, _ = run(people, n, cam_yaws=yaw, compensate=False)
    tid = hist[4][0]
    assert any(hist[k].get(0) != tid for k in range(8, 14))


def test_look_alike_newcomer_does_not_inherit_target_and_target_returns():
    n = 100
    # target: red shirt, blue trousers, centre; walks out to the right (frames 10-25), is away,
    # comes back at frame 70. A look-alike (same shirt, black trousers) walks in at frame 35 to the
    # spot where the target left and stays. A twin in identical clothes stands at the side
    # the whole time (it coexisted with the target, so it must never become the target either).
    tgt: list = [(0.0, 2.5)] * 10 + linear(0.0, -0.7, 2.5, 2.5, 16) + [None] * 44 + linear(-0.7, -0.1, 2.5, 2.5, 16) + [(-0.1, 2.5)] * 14
    look: list = [None] * 35 + linear(0.7, -0.25, 3.0, 3.0, 20) + [(-0.25, 3.0)] * 45
    twin: list = [(0.4, 3.2)] * n
    people = [Person(RED, BLUE, tgt), Person(RED, BLACK, look), Person(RED, BLUE, twin)]
    targets = []
    hist, trk = run(people, n, on_frame=lambda k, t, ids: targets.append(t.target_id))
    tid = hist[5][0]
    assert trk.target_id == tid, "the most central person is locked automatically"
    assert all(x == tid for x in targets[5:]), "the target id never changes"
    for k in range(n):
        assert hist[k].get(1) != tid, f"frame {k}: look-alike took the target id"
        assert hist[k].get(2) != tid, f"frame {k}: twin took the target id"
    assert hist[-1].get(0) == tid
    assert trk.target() is not None
    assert trk.target_lost_for(99 / FPS) == 0.0


def test_target_api_lost_for_last_seen_lock_release():
    n = 30
    a = Person(YELLOW, BLUE, [(0.05, 2.5)] * 12 + [None] * 18)
    b = Person(GREEN, BLACK, [(0.4, 3.0)] * n)
    hist, trk = run([a, b], n)
    tid_a, tid_b = hist[5][0], hist[5][1]
    assert trk.target_id == tid_a
    assert trk.target() is None
    last = trk.target_last_seen()
    assert last is not None and abs(last[0] - 11 / FPS) < 1e-9
    assert trk.target_lost_for(29 / FPS) == pytest.approx(18 / FPS)
    trk.release()
    assert trk.target_id is None and trk.target_lost_for(2.0) == float("inf")
    got = trk.lock_most_central()
    assert got is not None and got.track_id == tid_b and trk.target_id == tid_b
    with pytest.raises(KeyError):
        trk.lock(9999)


def test_ego_motion_sign_convention():
    """A left turn (positive d_yaw) moves a predicted box to the right by about fx * tan(d_yaw)."""
    trk = Tracker(TrackerConfig(embedder="histogram", n_init=1), HistogramEmbedder(), CAM, auto_lock=False)
    img = np.full((H, W, 3), 100, np.uint8)
    box = (150.0, 80.0, 170.0, 140.0)
    trk.update([Detection(box, 0.9)], img, 0.0)
    trk.update([Detection(box, 0.9)], img, 1 / FPS)
    d = 0.1
    shifted = (box[0] + CAM.fx * np.tan(d), box[1], box[2] + CAM.fx * np.tan(d), box[3])
    out = trk.update([Detection(shifted, 0.9)], img, 2 / FPS, EgoMotion(d_yaw=d))
    assert len(out) == 1 and out[0].track_id == 1
    assert abs(out[0].center[0] - (shifted[0] + shifted[2]) / 2) < 3.0


REID_MODEL = Path(__file__).resolve().parent.parent / "models" / "reid.onnx"


@pytest.mark.skipif(not REID_MODEL.exists(), reason="models/reid.onnx not built (follower train reid)")
def test_onnx_reid_model_embeds_and_tracks_the_scripted_scenes():
    emb = OnnxEmbedder(REID_MODEL)
    rng = np.random.default_rng(3)
    a = Person(RED, BLUE, [(0.15, 2.5)])
    b = Person(GREEN, BLACK, [(-0.15, 2.5)])
    img, dets, truth = render([a, b], 0, 0.0, rng, None)
    f = emb.embed(img, [d.box for d in dets] + [(400.0, 0.0, 420.0, 40.0)])
    assert f.shape == (3, emb.dim) and f.dtype == np.float32
    assert np.allclose(np.linalg.norm(f[:2], axis=1), 1.0, atol=1e-4) and not np.any(f[2])
    assert emb.embed(img, []).shape == (0, emb.dim)
    # the look-alike scene with the trained model instead of the histogram
    n = 100
    tgt: list = [(0.0, 2.5)] * 10 + linear(0.0, -0.7, 2.5, 2.5, 16) + [None] * 44 + linear(-0.7, -0.1, 2.5, 2.5, 16) + [(-0.1, 2.5)] * 14
    look: list = [None] * 35 + linear(0.7, -0.25, 3.0, 3.0, 20) + [(-0.25, 3.0)] * 45
    people = [Person(RED, BLUE, tgt), Person(RED, BLACK, look)]
    trk = Tracker(TrackerConfig(embedder="cnn"), emb, CAM)
    hist, trk = run(people, n, tracker=trk)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist)
    assert trk.target_id == tid


@pytest.mark.slow
def test_train_reid_smoke(tmp_path):
    pytest.importorskip("pybullet")
    from follower.training.reid import train_reid

    m = train_reid(tmp_path / "reid.onnx", seed=0, n_ids=16, views=3, iterations=3, log=lambda s: None)
    emb = OnnxEmbedder(tmp_path / "reid.onnx")
    assert emb.dim == 64 and (tmp_path / "reid.json").exists()
    assert set(m["cnn"]) >= {"rank1", "same_distance", "different_distance"}


# ---------------------------------------------------------------- identity (issue 14), real embedder


def _cnn_tracker(**cfg):
    return Tracker(TrackerConfig(embedder="cnn", **cfg), OnnxEmbedder(REID_MODEL), CAM)


needs_reid = pytest.mark.skipif(not REID_MODEL.exists(), reason="models/reid.onnx not built (follower train reid)")


def _crossing_scene(n=60):
    # the target stands at 3.2 m, slightly right; a look-alike in the same clothes walks across
    # between the robot and the target (2.4 m, 0.8 m nearer), hiding the target for a while
    tgt = [(-0.05, 3.2)] * n
    look: list = [None] * 10 + linear(0.45, -0.45, 2.4, 2.4, 40) + [None] * (n - 50)
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, look)], n


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_look_alike_crossing_in_front_does_not_take_the_target_box(seed):
    people, n = _crossing_scene()
    targets = []
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True, on_frame=lambda k, t, ids: targets.append(t.target()))
    tid = hist[5][0]
    assert trk.target_id == tid
    for k in range(n):
        assert hist[k].get(1) != tid, f"frame {k}: the look-alike in front carries the target id"
        tg = targets[k]
        if tg is not None and tg.xy is not None:
            assert abs(np.hypot(*tg.xy) - 3.2) < 0.3, f"frame {k}: the target's box is someone at {np.hypot(*tg.xy):.2f} m"
    assert hist[-1].get(0) == tid and trk.target() is not None


def _out_of_reach_scene():
    # target seen for 1 s at 2.5 m straight ahead, then gone; 0.3 s later a person in the same
    # clothes appears 2.5 m from where the target was (4.5 m away, to the left) and stays 0.8 s:
    # no one walks 2.5 m in 1.1 s at the bound of 1.5 m/s (reach 0.4 + 1.5 * 1.1 = 2.05 m)
    n = 15 + 4 + 12
    tgt: list = [(0.0, 2.5)] * 15 + [None] * 16
    look: list = [None] * 19 + [(0.42, 4.5)] * 12
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, look)], n


@needs_reid
def test_candidate_outside_the_reachable_region_is_refused():
    people, n = _out_of_reach_scene()
    hist, trk = run(people, n, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist), "a person the target cannot have reached took the target id"
    assert trk.target() is None and trk.target_id == tid
    centre, radius = trk.target_region((n - 1) / FPS)
    assert np.hypot(centre[0] - 2.5, centre[1]) < 0.2 and radius < 2.5


@needs_reid
def test_without_depth_the_same_look_alike_is_taken():
    """Control for the test above: with image evidence alone the look-alike is re-acquired (so
    the refusal there is the reachable region's doing, not a weak embedder's)."""
    people, n = _out_of_reach_scene()
    hist, trk = run(people, n, tracker=_cnn_tracker(), with_xy=False)
    assert hist[-1].get(1) == hist[5][0]


def _twins_scene():
    # the target stands in front and disappears (behind something); 0.8 s later two people dressed
    # exactly like it appear on either side of where it was, both within reach
    tgt: list = [(0.0, 2.5)] * 14 + [None] * 36
    a: list = [None] * 26 + [(0.16, 2.6)] * 24
    b: list = [None] * 26 + [(-0.16, 2.6)] * 24
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, a), Person(RED, BLUE, b)], 50


@needs_reid
@pytest.mark.parametrize("seed", [0, 1])
def test_two_indistinguishable_candidates_abstain_and_report(seed):
    people, n = _twins_scene()
    amb = []
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True, on_frame=lambda k, t, ids: amb.append(t.ambiguity()))
    tid = hist[5][0]
    assert all(h.get(1) != tid and h.get(2) != tid for h in hist), "the tracker picked one of two twins"
    assert trk.target() is None
    assert all(a is None for a in amb[:26]), "no ambiguity before the twins appear"
    a = amb[-1]
    assert a is not None and a.candidates == 2 and "cannot tell" in a.reason
    assert 26 / FPS <= a.since_t <= 36 / FPS
    trk.release()
    assert trk.ambiguity() is None


@needs_reid
@pytest.mark.parametrize("seed", [0, 1])
def test_true_target_is_reacquired_after_a_loss_with_depth(seed):
    # the target walks out to the right and comes back 1.5 s later; a bystander in other clothes
    # stands beside it the whole time, and one in the target's shirt (other trousers) too
    tgt: list = [(0.0, 2.5)] * 12 + linear(0.0, -0.6, 2.5, 2.5, 8) + [None] * 22 + linear(-0.6, -0.05, 2.5, 2.5, 8) + [(-0.05, 2.5)] * 20
    by: list = [(0.35, 3.4)] * 70
    sim: list = [(0.25, 2.2)] * 70
    people = [Person(RED, BLUE, tgt), Person(GREEN, BLACK, by), Person(RED, BLACK, sim)]
    hist, trk = run(people, 70, seed=seed, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert trk.target_id == tid
    assert all(h.get(1) != tid and h.get(2) != tid for h in hist)
    assert any(0 not in h for h in hist[20:42]), "the scene should lose the target"
    assert hist[-1].get(0) == tid and trk.target() is not None
    assert trk.ambiguity() is None


def _late_twin_scene(second_twin: bool):
    # the target stands in front and vanishes at frame 14 (it "moved rapidly" out of view); 2 s
    # later (past reacquire_continuity_s) a person in exactly its clothes walks into view beside
    # where it stood; optionally a second such person appears at the other side 1 s after that
    tgt: list = [(0.0, 2.5)] * 14 + [None] * 66
    a: list = [None] * 44 + linear(0.45, 0.2, 2.6, 2.6, 8) + [(0.2, 2.6)] * 28
    b: list = ([None] * 60 + [(-0.2, 2.4)] * 20) if second_twin else [None] * 80
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, a), Person(RED, BLUE, b)], 80


@needs_reid
def test_a_late_newcomer_is_only_noted_until_the_robot_has_looked_around():
    people, n = _late_twin_scene(second_twin=False)
    hist, trk = run(people, n, tracker=_cnn_tracker(), with_xy=True, looks=False)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist), "taken on sight, without looking around first"
    assert trk.chosen_candidate() is None
    # the search reports a full sweep: the one person seen is chosen, and locked when seen again
    trk.looked_around()
    chosen = trk.chosen_candidate()
    assert chosen is not None and abs(chosen[0] - 2.6 * np.cos(0.2)) < 0.2 and abs(chosen[1] - 2.6 * np.sin(0.2)) < 0.2
    people[1].path += [(0.2, 2.6)] * 10
    people[0].path += [None] * 10
    hist2, _ = run(people[:2], 10, tracker=trk, with_xy=True, looks=False, start=n)
    assert hist2[-1].get(1) == tid


@needs_reid
@pytest.mark.parametrize("seed", [0, 1])
def test_two_late_look_alikes_after_a_look_around_are_an_ambiguity_not_a_choice(seed):
    people, n = _late_twin_scene(second_twin=True)
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True, looks=False)
    trk.looked_around()  # the search's sweep saw both
    for p in people:
        p.path += [p.path[-1]] * 15
    hist += run(people, 15, seed=seed, tracker=trk, with_xy=True, start=n)[0]
    tid = hist[5][0]
    assert all(h.get(1) != tid and h.get(2) != tid for h in hist), "picked one of two late look-alikes"
    a = trk.ambiguity()
    assert a is not None and a.candidates == 2 and "cannot tell" in a.reason
    assert trk.chosen_candidate() is None


@needs_reid
@pytest.mark.parametrize("ask", [True, False])
def test_after_a_twin_was_seen_beside_the_target_the_look_around_asks_instead_of_choosing(ask, monkeypatch):
    """1005, 1010, 1014: a twin in the target's clothes was seen beside it, then both left the
    view; after the loss one person in those clothes is found, alone, late, and (seen nearer than
    the twin was) nearer the target's gallery than the negatives (forced here). They may be the
    twin: the look around chooses nobody, and the robot asks (``tracker.ask_when_twin_seen``).
    ``ask=False``: the same scene hands the one found the target's id."""
    n = 120  # the target stands 2 s with its twin 2 m behind it; both go; 3.3 s later someone in those clothes comes
    tgt: list = [(0.0, 2.5)] * 30 + [None] * 90
    twin: list = [(-0.3, 4.5)] * 30 + [None] * 90
    a: list = [None] * 80 + linear(0.45, 0.2, 2.6, 2.6, 8) + [(0.2, 2.6)] * 32
    people = [Person(RED, BLUE, tgt), Person(RED, BLUE, a), Person(RED, BLUE, twin)]
    forced = _forced_negative_test(monkeypatch, set(range(75, n + 1)), "pass")

    def on_frame(k, trk, ids):
        forced.frame = k + 1
        if k == 78:
            trk.looked_around()  # the search's sweep, before the newcomer

    hist, trk = run(people, n, tracker=_cnn_tracker(ask_when_twin_seen=ask), with_xy=True, looks=False, on_frame=on_frame)
    tid = hist[5][0]
    assert hist[12].get(2) not in (None, tid), "the twin is seen beside the target (the scene tests it)"
    taken = [k for k in range(n) if hist[k].get(1) == tid]
    if not ask:
        assert taken, "the scene does not test the rule"
        return
    assert not taken, f"frames {taken[:3]}: the one found, maybe the twin, took the target's id"
    assert trk.chosen_candidate() is None
    a = trk.ambiguity()
    assert a is not None and a.candidates == 1 and "twin" in a.reason


def _twins_then_one_walks_over(asked: bool, seed: int):
    """Two late look-alikes after the look around (an ambiguity); then one leaves the view and the
    other walks to where it stood: their notes merge by position into one person."""
    people, n = _late_twin_scene(second_twin=True)
    _, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True, looks=False)
    trk.looked_around()
    assert trk.ambiguity() is not None and trk.chosen_candidate() is None
    if asked:
        trk.asked_for_help()  # the tree's Speak leaf: "I lost you", waiting for the head touch
    people[1].path += [None] * 40  # a walks out of view
    people[2].path += linear(-0.2, 0.2, 2.4, 2.6, 20) + [(0.2, 2.6)] * 20  # b takes a's place
    people[0].path += [None] * 40
    hist, trk = run(people, 40, seed=seed, tracker=trk, with_xy=True, looks=False, start=n)
    return hist, trk


@needs_reid
@pytest.mark.parametrize("seed", [0, 1])
def test_after_asking_for_help_the_tracker_never_picks_between_the_same_people(seed):
    # without the ask, the merged notes make one person, who is chosen and followed: the failure
    # this guards against (generated layouts 1001, 1025: a twin taken while waiting for the touch)
    hist, trk = _twins_then_one_walks_over(asked=False, seed=seed)
    assert trk.target() is not None and any(h.get(2) == trk.target_id for h in hist)
    # asked: nobody is taken on its own; the ambiguity is still said; the head touch decides
    hist, trk = _twins_then_one_walks_over(asked=True, seed=seed)
    tid = trk.target_id
    assert all(h.get(1) != tid and h.get(2) != tid for h in hist), "picked a look-alike while waiting for the touch"
    a = trk.ambiguity()
    assert trk.target() is None and a is not None and "cannot tell" in a.reason
    new = trk.lock_most_central()  # the head touch: whoever stands in front is the target now
    assert new is not None and trk.target_id == new.track_id and trk.ambiguity() is None


@needs_reid
def test_after_asking_because_nobody_was_found_a_newcomer_waits_for_the_touch():
    # the robot looked around, found nobody and asked; then one person in the target's clothes
    # walks into view: judged alone, as weakly as in the look around, so left to the head touch
    people, n = _late_twin_scene(second_twin=False)
    people[1].path = [None] * n
    _, trk = run(people, n, tracker=_cnn_tracker(), with_xy=True, looks=False)
    trk.looked_around()
    assert trk.ambiguity() is None and trk.chosen_candidate() is None
    trk.asked_for_help()
    people[1].path += linear(0.45, 0.2, 2.6, 2.6, 8) + [(0.2, 2.6)] * 22
    people[0].path += [None] * 30
    hist, trk = run(people[:2], 30, tracker=trk, with_xy=True, looks=False, start=n)
    tid = trk.target_id
    assert all(h.get(1) != tid for h in hist) and trk.target() is None
    new = trk.lock_most_central()  # the head touch
    assert new is not None and trk.target() is not None


def test_a_frozen_loss_episode_chooses_nobody_even_after_a_better_look():
    from follower.perception.target_identity import LossEpisode

    def two_alike() -> LossEpisode:
        ep = LossEpisode(0.0, same_m=0.4, ratio=0.8, clothes_spread=1.0, clothes_margin=1.5)
        ep.note(1, 0.05, (0.0, 2.0), 1.0, clothes=0.2)
        ep.note(2, 0.05, (2.0, 0.0), 1.0, clothes=0.3)
        ep.looked_around()
        assert ep.alike == 2 and ep.chosen is None
        return ep

    ep = two_alike()  # not frozen: a much better look at 1 decides for 1
    ep.note(1, 0.001, (0.0, 2.0), 3.0, clothes=0.2)
    assert ep.chosen is not None and ep.chosen.uid == 1 and ep.alike == 0
    ep = two_alike()
    ep.freeze()  # asked for help: the same look decides nothing, the ambiguity stands
    ep.note(1, 0.001, (0.0, 2.0), 3.0, clothes=0.2)
    ep.looked_around()
    assert ep.chosen is None and ep.alike == 2


@needs_reid
def test_someone_appearing_where_the_target_could_not_have_been_is_never_taken():
    # the target vanishes at frame 14; one frame later a person in its clothes is seen 1.3 m from
    # where it stood: a walker cannot cover that in 1/15 s, so it is someone else, even after the
    # robot has looked around and nobody else is there
    tgt: list = [(0.0, 2.5)] * 14 + [None] * 46
    far: list = [None] * 15 + [(0.42, 2.9)] * 45
    hist, trk = run([Person(RED, BLUE, tgt), Person(RED, BLUE, far)], 60, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist)
    assert trk.chosen_candidate() is None and trk.target() is None


def test_a_track_that_jumps_to_someone_else_leaves_its_sightings_behind():
    # a track noted the target (g 0.02) at A, then, during a head sweep, took a look-alike 2.7 m
    # away (g 0.11): the look around must choose A, not wherever the track ended up
    from follower.perception.target_identity import LossEpisode

    ep = LossEpisode(t_lost=0.0, same_m=0.4, ratio=0.8)
    ep.note(2, 0.02, (0.4, -1.2), 6.0)
    ep.note(2, 0.11, (-2.3, -0.6), 11.0, full_view=True)
    ep.looked_around()
    assert ep.chosen is not None and ep.chosen.xy == (0.4, -1.2)
    assert not ep.is_chosen(2, (-2.3, -0.6), 11.1)  # the track itself, now elsewhere, is not the chosen one
    assert ep.is_chosen(7, (0.45, -1.15), 12.0)  # whoever is seen at A is
    # a track that stays put is one person: its best look counts, nothing is split
    ep2 = LossEpisode(t_lost=0.0, same_m=0.4, ratio=0.8)
    for k, g in enumerate((0.05, 0.03, 0.04)):
        ep2.note(3, g, (1.0 + 0.05 * k, 1.0), 5.0 + k / 15)
    assert len(ep2.notes) == 1 and ep2.notes[3].g == 0.03



def test_with_two_cues_the_choice_needs_both_to_agree():
    # cnn+colour: person 1 is best by the combined distance, but the part colours put person 2
    # nearer the target: the two witnesses disagree, so the robot asks instead of choosing
    from follower.perception.target_identity import LossEpisode

    ep = LossEpisode(t_lost=0.0, same_m=0.4, ratio=0.8)
    ep.note(1, 0.02, (1.0, 0.5), 4.0, cues=(0.01, 0.12))
    ep.note(2, 0.12, (-1.0, 1.5), 6.0, cues=(0.20, 0.05))
    ep.looked_around()
    assert ep.chosen is None and ep.alike == 2
    # when both cues agree, the clearly best is chosen
    ep2 = LossEpisode(t_lost=0.0, same_m=0.4, ratio=0.8)
    ep2.note(1, 0.02, (1.0, 0.5), 4.0, cues=(0.01, 0.04))
    ep2.note(2, 0.12, (-1.0, 1.5), 6.0, cues=(0.20, 0.05))
    ep2.looked_around()
    assert ep2.chosen is not None and ep2.chosen.uid == 1


def test_cue_distances_are_each_cues_own_cosine_distance():
    from follower.perception.target_identity import Galleries

    w = 0.5
    a = np.array([1.0, 0.0]), np.array([0.0, 1.0])  # cnn part, colour part of the gallery entry
    g = Galleries(10, 10, parts=((0, 2, 1 - w), (2, 4, w)))
    g.add_target(np.r_[a[0] * np.sqrt(1 - w), a[1] * np.sqrt(w)])
    f = np.r_[np.array([1.0, 0.0]) * np.sqrt(1 - w), np.array([1.0, 0.0]) * np.sqrt(w)]  # same cnn, other colour
    d_cnn, d_col = g.cue_distances(f)
    assert abs(d_cnn) < 1e-6 and abs(d_col - 1.0) < 1e-6
    assert Galleries(10, 10).cue_distances(f) is None


# a shirt 10-12 CIE dE from RED: the same to the re-id CNN and to a coarse histogram
RED_ALIKE = (185, 48, 42)


def _late_lookalike_scene():
    # the target vanishes at frame 14; 2 s later it is back at 0.2 rad and a look-alike (its
    # trousers, a shirt ~10 dE off) stands at -0.2 rad: both noted, then the look around decides
    tgt: list = [(0.0, 2.5)] * 14 + [None] * 30 + linear(0.45, 0.2, 2.6, 2.6, 8) + [(0.2, 2.6)] * 38
    alike: list = [None] * 44 + linear(-0.45, -0.2, 2.4, 2.4, 8) + [(-0.2, 2.4)] * 38
    return [Person(RED, BLUE, tgt), Person(RED_ALIKE, BLUE, alike)], 90


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_clothes_colours_tell_a_lookalike_from_the_returning_target(seed, monkeypatch):
    from follower.sim.people import delta_e76

    monkeypatch.setattr(sys.modules[__name__], "GAIN", (0.97, 1.03))  # a steadier exposure than the default scenes'
    assert 9.0 < delta_e76(np.array(RED) / 255, np.array(RED_ALIKE) / 255) < 13.0
    people, n = _late_lookalike_scene()
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist), "the look-alike took the target's id"
    assert hist[-1].get(0) == tid and trk.ambiguity() is None
    # without the clothes' colours the same scene cannot be decided: the robot would ask
    people, n = _late_lookalike_scene()
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(clothes_colour=False), with_xy=True)
    assert hist[-1].get(0) != tid and trk.ambiguity() is not None


@needs_reid
def test_someone_dressed_clearly_otherwise_is_refused_even_where_the_target_should_reappear(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "GAIN", (0.97, 1.03))
    # the target steps behind a wall (frames 10-17) and someone in a shirt of another shade of
    # red steps out where the target should reappear, within the continuity window: refused
    tgt: list = linear(0.1, -0.05, 2.5, 2.5, 10) + [None] * 50
    other: list = [None] * 18 + linear(-0.07, -0.2, 2.5, 2.5, 12) + [(-0.2, 2.5)] * 30
    orange = (215, 95, 40)  # about 25 dE from RED
    people = [Person(RED, BLUE, tgt), Person(orange, BLUE, other)]
    hist, trk = run(people, 60, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist)
    assert trk.target() is None


@needs_reid
@pytest.mark.parametrize("seed", [0, 1])
def test_a_lookalike_stepping_out_soon_after_the_loss_is_left_to_the_look_around(seed, monkeypatch):
    """Within the continuity window a lost target is taken back at once, but only in its own
    colours: a look-alike (shirt ~8 dE off, under the veto) stepping out where the target went
    is not taken unasked, and the look around, finding no one else in the target's colours,
    does not choose them either. The same scene without that test: the look-alike takes the id."""
    from follower.sim.people import delta_e76

    monkeypatch.setattr(sys.modules[__name__], "GAIN", (0.97, 1.03))
    alike = (190, 42, 38)  # its clothes measure ~3 times the target's own variation: under the veto (4)
    assert 7.0 < delta_e76(np.array(RED) / 255, np.array(alike) / 255) < 9.0
    tgt: list = linear(0.1, -0.05, 2.5, 2.5, 24) + [None] * 46
    other: list = [None] * 27 + linear(-0.07, -0.2, 2.5, 2.5, 12) + [(-0.2, 2.5)] * 31
    people = [Person(RED, BLUE, tgt), Person(alike, BLUE, other)]
    hist, trk = run(people, 70, seed=seed, tracker=_cnn_tracker(), with_xy=True)
    tid = hist[5][0]
    assert all(h.get(1) != tid for h in hist), "the look-alike took the target's id"
    assert trk.target() is None
    control = _cnn_tracker()
    monkeypatch.setattr(control, "_clothes_unlike", lambda d: False)
    hist, _ = run(people, 70, seed=seed, tracker=control, with_xy=True)
    assert any(h.get(1) == hist[5][0] for h in hist), "the scene does not test the rule"


def _coincident_twins_scene(n=75):
    # two people in the same clothes walk across each other's path at the same distance: for a
    # few frames one box covers both, the depth is the same; only their motion tells them apart
    tgt = [(0.3, 3.0)] * 10 + linear(0.3, -0.3, 3.0, 3.0, 50) + [(-0.3, 3.0)] * (n - 60)
    twin = [None] * 8 + [(-0.3, 3.05)] * 2 + linear(-0.3, 0.3, 3.05, 3.05, 50) + [(0.3, 3.05)] * (n - 60)  # comes in once the target is locked
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, twin)], n


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_twin_crossing_at_the_targets_depth_is_never_followed(seed):
    """While one box covers both the target is withheld (an ambiguity: the robot holds); once they
    part, whoever is where the target's own motion carried it is the target again."""
    people, n = _coincident_twins_scene()
    targets, ambiguous = [], []
    hist, trk = run(people, n, seed=seed, tracker=_cnn_tracker(), with_xy=True, looks=False,
                    on_frame=lambda k, t, ids: (targets.append(t.target()), ambiguous.append(t.ambiguity() is not None)))
    tid = hist[5][0]
    for k in range(n):
        tg = targets[k]
        if tg is None or tg.xy is None:
            continue
        truth = people[0].path[k]
        twin = people[1].path[k]
        if twin is None:
            continue
        where = np.array([truth[1] * np.cos(truth[0]), truth[1] * np.sin(truth[0])])
        other = np.array([twin[1] * np.cos(twin[0]), twin[1] * np.sin(twin[0])])
        assert np.hypot(*(np.asarray(tg.xy) - where)) <= np.hypot(*(np.asarray(tg.xy) - other)) + 0.05, f"frame {k}: the twin's box is followed"
    assert any(ambiguous[25:45]), "the crossing was not noticed"
    assert trk.target() is not None and trk.target().track_id == tid and hist[-1].get(0) == tid


def test_contest_gives_the_target_to_whoever_its_motion_carried_there():
    """Contest.decide alone: the target walked +x at 0.5 m/s, the look-alike -x; 1 s after they met
    whoever stands where the target's motion leads is the target, someone only where the
    look-alike's leads means the target is elsewhere, and past CONTEST_DECIDE_S motion says nothing."""
    from follower.perception.target_identity import CONTEST_DECIDE_S, Contest, PlanarMotion

    def walker(vx):
        m = PlanarMotion()
        for k in range(10):
            m.add(0.1 * k, (vx * 0.1 * k, 0.0))
        return m

    tgt, twin = walker(0.5), walker(-0.5)  # both at the origin-ish at t = 0.9
    c = Contest.start(0.9, tgt, 1, {2: twin})
    t = 1.9
    assert c.decide(t, {7: (0.95, 0.02), 8: (-0.95, 0.0)}) == ("target", 7)
    assert c.decide(t, {8: (-0.95, 0.0)}) == ("gone", None)
    assert c.decide(t, {7: (0.05, 0.0), 8: (-0.1, 0.0)})[0] == "unsure"  # both near where they met
    # the target stood when they met; 3 s on, one stands 0.8 m from that spot, the other 2 m: the
    # prediction "still there" is 3 s old (either may have started or stopped): unsure. 1 s after
    # the meeting the same picture decides.
    still = PlanarMotion()
    for k in range(10):
        still.add(0.1 * k, (0.0, 0.0))
    c = Contest.start(0.9, still, 1, {2: walker(-0.5)})
    seen = {7: (0.0, -2.0), 8: (0.8, 0.0)}
    assert c.decide(3.9, seen)[0] == "unsure"
    assert Contest.start(0.9, still, 1, {2: walker(-0.5)}).decide(1.9, {7: (0.0, -1.2), 8: (0.3, 0.0)}) == ("target", 8)
    assert c.decide(0.9 + CONTEST_DECIDE_S + 0.1, {7: (2.5, 0.0)})[0] == "unsure"
    # 1042: the two parted, then one walked out of view where the target's motion led as well; the
    # one left in view is not the target for being alone now (someone last seen before they
    # parted, a fragment of a track while they overlapped, does not count)
    c = Contest.start(0.9, tgt, 1, {2: twin})
    c.parted_t = 1.2
    gone_by = PlanarMotion()
    for k in range(4):
        gone_by.add(1.2 + 0.1 * k, (0.15 + 0.5 * 0.1 * k, 0.0))  # last seen at t = 1.5, walking +x
    c.saw(9, gone_by)
    assert c.decide(t, {7: (0.95, 0.02)})[0] == "unsure"
    c.parted_t = 1.6
    assert c.decide(t, {7: (0.95, 0.02)}) == ("target", 7)
    assert Contest.start(0.9, tgt, 1, {2: twin}).decide(t, {7: (0.95, 0.02)}) == ("target", 7)  # nobody else about


def _relock_twin_scene(n=110):
    # a twin in identical clothes stands beside the target (frames 0-19) and walks off; the
    # target is locked again at frame 30 (a head touch: nobody else in view), walks out at 35-50;
    # at 65 the twin walks in from where the target left, alone in the image
    tgt: list = [(0.0, 2.5)] * 35 + linear(0.0, -0.7, 2.5, 2.5, 16) + [None] * (n - 51)
    twin: list = [(0.45, 2.8)] * 20 + [None] * 45 + linear(-0.75, -0.2, 2.6, 2.6, 20) + [(-0.2, 2.6)] * (n - 85)
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, twin)], n


@pytest.mark.parametrize("keep", [True, False])
def test_a_relock_keeps_the_twin_seen_beside_the_target(keep, monkeypatch):
    """A head-touch re-lock starts the target's gallery afresh but keeps the negatives: the twin
    seen beside the target before it is still someone else, so when it later comes back alone the
    tracker asks (an ambiguity) instead of taking it. ``keep=False``: negatives cleared on the
    re-lock (the old rule), and the same scene hands the twin the target's id."""
    from follower.perception.target_identity import Galleries

    if not keep:
        monkeypatch.setattr(Galleries, "relock", lambda self, owner: self.clear())
    people, n = _relock_twin_scene()
    ambiguous = []

    def relock(k, trk, ids):
        if k == 30:
            trk.lock(trk.target_id)
        ambiguous.append(trk.ambiguity() is not None)

    alone = Tracker(TrackerConfig(embedder="histogram", ask_when_twin_seen=False), HistogramEmbedder(), CAM)  # this rule alone
    hist, trk = run(people, n, with_xy=True, on_frame=relock, tracker=alone)
    tid = hist[5][0]
    assert hist[5].get(1) not in (None, tid), "the twin is seen beside the target"
    taken = [k for k in range(n) if hist[k].get(1) == tid]
    if keep:
        assert not taken, f"frames {taken[:3]}...: the twin took the target's id"
        assert any(ambiguous[70:]), "the lone twin is not reported"
    else:
        assert taken, "the scene does not test the rule"


def _twin_behind_scene(side, hide, n=80):
    # the target stands; a twin in identical clothes walks in behind it from one side, stays
    # hidden behind it for ``hide`` frames and walks out to the other side
    tgt = [(0.0, 2.5)] * n
    twin = [None] * 10 + linear(0.45 * side, 0.0, 3.1, 3.1, 10) + [(0.0, 3.1)] * hide + linear(0.0, -0.6 * side, 3.1, 3.0, 20)
    twin += [(-0.6 * side, 3.0)] * (n - len(twin))
    return [Person(RED, BLUE, tgt), Person(RED, BLUE, twin)], n


@pytest.mark.parametrize("hide", [4, 8, 12])
@pytest.mark.parametrize("side,seed", [(1, 0), (-1, 1)])
def test_a_twin_hidden_behind_the_target_is_never_followed(side, seed, hide):
    """A look-alike that vanishes behind the target before it comes near still makes a contest:
    while it is hidden the target's box is contested and the tracks may swap people; the target
    is withheld until they part and then goes to whoever stands where the target's motion says.
    (The old rule made contests only with people seen a frame ago: in (1, 0) the twin walked out
    with the target's id and was followed.)"""
    people, n = _twin_behind_scene(side, hide)
    followed = []
    hist, trk = run(people, n, seed=seed, with_xy=True, on_frame=lambda k, t, ids: followed.append(t.target()))
    tid = hist[5][0]
    for k, tg in enumerate(followed):
        if tg is None or tg.xy is None or people[1].path[k] is None:
            continue
        b, d = people[1].path[k]
        twin_xy = np.array([d * np.cos(b), d * np.sin(b)])
        assert np.hypot(*(np.asarray(tg.xy) - twin_xy)) > 0.3, f"frame {k}: the twin is followed"
    assert all(h.get(0) == tid for h in hist[60:]), "the target did not get its id back once they parted"
    assert trk.target() is not None and trk.target().track_id == tid


def test_a_contest_past_its_decision_window_ages_the_ambiguity_while_the_twin_loops_on():
    """A twin loops round the standing target, never far enough to part: motion decides nothing
    once ``CONTEST_DECIDE_S`` has passed since the contest began, so the ambiguity is dated from
    then and ages (the tree asks for the head touch ``recovery.ambiguity_timeout_s`` later)
    instead of being renewed on every frame they overlap. 1037: held 8-10 s a time, 11 times."""
    from follower.perception.target_identity import CONTEST_DECIDE_S

    n = 150  # 10 s; the twin walks to and fro behind the target, 0.5 m behind it, 0.4 m either side
    sweep = linear(0.16, -0.16, 3.0, 3.0, 20) + linear(-0.16, 0.16, 3.0, 3.0, 20)
    twin: list = [None] * 10 + linear(0.45, 0.16, 3.0, 3.0, 10) + sweep * 4
    twin += [twin[-1]] * (n - len(twin))
    people = [Person(RED, BLUE, [(0.0, 2.5)] * n), Person(RED, BLUE, twin)]
    ages = []
    hist, trk = run(people, n, with_xy=True, on_frame=lambda k, t, ids: ages.append(
        (k / FPS, t.ambiguity().since_t if t.ambiguity() is not None else None)))
    tid = hist[5][0]
    starts = [e.t for e in trk.events if e.kind == "contest"]
    assert starts, "the scene makes a contest"
    t0 = starts[-1]  # (an earlier one may have been decided while the two were still apart enough)
    assert all(h.get(1) != tid for h in hist), "the twin never gets the target's id"
    late = [(t, since) for t, since in ages if t > t0 + CONTEST_DECIDE_S + 1.0 and since is not None]
    assert late, "the target is withheld past the decision window"
    assert all(since <= t0 + CONTEST_DECIDE_S + 1e-6 for _t, since in late), late[:3]
    assert late[-1][0] - late[-1][1] > 2.0  # old enough for recovery.ambiguity_timeout_s (2 s) to ask


def _forced_negative_test(monkeypatch, frames, result, after=None, first=0):
    """``Galleries.negative_margin`` with its verdict forced on ``frames`` and on its ``first``
    calls from frame ``after`` on (``result`` "pass": no negative near; "fail": a negative as near
    as the target's gallery). Returns the function; the scene's ``on_frame`` sets its ``frame``."""
    import follower.perception.tracker as tracker_mod

    real = tracker_mod.Galleries.negative_margin

    def forced(self, f, exclude=frozenset()):
        g, neg = real(self, f, exclude)
        early = after is not None and forced.frame >= after and forced.calls < first
        forced.calls += after is not None and forced.frame >= after
        if forced.frame not in frames and not early:
            return g, neg
        return (g, float("inf")) if result == "pass" else (g, g)

    forced.frame = forced.calls = 0
    monkeypatch.setattr(tracker_mod.Galleries, "negative_margin", forced)
    return forced


def _judge_by(monkeypatch, rule):
    """The tracker's rule for a candidate's negative test over a loss: "majority" (the shipped
    one), "per_frame" (each frame alone) or "sticky" (failed once, failed for the loss)."""
    import follower.perception.tracker as tracker_mod

    if rule == "majority":
        return
    real = tracker_mod.Tracker._vote_unlike_negatives

    def judge(self, tr, passed):
        real(self, tr, passed)
        return passed if rule == "per_frame" else tr.negative_votes[2] == 0

    monkeypatch.setattr(tracker_mod.Tracker, "_vote_unlike_negatives", judge)


@pytest.mark.parametrize("rule", ["majority", "per_frame"])
def test_a_twin_mostly_as_like_a_negative_is_never_taken(rule, monkeypatch):
    """A twin seen beside the target comes back alone after the target left. Its views fail the
    test against the negatives, except on a few frames (noise: here forced on frame 75 and 85-90).
    Judged over the loss's frames it stays failed: never noted, never chosen, never taken, and
    reported as an ambiguity. ``per_frame`` (each frame judged alone): the one passing frame notes
    it, the look around chooses it and the run of passes hands it the id."""
    _judge_by(monkeypatch, rule)
    people, n = _relock_twin_scene()
    forced = _forced_negative_test(monkeypatch, {75, *range(85, 91)}, "pass")
    ambiguous = []

    def on_frame(k, trk, ids):
        forced.frame = k + 1  # the next update's frame
        ambiguous.append(trk.ambiguity() is not None)

    alone = Tracker(TrackerConfig(embedder="histogram", ask_when_twin_seen=False), HistogramEmbedder(), CAM)  # this rule alone
    hist, trk = run(people, n, with_xy=True, on_frame=on_frame, tracker=alone)
    tid = hist[5][0]
    taken = [k for k in range(n) if hist[k].get(1) == tid]
    if rule == "majority":
        assert not taken, f"frames {taken[:3]}...: the twin took the target's id"
        assert any(ambiguous[70:]), "the lone twin is not reported"
    else:
        assert taken, f"the scene does not test the rule: {hist[5]} {hist[88]}"


@pytest.mark.parametrize("rule", ["majority", "sticky"])
def test_the_target_failing_the_negative_test_on_a_few_frames_is_given_back(rule, monkeypatch):
    """Someone in other clothes stands beside the target (a negative); the target walks out of
    view and back in alone. Its first two judged frames back fail the test against the negatives (noise,
    forced), the rest pass: most of the loss's frames say it is the target, and it gets its id
    back. ``sticky`` (failed once, failed for the loss: the rule before): it is never given back
    and the robot would have to ask."""
    _judge_by(monkeypatch, rule)
    n = 110
    tgt: list = [(0.0, 2.5)] * 25 + linear(0.0, -0.7, 2.5, 2.5, 16) + [None] * 24 + linear(-0.75, 0.0, 2.5, 2.5, 16)
    tgt += [(0.0, 2.5)] * (n - len(tgt))
    other: list = [(0.5, 2.8)] * 20 + [None] * (n - 20)
    people = [Person(RED, BLUE, tgt), Person(GREEN, BLACK, other)]
    forced = _forced_negative_test(monkeypatch, set(), "fail", after=45, first=2)

    def on_frame(k, trk, ids):
        forced.frame = k + 1

    hist, trk = run(people, n, with_xy=True, on_frame=on_frame)
    tid = hist[5][0]
    assert hist[5].get(1) not in (None, tid), "the other is seen beside the target"
    assert all(h.get(0) != tid for h in hist[45:65]), "the target is out of view"
    back = [k for k in range(65, n) if hist[k].get(0) == tid]
    if rule == "majority":
        assert back, "the target is never given back"
    else:
        assert not back, f"the scene does not test the rule (given back at {back[:3]})"


@pytest.mark.parametrize("other", ["stranger", "twin"])
def test_most_like_target_picks_the_lost_target_of_two_not_a_twin(other):
    """The head touch's tie-break (1036): two people stand where either could have touched; the
    lost target's gallery picks the target over a stranger in other clothes, and refuses to
    choose between the target and its twin."""
    n = 50
    tgt = Person(RED, BLUE, [(0.0, 2.5)] * 15 + [None] * 20 + [(0.15, 2.4)] * 15)
    them = Person(GREEN, BLACK, [None] * 35 + [(-0.2, 2.4)] * 15) if other == "stranger" else Person(RED, BLUE, [None] * 35 + [(-0.2, 2.4)] * 15)
    hist, trk = run([tgt, them], n, looks=False)
    back, new = hist[-1][0], hist[-1][1]
    got = trk.most_like_target([new, back])
    assert got == (back if other == "stranger" else None)
    assert trk.most_like_target([back]) is None  # one person alone: no tie to break


def _merged_crossing(cfg: dict, seed: int, enter: float = 0.5, depth: str = "flip") -> tuple[list[int | None], list, list]:
    """1046: a twin walks across 0.35 m in front of the standing target, from bearing ``enter``
    (0.5: seen apart first; 0.3: stepping into view already in one box with the target, as in
    1046, where the twin came round the robot's side). While their boxes overlap the detector
    gives one box over both, its depth position sliding from the target's to the twin's as the
    twin covers more of it; hidden, the target gives no box. ``depth``: "flip", the box's depth
    is the target's until the twin covers 30 % of it, then the twin's (the nearest surface
    holding a good share of the window wins the median: :func:`nearest_cluster_median`); "blend",
    it slides in proportion to the cover. Returns per frame the person the target's id is on (by
    box), the target's reported place and the twin's true place."""
    n = 70
    tgt = [(0.0, 2.0)] * n
    steps = int(round(30 * (enter + 0.5)))
    twin: list = [None] * (45 - steps) + linear(enter, -0.5, 1.65, 1.65, steps) + [None] * (n - 45)
    people = [Person(RED, BLUE, tgt), Person(RED, BLUE, twin)]
    rng = np.random.default_rng(seed)
    trk = Tracker(TrackerConfig(embedder="cnn", **cfg), OnnxEmbedder(REID_MODEL), CAM)
    on, placed, twin_xy = [], [], []
    for k in range(n):
        img, dets, truth = render(people, k, 0.0, rng, None)
        xy = {pid: _odom_xy(people[pid].path[k], rng) for pid in truth.values()}
        dets = [replace(d, xy=xy[truth[i]]) for i, d in enumerate(dets)]
        owner = dict(truth)
        if len(dets) == 2:
            a, b = (dets[0], dets[1]) if truth[0] == 0 else (dets[1], dets[0])
            cover = max(0.0, min(a.box[2], b.box[2]) - max(a.box[0], b.box[0])) / (a.box[2] - a.box[0])
            if cover > 0.0:  # one box over both, its depth sliding to the twin's
                w = (1.0 if cover >= 0.3 else 0.0) if depth == "flip" else min(1.0, 2.0 * cover)
                box = (min(a.box[0], b.box[0]), min(a.box[1], b.box[1]), max(a.box[2], b.box[2]), max(a.box[3], b.box[3]))
                slid = tuple((1.0 - w) * np.asarray(a.xy) + w * np.asarray(b.xy))
                dets, owner = [Detection(box, a.score, slid)], {0: 0 if w < 0.5 else 1}
        trk.update(dets, img, k / FPS, EgoMotion(origin=(0.0, 0.0)))
        tg = trk.target()  # what the robot follows (nobody while a contest is on)
        on.append(None if tg is None else owner.get(next((i for i, d in enumerate(dets) if _iou(tg.box, d.box) > 0.5), -1)))
        placed.append(None if tg is None else tg.xy)
        twin_xy.append(None if twin[k] is None else (twin[k][1] * np.cos(twin[k][0]), twin[k][1] * np.sin(twin[k][0])))
    return on, placed, twin_xy


_GRADUAL = pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): a box whose depth slides onto the twin's in proportion to its cover moves "
    "by less per frame than the gates' noise margin (range_gate_m 0.2 m; 0.1 m catches it but refuses the "
    "target on 3 cm depth noise), and a box over two people still moves the tracks (refusing its fixes "
    "kept the contest from giving the target back in home_lookalike, test_eval_lookalike.py)"))


_SEEN_APART = pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): a twin seen apart first (it has a track of its own): gated, the target is refused "
    "the box over both and lost, and the twin, out of the box again, passes every re-acquisition test as the "
    "target; gated as before, the target's track stays with the box in this scene (seeds 0 and 2 hold with "
    "tracker.second_track_candidates, off: the test below)"))


def _crossing_cases() -> list:
    cases = []
    for seed in (0, 1, 2):
        cases += [pytest.param(seed, 0.3, "flip"), pytest.param(seed, 0.5, "flip", marks=_SEEN_APART),
                  # seed 1 holds since no other track takes a box nearer where the lost target
                  # should be (``Tracker._nearer_the_target``); seeds 0 and 2 still do not
                  pytest.param(seed, 0.5, "blend", marks=() if seed == 1 else _GRADUAL),
                  pytest.param(seed, 0.3, "blend", marks=_GRADUAL)]
    return cases


@needs_reid
@pytest.mark.parametrize("seed,enter,depth", _crossing_cases())
def test_a_twin_crossing_in_front_in_one_box_with_the_target_is_never_followed(seed, enter, depth):
    """The target's fixes may not jump 0.35 m along the line of sight in a frame (that is 5 m/s
    from standing): the box is the twin's once its depth is, the target waits behind it and is
    followed again where it stood."""
    on, placed, twin_xy = _merged_crossing({}, seed, enter, depth)
    assert on[10] == 0, "the target is followed before the crossing"
    for k, (who, xy) in enumerate(zip(on, placed)):
        assert who != 1, f"frame {k}: the target's id is on the twin"
        if xy is not None:
            assert np.hypot(xy[0] - 2.0, xy[1]) < 0.3, f"frame {k}: the target is placed at {np.round(xy, 2)}, the twin's place"
    assert on[-1] == 0, "the target is not followed again after the crossing"


@needs_reid
@pytest.mark.parametrize("seed", [0, 2])
def test_with_second_track_candidates_a_twin_seen_apart_first_is_never_followed(seed):
    """With ``tracker.second_track_candidates``: the twin seen apart first, crossing in one box
    with the target, is never followed, and the target is taken back after the crossing on the
    second track that held it (without the option, both seeds follow the twin: the xfail above)."""
    on, placed, _twin = _merged_crossing({"second_track_candidates": True}, seed, 0.5, "flip")
    assert on[10] == 0, "the target is followed before the crossing"
    assert 1 not in on, f"frame {on.index(1)}: the target's id is on the twin"
    assert on[-1] == 0, "the target is not followed again after the crossing"


@needs_reid
def test_gated_as_before_the_box_takes_the_target():
    """The scene tests the gates: gated as before (0.4 m round the prediction, human speed from
    the first frame unseen), the target's id goes with the box onto the twin (1046)."""
    on, placed, _ = _merged_crossing({"range_gate_m": 10.0, "max_human_accel_mps2": 50.0}, 0, 0.3, "flip")
    assert 1 in on or any(xy is not None and np.hypot(xy[0] - 2.0, xy[1]) >= 0.3 for xy in placed)


def _twin_behind_twin_scene(n=60):
    # the target stands off to the left; a look-alike pair in identical clothes: B stands at the
    # right, 1.9 m off, beside A, who stands at 1.3 m (both boxes fill the image's height: the
    # same size on screen), then walks behind A at 0.8 m/s and out to the left
    tgt = [(0.4, 2.5)] * n
    a = [None] * 5 + [(0.0, 1.3)] * (n - 5)
    b = [(-0.4, 1.9)] * 15 + linear(-0.4, 0.4, 1.9, 1.9, 30)
    b += [(0.4, 1.9)] * (n - len(b))
    return [Person(GREEN, YELLOW, tgt), Person(RED, BLUE, a), Person(RED, BLUE, b)], n


def test_a_look_alike_hidden_behind_another_is_not_merged_into_them():
    """1046: two people in the same clothes, seen at the same time 0.6 m apart in depth, are two
    people: when one walks behind the other, its lost track sits on the other's box and looks the
    same, but it is not their duplicate. Merged, the one in front took the hidden one's id and
    flags (there: the target's own new track took the look-alike's, was barred from
    re-acquisition as "seen beside the target", and the look-alike was followed for 30 s)."""
    people, n = _twin_behind_twin_scene()

    def lock_target(k, trk, ids):
        if k == 3:
            trk.lock(ids[0])

    hist, trk = run(people, n, with_xy=True, on_frame=lock_target)
    assert all(hist[k].get(0) == hist[3][0] for k in range(4, n) if 0 in hist[k])
    a_ids = {hist[k].get(1) for k in range(8, n)} - {None}
    assert len(a_ids) == 1, f"the one in front changed ids: {sorted(a_ids)}"
    b_before = {hist[k].get(2) for k in range(8, 15)} - {None}
    assert len(b_before) == 1 and not (b_before & a_ids), "the scene does not show the two as two"


def _stepping_in_front_scene(hide: int, n: int = 70):
    # the target stands 1.3 m off, near the image's left edge. A look-alike in the same clothes
    # steps in front of it, 0.35 m nearer, first detected already over it (the detector misses a
    # body cut by the image's edge), stands there 10 frames and is then no longer detected (1046:
    # it walked out of the image's side); the target stays undetected ``hide`` frames more (1046:
    # 0.9 s, at the image's edge) and is then seen where it stood
    tgt = [(0.38, 1.3)] * 30 + [None] * hide + [(0.38, 1.3)] * (n - 30 - hide)
    alike = [None] * 20 + [(0.45, 0.95)] * 10 + [None] * (n - 30)
    return [Person(GREEN, YELLOW, tgt), Person(GREEN, YELLOW, alike)], n


@pytest.mark.parametrize("hide", [3, 6])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_look_alike_who_stepped_in_front_of_the_target_does_not_take_it_back_when_it_reappears(seed, hide):
    """1046: a look-alike never seen beside the target stepped in front of it and walked on. Its
    track, coasting unseen with a widening gate, took the target's first box when the target
    came out again (and again the frame after the target had been taken back), and the target,
    now on a track "seen beside the target", was never given back. A box clearly nearer where the
    target should be than where another track should be is not that track's."""
    people, n = _stepping_in_front_scene(hide)

    def lock_target(k, trk, ids):
        if k == 3:
            trk.lock(ids[0])

    hist, trk = run(people, n, with_xy=True, on_frame=lock_target, seed=seed)
    tid = hist[3][0]
    assert any(1 in hist[k] for k in range(20, 30)), "the look-alike was never tracked"
    assert all(hist[k].get(1) != tid for k in range(n)), "the look-alike took the target's track"
    back = [hist[k].get(0) for k in range(30 + hide + 5, n)]
    assert back and all(b == tid for b in back), f"the target is not followed again: {back}"


def _walks_in_front_and_stops_scene(bearing: float, dist: float, gap: float, side: int, speed: float, n: int = 90):
    # the target stands; a look-alike in its clothes walks in from one side at ``speed`` (m/s),
    # stops ``gap`` m in front of it on the same bearing (hiding it) for 12 frames, and walks on
    d = dist - gap
    steps = max(2, int(round(0.3 * d / speed * FPS)))
    tgt = [(bearing, dist)] * n
    alike = [None] * 30 + linear(bearing + side * 0.3, bearing, d, d, steps + 1) + [(bearing, d)] * 12
    alike += linear(bearing, bearing - side * 0.6, d, d, int(0.6 * d / speed * FPS))
    return [Person(GREEN, YELLOW, tgt), Person(GREEN, YELLOW, alike + [None] * (n - len(alike)))], n


_STOPS_IN_FRONT_GAP = pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): range telling overlapping people apart, and a contest member behind "
    "someone seen staying hidden, answered these scenes (edb8fc9) but cost identity in the closed "
    "loop (eval suite, 50 layouts: wrong-person ticks 332 without them, 966 with them) and were "
    "taken out"))


@pytest.mark.parametrize("bearing, dist, gap, side, speed, seed", [
    # brisk, 1 m off: its track 1-3 frames old when it hid the target
    pytest.param(0.38, 1.3, 0.25, 1, 1.9, 0, marks=_STOPS_IN_FRONT_GAP),
    pytest.param(0.38, 1.3, 0.2, 1, 1.9, 3, marks=_STOPS_IN_FRONT_GAP),
    (0.38, 1.3, 0.25, 1, 1.2, 2),
    # it stood 0.8 s in front, then walked on before the target showed (holds with
    # tracker.contest_shadow: a member farther on the bearing of someone seen is hidden by them)
    pytest.param(0.15, 2.3, 0.25, 1, 1.2, 5, marks=_STOPS_IN_FRONT_GAP),
    pytest.param(0.15, 2.3, 0.4, 1, 0.6, 6, marks=_STOPS_IN_FRONT_GAP),
    (-0.1, 1.8, 0.3, -1, 0.9, 1),
])
def test_a_look_alike_who_walks_in_front_of_the_target_and_stops_never_takes_its_track(bearing, dist, gap, side, speed, seed):
    """Identity first: a look-alike stepping in front of the target, 0.2-0.4 m nearer, hides it.
    Its box, at the target's bearing, was taken for the target's (its own track young, its
    extrapolated place as far from the box as the target's), and after they had stood so for a
    while the contest gave the look-alike the target's place as it walked on, the target still
    behind it. Two of the six scenes hold today; the other four are a known gap (the mark)."""
    people, n = _walks_in_front_and_stops_scene(bearing, dist, gap, side, speed)

    def lock_target(k, trk, ids):
        if k == 3:
            trk.lock(ids[0])

    hist, _trk = run(people, n, with_xy=True, on_frame=lock_target, seed=seed)
    tid = hist[3][0]
    took = [k for k in range(n) if hist[k].get(1) == tid]
    assert not took, f"the look-alike took the target's track in frames {took}"


def _alike_where_the_hidden_target_stood(d_new: float, n: int = 60):
    # the target, 1.3 m ahead, is hidden for 12 frames; from the 4th of them a look-alike in its
    # clothes stands 0.2-0.3 m nearer on the same bearing for 8 frames, then is gone
    tgt = [(0.0, 1.3)] * 20 + [None] * 12 + [(0.0, 1.3)] * (n - 32)
    alike = [None] * 23 + [(0.0, d_new)] * 8 + [None] * (n - 31)
    return [Person(GREEN, YELLOW, tgt), Person(GREEN, YELLOW, alike)], n


@pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): the target's coasting track takes a look-alike's first box 0.2-0.3 m "
    "nearer where it was hidden (the depth gate grows with the time unseen; nothing tells an identical "
    "newcomer from the target stepping forward)"))
@pytest.mark.parametrize("d_new", [1.0, 1.1])
def test_a_look_alike_appearing_where_the_hidden_target_stood_does_not_take_its_track(d_new):
    """Identity first: someone first seen while the target is hidden, nearer the camera than
    where it stood, is not the target because it looks like it."""
    people, n = _alike_where_the_hidden_target_stood(d_new)

    def lock_target(k, trk, ids):
        if k == 3:
            trk.lock(ids[0])

    hist, _trk = run(people, n, with_xy=True, on_frame=lock_target)
    tid = hist[3][0]
    assert all(h.get(1) != tid for h in hist), "the look-alike took the target's track"



def _sliver_scene(seed: int) -> tuple[list[int], Tracker]:
    """The target walks up to 1.2 m, filling the image's height, its box near the image's left
    edge; on frames 20-39 the detector also gives, every other frame, a weak sliver box (28 px
    wide) inside the target's, at its left edge, whose depth reads the wall 0.6 m behind it
    (8406's dead end). Returns the frames the target was withheld or lost, and the tracker."""
    n = 50
    people = [Person(RED, BLUE, linear(0.35, 0.42, 1.8, 1.2, 20) + [(0.42, 1.2)] * (n - 20))]
    trk = _cnn_tracker()
    update, frame = trk.update, iter(range(n))

    def with_sliver(dets, img, t, ego=None):
        k = next(frame)
        if 20 <= k < 40 and k % 2 == 0 and dets:
            x1 = max(0.0, dets[0].box[0])
            b, d = people[0].path[k]
            wall = ((d + 0.6) * np.cos(b), (d + 0.6) * np.sin(b))
            dets = [*dets, Detection((x1, 0.0, x1 + 28.0, H - 1.0), 0.31, xy=wall)]
        return update(dets, img, t, ego)

    trk.update = with_sliver
    missing: list[int] = []

    def note(k, t, ids):
        if k >= 5 and (t.target() is None or t.ambiguity() is not None):
            missing.append(k)

    run(people, n, seed=seed, tracker=trk, with_xy=True, looks=False, on_frame=note)
    return missing, trk


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_sliver_box_inside_the_targets_is_no_look_alike(seed, monkeypatch):
    """8406: at a dead end the target turned back 0.9 m from the camera, its box touching the
    image's edge, and the detector gave a weak sliver box inside it whose depth read the wall
    behind; its new track, "clearly apart" by depth, made a look-alike contest, the robot asked for
    help eleven times and never followed again. A box inside the target's is not judged apart by
    its depth; with the rule off (``NESTED`` above 1) the same scene withholds the target."""
    import follower.perception.tracker as tracker_module

    missing, trk = _sliver_scene(seed)
    assert missing == [], f"frames {missing[:5]}...: the target withheld or lost"
    assert not any(e.kind == "contest" for e in trk.events)
    monkeypatch.setattr(tracker_module, "NESTED", 1.01)
    missing, trk = _sliver_scene(seed)
    assert any(e.kind == "contest" for e in trk.events), "the scene does not test the rule"
    assert missing, "the scene does not test the rule"


def _hidden_behind_a_weaver_scene(n: int = 100):
    # the target stands 1.6 m off, then (frame 25 on) walks straight away at 0.6 m/s; a look-alike
    # in its clothes crosses in front of it while it stands (the contest: the target's motion then
    # says "standing there"), turns back and stops on the target's bearing 1.5 m off, exactly where
    # the target stood, hiding it as it walks on behind (frames 44-72), then walks out of view
    tgt = [(0.0, 1.6)] * 25 + linear(0.0, 0.0, 1.6 + 0.04, 1.6 + 0.04 * (n - 25), n - 25)
    alike = ([None] * 10 + linear(0.4, -0.45, 1.5, 1.5, 22) + linear(-0.45, 0.0, 1.5, 1.5, 12)
             + [(0.0, 1.5)] * 28 + linear(0.0, 0.6, 1.5, 1.5, 14) + [None] * (n - 86))
    return [Person(GREEN, YELLOW, tgt), Person(GREEN, YELLOW, alike)], n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_look_alike_standing_in_front_of_the_target_it_hides_is_not_given_its_place(seed):
    """1045: a look-alike weaving in front of the walking target hid it, 0.93 m farther on the
    same bearing; the target's last sighting was just beyond ``PARTED_M`` of the look-alike, so
    the two counted as parted, and the look-alike, standing where the target's walk before the
    contest led, was given the target's track (384 wrong-person ticks). With
    ``tracker.contest_shadow`` someone farther on a bearing within the silhouette of the person
    seen is hidden by them, not gone; without it (the default: measured worse in the closed loop,
    README) the same scene hands the look-alike the target's id."""
    people, n = _hidden_behind_a_weaver_scene()

    def lock_target(k, trk, ids):
        if k == 3:
            trk.lock(ids[0])

    def taken(hist, tid):
        return [k for k in range(n) if hist[k].get(1) == tid]

    shadow = Tracker(TrackerConfig(embedder="histogram", contest_shadow=True), HistogramEmbedder(), CAM)
    hist, _trk = run(people, n, with_xy=True, on_frame=lock_target, seed=seed, tracker=shadow)
    tid = hist[3][0]
    assert any(1 in hist[k] for k in range(12, 30)), "the look-alike was never tracked"
    assert sum(0 not in hist[k] for k in range(44, 72)) >= 20, "the scene should hide the target behind the look-alike"
    assert not taken(hist, tid), f"the look-alike took the target's track at frames {taken(hist, tid)}"
    if seed == 0:  # (on the other seeds the target's own track is lost at the crossing and the contest stays unsure)
        hist, _ = run(people, n, with_xy=True, on_frame=lock_target, seed=seed)
        assert taken(hist, hist[3][0]), "without the shadow the look-alike should take the target's track"


def test_a_contest_member_in_the_shadow_of_someone_seen_is_hidden_not_gone():
    """Contest.hidden_near with 1045's numbers (odometry frame, camera at (2.12, 1.45)): the
    target, last seen 0.4 s before walking away at 0.42 m/s, is 0.935 m from the look-alike seen
    now (just beyond ``PARTED_M``) but on its bearing to within a degree, farther: hidden. Off
    that bearing, or nearer the camera than the one seen, it is not."""
    from follower.perception.target_identity import PARTED_M, Contest, PlanarMotion

    c = Contest.start(23.0, PlanarMotion(), 12, {14: PlanarMotion()})
    c.last[12] = (25.0, np.array([4.24, 1.08]), np.array([0.42, -0.02]))
    seen = {14: (3.49, 1.24)}
    origin = np.array([2.12, 1.45])
    p = c.last[12][1] + 0.4 * c.last[12][2]
    assert float(np.hypot(*(p - np.array(seen[14])))) > PARTED_M
    assert not c.hidden_near(25.4, seen, 1.0)
    assert c.hidden_near(25.4, seen, 1.0, origin)
    assert c.hidden_near(27.0, seen, 1.0, origin)  # still walking on behind them, 2 s later
    c.last[12] = (25.0, np.array([4.24, 2.3]), np.zeros(2))  # off their bearing by 31 deg
    assert not c.hidden_near(25.4, seen, 1.0, origin)
    c.last[12] = (25.0, np.array([2.55, 1.4]), np.zeros(2))  # on it, but nearer the camera: it would be seen
    assert not c.hidden_near(25.4, seen, 1.0, origin)


def _second_track_run(seed: int, second: bool, lateral: float = 0.55, **cfg) -> list:
    """The target stands 2.5 m off. Frames 15-39 the detector gives a second box on it too (its
    upper 70 %, as detectors do on a person half hidden): a second track. Frames 40-45 only that
    box: the target's own track coasts, the second holds the target. From frame 46 the target's
    whole box is back (the second track takes it) and a twin stands ``lateral`` m beside it, seen
    only down to the waist (a close-up or a half-hidden view, looking less like the target's
    gallery than the target's own box). ``second`` False: no second box, the target gone from
    frame 40. Per frame, the person the target's id is on."""
    n = 70
    look = [None] * 46 + [(float(np.arctan2(lateral, 2.5)), float(np.hypot(lateral, 2.5)))] * (n - 46)
    people = [Person(RED, BLUE, [(0.0, 2.5)] * n), Person(RED, BLUE, look)]
    rng = np.random.default_rng(seed)
    trk = _cnn_tracker(**cfg)
    on = []
    for k in range(n):
        img, dets, truth = render(people, k, 0.0, rng, None)
        dets = [replace(d, xy=_odom_xy(people[truth[i]].path[k], rng)) for i, d in enumerate(dets)]
        owner = dict(truth)
        ti = next(i for i, p in truth.items() if p == 0)
        x1, y1, x2, y2 = dets[ti].box
        upper = replace(dets[ti], box=(x1, y1, x2, y1 + 0.7 * (y2 - y1)))
        if second and 15 <= k < 40:
            dets, owner = dets + [upper], {**owner, len(dets): 0}
        elif second and 40 <= k < 46:
            dets[ti] = upper
        elif not second and k >= 40:
            dets, owner = [d for i, d in enumerate(dets) if i != ti], {i: 1 for i in range(len(dets) - 1)}
        for i, p in owner.items():
            if p == 1:  # the twin seen down to the waist
                b = dets[i].box
                dets[i] = replace(dets[i], box=(b[0], b[1], b[2], b[1] + 0.7 * (b[3] - b[1])))
        trk.update(dets, img, k / FPS, EgoMotion(origin=(0.0, 0.0)))
        tg = trk.target()
        on.append(None if tg is None else owner.get(next((i for i, d in enumerate(dets) if _iou(tg.box, d.box) > 0.5), -1)))
    return on


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_lost_target_is_not_taken_back_on_a_twin_while_a_second_track_holds_it(seed):
    """1036: a twin walked between the robot and the target; the target's track coasted, a second
    track held the target's own box (gallery distance 0.03) and the lost target's track took the
    twin's (0.16, within ``reacquire_distance``, as like the gallery as any view on its own). A
    lost target is taken back only clearly more like the target than what may be a second track
    on it (seen beside it, never clearly apart): the twin here never gets the target's id."""
    on = _second_track_run(seed, True)
    assert on[10] == 0 and on[39] == 0, "the target is followed before the loss"
    assert all(o is None for o in on[40:46]), "the target's own track is lost while the second holds the target"
    assert 1 not in on, f"frame {on.index(1)}: the target's id is on the twin"


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_second_track_on_the_target_is_handed_the_lost_target(seed):
    """With ``tracker.second_track_candidates`` (off by default: README): 1014 at 74 s, the
    target's own track lost, a second track held the target (seen beside it, never clearly apart)
    for 7 s as it walked off in full view, barred from re-acquisition as someone seen beside the
    target, and the look around later chose a twin. A second track where the lost target can be is
    a candidate like anyone new: here it is given the target's id within the loss's first frames,
    and the twin, seen from frame 46, never is."""
    on = _second_track_run(seed, True, second_track_candidates=True)
    assert on[10] == 0 and on[39] == 0, "the target is followed before the loss"
    assert 0 in on[40:46], "the second track on the target is not handed the lost target"
    assert all(o == 0 for o in on[46:]), "the target is not followed once its whole box is back beside the twin"


@needs_reid
def test_without_a_second_track_the_same_twin_view_is_taken_back():
    """Control for the refusal (``..._while_a_second_track_holds_it``): with nothing in view that
    may be the target, the same view of the twin passes every re-acquisition test (so the refusal
    there is the second track's doing)."""
    on = _second_track_run(0, False)
    assert on[10] == 0 and 1 in on[46:]


def _twin_walks_up_behind(seed: int, seen_apart: bool) -> tuple[list, list]:
    """Untuned layout 9403 at 41.6 s: the target stands 1.3 m off; a twin in its clothes walks up
    from behind it and on past it in front. Frame 15 the detector gives the twin a box of its own,
    1.5 m off and 0.25 m beside the target's (``seen_apart``; else the twin is first seen already in
    one box with the target); frames 16-19 one box over both, at the target's depth; frames 20-29
    one box, the twin's, in front of the target, its depth position sliding from the target's onto
    the twin's (the median reads whoever holds most of the window); from frame 30 two boxes again,
    the twin's walking on past the robot. Per frame, the person the target's id is on (None:
    nobody is followed), and whether the tracker reports an ambiguity."""
    n = 60
    tgt = [(-0.05, 1.3)] * n
    twin: list = [None] * 15 + linear(0.12, -0.03, 1.5, 1.05, 15) + linear(-0.06, -0.5, 1.0, 0.9, n - 30)
    people = [Person(RED, BLUE, tgt), Person(RED, BLUE, twin)]
    rng = np.random.default_rng(seed)
    trk = _cnn_tracker(twin_beside=True)  # off by default (README: measured, more contests and asks)
    on, amb = [], []
    for k in range(n):
        img, _dets, _truth = render(people, k, 0.0, rng, None)
        xy = [_odom_xy(p.path[k], rng) if p.path[k] is not None else None for p in people]
        boxes = [person_box(*p.path[k], 0.0) if p.path[k] is not None else None for p in people]
        boxes = [None if b is None else (max(0.0, b[0]), max(0.0, b[1]), min(W - 1.0, b[2]), min(H - 1.0, b[3])) for b in boxes]
        dets, owner = [Detection(boxes[0], 0.9, xy[0])], {0: 0}
        if 16 <= k < 20 or (k == 15 and not seen_apart):  # one box over both, the target's depth
            u = (min(boxes[0][0], boxes[1][0]), 0.0, max(boxes[0][2], boxes[1][2]), H - 1.0)
            dets = [Detection(u, 0.9, xy[0])]
        elif 20 <= k < 30:  # the twin's box in front, its depth sliding onto the twin's
            w = (k - 19) / 10
            dets, owner = [Detection(boxes[1], 0.9, tuple((1.0 - w) * np.asarray(xy[0]) + w * np.asarray(xy[1])))], {0: 1}
        elif k >= 15:
            dets.append(Detection(boxes[1], 0.85, xy[1]))
            owner[1] = 1
        trk.update(dets, img, k / FPS, EgoMotion(origin=(0.0, 0.0)))
        tg = trk.target()
        on.append(None if tg is None else owner.get(next((i for i, d in enumerate(dets) if _iou(tg.box, d.box) > 0.5), -1)))
        amb.append(trk.ambiguity() is not None)
    return on, amb


@needs_reid
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_twin_seen_beside_the_target_in_one_box_of_its_own_makes_a_contest(seed):
    """9403, with ``tracker.twin_beside``: one box of a twin's own, 0.3 m beside the target's
    (nearer than ``xy_gate_m``), whole and as tall as the target's, in its look: a second person,
    not a second box on the target. The contest made then withholds the target while the two are one box, and the twin
    never gets the target's id when they are two boxes again."""
    on, amb = _twin_walks_up_behind(seed, True)
    assert all(o == 0 for o in on[5:15]), "the target is followed before the twin comes"
    assert any(amb[15:30]), "no ambiguity while a twin and the target are one box"
    assert 1 not in on, f"frame {on.index(1)}: the target's id is on the twin"


@needs_reid
@pytest.mark.xfail(strict=True, reason=(
    "known gap (issue #15): a twin never seen in a box of its own before it is in one box with the target: "
    "nothing says a second person is there, and the target's track goes with the box, the twin's, while its "
    "depth slides onto the twin (frames 20-29)"))
def test_a_twin_first_seen_in_one_box_with_the_target_is_never_followed():
    """The same walk as above, but the twin is first seen already in one box with the target."""
    on, _amb = _twin_walks_up_behind(0, False)
    assert on[10] == 0
    assert 1 not in on, f"frame {on.index(1)}: the target's id is on the twin"

