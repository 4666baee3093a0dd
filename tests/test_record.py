"""The flight recorder on the real simulator: what it writes is what happened, replay shows what
the run showed, and a recorder killed with SIGKILL leaves a readable recording."""

import io
import json
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from py_trees.common import Status
from rich.console import Console

from follower.app import FollowerApp
from follower.config import load_profile
from follower.record import Recorder, RecordingError, load_recording
from follower.replay import render_video, replay
from follower.tree import LEAF_NAMES, build_tree
from follower.view import LiveView, LogView, render_text, snapshot

CORRIDOR = {
    "name": "straight",
    "corridors": [{"path": [[-2, 0], [12, 0]], "width": 3.0}],
    "robot": {"x": 0, "y": 0, "theta": 0},
    "target": {"behaviour": "static", "start": [1.6, 0.2], "yaw": 0.0},
}
OVERRIDES = ["perception=oracle", "controller.kind=proportional", "sim.touch_responder=false", "recovery.lost_timeout_s=0.5"]


class Witness:
    """An on_tick callback after the recorder and views: what the robot really got each tick."""

    def __init__(self, remove_target_at: int) -> None:
        self.remove_at = remove_target_at
        self.n_sent = 0
        self.ticks: list[dict] = []

    def __call__(self, app) -> None:
        sent = app.robot.sent[self.n_sent :]
        self.n_sent = len(app.robot.sent)
        w = app.world
        self.ticks.append(
            {
                "t": app.robot.now(),
                "sent": [c.as_array() for c in sent],
                "leaves": {n: s.name for n, s in app.leaf_statuses().items()},
                "robot": w.robot_pose(),
                "target_distance": w.distance_to(w.target_id) if w.person(w.target_id).present else None,
                "snapshot": dict(snapshot(app)),  # what the live views drew from this tick
            }
        )
        if len(self.ticks) == self.remove_at:
            w.remove_person(w.target_id)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Follow for 0.8 s, then the target vanishes: hold on, then search. Recorded with frames."""
    out = tmp_path_factory.mktemp("rec") / "run1"
    prof = load_profile("sim", OVERRIDES)
    app = FollowerApp(prof, scenario=CORRIDOR, seed=0)
    app.setup()
    app.robot.keep_sent = True
    rec = Recorder(out, prof, frames_every=5).attach(app)
    live = LiveView(Console(file=io.StringIO(), width=100), refresh_hz=1e6, keep_text=True)  # draws every tick
    log = LogView(Console(file=io.StringIO(), width=200))
    witness = Witness(remove_target_at=12)
    app.on_tick += [live, log, witness]
    try:
        with live:
            app.run(2.4, fast=True)
    finally:
        rec.close()
    return out, rec, live, log, witness


def test_recording_holds_what_happened_each_tick(recorded):
    out, rec, _live, _log, witness = recorded
    r = load_recording(out)
    assert r.clean_end and not r.truncated and not r.bad_lines
    assert len(r.ticks) == len(witness.ticks) == rec.ticks == 36
    assert [s["i"] for s in r.ticks] == list(range(36))
    assert r.meta["seed"] == 0 and r.meta["scenario"]["name"] == "straight"
    assert r.profile.perception == "oracle" and r.meta["tree"][-1][0] == "Follower"
    leaves_seen = set()
    for s, w in zip(r.ticks, witness.ticks):
        assert s["t"] == pytest.approx(w["t"], abs=1e-5)
        assert w["sent"], "every branch of this tree sends something each tick"
        assert s["sent"] == len(w["sent"])
        np.testing.assert_allclose(s["cmd"], w["sent"][-1], atol=1e-5)  # the command that reached the robot
        for name, st in w["leaves"].items():
            assert s["status"][name] == st
            leaves_seen.add((name, st))
        for name in set(LEAF_NAMES) - set(w["leaves"]):  # not ticked this tick: no status, no feedback
            assert s["status"][name] == "INVALID" and name not in s["feedback"]
        np.testing.assert_allclose(s["truth"]["robot"], w["robot"], atol=1e-5)
        if w["target_distance"] is None:
            assert s["truth"]["target_distance_m"] is None
        else:
            assert s["truth"]["target_distance_m"] == pytest.approx(w["target_distance"], abs=1e-5)
        assert s["tick_ms"] is not None and s["tick_ms"] > 0
    # the run went through following, holding on and searching, and the recording says so
    assert {("PolicyStep", "SUCCESS"), ("GoToLastSeen", "RUNNING"), ("RotateSearch", "RUNNING")} <= leaves_seen
    first, last = r.ticks[0], r.ticks[-1]
    assert first["leaf"] == "PolicyStep" and first["pose"]["valid"] and len(first["obs"]) == 8 and len(first["action"]) == 5
    assert first["tracks"][0][0] == first["target_id"]
    assert last["leaf"] == "RotateSearch" and last["tracks"] == [] and "searching" in last["feedback"]["RotateSearch"]
    df = r.to_dataframe()
    assert len(df) == 36
    np.testing.assert_allclose(df["cmd.vx"].to_numpy(float), [w["sent"][-1][0] for w in witness.ticks], atol=1e-5)
    assert df["status.PolicyStep"].iloc[0] == "SUCCESS"
    # frames: every 5th tick, whole JPEGs, named after their tick
    framed = [s for s in r.ticks if s.get("frame")]
    assert [s["i"] for s in framed] == list(range(0, 36, 5))
    img = r.frame(framed[0])
    assert img is not None and img.shape == (120, 160, 3)


def test_replay_reproduces_the_terminal_view(recorded):
    out, _rec, live, log, _w = recorded
    r = load_recording(out)
    assert sorted(live.texts) == [s["i"] for s in r.ticks]
    tree = build_tree(r.profile)  # one display tree, no robot
    for s in r.ticks:
        assert render_text(s, tree, width=100) == live.texts[s["i"]], f"tick {s['i']} differs"
    assert "RotateSearch [*] -- searching" in live.texts[r.ticks[-1]["i"]]
    # --no-live: the same one-line-per-second summary as the run printed
    buf = io.StringIO()
    replay(out, live=False, speed=1.0, fast=True, video=None, console=Console(file=buf, width=200))
    printed = buf.getvalue().splitlines()
    assert log.lines and printed[: len(log.lines)] == log.lines
    assert "replayed 36 ticks" in printed[-1] and "clean stop" in printed[-1]


def test_video_shows_the_recorded_frames(recorded, tmp_path):
    out = recorded[0]
    path, n = render_video(load_recording(out), tmp_path / "run.mp4")
    assert n == 8 and path.exists()
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    assert ok and frame.shape[1] == 480  # upscaled for legible text
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 8
    cap.release()


KILLED_RUN = """
import sys
from pathlib import Path
import json
from follower.app import FollowerApp
from follower.config import load_profile
from follower.record import Recorder
prof = load_profile("sim", json.loads(sys.argv[2]))
app = FollowerApp(prof, scenario=json.loads(sys.argv[3]), seed=3)
app.setup()
Recorder(Path(sys.argv[1]), prof, frames_every=2).attach(app)
app.run(600.0, fast=True)
"""


def test_recording_killed_with_sigkill_loads_up_to_its_last_tick(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_RUN, str(out), json.dumps(OVERRIDES), json.dumps(CORRIDOR)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            ticks = out / "ticks.jsonl"
            if ticks.exists() and ticks.read_bytes().count(b"\n") >= 12:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    r = load_recording(out)
    assert not r.clean_end and not r.bad_lines
    assert len(r.ticks) >= 12
    assert [s["i"] for s in r.ticks] == list(range(len(r.ticks)))
    assert all(s["cmd"] is not None for s in r.ticks)
    assert r.meta["seed"] == 3
    n = len(r.ticks)
    # a kill in the middle of a write leaves a torn line: dropped, the rest still loads
    with open(out / "ticks.jsonl", "ab") as f:
        f.write(json.dumps(r.ticks[-1]).encode()[:57])
    r2 = load_recording(out)
    assert r2.truncated and len(r2.ticks) == n and r2.ticks[-1] == r.ticks[-1]
    buf = io.StringIO()
    replay(out, live=False, speed=1.0, fast=True, video=None, console=Console(file=buf, width=200))
    assert f"replayed {n} ticks" in buf.getvalue() and "torn line" in buf.getvalue()
    path, frames = render_video(r2, tmp_path / "killed.mp4")  # frames are whole files or absent
    assert frames >= n // 2


def test_bad_recording_directories_give_one_line_errors(tmp_path, sim_profile):
    with pytest.raises(RecordingError, match="no recording at"):
        load_recording(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecordingError, match="not a recording directory"):
        load_recording(tmp_path / "file")
    with pytest.raises(RecordingError, match="is not a recording"):
        load_recording(tmp_path)
    rec = Recorder(tmp_path / "r", sim_profile)
    rec.write({"i": 0, "t": 0.0})
    rec.close()
    (tmp_path / "r" / "meta.json").write_text("{not json")
    with pytest.raises(RecordingError, match="unreadable"):
        load_recording(tmp_path / "r")
    with pytest.raises(RecordingError, match="already holds a recording"):
        Recorder(tmp_path / "r", sim_profile)
    with pytest.raises(RecordingError, match="it is a file"):
        Recorder(tmp_path / "file", sim_profile)
    rec = Recorder(tmp_path / "r", sim_profile, overwrite=True)
    rec.write({"i": 0, "t": 0.0, "x": [1.5, None]})
    rec.close()
    r = load_recording(tmp_path / "r")
    assert r.ticks == [{"i": 0, "t": 0.0, "x": [1.5, None]}] and r.clean_end
    with pytest.raises(RecordingError, match="no frames"):
        replay(tmp_path / "r", live=False, speed=1.0, fast=True, video=tmp_path / "v.mp4")
    with pytest.raises(RecordingError, match="speed"):
        replay(tmp_path / "r", live=False, speed=0.0, fast=False, video=None)


def test_live_snapshot_equals_the_recorded_one(recorded):
    """The live views draw from exactly the values the recording holds (no NaN, tuples or numpy)."""
    r = load_recording(recorded[0])
    for s, w in zip(r.ticks, recorded[4].ticks):
        assert w["snapshot"] == s
    assert Status.INVALID.name in r.ticks[0]["status"].values()
