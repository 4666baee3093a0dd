"""NAOqi image arrays (``ALVideoDevice.getImageRemote``'s 12 fields) -> numpy images."""

from __future__ import annotations

from typing import Any

import numpy as np

from follower.errors import FrameError

K_TOP_CAMERA, K_DEPTH_CAMERA = 0, 2
RESOLUTIONS = {(160, 120): 0, (320, 240): 1, (640, 480): 2, (1280, 960): 3}
K_RGB, K_BGR, K_DEPTH, K_RAW_DEPTH = 11, 13, 17, 23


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


def image_key(img: Any) -> tuple | None:
    """Header + buffer length of an image array (to skip one already decoded), None if odd."""
    try:
        if isinstance(img, (list, tuple)) and len(img) >= 7:
            return (*(int(v) for v in img[:6]), len(img[6]))
    except (TypeError, ValueError):
        pass
    return None
