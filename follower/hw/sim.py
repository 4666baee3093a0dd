"""The simulation backend: a :class:`Robot` over the pybullet :class:`SimWorld`.

Time is the world's: :meth:`SimRobot.advance` steps it and renders new frames, so the program,
not the wall clock, decides how fast a run goes. Frames are rendered once per control tick
(the tree reads the newest, as from a real grabber thread) and carry their capture time.
"""

from __future__ import annotations

import logging

from follower.config import Profile
from follower.hw.base import Camera, Robot, SpeechHandle
from follower.types import CameraInfo, Command, Frame, RobotState

log = logging.getLogger(__name__)


class SimCamera(Camera):
    def __init__(self, info: CameraInfo) -> None:
        self.info = info
        self._frame: Frame | None = None
        self._now = lambda: 0.0
        self.stalled = False  # a test hook: stop delivering new frames

    def publish(self, frame: Frame) -> None:
        if not self.stalled:
            self._frame = frame

    def read_latest(self, max_age_s: float | None = None) -> Frame | None:
        f = self._frame
        if f is None:
            return None
        if max_age_s is not None and self._now() - f.t > max_age_s:
            return None
        return f


class _Done(SpeechHandle):
    def done(self) -> bool:
        return True


class SimRobot(Robot):
    def __init__(self, profile: Profile, scenario: str = "1", seed: int = 0, gui: bool = False, world=None) -> None:
        self.profile = profile
        self.limits = profile.limits
        self.scenario = scenario
        self.seed = seed
        self.gui = gui
        self.world = world
        self._rgb: SimCamera | None = None
        self._depth: SimCamera | None = None
        self._seq = 0
        self.sent: list[Command] = []  # every command that reached the robot (for tests)
        self.keep_sent = False

    def connect(self) -> None:
        if self.world is None:
            # lazy: the one import from the runtime back up into follower.sim: this backend *is*
            # the simulator seen through the HAL (pybullet loads only when simulating)
            from follower.sim.world import SimWorld

            self.world = SimWorld(self.profile, self.scenario, seed=self.seed, gui=self.gui)
        w = self.world
        self._rgb = SimCamera(w.rgb_info)
        self._depth = SimCamera(w.depth_info)
        self._rgb._now = self._depth._now = self.now
        self._depth_t: float | None = None
        self.capture()

    def disconnect(self) -> None:
        if self.world is not None:
            self.stop()
            self.world.close()
            self.world = None

    @property
    def rgb(self) -> Camera:
        assert self._rgb is not None, "connect() first"
        return self._rgb

    @property
    def depth(self) -> Camera:
        assert self._depth is not None, "connect() first"
        return self._depth

    def now(self) -> float:
        return self.world.t if self.world is not None else 0.0

    def _send(self, cmd: Command) -> None:
        assert self.world is not None
        if self.keep_sent:
            self.sent.append(cmd)
        self.world.set_command(cmd)

    def stop(self) -> None:
        if self.world is None:
            return
        st = self.world.robot_state()
        self._send(Command(0.0, 0.0, 0.0, st.head_yaw, st.head_pitch))

    def state(self) -> RobotState:
        assert self.world is not None
        return self.world.robot_state()

    def say(self, text: str) -> SpeechHandle:
        assert self.world is not None
        self.world.say(text)
        return _Done()

    def head_touched(self) -> bool:
        return self.world.consume_head_touch() if self.world is not None else False

    # ---------------------------------------------------------------- sim-only
    def advance(self, dt: float) -> None:
        """Step the world by ``dt`` and render fresh frames (the sim's 'camera stream')."""
        assert self.world is not None
        self.world.step(dt)
        self.capture()

    def capture(self) -> None:
        w = self.world
        assert w is not None and self._rgb is not None and self._depth is not None
        # the depth camera runs at its own (lower or equal) rate; frames carry their capture time
        due = self._depth_t is None or w.t - self._depth_t >= 1.0 / w.profile.sim.depth_fps - 1e-6
        rgb, depth, _seg = w.render(depth=due)
        st = w.robot_state()
        self._seq += 1
        self._rgb.publish(Frame(rgb, w.t, self._seq, "top", st.head_yaw, st.head_pitch))
        if depth is not None:
            self._depth_t = w.t
            self._depth.publish(Frame(depth, w.t, self._seq, "depth", st.head_yaw, st.head_pitch))

    def truth(self):
        assert self.world is not None
        return self.world.truth()
