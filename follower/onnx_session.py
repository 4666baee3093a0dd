"""Loading an ONNX model for inference: one place for the session options and the errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from follower.errors import ModelFileError


def load_session(path: Path, what: str, command: str, threads: int = 1) -> Any:
    """An onnxruntime session, or a one-line ModelFileError naming the file and how to make it.

    One intra-op thread is the default: for this project's small models it was the fastest on
    2 shared cores.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{what} model file not found: {path} (make it with `{command}`)")
    import onnxruntime as ort  # lazy: heavy; only when a model loads

    so = ort.SessionOptions()
    so.intra_op_num_threads = max(1, int(threads))
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own Fail/InvalidGraph/... types
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ModelFileError(f"cannot read {what} model {path} ({first[:120]}); regenerate it with `{command}`") from None
