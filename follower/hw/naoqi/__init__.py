"""The NAOqi backend: a Pepper driven over the network through ``qi`` (libqi, Python 3).

Everything the app calls returns at once: camera frames are pulled by one grabber thread per
camera (the paper's continuous stream), the robot's state by a poller thread, and base/head
commands go out on a sender thread where the newest command replaces one still waiting. So a
slow or stalled robot shows up as *old* frames and state, which the tree's safety checks turn
into a stopped base, never as a blocked control loop.

Modules: ``robot`` (:class:`NaoqiRobot`: session, state, commands, failures), ``camera``
(:class:`NaoqiCamera`, which sees the robot only through a small ``CameraLink``), ``images``
(decoding ``getImageRemote`` arrays), ``clock`` (robot stamps -> local time, head angles at
capture), ``credentials`` (``tcps://``), ``autonomy`` (life / awareness, quieted and restored),
``lease`` (one follower per robot), ``qicalls`` (timeouts, liveness). Only this package imports
``qi``, and only when connecting.
"""

from follower.hw.naoqi.camera import NaoqiCamera
from follower.hw.naoqi.credentials import resolve_credentials
from follower.hw.naoqi.images import decode_image
from follower.hw.naoqi.robot import NaoqiRobot
from follower.urls import redact_url

__all__ = ["NaoqiCamera", "NaoqiRobot", "decode_image", "redact_url", "resolve_credentials"]
