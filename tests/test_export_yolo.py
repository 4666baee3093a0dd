"""`follower models export-yolo` on a model built here from an Ultralytics YAML (no download).

Skipped where ultralytics is not installed (the project's own venv: it is the optional extra
``yolo``); the decode itself is checked against golden reference outputs in tests/test_adapters.py
without it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from follower.export_yolo import ExportError, compare
from follower.types import Detection


def test_compare_counts_ious_and_scores():
    import numpy as np

    ref_b, ref_s = np.array([[0, 0, 10, 20.0], [30, 0, 40, 20.0]]), np.array([0.9, 0.5])
    ok = compare([Detection((0, 0, 10, 20.0), 0.9), Detection((30, 0, 40, 20.0), 0.5004)], ref_b, ref_s)
    assert ok["match"] and ok["min_iou"] == 1.0
    bad = compare([Detection((0, 0, 10, 20.0), 0.9)], ref_b, ref_s)
    assert not bad["match"] and bad["ours"] == 1 and bad["reference"] == 2


def test_missing_model_file_is_never_downloaded(tmp_path):
    pytest.importorskip("ultralytics")
    from follower.export_yolo import export_yolo

    with pytest.raises(ExportError, match="never downloads"):
        export_yolo(tmp_path / "yolo11n.pt", tmp_path / "o.onnx")


@pytest.mark.parametrize("nms", [False, True])
def test_export_a_locally_built_model(tmp_path, nms, monkeypatch):
    pytest.importorskip("ultralytics")
    monkeypatch.setenv("YOLO_OFFLINE", "1")
    import torch
    import yaml
    from ultralytics import YOLO

    import ultralytics
    from follower.export_yolo import export_yolo

    cfg = yaml.safe_load((Path(ultralytics.__file__).parent / "cfg/models/v8/yolov8.yaml").read_text())
    cfg["scales"] = {"n": [0.33, 0.0625, 64]}
    (tmp_path / "tinyv8n.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    m = YOLO(str(tmp_path / "tinyv8n.yaml"))
    pt = tmp_path / "tiny.pt"
    torch.save({"model": m.model, "train_args": {"data": "coco.yaml"}}, pt)
    out = tmp_path / "person_yolo.onnx"
    r = export_yolo(pt, out, imgsz=160, nms=nms)
    assert out.is_file() and r["format"] == ("ultralytics_nms" if nms else "ultralytics")
    assert r["check"]["match"], r["check"]
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["trained_on"] == "coco.yaml" and side["nms_in_graph"] is nms
    assert "  kind: onnx" in r["profile_lines"]
