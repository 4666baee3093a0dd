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
