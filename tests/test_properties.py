"""Property-based tests of what users and robots feed in: any input gives a correct result or a
clean one-line project error, never a crash."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from follower.config import Profile, load_profile, profile_from_dict
from follower.errors import ConfigError, FollowerError, FrameError, ModelFileError

SECTIONS = list(Profile.model_fields)
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)), max_leaves=8)
fields = st.dictionaries(st.sampled_from(SECTIONS + ["bogus"]), st.one_of(values, st.dictionaries(st.text(max_size=16), values, max_size=4)), max_size=4)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fields)
def test_any_profile_dict_validates_or_names_a_field(data):
    try:
        p = profile_from_dict(data)
    except ConfigError as e:
        msg = str(e)
        assert msg.startswith("invalid profile") and "\n" not in msg
    else:
        assert p.distances.min_m < p.distances.desired_m < p.distances.max_m


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=200))
def test_any_profile_text_loads_or_fails_cleanly(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("p") / "p.yaml"
    f.write_text(text, encoding="utf-8")
    try:
        load_profile(str(f))
    except ConfigError as e:
        assert "\n" not in str(e)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=512))
def test_any_model_file_loads_or_raises_model_file_error(tmp_path_factory, blob):
    from follower.onnx_session import load_session

    f = tmp_path_factory.mktemp("m") / "model.onnx"
    f.write_bytes(blob)
    try:
        load_session(f, "test", "follower train detector")
    except ModelFileError as e:
        assert str(f) in str(e) and "\n" not in str(e)


header = st.tuples(*(st.integers(-5, 400) for _ in range(6)))


@settings(max_examples=200, deadline=None)
@given(header, st.binary(max_size=2048), st.booleans(), st.lists(st.floats(allow_nan=True), max_size=6))
def test_any_naoqi_image_buffer_decodes_or_raises_frame_error(head, buf, depth, tail):
    from follower.hw.naoqi import decode_image

    img = [*head, bytearray(buf), *tail]
    try:
        image, _ts = decode_image(img, depth)
    except FrameError as e:
        assert "\n" not in str(e)
    else:
        w, h = head[0], head[1]
        assert image.shape[:2] == (h, w)
        assert image.dtype == (np.float32 if depth else np.uint8)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 40), min_size=0, max_size=4), st.sampled_from([np.uint8, np.float32, np.int64]))
def test_detector_accepts_any_array_or_raises_frame_error(shape, dtype):
    from follower.perception.detector import HogDetector

    arr = np.zeros(shape, dtype=dtype)
    try:
        out = HogDetector().detect(arr)
    except FollowerError as e:
        assert isinstance(e, FrameError)
    else:
        assert isinstance(out, list)


# ---------------------------------------------------------------- scenario files and replay lines (issue 19)

nums = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-50, 50), st.text(max_size=4), st.none(), st.booleans())
xy = st.one_of(st.lists(nums, min_size=0, max_size=3), nums)
person = st.dictionaries(
    st.sampled_from(["behaviour", "path", "start", "yaw", "speed", "out_and_back", "loop", "height", "shirt", "pants", "seed", "start_delay_s", "bogus"]),
    st.one_of(nums, xy, st.lists(xy, max_size=4), st.sampled_from(["waypoints", "random", "static", "flying"])),
    max_size=6,
)
scenario_dicts = st.dictionaries(
    st.sampled_from(["name", "corridors", "walls", "boxes", "robot", "target", "people", "wall_height", "wall_color", "floor_color", "extra"]),
    st.one_of(
        nums,
        st.lists(st.dictionaries(st.sampled_from(["path", "width", "center", "size", "height", "color"]), st.one_of(nums, xy, st.lists(xy, max_size=4)), max_size=3), max_size=3),
        st.lists(st.lists(nums, max_size=5), max_size=3),
        st.dictionaries(st.sampled_from(["x", "y", "theta", "z"]), nums, max_size=3),
        person,
        st.lists(person, max_size=2),
    ),
    max_size=6,
)


def _check_scenario_file(path) -> None:
    import math

    from follower.sim.scenario import load_scenario

    try:
        sc = load_scenario(str(path))
    except ConfigError as e:
        assert "\n" not in str(e) and str(e)
        return
    assert all(math.isfinite(v) for w in sc.walls for v in w)
    assert all(math.isfinite(v) for v in sc.robot)
    for p in ([sc.target] if sc.target else []) + sc.people:
        assert all(math.isfinite(v) for pt in p.path for v in pt)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(scenario_dicts)
def test_any_scenario_file_loads_or_fails_on_one_line(tmp_path_factory, data):
    import yaml

    f = tmp_path_factory.mktemp("s") / "s.yaml"
    f.write_text(yaml.safe_dump(data), encoding="utf-8")
    _check_scenario_file(f)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(max_size=200))
def test_any_scenario_text_loads_or_fails_on_one_line(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("s") / "s.yaml"
    f.write_text(text, encoding="utf-8")
    _check_scenario_file(f)


tick_values = st.one_of(nums, st.lists(nums, max_size=6), st.dictionaries(st.text(max_size=6), nums, max_size=3), st.lists(st.lists(nums, max_size=6), max_size=3))
ticks = st.dictionaries(
    st.sampled_from(["i", "t", "hz", "leaf", "status", "feedback", "current", "target_id", "people", "distance_m", "bearing_deg", "cmd",
                     "safety", "tracks", "detections", "frame"]),
    tick_values,
    max_size=16,
)
lines = st.one_of(ticks.map(lambda d: __import__("json").dumps(d)), st.text(max_size=40).filter(lambda s: "\n" not in s and "\r" not in s))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(lines, max_size=6), st.sampled_from([1, "1", 0, None]))
def test_any_replay_lines_play_or_fail_cleanly(tmp_path_factory, tick_lines, fmt):
    import io
    import json

    from rich.console import Console

    from follower.replay import replay

    d = tmp_path_factory.mktemp("r")
    meta = {"profile": Profile().model_dump(mode="json"), "ended": "x"}
    if fmt is not None:
        meta["format"] = fmt
    (d / "meta.json").write_text(json.dumps(meta))
    (d / "ticks.jsonl").write_text("".join(ln + "\n" for ln in tick_lines))
    out = io.StringIO()
    try:
        replay(d, live=False, fast=True, console=Console(file=out, width=120))
    except FollowerError as e:
        assert "\n" not in str(e)
    else:
        assert "replayed" in out.getvalue() or "no ticks" in out.getvalue()
