"""``follower models export-yolo``: an Ultralytics ``.pt`` -> the ONNX person detector for ``detector.kind: onnx``.

Needs the optional extra (``pip install -e '.[yolo]'``, ultralytics pinned to the version whose
post-processing tests/test_adapters.py checks the decode against). It never downloads: the
``.pt`` must be a local file (Ultralytics itself would fetch a missing ``yolo11n.pt``).

Steps: export with the reference library (static input ``imgsz``, NMS in the graph or not), run
the project's decode (:class:`follower.perception.detector.OnnxDetector`) and the reference's
``predict`` on a sample image and compare their person boxes, write a sidecar JSON (what the
model was trained on, for the domain guard), and print the profile lines to use.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from follower.errors import FollowerError
from follower.perception.detector import OnnxDetector

SAMPLE = Path(__file__).resolve().parent.parent / "tests" / "data" / "real" / "vtest_000.jpg"
CONF, IOU = 0.25, 0.7  # Ultralytics' predict defaults


class ExportError(FollowerError):
    """The export cannot run (no ultralytics, no model file) or its check failed."""


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / u if u > 0 else 0.0


def compare(ours: list[Any], ref_boxes: np.ndarray, ref_scores: np.ndarray) -> dict[str, Any]:
    """How the project's detections match the reference's: counts, worst IoU and score difference."""
    left = list(range(len(ref_boxes)))
    worst_iou, worst_ds = 1.0, 0.0
    for d in ours:
        if not left:
            worst_iou = 0.0
            break
        k = max(left, key=lambda j: _iou(d.box, ref_boxes[j]))
        worst_iou = min(worst_iou, _iou(d.box, ref_boxes[k]))
        worst_ds = max(worst_ds, abs(d.score - float(ref_scores[k])))
        left.remove(k)
    same = len(ours) == len(ref_boxes) and worst_iou >= 0.99 and worst_ds <= 1e-3
    return {"ours": len(ours), "reference": int(len(ref_boxes)), "min_iou": round(worst_iou, 4),
            "max_score_diff": round(worst_ds, 6), "match": bool(same)}


def export_yolo(model: Path, out: Path, imgsz: int = 320, nms: bool = False, sample: Path | None = None,
                person_class: int = 0) -> dict[str, Any]:
    """Export ``model`` to ``out``, check the decode on ``sample``; the summary (and the profile lines)."""
    try:
        import ultralytics  # lazy: optional (the yolo extra)
        from ultralytics import YOLO  # lazy: optional (the yolo extra)
    except ImportError:
        raise ExportError("export-yolo needs Ultralytics: pip install -e '.[yolo]' (in a separate venv if you like; "
                          "it pulls its own OpenCV)") from None
    model, out = Path(model), Path(out)
    if not model.is_file():
        raise ExportError(f"no model file {model}: this command never downloads; fetch the .pt yourself "
                          "(e.g. yolo11n.pt from the Ultralytics releases) or train one")
    y = YOLO(str(model))
    names = dict(getattr(y, "names", {}) or {})
    if names and names.get(person_class, "") != "person":
        note = f"class {person_class} is '{names.get(person_class)}', not 'person'"
    else:
        note = None
    exported = Path(y.export(format="onnx", imgsz=int(imgsz), nms=bool(nms), simplify=True, dynamic=False,
                             conf=CONF if nms else None, iou=IOU))
    out.parent.mkdir(parents=True, exist_ok=True)
    if exported.resolve() != out.resolve():
        shutil.move(str(exported), out)
    train_args = {}
    try:
        train_args = dict(getattr(y, "ckpt", {}).get("train_args", {}) or {})
    except AttributeError:
        pass
    data = str(train_args.get("data") or "unknown")
    side = {
        "trained_on": data,  # e.g. coco.yaml: real images (the domain guard refuses only "simulator")
        "exported_by": f"ultralytics {ultralytics.__version__}",
        "source": model.name,
        "imgsz": int(imgsz),
        "nms_in_graph": bool(nms),
        "names": {int(k): v for k, v in names.items()},
    }
    sample = Path(sample) if sample is not None else SAMPLE
    bgr = cv2.imread(str(sample), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ExportError(f"cannot read the sample image {sample}")
    det = OnnxDetector(out, score_threshold=CONF, nms_iou=IOU, input_size=int(imgsz), person_class=person_class)
    ours = det.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    det.close()
    r = YOLO(str(out), task="detect").predict(bgr, imgsz=int(imgsz), conf=CONF, iou=IOU, classes=[person_class],
                                              verbose=False, device="cpu")[0]
    check = compare(ours, r.boxes.xyxy.cpu().numpy(), r.boxes.conf.cpu().numpy())
    side["decode_check"] = {"sample": sample.name, **check}
    out.with_suffix(".json").write_text(json.dumps(side, indent=2) + "\n", encoding="utf-8")
    lines = [
        "detector:",
        "  kind: onnx",
        f"  model: {out}",
        f"  format: {det.format}",
        f"  input_size: {int(imgsz)}",
        f"  score_threshold: {CONF}",
        f"  nms_iou: {IOU}",
    ]
    return {"out": str(out), "format": det.format, "check": check, "note": note, "profile_lines": lines, "sidecar": side}


__all__ = ["ExportError", "compare", "export_yolo"]
