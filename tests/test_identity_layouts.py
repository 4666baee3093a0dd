"""Identity on generated layouts where it failed, with the full camera pipeline (slow: minutes).

Each test runs a stretch of one layout of ``eval suite --seed 1000`` with a trace
(:mod:`follower.eval.trace`) and asserts what the trace says the tracker did there.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from follower.config import load_profile
from follower.eval.follow import eval_follow
from follower.eval.trace import read, summarise
from follower.sim.generate import write

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (ROOT / "models" / "detector.onnx").exists() or not (ROOT / "models" / "reid.onnx").exists(),
                       reason="models not built"),
]


def test_1036_a_twin_walking_behind_the_target_makes_a_contest_and_is_never_followed(tmp_path):
    """At about 37.7 s a person in the target's clothes walks behind it at nearly its distance
    and is hidden for two seconds. Its lost track was merged into the target's as a duplicate
    (same place in the image, same look), so when it stepped out the target's track went with
    it: 45 wrong-person ticks from 39.5 s. Seen apart from the target before, it keeps its own
    track, the overlap makes a contest, and the twin is never followed."""
    prof = load_profile("sim", [])
    layout = tmp_path / "layout_1036.yaml"
    write(1036, layout, max_target_speed=prof.limits.max_vx)
    m = eval_follow(str(layout), "ppo", 1036, tmp_path / "run", prof, max_sim_s=45.0, progress=False, trace=True)
    rows = list(read(tmp_path / "run" / "trace.jsonl"))
    assert rows[-1]["t"] > 44.0
    contests = [e for r in rows for e in r["events"] if e["kind"] == "contest" and 37.0 <= e["t"] <= 41.0]
    assert contests, "no contest while the twin was behind the target"
    assert m["wrong_person_ticks"] == 0 == summarise(tmp_path / "run" / "trace.jsonl")["wrong_person_ticks"]
