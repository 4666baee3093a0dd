"""The domain guard: the simulator-trained detector is refused on a real robot, not on the virtual Pepper."""

from __future__ import annotations

import json

import pytest

from follower.config import load_profile
from follower.errors import ConfigError
from follower.perception.domain import check_detector_domain, robot_is_virtual, trained_on


class RealPepper:
    _svc = {"ALMotion": object(), "ALVideoDevice": object()}


class VirtualPepper:
    _svc = {"ALMotion": object(), "ALVideoDevice": object(), "FollowerSimControl": object()}


def test_shipped_models_say_what_they_were_trained_on():
    p = load_profile("pepper")
    assert trained_on(p.resolve(p.detector.model)) == "simulator"
    assert trained_on(p.resolve(p.tracker.reid_model)) == "simulator"


def test_refused_on_a_real_robot_with_how_to_get_a_real_one():
    with pytest.raises(ConfigError, match="export-yolo") as e:
        check_detector_domain(load_profile("pepper"), RealPepper())
    assert "allow_simulator_model" in str(e.value)


def test_allowed_on_the_virtual_pepper_in_simulation_with_the_flag_or_hog():
    assert robot_is_virtual(VirtualPepper()) and not robot_is_virtual(RealPepper())
    check_detector_domain(load_profile("pepper"), VirtualPepper())
    check_detector_domain(load_profile("sim"), RealPepper())
    check_detector_domain(load_profile("pepper", ["detector.allow_simulator_model=true"]), RealPepper())
    check_detector_domain(load_profile("pepper", ["detector.kind=hog"]), RealPepper())


def test_a_user_model_without_metadata_is_not_refused(tmp_path):
    model = tmp_path / "yolo.onnx"
    model.write_bytes(b"\0")
    check_detector_domain(load_profile("pepper", ["detector.kind=onnx", f"detector.model={model}"]), RealPepper())
    (tmp_path / "yolo.json").write_text(json.dumps({"trained_on": "simulator"}))
    with pytest.raises(ConfigError):
        check_detector_domain(load_profile("pepper", ["detector.kind=onnx", f"detector.model={model}"]), RealPepper())


def test_onnx_metadata_is_read(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    m = helper.make_model(g)
    helper.set_model_props(m, {"trained_on": "coco"})
    onnx.save(m, tmp_path / "m.onnx")
    assert trained_on(tmp_path / "m.onnx") == "coco"
