"""Issue 19 (hardening): interrupts, metrics on every exit path, one-line errors, odd input.

CLI items run end to end: in a subprocess where signals or the process's own stderr matter, else
through ``follower.cli.main`` in-process (same code path, no interpreter start-up per case).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

PY = sys.executable
ROOT = Path(__file__).resolve().parent.parent
FOLLOWER = str(Path(PY).with_name("follower"))
FAST_RUN = ["run", "--profile", "sim", "--fast", "--no-live", "--set", "perception=oracle", "--controller", "proportional"]


def cli(args: list[str], capsys) -> tuple[int, str, str]:
    """``follower ARGS`` through the real entry point, in this process: (status, stdout, stderr)."""
    from follower import cli as cli_mod

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    argv = sys.argv
    sys.argv = ["follower", *args]
    code = 0
    try:
        cli_mod.main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = argv
        for s, h in old.items():
            signal.signal(s, h)
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ----------------------------------------------------------------------------- item 4: interrupts


def _wait_sigterm_caught(pid: int, timeout: float = 60.0) -> None:
    """Until the process catches SIGTERM (the CLI's first lines installed its handler)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return
        caught = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.005)
    raise AssertionError("the CLI never installed its SIGTERM handler")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_ctrl_c_while_importing_is_one_line_and_130():
    p = subprocess.Popen([FOLLOWER, *FAST_RUN, "--duration", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_sigterm_caught(p.pid)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, (p.returncode, err)
    line = one_error_line(err)
    assert "SIGINT" in line and "while" in line, line


def _stream(p: subprocess.Popen, which: str, sink: list[str]) -> threading.Thread:
    def pump() -> None:
        for line in getattr(p, which):
            sink.append(line)

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    return t


def _wait_for(lines: list[str], pred, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(pred(ln) for ln in list(lines)):
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out; got {lines[-5:]}")


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_during_start_up_exits_non_zero_with_metrics(tmp_path, sig, code):
    """Sent while the app sets up (the detector's log line comes from setup): not 0, one line, metrics."""
    m = tmp_path / "m.json"
    args = ["run", "--profile", "sim", "--fast", "--no-live", "--duration", "30", "--metrics-out", str(m), "-v"]
    p = subprocess.Popen([FOLLOWER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    out: list[str] = []
    te, to = _stream(p, "stderr", err), _stream(p, "stdout", out)
    _wait_for(err, lambda ln: "INFO" in ln)
    p.send_signal(sig)
    p.wait(timeout=120)
    te.join(10)
    to.join(10)
    assert p.returncode == code, (p.returncode, err[-5:])
    msgs = [ln for ln in err if ln.startswith("error:")]
    assert len(msgs) == 1 and signal.Signals(sig).name in msgs[0], err
    assert not any("Traceback" in ln for ln in err)
    data = json.loads(m.read_text())
    assert data["ended"] == "signal" and data["signal"] == signal.Signals(sig).name


def test_a_signal_while_the_profile_loads_still_writes_how_the_run_ended(tmp_path, monkeypatch):
    """The test above sends its signal after the first log line, which may come while the profile
    is loading: the run's figures do not exist yet, and the metrics file was not written at all
    (a flaky failure of that test under load). Now it says how the run ended."""
    from typer.testing import CliRunner

    import follower.cli as cli

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_profile", interrupted)
    m = tmp_path / "m.json"
    res = CliRunner().invoke(cli.app, ["run", "--profile", "sim", "--fast", "--no-live", "--metrics-out", str(m)])
    assert res.exit_code != 0 and "Traceback" not in res.output
    data = json.loads(m.read_text())
    assert data["ended"] == "signal" and data["signal"] == "SIGINT" and "loading the profile" in data["error"]


def test_sigterm_during_eval_suite_stops_the_whole_suite(tmp_path):
    """A signal during one layout's run stops the evaluation (143, one line), not just that run:
    the suite does not go on to the next layout."""
    out = tmp_path / "suite"
    p = subprocess.Popen([FOLLOWER, "eval", "suite", "--scenarios", "3", "--seed", "5", "--controller", "proportional",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "runs" / "layout_5").exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.05)
        time.sleep(2.0)  # into the run's ticks
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, (p.returncode, err[-2000:])
    line = one_error_line(err)
    assert "SIGTERM" in line and "Traceback" not in err, err[-2000:]
    assert not (out / "runs" / "layout_6").exists() and not (out / "metrics.json").exists()


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
def test_sigterm_during_a_parallel_eval_suite_stops_every_run(tmp_path):
    """``--jobs 2``: a SIGTERM to the suite stops both runs in their worker processes (none is left
    running on), exits 143 with one line, and writes no figures for runs that did not end."""
    out = tmp_path / "suite"
    p = subprocess.Popen([FOLLOWER, "eval", "suite", "--scenarios", "3", "--seed", "5", "--controller", "proportional",
                          "--jobs", "2", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 180
        while not all((out / "runs" / f"layout_{s}").exists() for s in (5, 6)) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.05)
        time.sleep(2.0)  # into the runs' ticks
        workers = _children(p.pid)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert len(workers) >= 2, workers  # the two runs, each in its own process
    assert p.returncode == 143, (p.returncode, err[-2000:])
    line = one_error_line(err)
    assert "SIGTERM" in line and "Traceback" not in err, err[-2000:]
    time.sleep(0.5)
    assert not [w for w in workers if Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text().split(")")[-1][:3]]
    assert not (out / "runs" / "layout_7").exists() and not (out / "metrics.json").exists()


def test_ctrl_c_while_running_exits_130_with_what_was_measured(tmp_path):
    m = tmp_path / "m.json"
    p = subprocess.Popen([FOLLOWER, *FAST_RUN, "--duration", "600", "--metrics-out", str(m)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    out: list[str] = []
    err: list[str] = []
    to, te = _stream(p, "stdout", out), _stream(p, "stderr", err)
    _wait_for(out, lambda ln: ln.startswith("t=") and "t=   0.0s" not in ln)
    p.send_signal(signal.SIGINT)
    p.wait(timeout=120)
    to.join(10)
    te.join(10)
    assert p.returncode == 130, err
    assert "stopped by SIGINT" in one_error_line("".join(err))
    data = json.loads(m.read_text())
    assert data["ended"] == "signal" and data["ticks"] > 0


# ----------------------------------------------------------------------------- item 5: metrics on every exit path

_CRASH = textwrap.dedent('''
    import sys
    from follower import app as app_mod
    from follower.errors import RobotConnectionError
    kind = sys.argv.pop(1)
    orig = app_mod.FollowerApp.tick
    def tick(self):
        orig(self)
        self._n = getattr(self, "_n", 0) + 1
        if self._n == 20:
            if kind == "lost":
                raise RobotConnectionError("lost the robot (test): no reply for 3.0 s")
            raise RuntimeError("a leaf crashed (test)")
    app_mod.FollowerApp.tick = tick
    from follower.cli import main
    sys.argv[0] = "follower"
    main()
''')


@pytest.mark.parametrize("kind, code, text", [("lost", 3, "lost the robot"), ("crash", 1, "a leaf crashed")])
def test_metrics_written_when_the_run_fails(tmp_path, kind, code, text):
    script = tmp_path / "crash.py"
    script.write_text(_CRASH)
    m = tmp_path / "m.json"
    r = subprocess.run([PY, str(script), kind, *FAST_RUN, "--duration", "30", "--metrics-out", str(m)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == code, r.stderr[-2000:]
    assert text in one_error_line(r.stderr)
    data = json.loads(m.read_text())
    assert data["ended"] == "error" and text in data["error"]
    assert data["ticks"] == 19 and data["sim_time_s"] > 0  # the 20th tick raised


def test_metrics_ok_and_never_nan(tmp_path, capsys):
    from follower.app import write_metrics

    f = tmp_path / "nan.json"
    write_metrics({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -math.inf}}, f)
    assert json.loads(f.read_text(), parse_constant=lambda c: pytest.fail(f"bare {c} in JSON")) == {"a": None, "b": [1.0, None], "c": {"d": None}}
    m = tmp_path / "m.json"
    code, out, err = cli([*FAST_RUN, "--duration", "1", "--metrics-out", str(m)], capsys)
    assert code == 0, err
    assert json.loads(m.read_text())["ended"] == "ok"


# ----------------------------------------------------------------------------- item 9: scenarios

SCENARIO_CASES = [
    ("corridors: [{path: [[-1, 0], [5, 0]], width: wide}]", "corridors[0].width", "'wide'"),
    ("target: {path: [[1, 0], [3, 0]], speed: fast}", "target.speed", "'fast'"),
    ("target: {path: [[1, 0], [3, 0]], height: tall}", "target.height", "'tall'"),
    ("robot: [0, 0, 0]", "robot", "[0, 0, 0]"),
    ("corridors: 5", "corridors", "5"),
    ("target: {path: [[.nan, 0], [3, 0]]}", "target.path[0][0]", "finite"),
    ("corridors: [{path: [[-1, 0], [-1, 0], [5, 0]]}]", "corridors[0].path", "same point"),
    ("corridors: [{path: [[-1, 0], [5, 0]], width: 0}]", "corridors[0].width", "greater than or equal to 0.8"),
    ("walls: [[2, -1, 2, 1]]\ntarget: {path: [[2, 0], [3, 0]]}", "target.path[0]", "inside a wall"),
    ("target: {path: [[0.1, 0], [3, 0]]}", "target.path[0]", "from the robot"),
    ("target: {path: [[3, 0]]}", "target.path", "two or more points"),
    ("name: a\nname: b", "duplicate key 'name'", "line 1"),
    ("people: [{behaviour: random, start: [5, 0.5], seed: 3, colour: red}]", "people[0].colour", "unknown field"),
]


@pytest.mark.parametrize("text, field, allowed", SCENARIO_CASES)
def test_bad_scenario_is_one_line_naming_the_field(tmp_path, capsys, text, field, allowed):
    f = tmp_path / "sc.yaml"
    f.write_text(text + "\n")
    code, out, err = cli([*FAST_RUN, "--duration", "1", "--scenario", str(f)], capsys)
    assert code == 2, err
    line = one_error_line(err)
    assert field in line and allowed in line, line


def test_shipped_scenarios_still_validate():
    from follower.sim.scenario import load_scenario

    for name in ("1", "2", "3", str(ROOT / "tests/data/corridor_pepper_pace.yaml")):
        assert load_scenario(name).target is not None


# ----------------------------------------------------------------------------- item 12: option values


@pytest.mark.parametrize(
    "args, text",
    [
        (["run", "--seed", "-1"], "--seed"),
        (["eval", "recovery", "--seed", "4294967296"], "--seed"),
        (["run", "--duration", "nan"], "--duration"),
        (["run", "--duration", "-3"], "--duration"),
        (["run", "--duration", "inf"], "--duration"),
    ],
)
def test_bad_option_values_are_one_line_status_2(capsys, args, text):
    code, out, err = cli(args, capsys)
    assert code == 2
    line = one_error_line(err)
    assert text in line and ("got" in line or "range" in line), line


def test_set_coerces_to_the_fields_type(capsys):
    from follower.config import load_profile

    assert load_profile("sim", ["sim.scenario=2"]).sim.scenario == "2"
    assert load_profile("sim", ["recovery.speech_text=yes"]).recovery.speech_text == "yes"
    assert load_profile("sim", ["recovery.lost_timeout_s=5"]).recovery.lost_timeout_s == 5.0  # numbers stay numbers
    code, out, err = cli(["check-profile", "--set", "sim.scenario=2"], capsys)
    assert code == 0, err
    assert "scenario: '2'" in out


# ----------------------------------------------------------------------------- item 13: one line, unwrapped


def test_errors_are_not_wrapped_when_stderr_is_not_a_terminal(tmp_path):
    f = tmp_path / ("a-rather-long-directory-name-" * 3) / "profile.yaml"
    f.parent.mkdir()
    f.write_text("distances: {max_m: 50}\nrecovery: {search_speed: -1}\n")
    env = {**os.environ, "COLUMNS": "40"}
    r = subprocess.run([FOLLOWER, "check-profile", "--profile", str(f)], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2
    line = one_error_line(r.stderr)
    assert len(line) > 120 and "distances.max_m" in line and "recovery.search_speed" in line


# ----------------------------------------------------------------------------- item 14: silent no-ops


def test_empty_profile_is_warned(tmp_path, capsys):
    f = tmp_path / "empty.yaml"
    f.write_text("# nothing here\n")
    code, out, err = cli(["check-profile", "--profile", str(f)], capsys)
    assert code == 0
    assert "warning:" in err and "empty" in err and "default" in err


def test_duplicate_profile_key_is_an_error(tmp_path, capsys):
    f = tmp_path / "dup.yaml"
    f.write_text("distances: {desired_m: 1.2}\ndistances: {desired_m: 0.8}\n")
    code, out, err = cli(["check-profile", "--profile", str(f)], capsys)
    assert code == 2
    line = one_error_line(err)
    assert "duplicate key 'distances'" in line and "line 2" in line


def test_homography_outside_the_image_is_warned(capsys):
    code, out, err = cli(["check-profile", "--set", "pose.homography=[[1,0,5000],[0,1,5000],[0,0,1]]"], capsys)
    assert code == 0
    assert "warning:" in err and "pose.homography" in err
    code, out, err = cli(["check-profile"], capsys)
    assert "warning" not in err


def test_stale_frames_say_why_the_robot_is_still(oracle_profile, capsys):
    from follower import errors
    from follower.app import FollowerApp

    errors._last_warned.clear()
    app = FollowerApp(oracle_profile, scenario="1", seed=0)
    app.setup()
    app.robot.rgb.read_latest = lambda *a, **k: None  # every frame too old (a --slow robot)
    m = app.run(4.0, fast=True)
    err = capsys.readouterr().err
    assert m.ticks > 0
    warnings = [ln for ln in err.splitlines() if "not moving" in ln]
    assert len(warnings) == 1, err  # rate-limited
    assert "camera.max_frame_age_s" in warnings[0]


# ----------------------------------------------------------------------------- item 11: replay lines


def _recording(tmp_path: Path, ticks: list, meta_extra: dict | None = None, raw_lines: list[str] | None = None) -> Path:
    from follower.config import Profile

    d = tmp_path / "rec"
    d.mkdir()
    meta = {"format": 1, "profile": Profile().model_dump(mode="json"), "ended": "now", **(meta_extra or {})}
    (d / "meta.json").write_text(json.dumps(meta))
    lines = [json.dumps(t) for t in ticks] + (raw_lines or [])
    (d / "ticks.jsonl").write_text("".join(line + "\n" for line in lines))
    return d


def _tick(i: int, t, **kw) -> dict:
    s = {"i": i, "t": t, "hz": 15.0, "leaf": "PolicyStep", "status": {"PolicyStep": "RUNNING"}, "feedback": {}, "current": {},
         "target_id": 1, "people": 1, "distance_m": 1.0, "bearing_deg": 0.0, "cmd": [0.1, 0.0, 0.0, 0.0, 0.0], "safety": []}
    s.update(kw)
    if t is ...:
        del s["t"]
    return s


def test_replay_skips_ticks_without_a_usable_time(tmp_path, capsys):
    d = _recording(tmp_path, [_tick(0, 0.0), _tick(1, ...), _tick(2, "abc"), _tick(3, None), _tick(4, 0.2)],
                   raw_lines=['{"i": 5, "t": NaN}'])
    code, out, err = cli(["replay", str(d), "--no-live", "--fast"], capsys)
    assert code == 0, err
    assert "Traceback" not in err
    assert "skipped 4 tick(s)" in err and "'t'" in err
    assert "replayed 2 ticks" in out


def test_replay_string_format_is_read_with_a_warning(tmp_path, capsys):
    d = _recording(tmp_path, [_tick(0, 0.0), _tick(1, 0.1)], meta_extra={"format": "1"})
    code, out, err = cli(["replay", str(d), "--no-live", "--fast"], capsys)
    assert code == 0, err
    assert "warning:" in err and "format" in err
    (tmp_path / "x").mkdir()
    d2 = _recording(tmp_path / "x", [_tick(0, 0.0)], meta_extra={"format": "one"})
    code, out, err = cli(["replay", str(d2), "--no-live"], capsys)
    assert code == 2
    assert "format" in one_error_line(err)


def test_replay_does_not_sleep_through_a_huge_gap(tmp_path, capsys, monkeypatch):
    import follower.replay as replay_mod

    slept: list[float] = []
    monkeypatch.setattr(replay_mod.time, "sleep", lambda s: slept.append(s))
    d = _recording(tmp_path, [_tick(0, 0.0), _tick(1, 1e9), _tick(2, 1e9 + 0.1)])
    code, out, err = cli(["replay", str(d), "--no-live", "--speed", "100"], capsys)
    assert code == 0, err
    assert sum(slept) < 5.0, slept
    assert "gap" in err and "warning:" in err


def test_replay_odd_fields_are_shown_as_dashes(tmp_path, capsys):
    d = _recording(tmp_path, [_tick(0, 0.0, cmd="fast", distance_m="near", safety=5, status=[1], tracks=[[1, "a"]], leaf=3)])
    code, out, err = cli(["replay", str(d), "--no-live", "--fast"], capsys)
    assert code == 0, err
    assert "wrong type" in err and "replayed 1 ticks" in out


# ----------------------------------------------------------------------------- item 10: ONNX layouts


def _onnx(path: Path, inputs: list[tuple[str, int, list]], outputs: list[tuple[str, int, list]]) -> Path:
    """A tiny valid model: every output a constant of its (static) shape; the inputs are declared only."""
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper, save

    np_types = {TensorProto.FLOAT: np.float32, TensorProto.DOUBLE: np.float64, TensorProto.UINT8: np.uint8, TensorProto.INT64: np.int64}
    nodes, outs = [], []
    for name, etype, shape in outputs:
        arr = np.zeros([d if isinstance(d, int) else 1 for d in shape], np_types[etype])
        nodes.append(helper.make_node("Constant", [], [name], value=numpy_helper.from_array(arr, name=name + "_v")))
        outs.append(helper.make_tensor_value_info(name, etype, shape))
    ins = [helper.make_tensor_value_info(n, t, s) for n, t, s in inputs]
    model = helper.make_model(helper.make_graph(nodes, "g", ins, outs), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    save(model, str(path))
    return path


def _models(tmp_path: Path) -> dict[str, Path]:
    from onnx import TensorProto as T

    F, D, U = T.FLOAT, T.DOUBLE, T.UINT8
    centernet_outs = [("heat", F, [1, 1, 60, 80]), ("wh", F, [1, 2, 60, 80]), ("offset", F, [1, 2, 60, 80])]
    return {
        "nchw_centernet": _onnx(tmp_path / "nchw.onnx", [("image", U, [1, 3, 240, 320])], centernet_outs),
        "policy_3_outputs": _onnx(tmp_path / "p3.onnx", [("obs", F, ["batch", 8])],
                                  [("action", F, [1, 5]), ("value", F, [1, 1]), ("log_prob", F, [1, 1])]),
        "policy_float64": _onnx(tmp_path / "p64.onnx", [("obs", D, ["batch", 8])], [("action", F, [1, 5])]),
        "policy_wrong_action": _onnx(tmp_path / "p4.onnx", [("obs", F, ["batch", 8])], [("action", F, [1, 4])]),
        "ultralytics": _onnx(tmp_path / "u.onnx", [("images", F, [1, 3, 64, 64])], [("output0", F, [1, 84, 100])]),
    }


@pytest.mark.parametrize(
    "model, sets, text",
    [
        ("nchw_centernet", [], "[1, H, W, 3]"),
        ("policy_3_outputs", ["controller.kind=ppo"], "3 outputs"),
        ("policy_float64", ["controller.kind=ppo"], "tensor(double)"),
        ("policy_wrong_action", ["controller.kind=ppo"], "[1, 4]"),
        ("policy_3_outputs", ["detector.kind=onnx"], "[1, 3, H, W]"),
        ("ultralytics", ["detector.kind=onnx", "detector.format=yolo_nas_flat"], "detector.format yolo_nas_flat"),
        ("ultralytics", ["detector.kind=onnx", "detector.format=ultralytics_nms"], "[1, N, 6]"),
        ("ultralytics", ["detector.kind=onnx", "detector.format=yolo_nas"], "expected 4 for yolo_nas"),
    ],
)
def test_wrong_onnx_layout_is_refused_at_load(tmp_path, capsys, model, sets, text):
    path = _models(tmp_path)[model]
    key = "controller.policy" if sets and sets[0].startswith("controller") else "detector.model"
    args = ["run", "--profile", "sim", "--fast", "--no-live", "--duration", "1", "--set", f"{key}={path}"]
    for s in sets:
        args += ["--set", s]
    code, out, err = cli(args, capsys)
    assert code == 2, err
    line = one_error_line(err)
    assert str(path) in line and text in line and "expected" in line, line


def test_matching_onnx_layout_still_loads(tmp_path):
    from follower.perception.detector import OnnxDetector

    det = OnnxDetector(_models(tmp_path)["ultralytics"], format="ultralytics")
    assert det.format == "ultralytics"
    assert OnnxDetector(_models(tmp_path)["ultralytics"]).format == "ultralytics"
