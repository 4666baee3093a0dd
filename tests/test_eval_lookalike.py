"""The look-alike evaluation options run at tiny sizes and write the identity keys."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from follower.cli import app as cli_app
from follower.config import load_profile
from follower.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent

IDENTITY_KEYS = ("wrong_person_ticks", "wrong_person_s", "hijacks")


def _oracle_quick():
    return load_profile("sim", ["perception=oracle", "controller.kind=proportional", "recovery.lost_timeout_s=0.5",
                                "recovery.search_timeout_s=0.2", "sim.render_depth=false"])


def test_eval_recovery_with_a_lookalike_bystander_writes_identity_and_help_keys(tmp_path):
    from follower.eval.recovery import eval_recovery

    m = eval_recovery(1, 3, tmp_path, _oracle_quick(), progress=False, perception="oracle", bystanders=1, lookalike=True,
                      bystander_motion="walking")
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for k in (*IDENTITY_KEYS, "wrong_person_rate", "first_stage_success_rate", "asked_for_help", "second_stage_rate",
              "neither_found_nor_mistaken", "hijack_without_loss", "identity_rule"):
        assert k in saved, k
    rec = m["records"][0]
    assert rec["bystanders"] == 1 and rec["bystander_motion"] == ["walking"] and rec["lookalike"]
    assert all(de < 15.0 for de in rec["bystander_de"][0])
    assert m["asked_for_help"] == int(rec["reached_second_stage"])
    # oracle identities cannot be fooled by clothes: never the wrong person
    assert m["wrong_person_rate"] == 0.0 and m["hijacks"] == 0


def test_eval_recovery_refuses_lookalike_without_bystanders(tmp_path):
    from follower.eval.recovery import eval_recovery

    with pytest.raises(ConfigError, match="bystanders"):
        eval_recovery(1, 0, tmp_path, _oracle_quick(), progress=False, perception="oracle", lookalike=True)
    with pytest.raises(ConfigError, match="motion"):
        eval_recovery(1, 0, tmp_path, _oracle_quick(), progress=False, perception="oracle", bystanders=1, bystander_motion="running")


def test_eval_tracking_lookalike_fraction_from_the_cli(tmp_path):
    r = CliRunner().invoke(cli_app, ["eval", "tracking", "--sequences", "1", "--boxes", "noisy-truth", "--lookalike-fraction", "1",
                                     "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in (*IDENTITY_KEYS, "target_id_switches", "target_kept_rate", "hijacked_sequences", "lookalike_people", "crossers"):
        assert k in m, k
    assert m["lookalike_fraction"] == 1.0 and m["lookalike_people"] == m["crossers"] >= 1
    assert [p.name for p in (tmp_path / "sequences").glob("*.npz")] == ["seq_0_000_la100.npz"]
    assert "hijacks" in m["per_kind"]["crossing"]


def test_eval_follow_takes_a_lookalike_scenario_by_name(tmp_path, oracle_profile):
    from follower.eval.follow import eval_follow

    m = eval_follow("corridor_lookalike", "proportional", 0, tmp_path, oracle_profile, max_sim_s=2.0, progress=False)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for k in (*IDENTITY_KEYS, "target_id_switches", "in_range_fraction"):
        assert k in saved, k
    assert m["scenario"] == "corridor_lookalike" and m["wrong_person_ticks"] == 0 and m["right_person_ticks"] > 0


def test_eval_cli_lists_the_lookalike_options():
    runner = CliRunner()
    rec = runner.invoke(cli_app, ["eval", "recovery", "--help"], env={"COLUMNS": "200"})
    assert all(o in rec.output for o in ("--bystanders", "--lookalike", "--bystander-motion"))
    trk = runner.invoke(cli_app, ["eval", "tracking", "--help"], env={"COLUMNS": "200"})
    assert "--lookalike-fraction" in trk.output


@pytest.mark.skipif(not (ROOT / "models" / "detector.onnx").exists() or not (ROOT / "models" / "reid.onnx").exists(), reason="models not built")
def test_a_look_alike_crossing_close_in_front_of_the_target_in_pybullet_does_not_take_its_box():
    """The home look-alike scene, camera perception: at ~14.8 s a person in the target's clothes
    (shirt ΔE ~4) crosses 0.38 m in front of it, one detector box over both with the crosser's
    depth. The followed box must never cover the crosser, and the target must be followed again
    once it steps out (it was hijacked for the rest of the run before: 777 wrong ticks)."""
    from follower.app import FollowerApp
    from follower.behaviors import keys
    from follower.eval import identity

    prof = load_profile("sim", ["perception=camera", "controller.kind=proportional"])
    app = FollowerApp(prof, scenario="home_lookalike", seed=0)
    app.setup()
    ident = identity.IdentityLog(prof.dt)
    labels = []
    try:
        w = app.world
        while w.t < 18.5:
            app.tick()
            box = getattr(app.blackboard(keys.TARGET), "box", None)
            labels.append((w.t, ident.add_truth(w.t, box, w.truth(), w.target_id)))
            app.robot.advance(prof.dt)
    finally:
        app.shutdown()
    assert ident.summary()["wrong_person_ticks"] == 0
    assert any(lb == identity.RIGHT for t, lb in labels if t < 14.5)
    assert sum(lb == identity.RIGHT for t, lb in labels if t > 16.5) >= 15, "the target was not followed again after the crossing"


def _recovery_trial(monkeypatch, clothes):
    """Trial 12 of seed 2 (target to 1.4 m at the left, the bystander 1.6 m beside it, both out of
    view at the move), camera perception, the bystander in ``clothes(target shirt, pants)``."""
    from follower.eval import recovery as R

    monkeypatch.setattr(R, "lookalike_clothes", lambda shirt, pants, rng: clothes(shirt, pants))
    # the hold stands still (no GoToLastSeen), so that the search starts where the robot lost the
    # target and its sweep sees both; driven to the last sighting first, it saw only the target
    prof, _ = R.choose_perception(load_profile("sim", ["recovery.go_to_last_seen=false"]), "camera")
    prof = prof.model_copy(update={"sim": prof.sim.model_copy(update={"touch_responder": True, "distractors": 0})})
    return R.run_trial(prof, 2, 12, 0, 1, True, "standing")


@pytest.mark.skipif(not (ROOT / "models" / "detector.onnx").exists() or not (ROOT / "models" / "reid.onnx").exists(), reason="models not built")
def test_a_recovery_with_a_bystander_in_the_targets_very_clothes_asks_instead_of_guessing(monkeypatch):
    rec = _recovery_trial(monkeypatch, lambda shirt, pants: (shirt, pants))
    assert rec.bystanders == 1 and rec.bystander_de == [[0.0, 0.0]]
    assert not rec.wrong_person and rec.hijacks == 0
    assert rec.reached_second_stage and not rec.first_stage


@pytest.mark.skipif(not (ROOT / "models" / "detector.onnx").exists() or not (ROOT / "models" / "reid.onnx").exists(), reason="models not built")
def test_a_recovery_with_a_lookalike_in_another_hue_finds_the_target_by_its_clothes(monkeypatch):
    from follower.sim.people import lab_to_srgb, srgb_to_lab

    def other_hue(shirt, pants):  # same lightness, the shirt's a*b* turned by 12 (within dE 15)
        lab = srgb_to_lab(shirt)
        return tuple(float(v) for v in np.clip(lab_to_srgb(lab + np.array([0.0, 8.5, -8.5])), 0, 1)), pants

    rec = _recovery_trial(monkeypatch, other_hue)
    assert 8.0 < rec.bystander_de[0][0] < 15.0 and rec.bystander_de[0][1] == 0.0
    assert not rec.wrong_person and rec.hijacks == 0
    assert rec.first_stage and not rec.reached_second_stage
