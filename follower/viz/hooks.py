"""What the CLI calls: attach the optional loggers to a run, convert a recording. Imports rerun /
mcap only here, only when asked, and turns a missing extra into one line with the fix."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from follower.errors import ConfigError, warn

INSTALL = "install the viz extra: pip install -e '.[viz]' (rerun-sdk, mcap)"


def _need(module: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise ConfigError(f"{module} is not installed; {INSTALL}")


def _check_suffix(path: Path, suffix: str, option: str) -> Path:
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise ConfigError(f"{option} must name a {suffix} file, got {path}")
    if path.is_dir():
        raise ConfigError(f"{option} {path} is a directory")
    return path


def attach_loggers(app: Any, rerun: bool = False, rerun_save: Path | None = None, record_mcap: Path | None = None) -> list[Any]:
    """Attach the asked-for loggers to a set-up app; returns them (call ``close()`` on each at the end)."""
    out: list[Any] = []
    if rerun or rerun_save is not None:
        _need("rerun")
        if rerun_save is not None:
            rerun_save = _check_suffix(rerun_save, ".rrd", "--rerun-save")
        # lazy: rerun is optional (viz extra)
        from follower.viz.rerun_log import RerunLogger

        out.append(RerunLogger(save=rerun_save, spawn=rerun).attach(app))
    if record_mcap is not None:
        _need("mcap")
        # lazy: mcap is optional (viz extra)
        from follower.viz.mcap_log import McapLogger

        out.append(McapLogger(_check_suffix(record_mcap, ".mcap", "--record-mcap")).attach(app))
    return out


def close_all(loggers: list[Any]) -> None:
    for lg in loggers:
        try:
            lg.close()
        except Exception as e:  # one writer failing must not lose the other's file
            warn(f"closing {type(lg).__name__}: {e}", key=f"viz-close-{id(lg)}")


def convert(directory: Path, rerun_save: Path | None = None, mcap: Path | None = None) -> list[str]:
    """``follower replay DIR --rerun-save F.rrd --mcap F.mcap``: one line per file written."""
    lines = []
    if rerun_save is not None:
        _need("rerun")
        from follower.viz.rerun_log import convert_recording  # lazy: rerun is optional

        p, n, k = convert_recording(directory, _check_suffix(rerun_save, ".rrd", "--rerun-save"))
        lines.append(f"wrote {p} ({n} ticks, {k} images)")
    if mcap is not None:
        _need("mcap")
        # lazy: mcap is optional
        from follower.viz.mcap_log import convert_recording as to_mcap

        p, n, k = to_mcap(directory, _check_suffix(mcap, ".mcap", "--mcap"))
        lines.append(f"wrote {p} ({n} ticks, {k} images)")
    return lines
