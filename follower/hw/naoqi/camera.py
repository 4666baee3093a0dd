"""One NAOqi camera: a grabber thread keeps its newest decoded frame.

The camera knows its robot only through :class:`CameraLink` (fetch an image, am I still
running, where and when was this frame taken), so it never touches the robot's internals.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol

from follower.errors import FrameError, RobotConnectionError
from follower.hw.base import Camera
from follower.hw.naoqi.images import decode_image, image_key
from follower.hw.naoqi.qicalls import SoftFailure
from follower.types import CameraInfo, Frame

log = logging.getLogger(__name__)


class CameraLink(Protocol):
    """What a camera needs from the robot that owns it."""

    url: str  # redacted, for messages

    def fetch_image(self, handle: str) -> Any:
        """``getImageRemote(handle)``: the array or None; RobotConnectionError once the robot is
        lost, SoftFailure on a remote error over a live connection."""

    def running(self) -> bool:
        """False once the robot is disconnecting or lost: the grabber ends."""

    def wait(self, timeout_s: float) -> None:
        """Sleep, returning early when the robot starts disconnecting."""

    def check(self) -> None:
        """Raise RobotConnectionError once the robot is lost."""

    def now(self) -> float:
        """The clock frames are stamped on."""

    def capture(self, stamp: float, t_recv: float) -> tuple[float, float, float]:
        """Robot image stamp + receive time -> (local capture time, head yaw, head pitch)."""


class NaoqiCamera(Camera):
    """One subscribed NAOqi camera whose newest decoded frame is kept by a grabber thread."""

    def __init__(self, link: CameraLink, info: CameraInfo, index: int, colorspace: int, depth: bool,
                 fps: float) -> None:
        self.info = info
        self.index = index
        self.colorspace = colorspace
        self.is_depth = depth
        self.fps = fps
        self.handle: str | None = None
        self.frames = 0  # accepted frames
        self.rejected = 0  # malformed buffers skipped
        self.errors = 0  # failed getImageRemote calls
        self._link = link
        self._latest: Frame | None = None
        self._last_stamp: float | None = None
        self._last_key: tuple | None = None  # header + buffer length of the last accepted image
        self._thread: threading.Thread | None = None

    @property
    def has_frame(self) -> bool:
        return self._latest is not None

    def read_latest(self, max_age_s: float | None = None) -> Frame | None:
        self._link.check()
        f = self._latest
        if f is None:
            return None
        if max_age_s is not None and self._link.now() - f.t > max_age_s:
            return None
        return f

    def start(self) -> threading.Thread:
        """Start the grabber thread (a daemon: a frozen robot cannot hold the process)."""
        self._thread = threading.Thread(target=self._grab_loop, name=f"naoqi-grab-{self.info.name}", daemon=True)
        self._thread.start()
        return self._thread

    def _grab_loop(self) -> None:
        link = self._link
        period = 1.0 / self.fps
        next_t = started = time.monotonic()
        while link.running():
            try:
                img = link.fetch_image(self.handle or "")
            except RobotConnectionError:
                return
            except SoftFailure as e:
                self.errors += 1
                if self.frames == 0 and time.monotonic() - started < 3.0:
                    log.debug("%s camera: no image yet (%s)", self.info.name, e)
                elif self.errors <= 3 or self.errors % 100 == 0:
                    log.warning("%s camera: getImageRemote failed (%s); retrying", self.info.name, e)
                img = None
            t_recv = time.monotonic()
            if img is not None:  # NAOqi answers None while it has no image
                self._accept(img, t_recv)
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                next_t = now
            link.wait(max(0.0, next_t - now))

    def _accept(self, img: Any, t_recv: float) -> None:
        key = image_key(img)
        if key is not None and key == self._last_key:
            return  # the robot answers with its latest image: skip one we already hold before decoding
        try:
            image, stamp = decode_image(img, self.is_depth, self.info.width, self.info.height)
        except FrameError as e:
            self.rejected += 1
            if self.rejected <= 5 or self.rejected % 100 == 0:
                log.warning("rejected a malformed %s frame from %s (%d so far): %s",
                            self.info.name, self._link.url, self.rejected, e)
            return
        if stamp == self._last_stamp:
            return  # the robot has no newer image (or its camera stalled): keep the old frame's age
        self._last_stamp = stamp
        self._last_key = key
        t, yaw, pitch = self._link.capture(stamp, t_recv)
        self._latest = Frame(image=image, t=t, seq=self.frames, camera=self.info.name, head_yaw=yaw, head_pitch=pitch)
        self.frames += 1
