"""``eval follow --trace`` writes one line per tick that agrees with the run's own identity
figures, and ``eval trace`` finds each wrong-person episode's cause."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from follower.cli import app as cli_app
from follower.eval.trace import episodes, summarise

ROOT = Path(__file__).resolve().parent.parent


def _row(t, label, covers=None, events=(), leaves=None):
    return {"t": t, "robot": [0.0, 0.0, 0.0], "people": [[0, 2.0, 0.0], [1, 1.0, 0.5]], "target": 0, "followed": 3, "label": label,
            "covers": covers, "tracks": [], "leaves": leaves or {"Track": "S"}, "cmd": [0.0, 0.0, 0.0], "rules": [],
            "ambiguity": None, "lost_for_s": None, "events": list(events)}


def test_an_episode_after_a_reacquisition_is_blamed_on_it_and_a_one_tick_gap_is_bridged():
    ev = {"t": 1.0, "kind": "reacquire", "track_id": 7, "uid": 9, "detail": "passed every test"}
    rows = [_row(0.0, "right", 0), _row(0.5, "absent"), _row(1.0, "wrong", 1, [ev]), _row(1.1, "wrong", 1),
            _row(1.2, "unmatched"), _row(1.3, "wrong", 1), _row(1.4, "right", 0),
            _row(2.0, "right", 0), _row(2.1, "wrong", 1), _row(2.2, "wrong", 1)]
    eps = episodes(rows)
    assert [(e.t_start, e.t_end, e.ticks) for e in eps] == [(1.0, 1.3, 3), (2.1, 2.2, 2)]
    assert eps[0].cause == "reacquire" and eps[0].event == ev and eps[0].before == "right>absent"
    # no event gave the target away: the target's own track moved onto the other person
    assert eps[1].cause == "drift" and eps[1].event is None and eps[1].before.endswith("right")
    assert [e.root for e in eps] == ["reacquire", "drift"]


def test_episodes_after_a_wrong_lock_without_the_target_between_count_under_the_lock():
    lock = {"t": 1.0, "kind": "lock", "track_id": 5, "uid": 5, "detail": ""}
    again = {"t": 2.0, "kind": "reacquire", "track_id": 6, "uid": 6, "detail": "passed every test"}
    rows = [_row(0.0, "right", 0), _row(0.5, "absent"), _row(1.0, "wrong", 1, [lock]), _row(1.1, "wrong", 1),
            _row(1.5, "absent"), _row(2.0, "wrong", 1, [again]), _row(3.0, "right", 0), _row(3.1, "absent"), _row(3.5, "wrong", 1, [again])]
    eps = episodes(rows)
    assert [(e.cause, e.root) for e in eps] == [("lock", "lock"), ("reacquire", "lock"), ("reacquire", "reacquire")]
    assert eps[0].robot_to_target_m == 2.0 and eps[0].robot_to_covered_m == pytest.approx(1.118, abs=0.01)


def test_a_lock_more_than_the_context_before_an_episode_is_not_blamed():
    ev = {"t": 0.0, "kind": "lock", "track_id": 1, "uid": 1, "detail": ""}
    rows = [_row(0.0, "right", 0, [ev])] + [_row(0.1 * k, "absent") for k in range(1, 60)] + [_row(6.0, "wrong", 1)]
    (e,) = episodes(rows)
    assert e.cause == "drift_after_absent" and e.event is None


@pytest.mark.skipif(not (ROOT / "models" / "detector.onnx").exists() or not (ROOT / "models" / "reid.onnx").exists(), reason="models not built")
def test_a_traced_run_matches_its_metrics_tick_for_tick(tmp_path):
    from follower.config import load_profile
    from follower.eval.follow import eval_follow

    prof = load_profile("sim", ["controller.kind=proportional"])
    m = eval_follow("corridor_lookalike", "proportional", 0, tmp_path, prof, max_sim_s=2.0, progress=False, trace=True)
    rows = [json.loads(line) for line in (tmp_path / "trace.jsonl").read_text().splitlines()]
    s = summarise(tmp_path / "trace.jsonl")
    assert s["ticks"] == len(rows) == sum(m["status_counts"]["Track"].values())
    assert s["labels"].get("right", 0) == m["right_person_ticks"] > 0
    assert s["wrong_person_ticks"] == m["wrong_person_ticks"]
    assert s["wall_contact_steps"] == m["wall_contacts"]
    assert s["too_close_ticks"] == m["person_distance_violations"]  # one test, shared (eval.motion.too_close)
    # the camera tracker locks the most central person on its first frame: the trace shows it
    locks = [e for r in rows for e in r["events"] if e["kind"] == "lock"]
    assert locks and locks[0]["track_id"] == next(r["followed"] for r in rows if r["followed"] is not None)
    assert all(r["leaves"].get("Track") in ("S", "F", "R") for r in rows)
    assert {p[0] for p in rows[0]["people"]} >= {rows[0]["target"]}
    out = CliRunner().invoke(cli_app, ["eval", "trace", str(tmp_path / "trace.jsonl"), "--out", str(tmp_path / "s.json")])
    assert out.exit_code == 0, out.output
    assert json.loads((tmp_path / "s.json").read_text())["ticks"] == len(rows)


def test_eval_trace_on_a_missing_or_broken_file_says_so_without_a_traceback(tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "follower.cli", "eval", "trace", *args], capture_output=True, text=True, timeout=120)

    r = cli(str(tmp_path / "nope.jsonl"))
    assert r.returncode == 2 and "eval follow --trace" in r.stderr and "Traceback" not in r.stderr + r.stdout
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(_row(0.0, "right", 0)) + "\n{\"t\": 0.1, \"robot\n")
    r = cli(str(bad))
    assert r.returncode == 2 and "bad.jsonl:2" in r.stderr and "Traceback" not in r.stderr + r.stdout


def test_a_suite_folder_adds_the_causes_up_over_its_runs(tmp_path):
    from follower.eval.trace import summarise_many

    lock = {"t": 1.0, "kind": "lock", "track_id": 5, "uid": 5, "detail": ""}
    runs = {"layout_1": [_row(0.0, "right", 0), _row(1.0, "wrong", 1, [lock]), _row(1.1, "wrong", 1)],
            "layout_2": [_row(0.0, "right", 0), _row(0.1, "wrong", 1), _row(0.2, "right", 0)],
            "layout_3": [_row(0.0, "right", 0)]}
    for name, rows in runs.items():
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "trace.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    m = summarise_many(tmp_path)
    assert len(m["runs"]) == 3 and m["wrong_person_ticks"] == 3
    assert m["wrong_ticks_by_cause"] == {"lock": 2, "drift": 1}
    r = subprocess.run([sys.executable, "-m", "follower.cli", "eval", "trace", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "layout_1" in r.stdout and "layout_3" not in r.stdout


def test_wall_contacts_are_counted_and_timed_and_old_traces_have_none(tmp_path):
    rows = [_row(k / 15, "right") for k in range(30)]
    for k, n in ((10, 2), (11, 1), (20, 1)):
        rows[k]["contacts"] = n
    path = tmp_path / "trace.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    s = summarise(path)
    assert s["wall_contact_steps"] == 4 and s["wall_contact_times_s"] == [rows[10]["t"], rows[11]["t"], rows[20]["t"]]
    out = CliRunner().invoke(cli_app, ["eval", "trace", str(path)])
    assert out.exit_code == 0 and "wall contacts: 4 steps, in 3 ticks" in out.output, out.output
    for r in rows:
        r.pop("contacts", None)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert summarise(path)["wall_contact_steps"] == 0


def test_too_close_ticks_say_whether_the_base_drove_or_braked_who_walked_and_what_could_see_them(tmp_path):
    """The base at the origin facing +x; each row one too-close tick (as the suite counts them):
    commanded toward someone ahead in the front laser's field whom the camera sees; braking (the
    command no longer closing) with them walking at the base; someone in the front-right gap
    between the lasers; someone behind. Old traces (no field) have none."""
    def tick(t, place, cmd, theirs, seen):
        r = _row(t, "right", 0)
        r["people"] = [[0, 2.0, 0.0], [1, *place]]
        r["cmd"] = list(cmd)
        r["tracks"] = [[4, 1]] if seen else []
        r["too_close"] = [[1, 0.45, 0.1, theirs]]
        return r

    rows = [tick(0.0, (0.6, 0.0), (0.2, 0.0, 0.0), 0.0, True), tick(0.1, (0.6, 0.0), (0.0, 0.0, 0.0), 0.4, False),
            tick(0.2, (0.45, -0.45), (0.3, -0.2, 0.0), 0.0, False), tick(0.3, (-0.6, 0.05), (-0.2, 0.0, 0.0), 0.0, False)]
    path = tmp_path / "trace.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    s = summarise(path)
    got = [(c["cause"], c["camera"], c["sensor"]) for c in s["too_close"]]
    assert got == [("commanded", True, "front laser"), ("braking, walking at the base", False, "front laser"),
                   ("commanded", False, "gap"), ("commanded", False, "behind")]
    assert s["too_close_ticks"] == 4 and s["too_close_by_cause"] == {"commanded": 3, "braking, walking at the base": 1}
    assert s["too_close"][0]["command_toward_mps"] == pytest.approx(0.2)
    out = CliRunner().invoke(cli_app, ["eval", "trace", str(path)])
    assert out.exit_code == 0 and "too close: 4 ticks" in out.output, out.output
    for r in rows:
        r.pop("too_close")
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert summarise(path)["too_close_ticks"] == 0
