"""The flight recorder: one JSON line per tick, readable after a crash or a SIGKILL.

A recording is a directory::

    meta.json      profile dump, scenario, seed, version, start time (rewritten atomically)
    ticks.jsonl    one snapshot (follower.view.snapshot) per tick, one line each
    frames/        optional downscaled RGB frames, ``<tick>.jpg``, written under a temp name
                   and renamed, so a frame file is whole or absent

Each tick's line goes to the file in one ``os.write`` on an ``O_APPEND`` descriptor: a killed
process leaves every completed tick in the kernel's page cache (only power loss needs fsync,
which ``fsync_every`` adds). A reader drops a torn last line.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from follower import __version__
from follower.behaviors import keys
from follower.config import Profile
from follower.errors import FollowerError
from follower.view import Snapshotter, snapshot

TICKS = "ticks.jsonl"
META = "meta.json"
FRAMES = "frames"
FORMAT = 1

log = logging.getLogger(__name__)


class RecordingError(FollowerError):
    """A recording directory is missing, unreadable or not a recording."""


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _jsonable(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


class Recorder:
    """Appends one snapshot per tick to ``out_dir``; append to ``FollowerApp.on_tick`` (or :meth:`attach`).

    ``frames_every`` > 0 also saves every N-th tick's RGB frame, scaled by ``frame_scale``.
    """

    def __init__(
        self,
        out_dir: Path,
        profile: Profile,
        frames_every: int = 0,
        frame_scale: float = 0.5,
        fsync_every: int = 0,
        overwrite: bool = False,
        scenario: Any = None,
        seed: int | None = None,
    ) -> None:
        if frames_every < 0:
            raise RecordingError(f"--record-frames must be >= 0, got {frames_every}")
        if not 0.05 <= frame_scale <= 1.0:
            raise RecordingError(f"frame scale must be in [0.05, 1], got {frame_scale}")
        self.dir = Path(out_dir)
        if self.dir.exists() and not self.dir.is_dir():
            raise RecordingError(f"cannot record into {self.dir}: it is a file")
        ticks = self.dir / TICKS
        if ticks.exists() and not overwrite:
            raise RecordingError(f"{self.dir} already holds a recording; choose a new directory or remove it")
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            if overwrite:
                for f in (ticks, self.dir / META):
                    f.unlink(missing_ok=True)
                if (self.dir / FRAMES).is_dir():
                    for f in (self.dir / FRAMES).iterdir():
                        f.unlink()
            if frames_every:
                (self.dir / FRAMES).mkdir(exist_ok=True)
            self._fd: int | None = os.open(ticks, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as e:
            raise RecordingError(f"cannot record into {self.dir}: {e.strerror or e}") from None
        self.profile = profile
        self.frames_every = int(frames_every)
        self.frame_scale = float(frame_scale)
        self.fsync_every = int(fsync_every)
        self.ticks = 0
        self.frames = 0
        self.bytes = 0
        self._attached: Any = None
        self.failed: str | None = None  # why recording stopped early, if it did
        self.meta: dict[str, Any] = {
            "format": FORMAT,
            "version": _version(),
            "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
            "profile": profile.model_dump(mode="json"),
            "scenario": _jsonable(scenario),
            "seed": seed,
            "backend": profile.robot.backend,
            "control_rate_hz": profile.control_rate_hz,
            "camera": [profile.camera.width, profile.camera.height],
            "frames_every": self.frames_every,
            "frame_scale": self.frame_scale,
        }
        self._write_meta()

    def _write_meta(self) -> None:
        _atomic_write(self.dir / META, (json.dumps(self.meta, indent=1) + "\n").encode())

    def attach(self, app: Any) -> Recorder:
        """Record ``app`` from its next tick: hooks the snapshot in before the first tick, joins on_tick."""
        Snapshotter.of(app)
        self._note_app(app)
        if self not in app.on_tick:
            app.on_tick.append(self)
        return self

    def _note_app(self, app: Any) -> None:
        if self._attached is app:
            return
        self._attached = app
        robot = app.robot
        self.meta["scenario"] = _jsonable(getattr(robot, "scenario", self.meta["scenario"]))
        seed = getattr(robot, "seed", self.meta["seed"])
        self.meta["seed"] = seed if isinstance(seed, int) else self.meta["seed"]
        self.meta["tree"] = [[n.name, type(n).__name__, [c.name for c in n.children]] for n in app.tree.root.iterate()]
        self._write_meta()

    def __call__(self, app: Any) -> None:
        if self._fd is None:
            return
        try:
            self._note_app(app)
            s = snapshot(app)
            if self.frames_every and self.ticks % self.frames_every == 0:
                name = self._save_frame(app, int(s["i"]))
                if name is not None:
                    s["frame"] = name
            self.write(s)
        except OSError as e:  # disk full, directory gone: the robot keeps going, the recording stops
            self.failed = f"{e.strerror or e}"
            log.warning("recording to %s stopped after %d ticks: %s", self.dir, self.ticks, self.failed)
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def write(self, s: dict[str, Any]) -> None:
        """Append one tick (any JSON-able dict) as one line, in one write."""
        if self._fd is None:
            raise RecordingError(f"recording {self.dir} is closed")
        line = (json.dumps(s, separators=(",", ":"), allow_nan=False) + "\n").encode()
        view = memoryview(line)
        while view:  # a regular file takes it in one go; loop only for the pathological case
            n = os.write(self._fd, view)
            view = view[n:]
        self.ticks += 1
        self.bytes += len(line)
        if self.fsync_every and self.ticks % self.fsync_every == 0:
            os.fsync(self._fd)

    def _save_frame(self, app: Any, i: int) -> str | None:
        frame = app.blackboard(keys.RGB_FRAME)
        if frame is None:
            return None
        img = np.ascontiguousarray(frame.image)
        if self.frame_scale != 1.0:
            h, w = img.shape[:2]
            size = (max(1, round(w * self.frame_scale)), max(1, round(h * self.frame_scale)))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            return None
        name = f"{FRAMES}/{i:08d}.jpg"
        _atomic_write(self.dir / name, buf.tobytes())
        self.frames += 1
        return name

    def close(self) -> None:
        """Flush to disk and note a clean end in meta.json. Safe to call twice."""
        if "ended" in self.meta:
            return
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            except OSError:
                pass
            finally:
                os.close(self._fd)
                self._fd = None
        self.meta["ended"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")
        self.meta["ticks"] = self.ticks
        self.meta["frames"] = self.frames
        if self.failed:
            self.meta["failed"] = self.failed
        try:
            self._write_meta()
        except OSError as e:
            log.warning("could not finish %s: %s", self.dir / META, e.strerror or e)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _version() -> str:
    return __version__


# the fixed-length vectors, expanded into named columns by to_dataframe()
VECTORS = {
    "cmd": ("vx", "vy", "vtheta", "head_yaw", "head_pitch"),
    "action": ("vx", "vy", "vtheta", "head_yaw", "head_pitch"),
    "state": ("vx", "vy", "vtheta", "head_yaw", "head_pitch"),
    "obs": tuple(f"o{k}" for k in range(8)),
}


@dataclass
class Recording:
    """A recording read back: ``meta`` (meta.json) and ``ticks`` (one dict per complete tick)."""

    path: Path
    meta: dict[str, Any]
    ticks: list[dict[str, Any]]
    truncated: bool = False  # the last line was torn (the process was killed mid-write)
    bad_lines: list[int] = field(default_factory=list)  # unreadable lines skipped (1-based)

    @property
    def clean_end(self) -> bool:
        """True when the recorder was closed (not killed)."""
        return "ended" in self.meta

    @property
    def profile(self) -> Profile:
        try:
            return Profile.model_validate(self.meta["profile"])
        except Exception as e:
            raise RecordingError(f"{self.path}: meta.json's profile is not valid for this version: {str(e).splitlines()[0]}") from None

    def frame(self, tick: dict[str, Any]) -> np.ndarray | None:
        """The recorded RGB frame of ``tick`` (H×W×3 uint8), or None."""
        name = tick.get("frame")
        if not name:
            return None
        img = cv2.imread(str(self.path / name), cv2.IMREAD_COLOR)
        return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def column(self, key: str) -> np.ndarray:
        """One field over all ticks as a float array (NaN where missing), e.g. ``column("t")``."""
        out = []
        for s in self.ticks:
            v = s.get(key)
            out.append(np.nan if v is None else v)
        try:
            return np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError):
            return np.asarray(out, dtype=object)

    def to_dataframe(self):
        """A pandas DataFrame, one row per tick; nested dicts flattened (``status.Track``),
        fixed vectors expanded (``cmd.vx``, ``obs.o3``, ``pose.distance``)."""
        import pandas as pd  # lazy: pandas is optional at run time

        rows = []
        for s in self.ticks:
            r = dict(s)
            for key, names in VECTORS.items():
                v = r.pop(key, None)
                for k, n in enumerate(names):
                    r[f"{key}.{n}"] = v[k] if isinstance(v, list) and k < len(v) else None
            rows.append(r)
        df = pd.json_normalize(rows)
        return df.set_index("i", drop=False) if "i" in df.columns else df


def load_recording(path: Path | str) -> Recording:
    """Read a recording directory; tolerates a torn last line (a killed recorder)."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"no recording at {p}")
    if not p.is_dir():
        raise RecordingError(f"{p} is not a recording directory")
    meta_path, ticks_path = p / META, p / TICKS
    if not meta_path.is_file() or not ticks_path.is_file():
        raise RecordingError(f"{p} is not a recording (needs {META} and {TICKS}; record with `follower run --record {p}`)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("not an object")
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise RecordingError(f"{meta_path} is unreadable: {e}") from None
    fmt = meta.get("format", FORMAT)
    if isinstance(fmt, str) and fmt.strip().isdigit():  # "1": read as 1 (follower.replay warns)
        fmt = int(fmt.strip())
    if not isinstance(fmt, int) or isinstance(fmt, bool):
        raise RecordingError(f"{meta_path}: format must be an integer (this version reads {FORMAT}), got {fmt!r}")
    if fmt > FORMAT:
        raise RecordingError(f"{p} was recorded in format {meta.get('format')}; this version reads format {FORMAT}")
    try:
        data = ticks_path.read_bytes()
    except OSError as e:
        raise RecordingError(f"{ticks_path} is unreadable: {e.strerror or e}") from None
    lines = data.split(b"\n")
    torn = lines.pop()  # after the last newline: empty, or a line the kill interrupted
    truncated = bool(torn.strip())
    ticks: list[dict[str, Any]] = []
    bad: list[int] = []
    for n, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            s = json.loads(raw)
        except ValueError:
            s = None
        if isinstance(s, dict):
            ticks.append(s)
        else:
            bad.append(n)
    if truncated:  # a torn last line can still parse if only its newline was lost
        try:
            s = json.loads(torn)
            if isinstance(s, dict):
                ticks.append(s)
                truncated = False
        except ValueError:
            pass
    return Recording(p, meta, ticks, truncated=truncated, bad_lines=bad)


__all__ = ["Recorder", "Recording", "RecordingError", "load_recording"]
