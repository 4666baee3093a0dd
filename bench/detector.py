"""Milliseconds per 320×240 image for each detector kind on this CPU.

    python bench/detector.py [--model models/detector.onnx] [--onnx YOUR_EXPORT.onnx] [--n 200] [--json FILE]

Rows: the project's CenterNet (onnxruntime, 1 and 2 intra-op threads), OpenCV HOG (2× upscale), and
the generic ONNX adapter on an Ultralytics-layout graph (a constant [1, 84, 8400] output at 640×640
input, so the row is the adapter's own cost: letterbox, decode, NMS) or on ``--onnx`` if given.
Images are simulator-like renders when the simulator is importable, else random noise.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from follower.config import REPO_ROOT  # noqa: E402
from follower.perception.detector import (  # noqa: E402
    CenterNetOnnxDetector,
    HogDetector,
    OnnxDetector,
)


def _images(n: int) -> list[np.ndarray]:
    try:
        from follower.training.detector_data import generate

        ds = generate(min(n, 40), seed=123, split="bench", progress=False, workers=1)
        ims = list(ds.images)
    except Exception:  # no simulator: noise images still time the network
        rng = np.random.default_rng(0)
        ims = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(min(n, 40))]
    return [ims[i % len(ims)] for i in range(n)]


def _ultralytics_const(path: Path) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    a = np.zeros((1, 84, 8400), np.float32)
    a[0, 0:2] = rng.uniform(0, 640, (2, 8400))
    a[0, 2:4] = rng.uniform(10, 200, (2, 8400))
    a[0, 4:] = rng.uniform(0, 0.3, (80, 8400))
    a[0, 4, :40] = rng.uniform(0.5, 0.95, 40)  # some confident people, overlapping: NMS has work
    node = helper.make_node("Constant", [], ["output0"], value=numpy_helper.from_array(a, "c"))
    g = helper.make_graph(
        [node], "ultra",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 84, 8400])],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def _time(det, images: list[np.ndarray], warm: int = 10) -> dict:
    for im in images[:warm]:
        det.detect(im)
    ts = []
    c0 = time.process_time()
    for im in images:
        t0 = time.perf_counter()
        det.detect(im)
        ts.append((time.perf_counter() - t0) * 1000.0)
    cpu = (time.process_time() - c0) * 1000.0 / len(images)  # all threads: what it costs the machine
    ts.sort()
    return {"ms_median": statistics.median(ts), "ms_p90": ts[int(0.9 * (len(ts) - 1))], "cpu_ms": cpu, "n": len(ts)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/detector.onnx")
    ap.add_argument("--onnx", default=None, help="a YOLO-NAS / Ultralytics export to time through OnnxDetector")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    images = _images(args.n)
    rows: list[dict] = []
    model = Path(args.model) if Path(args.model).is_absolute() else REPO_ROOT / args.model
    if model.exists():
        for th in (1, 2):
            rows.append({"kind": "cnn", "detail": f"CenterNet, onnxruntime, {th} thread(s)", "threads": th,
                         **_time(CenterNetOnnxDetector(model, threads=th), images)})
    else:
        print(f"(no {model}: make it with `follower train detector --out models/detector.onnx`)")
    rows.append({"kind": "hog", "detail": "OpenCV HOG people detector, 2x upscale (not a CNN)", "threads": 1,
                 **_time(HogDetector(), images[: max(20, args.n // 4)], warm=2)})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.onnx) if args.onnx else _ultralytics_const(Path(tmp) / "ultra.onnx")
        det = OnnxDetector(path, threads=1)
        what = f"{path.name}" if args.onnx else "constant [1,84,8400] graph: letterbox+decode+NMS only"
        rows.append({"kind": "onnx", "detail": f"{det.format}: {what}", "threads": 1, **_time(det, images)})
    load = os.getloadavg()[0]
    print(f"{'kind':6} {'thr':>3} {'ms median':>10} {'ms p90':>8} {'cpu ms':>7}  detail")
    for r in rows:
        print(f"{r['kind']:6} {r['threads']:>3} {r['ms_median']:>10.2f} {r['ms_p90']:>8.2f} {r['cpu_ms']:>7.2f}  {r['detail']}")
    print(f"({os.cpu_count()} cores, load average {load:.1f}: wall times grow with other work; cpu ms is per image, all threads)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "cpu_count": os.cpu_count(), "load_average": load}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
