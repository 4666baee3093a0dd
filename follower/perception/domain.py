"""The domain guard: a detector trained only on simulator renders is not run on a real robot.

Each shipped model says what it was trained on: ``trained_on`` in its sidecar JSON
(``models/detector.json`` beside ``models/detector.onnx``) or in the ONNX metadata. On the NAOqi
backend a ``simulator`` model is refused, with how to get a real one, unless the profile sets
``detector.allow_simulator_model: true``, or the robot is the project's virtual Pepper (it serves
``FollowerSimControl``, which no real robot has), so the end-to-end tests keep the shipped model.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from follower.errors import ConfigError

log = logging.getLogger(__name__)

VIRTUAL_SERVICE = "FollowerSimControl"
REAL_DETECTOR_HOWTO = (
    "get a real-image detector: pip install -e '.[yolo]' && follower models export-yolo --model yolo11n.pt "
    "--imgsz 320 --out models/person_yolo.onnx, then --set detector.kind=onnx --set detector.model=models/person_yolo.onnx "
    "(or detector.kind: hog, no model needed); detector.allow_simulator_model: true runs it anyway"
)


def trained_on(model: Path) -> str | None:
    """What ``model`` was trained on (``simulator``, ``real``, ...), or None when it does not say."""
    side = Path(model).with_suffix(".json")
    if side.is_file():
        try:
            v = json.loads(side.read_text(encoding="utf-8")).get("trained_on")
            if isinstance(v, str):
                return v
        except (OSError, ValueError, AttributeError):
            pass
    try:
        import onnx  # lazy: heavy; only when no sidecar says

        m = onnx.load(str(model), load_external_data=False)
        for p in m.metadata_props:
            if p.key == "trained_on":
                return p.value
    except Exception:  # not readable as ONNX here: the loader reports that with its own message
        return None
    return None


def robot_is_virtual(robot: Any) -> bool:
    """The project's virtual Pepper (``follower sim serve-naoqi``), not a physical robot."""
    flag = getattr(robot, "is_virtual", None)
    if isinstance(flag, bool):
        return flag
    svc = getattr(robot, "_svc", None)
    return isinstance(svc, dict) and VIRTUAL_SERVICE in svc


def check_detector_domain(profile: Any, robot: Any) -> None:
    """Raise :class:`ConfigError` when a simulator-only detector would run on a real robot."""
    det = profile.detector
    if profile.robot.backend == "sim" or profile.perception != "camera" or det.kind == "hog":
        return
    if getattr(det, "allow_simulator_model", False):
        return
    path = profile.resolve(det.model)
    origin = trained_on(path)
    if origin != "simulator":
        return
    if robot_is_virtual(robot):
        log.info("detector %s is trained on the simulator; allowed on the virtual Pepper", path)
        return
    raise ConfigError(
        f"detector.model {det.model} was trained only on simulator renders and finds no one (or grass) in real "
        f"camera images; {REAL_DETECTOR_HOWTO}"
    )


__all__ = ["REAL_DETECTOR_HOWTO", "check_detector_domain", "robot_is_virtual", "trained_on"]
