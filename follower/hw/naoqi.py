"""The NAOqi backend: a Pepper driven over the network through ``qi`` (libqi, Python 3).

Everything the app calls returns at once: camera frames are pulled by one grabber thread per
camera (the paper's continuous stream), the robot's state by a poller thread, and base/head
commands go out on a sender thread where the newest command replaces one still waiting. So a
slow or stalled robot shows up as *old* frames and state, which the tree's safety checks turn
into a stopped base, never as a blocked control loop.

Clocks: :meth:`NaoqiRobot.now` is this computer's monotonic clock. Image timestamps (the
robot's wall clock) are mapped onto it exactly when both wall clocks agree, else through the
smallest observed ``receive time - stamp`` (see ``_ClockMap``); head angles at capture are
interpolated from the poller's recent ``getAngles`` readings.

Failures: a lost session (``disconnected`` signal), a call that fails on a dead socket, or a
call the robot does not answer within ``call_timeout_s`` mark the robot lost. We then try to
stop the base (over the old session if it still answers, else over a fresh connection made
within ``rescue_timeout_s``, 1.2 s), and every later call raises :class:`RobotConnectionError` with one
line naming the robot URL. Malformed images are logged and skipped. Credentials for
``tcps://`` come from ``FOLLOWER_NAOQI_USER`` / ``FOLLOWER_NAOQI_PASSWORD`` /
``FOLLOWER_NAOQI_TOKEN`` or ``robot.credentials_file`` and are never printed or logged.
"""

from __future__ import annotations

import bisect
import collections
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from follower.config import Profile
from follower.errors import ConfigError, FrameError, RobotConnectionError
from follower.hw.base import Camera, Robot, SpeechHandle
from follower.types import CameraInfo, Command, Frame, RobotState

log = logging.getLogger(__name__)

K_TOP_CAMERA, K_DEPTH_CAMERA = 0, 2
RESOLUTIONS = {(160, 120): 0, (320, 240): 1, (640, 480): 2, (1280, 960): 3}
K_RGB, K_BGR, K_DEPTH, K_RAW_DEPTH = 11, 13, 17, 23
TACTILE_EVENTS = ("FrontTactilTouched", "MiddleTactilTouched", "RearTactilTouched")
HEAD_JOINTS = ["HeadYaw", "HeadPitch"]
HEAD_MAX_SPEED = 7.0  # rad/s behind fractionMaxSpeed = 1 (Pepper's head joints)


# --------------------------------------------------------------------------- decoding
def decode_image(img: Any, depth: bool, width: int | None = None, height: int | None = None) -> tuple[np.ndarray, float]:
    """``getImageRemote``'s result -> (image, robot timestamp in s); raises :class:`FrameError`.

    RGB: H×W×3 uint8 (kRGB, or kBGR converted). Depth: H×W float32 metres from 16-bit
    little-endian millimetres (kDepth / kRawDepth), 0 = no measurement.
    """
    if not isinstance(img, (list, tuple)) or len(img) < 7:
        raise FrameError(f"expected the 12-field image array, got {type(img).__name__}"
                         f"{'' if not isinstance(img, (list, tuple)) else f' of {len(img)} fields'}")
    try:
        w, h, layers, cs, sec, usec = (int(v) for v in img[:6])
    except (TypeError, ValueError):
        raise FrameError("image header fields are not integers") from None
    buf = img[6]
    if isinstance(buf, str):
        raise FrameError("image buffer arrived as a string (the server did not declare a binary return type)")
    if not isinstance(buf, (bytes, bytearray, memoryview)):
        raise FrameError(f"image buffer has type {type(buf).__name__}")
    if width is not None and (w, h) != (width, height):
        raise FrameError(f"image is {w}x{h}, expected {width}x{height}")
    if w <= 0 or h <= 0:
        raise FrameError(f"image size {w}x{h}")
    if depth:
        if layers != 2 or cs not in (K_DEPTH, K_RAW_DEPTH):
            raise FrameError(f"depth image has {layers} layers in colour space {cs}, expected 2 in kDepthColorSpace (17)")
        if len(buf) != w * h * 2:
            raise FrameError(f"depth buffer has {len(buf)} bytes, expected {w * h * 2} for {w}x{h}x2")
        mm = np.frombuffer(buf, dtype="<u2").reshape(h, w)
        out = mm.astype(np.float32) * np.float32(0.001)
    else:
        if layers != 3 or cs not in (K_RGB, K_BGR):
            raise FrameError(f"RGB image has {layers} layers in colour space {cs}, expected 3 in kRGBColorSpace (11)")
        if len(buf) != w * h * 3:
            raise FrameError(f"RGB buffer has {len(buf)} bytes, expected {w * h * 3} for {w}x{h}x3")
        out = np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)
        out = np.ascontiguousarray(out[..., ::-1]) if cs == K_BGR else out.copy()
    return out, sec + usec * 1e-6


# --------------------------------------------------------------------------- credentials
@dataclass(frozen=True)
class _Credentials:
    user: str
    token: str

    def __repr__(self) -> str:  # never show secrets, even in a traceback
        return "_Credentials(<hidden>)"


def _read_credentials_file(path: Path) -> dict[str, str]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"robot.credentials_file: cannot read {path}: {e.__class__.__name__}") from None
    except yaml.YAMLError:
        raise ConfigError(f"robot.credentials_file: {path} is not YAML (expected user:, password: or token:)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"robot.credentials_file: {path} must map user/password/token to values")
    return {k: str(v) for k, v in data.items() if k in ("user", "password", "token") and v is not None}


def resolve_credentials(url: str, credentials_file: str | None, profile: Profile | None = None,
                        env: dict[str, str] | None = None) -> _Credentials | None:
    """Credentials for ``tcps://`` (None for plain ``tcp://``); environment wins over the file."""
    env = os.environ if env is None else env
    parts = urlsplit(url)
    if parts.scheme != "tcps":
        return None
    vals: dict[str, str] = {}
    if credentials_file:
        p = profile.resolve(credentials_file) if profile is not None else Path(credentials_file).expanduser()
        vals.update(_read_credentials_file(p))
    if parts.username:
        vals["user"] = parts.username
    if parts.password:
        vals["password"] = parts.password
    for key, name in (("user", "FOLLOWER_NAOQI_USER"), ("password", "FOLLOWER_NAOQI_PASSWORD"), ("token", "FOLLOWER_NAOQI_TOKEN")):
        if env.get(name):
            vals[key] = env[name]
    secret = vals.get("token") or vals.get("password")
    if not secret:
        raise RobotConnectionError(
            f"{redact_url(url)} needs credentials: set FOLLOWER_NAOQI_USER and FOLLOWER_NAOQI_PASSWORD "
            "(or FOLLOWER_NAOQI_TOKEN), or robot.credentials_file"
        )
    return _Credentials(vals.get("user", "nao"), secret)


def redact_url(url: str) -> str:
    """The URL without any ``user:password@`` part, for messages."""
    parts = urlsplit(url)
    if parts.username or parts.password:
        host = parts.hostname or ""
        port = f":{parts.port}" if parts.port else ""
        return f"{parts.scheme}://{host}{port}{parts.path}"
    return url


def _plain_url(url: str) -> str:
    """The URL qi connects to (userinfo removed: qi does not take it)."""
    return redact_url(url)


class _Authenticator:
    def __init__(self, creds: _Credentials) -> None:
        self._creds = creds

    def initialAuthData(self) -> dict[str, str]:  # noqa: N802 (qi's name)
        return {"user": self._creds.user, "token": self._creds.token}


class _AuthenticatorFactory:
    def __init__(self, creds: _Credentials) -> None:
        self._creds = creds

    def newAuthenticator(self) -> _Authenticator:  # noqa: N802 (qi's name)
        return _Authenticator(self._creds)


# --------------------------------------------------------------------------- helpers
class _QiSpeech(SpeechHandle):
    def __init__(self, future: Any | None) -> None:
        self._future = future

    def done(self) -> bool:
        if self._future is None:
            return True
        try:
            return bool(self._future.isFinished())
        except RuntimeError:
            return True


class _ClockMap:
    """Robot image stamps -> local monotonic time.

    NAOqi stamps images with the robot's wall clock. If that agrees with ours (NTP, or the
    virtual Pepper on this machine), the smallest ``receive - stamp`` is a plausible latency
    (-20 ms .. 250 ms) and stamps map exactly through our wall clock, so ages include the
    robot's own pipeline delay. Otherwise the smallest ``receive - stamp`` itself is taken as
    the offset (ages then exclude the smallest delay), leaking upward by 1 ms/s so a clock
    step on the robot is forgotten within seconds.
    """

    LEAK = 1e-3
    SYNCED = (-0.02, 0.25)

    def __init__(self) -> None:
        self._offset: float | None = None
        self._last = 0.0
        self._lock = threading.Lock()
        self.synced: bool | None = None

    def to_local(self, stamp: float, t_recv: float) -> float:
        with self._lock:
            sample = t_recv - stamp
            if self._offset is None:
                self._offset = sample
            else:
                self._offset = min(sample, self._offset + self.LEAK * max(0.0, t_recv - self._last))
            self._last = t_recv
            wall_to_mono = time.monotonic() - time.time()
            lat = self._offset - wall_to_mono  # smallest delay if the robot's clock were ours
            synced = self.SYNCED[0] <= lat <= self.SYNCED[1]
            if synced != self.synced:
                self.synced = synced
                log.info("robot clock %s", "agrees with ours: exact frame ages" if synced else
                         f"differs from ours by {lat:+.3f} s: frame ages exclude the smallest transfer delay "
                         "(sync both clocks with NTP for exact ages)")
            return min(stamp + (wall_to_mono if synced else self._offset), t_recv)


class _HeadHistory:
    """Recent measured head angles, interpolated at a frame's capture time."""

    def __init__(self, maxlen: int = 64) -> None:
        self._t: collections.deque[float] = collections.deque(maxlen=maxlen)
        self._v: collections.deque[tuple[float, float]] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, t: float, yaw: float, pitch: float) -> None:
        with self._lock:
            self._t.append(t)
            self._v.append((yaw, pitch))

    def at(self, t: float) -> tuple[float, float]:
        with self._lock:
            if not self._t:
                return 0.0, 0.0
            ts = list(self._t)
            i = bisect.bisect_left(ts, t)
            if i <= 0:
                return self._v[0]
            if i >= len(ts):
                return self._v[-1]
            t0, t1 = ts[i - 1], ts[i]
            a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
            (y0, p0), (y1, p1) = self._v[i - 1], self._v[i]
            return y0 + a * (y1 - y0), p0 + a * (p1 - p0)


class NaoqiCamera(Camera):
    """One subscribed NAOqi camera whose newest decoded frame is kept by a grabber thread."""

    def __init__(self, robot: NaoqiRobot, info: CameraInfo, index: int, colorspace: int, depth: bool) -> None:
        self.info = info
        self.index = index
        self.colorspace = colorspace
        self.is_depth = depth
        self.handle: str | None = None
        self.frames = 0  # accepted frames
        self.rejected = 0  # malformed buffers skipped
        self.errors = 0  # failed getImageRemote calls
        self._robot = robot
        self._latest: Frame | None = None
        self._last_stamp: float | None = None
        self._last_key: tuple | None = None  # header + buffer length of the last accepted image
        self._thread: threading.Thread | None = None

    def read_latest(self, max_age_s: float | None = None) -> Frame | None:
        self._robot._check()
        f = self._latest
        if f is None:
            return None
        if max_age_s is not None and self._robot.now() - f.t > max_age_s:
            return None
        return f

    def _start(self) -> None:
        self._thread = threading.Thread(target=self._grab_loop, name=f"naoqi-grab-{self.info.name}", daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        r = self._robot
        period = 1.0 / r.profile.camera.fps
        next_t = started = time.monotonic()
        while not r._stopping.is_set() and r._lost is None:
            try:
                img = r._call("ALVideoDevice", "getImageRemote", self.handle, soft=True)
            except RobotConnectionError:
                return
            except _SoftFailure as e:
                self.errors += 1
                if self.frames == 0 and time.monotonic() - started < 3.0:
                    log.debug("%s camera: no image yet (%s)", self.info.name, e)
                elif self.errors <= 3 or self.errors % 100 == 0:
                    log.warning("%s camera: getImageRemote failed (%s); retrying", self.info.name, e)
                img = None
            t_recv = time.monotonic()
            if img is not None:  # a real robot answers None while it has no image
                self._accept(img, t_recv)
            next_t += period
            now = time.monotonic()
            if next_t < now - period:
                next_t = now
            r._stopping.wait(max(0.0, next_t - now))

    def _accept(self, img: Any, t_recv: float) -> None:
        r = self._robot
        try:  # the robot answers with its latest image: skip one we already hold before decoding
            if (isinstance(img, (list, tuple)) and len(img) >= 7 and self._last_key is not None
                    and (*(int(v) for v in img[:6]), len(img[6])) == self._last_key):
                return
        except (TypeError, ValueError):
            pass
        try:
            image, stamp = decode_image(img, self.is_depth, self.info.width, self.info.height)
        except FrameError as e:
            self.rejected += 1
            if self.rejected <= 5 or self.rejected % 100 == 0:
                log.warning("rejected a malformed %s frame from %s (%d so far): %s", self.info.name, r.url, self.rejected, e)
            return
        if stamp == self._last_stamp:
            return  # the robot has no newer image (or its camera stalled): keep the old frame's age
        self._last_stamp = stamp
        self._last_key = (*(int(v) for v in img[:6]), len(img[6]))
        t = r._clock.to_local(stamp, t_recv)
        yaw, pitch = r._head.at(t)
        self._latest = Frame(image=image, t=t, seq=self.frames, camera=self.info.name, head_yaw=yaw, head_pitch=pitch)
        self.frames += 1


_STOP = Command()  # sentinel on the sender queue: send stopMove (compared by identity)


class _SoftFailure(Exception):
    """A call failed but the connection is alive (e.g. no image yet); the caller may retry."""


# --------------------------------------------------------------------------- the robot
class NaoqiRobot(Robot):
    """A Pepper (real or the virtual one) over NAOqi at ``profile.robot.url``."""

    def __init__(self, profile: Profile, url: str | None = None, call_timeout_s: float = 2.0,
                 connect_timeout_s: float = 5.0, state_rate_hz: float = 30.0, rescue_timeout_s: float = 1.2) -> None:
        self.profile = profile
        self.limits = profile.limits
        self._raw_url = url or profile.robot.url
        self.url = redact_url(self._raw_url)
        if urlsplit(self._raw_url).scheme not in ("tcp", "tcps"):
            raise ConfigError(f"robot.url must look like tcp://HOST:9559 or tcps://HOST:9503, got '{self.url}'")
        self.call_timeout_s = call_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.state_rate_hz = state_rate_hz
        self.rescue_timeout_s = rescue_timeout_s  # reconnect budget for the stop after a lost connection
        cam = profile.camera
        if (cam.width, cam.height) not in RESOLUTIONS:
            raise ConfigError(f"camera: NAOqi serves 160x120, 320x240, 640x480 or 1280x960, not {cam.width}x{cam.height}")
        self._rgb = NaoqiCamera(self, CameraInfo("top", cam.width, cam.height, cam.rgb_hfov_deg, cam.rgb_vfov_deg),
                                K_TOP_CAMERA, K_RGB, depth=False)
        self._depth = NaoqiCamera(self, CameraInfo("depth", cam.width, cam.height, cam.depth_hfov_deg, cam.depth_vfov_deg),
                                  K_DEPTH_CAMERA, K_DEPTH, depth=True)
        self._session: Any = None
        self._svc: dict[str, Any] = {}
        self._tactile_subs: list[Any] = []
        self._touched = threading.Event()
        self._state: RobotState | None = None
        self._clock = _ClockMap()
        self._head = _HeadHistory()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._send_cv = threading.Condition()
        self._pending: Command | None = None
        self._send_lock = threading.Lock()  # orders moves and stops on the wire
        self._lost: str | None = None
        self._lost_lock = threading.Lock()
        self._rescue_done = threading.Event()
        self._rescue_result = ""
        self._restore: dict[str, Any] = {}
        self._truth: dict[str, Any] | None = None
        self._connected = False
        self._closed = False

    # ------------------------------------------------------------------ cameras, clock
    @property
    def rgb(self) -> Camera:
        return self._rgb

    @property
    def depth(self) -> Camera:
        return self._depth

    def now(self) -> float:
        """This computer's monotonic clock; frames are stamped on it (see the module docstring)."""
        return time.monotonic()

    # ------------------------------------------------------------------ connect
    def connect(self, first_frame_timeout_s: float = 3.0) -> None:
        """Connect, quiet autonomy, wake up, subscribe; returns once both cameras gave a frame
        (or after ``first_frame_timeout_s``, with a warning)."""
        import qi  # lazy: only this backend needs libqi

        qi.logging.setLevel(qi.logging.ERROR)
        creds = resolve_credentials(self._raw_url, self.profile.robot.credentials_file, self.profile)
        session = self._open_session(self.connect_timeout_s, creds)
        self._session = session
        try:
            for name in ("ALMotion", "ALVideoDevice"):
                self._svc[name] = self._service(session, name, self.connect_timeout_s)
            for name in ("ALTextToSpeech", "ALMemory", "ALAutonomousLife", "ALBasicAwareness"):
                try:
                    self._svc[name] = session.service(name)
                except RuntimeError:
                    log.warning("robot at %s has no %s service; going on without it", self.url, name)
            try:  # only the virtual Pepper has it: ground truth for metrics
                self._svc["FollowerSimControl"] = session.service("FollowerSimControl")
            except RuntimeError:
                pass
        except RuntimeError as e:
            session.close()
            raise RobotConnectionError(f"robot at {self.url} does not offer {name}: {_one_line(e)}") from None
        session.disconnected.connect(self._on_disconnected)
        try:
            self._start_up(first_frame_timeout_s)
        except BaseException:
            self.disconnect()  # restore what was changed; the caller need not call disconnect()
            raise
        log.info("connected to the robot at %s", self.url)

    def _start_up(self, first_frame_timeout_s: float) -> None:
        self._quiet_autonomy()
        self._call("ALMotion", "wakeUp", timeout=max(self.call_timeout_s, 10.0))
        self._call("ALMotion", "moveInit", timeout=max(self.call_timeout_s, 10.0))
        self._subscribe_tactile()
        for cam in (self._rgb, self._depth):
            res = RESOLUTIONS[(cam.info.width, cam.info.height)]
            cam.handle = self._call("ALVideoDevice", "subscribeCamera", f"follower_{cam.info.name}", cam.index, res,
                                    cam.colorspace, int(np.clip(round(self.profile.camera.fps), 1, 30)))
        self._poll_state()
        self._connected = True
        for target, name in ((self._state_loop, "naoqi-state"), (self._send_loop, "naoqi-send")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        for cam in (self._rgb, self._depth):
            cam._start()
            self._threads.append(cam._thread)  # type: ignore[arg-type]
        deadline = time.monotonic() + first_frame_timeout_s
        while time.monotonic() < deadline and self._lost is None and not (self._rgb._latest and self._depth._latest):
            time.sleep(0.01)
        self._check()
        if not (self._rgb._latest and self._depth._latest):
            log.warning("robot at %s: no camera frames within %g s of connecting", self.url, first_frame_timeout_s)

    @staticmethod
    def _service(session: Any, name: str, timeout_s: float) -> Any:
        """``session.service(name)``, waiting a little for a robot that is still registering it."""
        try:
            return session.service(name)
        except RuntimeError:
            session.waitForService(name, _async=True).value(int(timeout_s * 1000))
            return session.service(name)

    def _open_session(self, timeout_s: float, creds: _Credentials | None) -> Any:
        import qi

        s = qi.Session()
        if creds is not None:
            s.setClientAuthenticatorFactory(_AuthenticatorFactory(creds))
        try:
            s.connect(_plain_url(self._raw_url), _async=True).value(int(timeout_s * 1000))
        except RuntimeError as e:
            try:
                s.close()
            except RuntimeError:
                pass
            msg = _one_line(e)
            if "timeout" in msg.lower():
                msg = f"no answer within {timeout_s:g} s"
            raise RobotConnectionError(f"cannot reach the robot at {self.url}: {msg}") from None
        return s

    def _quiet_autonomy(self) -> None:
        """Autonomous life and basic awareness would turn the head and base on their own."""
        life, aware = self._svc.get("ALAutonomousLife"), self._svc.get("ALBasicAwareness")
        if aware is not None:
            try:
                self._restore["awareness"] = bool(_timed(aware.isEnabled, timeout_s=5.0))
                _timed(aware.setEnabled, False, timeout_s=5.0)
            except RuntimeError:
                self._restore.pop("awareness", None)
                try:  # NAOqi 2.1-2.4 API
                    _timed(aware.pauseAwareness, timeout_s=5.0)
                    self._restore["awareness_paused"] = True
                except RuntimeError as e:
                    log.warning("could not pause ALBasicAwareness: %s", _one_line(e))
        if life is not None:
            try:
                state = str(_timed(life.getState, timeout_s=5.0))
                self._restore["life"] = state
                if state != "disabled":
                    _timed(life.setState, "disabled", timeout_s=15.0)
            except RuntimeError as e:
                log.warning("could not disable ALAutonomousLife: %s", _one_line(e))

    def _restore_autonomy(self) -> None:
        life, aware = self._svc.get("ALAutonomousLife"), self._svc.get("ALBasicAwareness")
        try:
            if aware is not None and "awareness" in self._restore:
                _timed(aware.setEnabled, self._restore["awareness"], timeout_s=3.0)
            if aware is not None and self._restore.get("awareness_paused"):
                _timed(aware.resumeAwareness, timeout_s=3.0)
            if life is not None and self._restore.get("life") not in (None, "disabled"):
                _timed(life.setState, self._restore["life"], timeout_s=5.0)
        except RuntimeError as e:
            log.warning("could not restore autonomous life / awareness on %s: %s", self.url, _one_line(e))
        self._restore.clear()

    def _subscribe_tactile(self) -> None:
        mem = self._svc.get("ALMemory")
        if mem is None:
            return
        for ev in TACTILE_EVENTS:
            try:
                sub = mem.subscriber(ev)
                sub.signal.connect(self._on_tactile)
                self._tactile_subs.append(sub)  # keep the remote object alive
            except RuntimeError as e:
                log.warning("cannot subscribe to %s: %s", ev, _one_line(e))

    def _on_tactile(self, value: Any) -> None:
        try:
            if float(value) > 0.5:
                self._touched.set()
        except (TypeError, ValueError):
            pass

    # ------------------------------------------------------------------ calls and failures
    def _call(self, service: str, method: str, *args: Any, timeout: float | None = None, soft: bool = False) -> Any:
        """Call with a timeout. Dead socket / no answer -> lost (raises RobotConnectionError);
        a remote error on a live connection raises _SoftFailure if ``soft`` else marks lost."""
        if self._lost is not None:
            self._check()
        if self._closed or service not in self._svc:
            raise RobotConnectionError(f"robot at {self.url} is not connected")
        timeout = self.call_timeout_s if timeout is None else timeout
        try:
            fut = getattr(self._svc[service], method)(*args, _async=True)
            return fut.value(int(timeout * 1000))
        except RuntimeError as e:
            msg = _one_line(e)
            alive = self._alive(msg)
            if "timeout" in msg.lower() and alive:
                self._mark_lost(f"{service}.{method} got no answer within {timeout:g} s")
            elif not alive:
                self._mark_lost("connection lost")
            elif soft:
                raise _SoftFailure(msg) from None
            else:
                self._mark_lost(f"{service}.{method} failed: {msg}")
            self._check()

    def _alive(self, error: str) -> bool:
        """Is the connection still up after a call failed with ``error``?"""
        if any(m in error.lower() for m in _DEAD_CONNECTION):
            return False
        return self._session is not None and _is_connected(self._session)

    def _on_disconnected(self, reason: Any = None) -> None:
        if not self._stopping.is_set():
            self._mark_lost("connection lost")

    def _mark_lost(self, reason: str) -> None:
        with self._lost_lock:
            if self._lost is not None or self._closed:
                return
            self._lost = reason
        log.error("robot at %s: %s; stopping the base", self.url, reason)
        threading.Thread(target=self._rescue, name="naoqi-rescue", daemon=True).start()

    def _rescue(self) -> None:
        """Stop the base after a failure, all within ``rescue_timeout_s``: over the old session
        if it still answers, else over a fresh connection (a network blip)."""
        t0 = time.monotonic()
        deadline = t0 + self.rescue_timeout_s

        def left() -> float:
            return max(0.05, deadline - time.monotonic())

        try:
            with self._send_cv:
                self._pending = None
            if self._session is not None and _is_connected(self._session):
                if self._stop_over(self._svc.get("ALMotion"), min(0.5, left())):
                    self._rescue_result = "base stop sent"
                    return
            creds = None
            try:
                creds = resolve_credentials(self._raw_url, self.profile.robot.credentials_file, self.profile)
            except (RobotConnectionError, ConfigError):
                pass
            while time.monotonic() < deadline and not self._closed:
                try:
                    s = self._open_session(left(), creds)
                except RobotConnectionError:
                    time.sleep(0.05)
                    continue
                try:
                    ok = self._stop_over(self._service(s, "ALMotion", left()), left())
                except RuntimeError:
                    ok = False
                finally:
                    try:
                        s.close()
                    except RuntimeError:
                        pass
                if ok:
                    self._rescue_result = "base stop sent after reconnecting"
                    log.info("robot at %s: base stop sent %.2f s after the loss", self.url, time.monotonic() - t0)
                    return
            self._rescue_result = "base stop could not be sent"
            log.error("robot at %s: could not reach it to stop the base", self.url)
        finally:
            self._rescue_done.set()

    @staticmethod
    def _stop_over(motion: Any, timeout_s: float) -> bool:
        """stopMove then move(0, 0, 0), both within ``timeout_s``."""
        if motion is None:
            return False
        end = time.monotonic() + timeout_s
        try:
            motion.stopMove(_async=True).value(int(timeout_s * 1000))
        except RuntimeError:
            return False
        try:
            motion.move(0.0, 0.0, 0.0, _async=True).value(max(1, int((end - time.monotonic()) * 1000)))
        except RuntimeError:
            pass
        return True

    def _check(self) -> None:
        """Raise the one-line RobotConnectionError once the robot is lost (after the stop attempt)."""
        if self._lost is None:
            return
        self._rescue_done.wait(self.rescue_timeout_s + 0.5)
        result = self._rescue_result or "stopping the base"
        raise RobotConnectionError(f"lost the robot at {self.url}: {self._lost} ({result})")

    @property
    def lost(self) -> str | None:
        """Why the robot was lost, or None while it is fine (lets a loop check without a call)."""
        return self._lost

    # ------------------------------------------------------------------ state
    def _poll_state(self) -> None:
        t0 = time.monotonic()
        m = self._svc.get("ALMotion")
        if m is None:  # disconnected meanwhile
            return
        timeout_ms = int(self.call_timeout_s * 1000)
        try:
            fv = m.getRobotVelocity(_async=True)
            fa = m.getAngles(HEAD_JOINTS, True, _async=True)
            fp = m.getRobotPosition(True, _async=True)
            v, a, p = fv.value(timeout_ms), fa.value(timeout_ms), fp.value(timeout_ms)
        except RuntimeError as e:
            msg = _one_line(e)
            alive = self._alive(msg)
            if not alive:
                self._mark_lost("connection lost")
            elif "timeout" in msg.lower():
                self._mark_lost(f"ALMotion state calls got no answer within {self.call_timeout_s:g} s")
            else:
                self._mark_lost(f"ALMotion state calls failed: {msg}")
            self._check()
            return
        t = (t0 + time.monotonic()) / 2.0
        self._head.add(t, float(a[0]), float(a[1]))
        self._state = RobotState(t=t, vx=float(v[0]), vy=float(v[1]), vtheta=float(v[2]),
                                 head_yaw=float(a[0]), head_pitch=float(a[1]),
                                 x=float(p[0]), y=float(p[1]), theta=float(p[2]))

    def _state_loop(self) -> None:
        period = 1.0 / self.state_rate_hz
        ctl = self._svc.get("FollowerSimControl")
        while not self._stopping.wait(period) and self._lost is None:
            truth = ctl.truth(_async=True) if ctl is not None else None
            try:
                self._poll_state()
            except RobotConnectionError:
                return
            if truth is not None:
                try:
                    self._truth = dict(truth.value(int(self.call_timeout_s * 1000)))
                except RuntimeError:
                    pass

    def sim_truth(self) -> dict[str, Any] | None:
        """The virtual Pepper's latest ground truth (``FollowerSimControl.truth()``: t,
        target_distance (-1 if none), target_present, target_done, min_person_distance), polled
        with the state; None on a real robot. For run metrics only, never for control."""
        return self._truth

    def state(self) -> RobotState:
        """The newest polled state (``t`` on :meth:`now`'s clock says how fresh it is)."""
        self._check()
        if self._state is None:
            raise RobotConnectionError(f"robot at {self.url} is not connected")
        return self._state

    # ------------------------------------------------------------------ commands
    def _send(self, cmd: Command) -> None:
        self._check()
        if not self._connected:
            raise RobotConnectionError(f"robot at {self.url} is not connected")
        with self._send_cv:
            self._pending = cmd
            self._send_cv.notify()

    def _send_loop(self) -> None:
        frac = float(np.clip(self.limits.head_speed / HEAD_MAX_SPEED, 0.05, 1.0))
        stopped = False
        last_head: tuple[float, float] | None = None
        head_sent = 0.0
        while True:
            with self._send_cv:
                while self._pending is None and not self._stopping.is_set() and self._lost is None:
                    self._send_cv.wait(0.2)
                if self._stopping.is_set() or self._lost is not None:
                    return
                cmd, self._pending = self._pending, None
            try:
                with self._send_lock:
                    if self._stopping.is_set():
                        return
                    if cmd is _STOP:
                        if not stopped:  # one stop per stop, however often the loop asks
                            self._call("ALMotion", "stopMove")
                            self._call("ALMotion", "move", 0.0, 0.0, 0.0)  # also ends a moveToward
                            stopped = True
                        continue
                    if cmd.moving or not stopped:
                        self._call("ALMotion", "move", cmd.vx, cmd.vy, cmd.vtheta)
                        stopped = not cmd.moving
                    head = (cmd.head_yaw, cmd.head_pitch)
                    if head != last_head or time.monotonic() - head_sent > 0.5:
                        self._call("ALMotion", "setAngles", HEAD_JOINTS, list(head), frac)
                        last_head, head_sent = head, time.monotonic()
            except RobotConnectionError:
                return

    def stop(self) -> None:
        """Zero the base velocity: replaces any queued command, goes out at once on the sender
        thread (after a command already on the wire, so it cannot be overtaken). Never blocks."""
        self._check()
        if not self._connected:
            raise RobotConnectionError(f"robot at {self.url} is not connected")
        with self._send_cv:
            self._pending = _STOP
            self._send_cv.notify()

    def say(self, text: str) -> SpeechHandle:
        self._check()
        tts = self._svc.get("ALTextToSpeech")
        if tts is None:
            log.warning("robot at %s has no ALTextToSpeech; not saying: %s", self.url, text)
            return _QiSpeech(None)
        try:
            return _QiSpeech(tts.say(str(text), _async=True))
        except RuntimeError as e:
            log.warning("ALTextToSpeech.say failed: %s", _one_line(e))
            return _QiSpeech(None)

    def head_touched(self) -> bool:
        self._check()
        if self._touched.is_set():
            self._touched.clear()
            return True
        return False

    # ------------------------------------------------------------------ disconnect
    def disconnect(self) -> None:
        """Stop the base, unsubscribe the cameras, restore autonomy, close. Never raises."""
        if self._closed:
            return
        if self._lost is None and self._session is not None:
            try:
                with self._send_cv:
                    self._pending = None
                with self._send_lock:
                    self._stopping.set()
                    self._stop_over(self._svc.get("ALMotion"), 1.0)
            except RuntimeError:
                pass
        self._stopping.set()
        if self._lost is not None:
            self._rescue_done.wait(self.rescue_timeout_s + 0.5)
        with self._send_cv:
            self._send_cv.notify_all()
        deadline = time.monotonic() + 1.0
        for t in self._threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        if self._lost is None and self._session is not None:
            vid = self._svc.get("ALVideoDevice")
            for cam in (self._rgb, self._depth):
                if cam.handle and vid is not None:
                    try:
                        vid.unsubscribe(cam.handle, _async=True).value(1000)
                    except RuntimeError:
                        pass
                    cam.handle = None
            self._restore_autonomy()
        self._closed = True
        if self._session is not None:
            try:
                self._session.close()
            except RuntimeError:
                pass
        # drop the qi objects now, not during interpreter shutdown (which can abort the process)
        self._tactile_subs.clear()
        self._svc = {}
        self._session = None
        self._connected = False

    def __enter__(self) -> NaoqiRobot:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


# libqi messages of calls that died with the connection (the signal may come a moment later)
_DEAD_CONNECTION = ("socket is not connected", "service removed", "disconnected", "connection reset",
                    "broken pipe", "connection refused", "endpoint")


def _timed(method: Any, *args: Any, timeout_s: float) -> Any:
    """A qi call that gives up (RuntimeError) after ``timeout_s``."""
    return method(*args, _async=True).value(int(timeout_s * 1000))


def _is_connected(session: Any) -> bool:
    try:
        return bool(session.isConnected())
    except RuntimeError:
        return False


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else e.__class__.__name__
