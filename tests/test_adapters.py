"""The real-detector adapters against the reference library's own predictions on a trained model.

tests/data/ultralytics/ (made once with ultralytics in a separate venv; see its README.md):

* ``tiny.onnx`` / ``tiny_nms.onnx``: a YOLOv8 of width 1/16 (150 k parameters, 2 classes: 0 a
  person cut by the image border, 1 a whole person), trained with ``ultralytics`` on the project's
  own renders, exported at 256 without and with NMS in the graph;
* ``golden.json``: what ``YOLO(model).predict(image, imgsz=256, conf, iou, classes=[0])`` returned
  for each image in ``images/`` (renders and real frames), per exported model.

The project's decode must give the same person boxes (IoU >= 0.99) and scores (within 1e-3). The
tests need neither ultralytics nor torch.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from follower.perception.detector import OnnxDetector, decode_ultralytics, decode_ultralytics_nms

DATA = Path(__file__).parent / "data" / "ultralytics"
REAL = Path(__file__).parent / "data" / "real"
GOLDEN = DATA / "golden.json"
# golden key -> (model file, layout, which threshold): "@low" is the raw model at a low threshold,
# where anchors whose person score passes but whose best class is the other one do occur
MODELS = {"tiny.onnx": ("tiny.onnx", "ultralytics", "conf"), "tiny_nms.onnx": ("tiny_nms.onnx", "ultralytics_nms", "conf"),
          "tiny.onnx@low": ("tiny.onnx", "ultralytics", "low_conf")}


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def golden() -> dict:
    return json.loads(GOLDEN.read_text())


def _read_bgr(name: str) -> np.ndarray:
    import cv2

    path = DATA / "images" / name if (DATA / "images" / name).is_file() else REAL / name
    return cv2.imread(str(path), cv2.IMREAD_COLOR)


@pytest.mark.skipif(not GOLDEN.is_file(), reason="no ultralytics fixtures")
@pytest.mark.parametrize("key", sorted(MODELS))
def test_decode_reproduces_the_reference_predictions(key):
    import cv2

    g = golden()
    model, layout, thr = MODELS[key]
    det = OnnxDetector(DATA / model, score_threshold=g[thr], nms_iou=g["iou"], input_size=g["imgsz"])
    assert det.format == layout  # the layout is detected from the graph
    total = 0
    for name, ref in g["models"][key].items():
        bgr = _read_bgr(name)
        assert int(bgr.astype(np.int64).sum()) == ref["pixel_sum"], f"{name}: this OpenCV decodes the JPEG differently"
        got = det.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        assert len(got) == len(ref["boxes"]), f"{name}: {len(got)} boxes, the reference {len(ref['boxes'])}"
        # both sorted by score; match greedily by IoU to be robust to ties
        left = list(range(len(ref["boxes"])))
        for d in got:
            k = max(left, key=lambda j: iou(d.box, ref["boxes"][j]))
            assert iou(d.box, ref["boxes"][k]) >= 0.99, (name, d.box, ref["boxes"][k])
            assert abs(d.score - ref["scores"][k]) <= 1e-3, (name, d.score, ref["scores"][k])
            left.remove(k)
        total += len(got)
    assert total >= g.get("min_total_boxes", 1)


@pytest.mark.skipif(not GOLDEN.is_file(), reason="no ultralytics fixtures")
def test_fixture_exercises_the_best_class_rule():
    """At the low threshold some raw anchors pass on their person score while their best class is
    the other one, so the golden data covers them. (In these images NMS then suppresses them under
    higher-scored person boxes, so the person-score-only rule of the adapter before happens to give
    the same boxes here; test_best_class_then_person_filter is the case where it does not.)"""
    import cv2

    from follower.perception.detector import letterbox

    g = golden()
    det = OnnxDetector(DATA / "tiny.onnx", score_threshold=g["low_conf"], nms_iou=g["iou"], input_size=g["imgsz"])
    n = 0
    for name in g["models"]["tiny.onnx@low"]:
        net, _ = letterbox(cv2.cvtColor(_read_bgr(name), cv2.COLOR_BGR2RGB), (det.net_h, det.net_w))
        a = det._run(net)[0][0]
        n += int(np.sum((a[4] > g["low_conf"]) & (a[5] > a[4])))
    assert n >= 1


def _anchors(rows: list[list[float]], n: int = 100) -> np.ndarray:
    """[A, 4+nc]: the rows, then empty anchors up to ``n`` (real heads have hundreds)."""
    a = np.zeros((n, len(rows[0])), np.float32)
    a[: len(rows)] = rows
    a[len(rows) :, 2:4] = 1.0
    return a


def _head(rows: list[list[float]]) -> np.ndarray:
    """[1, 4+nc, A] from per-anchor rows (cx, cy, w, h, s0, s1, ...)."""
    return _anchors(rows).T[None]


def test_best_class_then_person_filter():
    out = _head([
        [50, 50, 20, 40, 0.9, 0.1],   # person
        [150, 50, 20, 40, 0.6, 0.8],  # person score passes, but its best class is 1: not a person
        [250, 50, 20, 40, 0.5, 0.0],  # exactly at the threshold: the reference keeps only conf > thr
    ])
    boxes, scores = decode_ultralytics(out, 0, 0.5, 0.7)
    assert scores.tolist() == pytest.approx([0.9])
    assert boxes[0].tolist() == pytest.approx([40, 30, 60, 70])
    b1, s1 = decode_ultralytics(out, 1, 0.5, 0.7)  # class 1's filter sees the second anchor
    assert s1.tolist() == pytest.approx([0.8])


def test_mask_coefficients_are_not_classes():
    out = _head([[50, 50, 20, 40, 0.7, 0.1, 5.0, 9.0]])  # 2 classes + 2 mask coefficients
    _, s = decode_ultralytics(out, 0, 0.5, 0.7, num_classes=2)
    assert s.tolist() == pytest.approx([0.7])
    _, s = decode_ultralytics(out, 0, 0.5, 0.7)  # without the class count a coefficient "wins"
    assert s.size == 0


def test_transposed_head_and_nms():
    rows = [[50, 50, 20, 40, 0.9], [51, 50, 20, 40, 0.8], [150, 50, 20, 40, 0.7]]
    out = _anchors(rows)[None]  # [1, A, 4+nc]
    _, s = decode_ultralytics(out, 0, 0.25, 0.7)
    assert s.tolist() == pytest.approx([0.9, 0.7])


def test_nms_graph_rows_drop_padding_and_other_classes():
    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = [10, 10, 50, 90, 0.9, 0]
    out[0, 1] = [60, 10, 90, 90, 0.8, 1]
    out[0, 2] = [100, 10, 140, 90, 0.3, 0]
    boxes, scores = decode_ultralytics_nms(out, 0, 0.25)
    assert scores.tolist() == pytest.approx([0.9, 0.3])
    _, scores = decode_ultralytics_nms(out, 0, 0.0)  # zero padding rows (score 0, class 0) never count
    assert scores.size == 2
