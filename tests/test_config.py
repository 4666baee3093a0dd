"""Profiles: validation with errors that name the field, overrides, and the CLI's clean exit."""

import subprocess
import sys

import pytest

from follower.config import load_profile
from follower.errors import ConfigError

PY = sys.executable


def test_shipped_profiles_validate():
    sim = load_profile("sim")
    assert sim.distances.desired_m == 1.0 and sim.distances.min_m == 0.5 and sim.distances.max_m == 2.0
    assert sim.recovery.lost_timeout_s == 3.0
    pepper = load_profile("pepper")
    assert pepper.robot.backend == "naoqi"


def test_override_and_path(tmp_path):
    p = load_profile("sim", ["recovery.lost_timeout_s=5", "controller.kind=proportional"])
    assert p.recovery.lost_timeout_s == 5.0 and p.controller.kind == "proportional"
    f = tmp_path / "mine.yaml"
    f.write_text("distances: {desired_m: 1.2}\n")
    assert load_profile(str(f)).distances.desired_m == 1.2


@pytest.mark.parametrize(
    "text, field, allowed",
    [
        ("distances: {min_m: -1}\n", "distances.min_m", "greater than 0"),
        ("limits: {max_vx: 3}\n", "limits.max_vx", "less than or equal to 0.55"),
        ("recovery: {lost_timeout_s: soon}\n", "recovery.lost_timeout_s", "number"),
        ("controller: {kind: magic}\n", "controller.kind", "'ppo' or 'proportional'"),
        ("safety: {enabeld: true}\n", "safety.enabeld", "unknown field"),
        ("distances: {min_m: 1.5, desired_m: 1.0}\n", "distances", "min_m < desired_m < max_m"),
    ],
)
def test_bad_profile_names_field_value_and_range(tmp_path, text, field, allowed):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_profile(str(f))
    msg = str(e.value)
    assert field in msg and allowed in msg and "\n" not in msg


def test_not_yaml_and_missing(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("distances: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_profile(str(f))
    with pytest.raises(ConfigError, match="unknown profile"):
        load_profile("nonexistent")
    with pytest.raises(ConfigError, match="key=value"):
        load_profile("sim", ["recovery.lost_timeout_s"])


def test_cli_bad_profile_is_one_line_no_traceback(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("distances: {max_m: 50}\n")
    r = subprocess.run([PY, "-m", "follower.cli", "run", "--profile", str(f), "--no-live"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout
    assert "distances.max_m" in r.stderr and "50" in r.stderr
    r = subprocess.run([PY, "-m", "follower.cli", "tree", "--set", "recovery.search_speed=-1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "recovery.search_speed" in r.stderr and "Traceback" not in r.stderr


def test_cli_tree_lists_the_leaves():
    r = subprocess.run([PY, "-m", "follower.cli", "tree", "--profile", "sim"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for leaf in ("Track", "EstimatePose", "PolicyStep", "RotateSearch", "Speak", "WaitForHeadTouch"):
        assert leaf in r.stdout


def test_robot_url_from_environment(monkeypatch):
    monkeypatch.setenv("FOLLOWER_ROBOT_URL", "tcp://10.0.0.5:9559")
    assert load_profile("pepper").robot.url == "tcp://10.0.0.5:9559"
    # --set beats the environment
    assert load_profile("pepper", ["robot.url=tcp://127.0.0.1:9600"]).robot.url == "tcp://127.0.0.1:9600"
