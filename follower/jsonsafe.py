"""JSON that every reader accepts: no bare ``NaN`` / ``Infinity`` (they become ``null``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def clean(v: Any) -> Any:
    """``v`` with non-finite floats replaced by None, numpy scalars/arrays and tuples made plain."""
    if isinstance(v, bool) or v is None or isinstance(v, (int, str)):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [clean(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    tolist = getattr(v, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return clean(tolist())
    return v


def dumps(v: Any, **kw: Any) -> str:
    """``json.dumps`` of :func:`clean` ``(v)``, refusing NaN if anything slipped through."""
    return json.dumps(clean(v), allow_nan=False, **kw)


def write(v: Any, path: Path) -> None:
    """:func:`dumps` ``(v)`` to ``path`` (its folder made), one object per file, newline-ended."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(v, indent=2) + "\n", encoding="utf-8")  # NaN -> null: valid JSON
