"""Identity by truth (follower/eval/identity.py) and look-alike clothes, on constructed cases."""

from __future__ import annotations

import numpy as np
import pytest

from follower.eval import identity
from follower.eval.identity import (
    ABSENT,
    AMBIGUOUS,
    RIGHT,
    UNMATCHED,
    WRONG,
    IdentityLog,
    classify,
)
from follower.sim.people import (
    delta_e76,
    lookalike_clothes,
    random_clothes,
    srgb_to_lab,
)

TARGET, OTHER = 1, 2
# the target on the left, another person on the right, apart
BOXES = np.array([[40.0, 50.0, 80.0, 170.0], [200.0, 50.0, 240.0, 170.0]])
IDS = [TARGET, OTHER]
DT = 1.0 / 15.0


def test_a_box_over_the_target_is_right_and_over_someone_else_is_wrong():
    assert classify(BOXES[0] + 2, IDS, BOXES, TARGET) == (RIGHT, TARGET)
    assert classify(BOXES[1] - 3, IDS, BOXES, TARGET) == (WRONG, OTHER)


def test_no_box_is_absent_and_a_box_on_nobody_is_unmatched():
    assert classify(None, IDS, BOXES, TARGET) == (ABSENT, None)
    assert classify([120.0, 50.0, 160.0, 170.0], IDS, BOXES, TARGET) == (UNMATCHED, None)  # between them
    assert classify(BOXES[0], [], np.zeros((0, 4)), TARGET) == (UNMATCHED, None)


def test_the_match_threshold_is_iou_0_3():
    w = BOXES[1, 2] - BOXES[1, 0]
    # shifted sideways by s: IoU = (w - s) / (w + s); 0.35 counts, 0.25 does not
    for iou, label in ((0.35, WRONG), (0.25, UNMATCHED)):
        s = w * (1 - iou) / (1 + iou)
        box = BOXES[1] + np.array([s, 0, s, 0])
        assert classify(box, IDS, BOXES, TARGET)[0] == label


def test_two_people_overlapping_alike_in_the_image_is_ambiguous_not_wrong():
    boxes = np.array([[100.0, 50.0, 140.0, 170.0], [104.0, 50.0, 144.0, 170.0]])  # target and a crosser, nearly one box
    assert classify([103.0, 50.0, 143.0, 170.0], IDS, boxes, TARGET)[0] == AMBIGUOUS  # IoU 0.86 vs 0.95
    # clearly on the crosser (the target only partly behind): wrong
    boxes = np.array([[100.0, 50.0, 140.0, 170.0], [125.0, 50.0, 165.0, 170.0]])
    assert classify([125.0, 50.0, 165.0, 170.0], IDS, boxes, TARGET)[0] == WRONG


def _log(labels: str) -> IdentityLog:
    """r = on the target, w = on the other person, . = no box."""
    log = IdentityLog(DT)
    for k, c in enumerate(labels):
        box = {"r": BOXES[0], "w": BOXES[1], ".": None}[c]
        log.add(k * DT, box, IDS, BOXES, TARGET)
    return log


def test_a_hijack_needs_half_a_second_on_someone_else():
    short = _log("rrrr" + "w" * 7 + "rrrr").summary()  # 7 ticks = 0.47 s
    assert short["wrong_person_ticks"] == 7 and short["hijacks"] == 0
    assert short["wrong_person_s"] == pytest.approx(7 * DT, abs=1e-3)
    long = _log("rrrr" + "w" * 8 + "rrrr").summary()  # 8 ticks = 0.53 s
    assert long["hijacks"] == 1 and long["wrong_people"] == [OTHER]


def test_missed_frames_inside_an_episode_do_not_end_it_but_a_right_tick_does():
    bridged = _log("rr" + "wwww..wwww" + "rr").summary()
    assert bridged["wrong_person_ticks"] == 8 and bridged["hijacks"] == 1
    assert bridged["wrong_person_s"] == pytest.approx(10 * DT, abs=1e-3)
    split = _log("rr" + "wwwwrwwww" + "rr").summary()
    assert split["hijacks"] == 0 and split["wrong_person_s"] == pytest.approx(4 * DT, abs=1e-3)
    gap = _log("wwww" + "." * 5 + "wwww").summary()  # 0.33 s without a box: two episodes
    assert gap["hijacks"] == 0


def test_episodes_since_a_time_and_the_first_hijack():
    log = _log("w" * 10 + "r" * 5 + "w" * 9)
    assert len(log.episodes()) == 2
    first = log.first_hijack(since=12 * DT)
    assert first is not None and first.t_start == pytest.approx(15 * DT)
    assert log.summary(since=12 * DT)["hijacks"] == 1


def test_combine_adds_ticks_and_keeps_the_longest_run():
    a, b = _log("w" * 9).summary(), _log("w" * 3 + "r").summary()
    c = identity.combine([a, b])
    assert c["wrong_person_ticks"] == 12 and c["hijacks"] == 1 and c["wrong_person_s"] == a["wrong_person_s"]
    assert identity.id_switches([None, 3, 3, None, 4, 4, 3]) == 2


def test_run_metrics_carry_the_identity_keys():
    from follower.app import RunMetrics

    m = RunMetrics(0.5, 2.0, 1.0, identity=_log("rrr" + "w" * 8))
    d = m.as_dict()
    for k in ("wrong_person_ticks", "wrong_person_s", "hijacks", "target_id_switches", "identity_rule"):
        assert k in d
    assert d["hijacks"] == 1 and d["wrong_person_ticks"] == 8
    assert "wrong_person_ticks" not in RunMetrics(0.5, 2.0, 1.0).as_dict()  # no simulator truth: no claim


def test_lab_and_lookalike_clothes_are_within_delta_e_15():
    assert srgb_to_lab([1.0, 0.0, 0.0]) == pytest.approx([53.24, 80.09, 67.20], abs=0.02)
    assert srgb_to_lab([1.0, 1.0, 1.0]) == pytest.approx([100.0, 0.0, 0.0], abs=1e-3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        shirt, pants = random_clothes(rng)
        s2, p2 = lookalike_clothes(shirt, pants, rng)
        assert delta_e76(shirt, s2) < 15.0 and delta_e76(pants, p2) < 15.0
        assert all(0.0 <= c <= 1.0 for c in (*s2, *p2))


def test_lookalike_fraction_changes_only_the_crossers_clothes():
    from follower.eval.tracking.scenes import script_scene

    def scene(kind, f):
        return script_scene(kind, np.random.default_rng([0, 7]), f, np.random.default_rng([0, 7, 77]))

    for kind in ("crossing", "lookalike"):
        _, plain, _ = scene(kind, 0.0)
        _, alike, _ = scene(kind, 1.0)
        assert [p["start"] for p in plain] == [p["start"] for p in alike]
        target = alike[0]
        crossers = [p for p in alike if p.get("crosser")]
        assert crossers and all(p.get("lookalike") and p.get("target_height") for p in crossers)
        assert all(delta_e76(p["shirt"], target["shirt"]) < 15 and delta_e76(p["pants"], target["pants"]) < 15 for p in crossers)
    _, occl, _ = scene("occlusion", 1.0)
    assert not any(p.get("lookalike") for p in occl)  # only crossers become look-alikes


def test_tracking_identity_counts_a_target_box_on_another_person_from_the_ground_truth():
    from follower.eval.tracking import (
        SequenceResult,
        TrackingSequence,
        sequence_identity,
    )
    from follower.types import CameraInfo

    n = 20
    gt = np.array([[k, pid, *BOXES[i], 1.0] for k in range(n) for i, pid in enumerate(IDS)])
    seq = TrackingSequence("s", "crossing", [b""] * n, np.arange(n) / 15.0, np.zeros((n, 2)), gt, np.zeros((0, 6)), TARGET,
                           CameraInfo("top", 320, 240, 57.2, 44.3), lookalike_ids=np.array([OTHER]), crossers=1)
    boxes = [BOXES[0]] * 5 + [BOXES[1]] * 10 + [None] * 5  # the target's track takes the other person, same id
    res = SequenceResult([(np.zeros(0, np.int64), np.zeros((0, 4)))] * n, boxes, [0.0] * n, [0.0] * n, [7] * 15 + [None] * 5)
    out = sequence_identity(seq, res)
    assert out["wrong_person_ticks"] == 10 and out["hijacks"] == 1 and out["lookalike_taken"]
    assert out["target_id_switches"] == 0  # the id did not change: only the truth sees it


def test_truth_of_a_real_world_tells_who_a_box_covers(sim_profile):
    from follower.sim.world import SimWorld

    prof = sim_profile.model_copy(update={"sim": sim_profile.sim.model_copy(update={"render_depth": False})})
    with SimWorld(prof, {"name": "two", "walls": [], "robot": {"x": 0, "y": 0, "theta": 0}}, seed=0, distractors=0) as w:
        a = w.spawn_person(2.5, 0.5, np.pi, 1.75, is_target=True)
        b = w.spawn_person(2.5, -0.5, np.pi, 1.75)
        truths = {t.person_id: t for t in w.truth()}
        log = IdentityLog(DT)
        assert log.add_truth(0.0, truths[a].box, truths.values(), a) == RIGHT
        assert log.add_truth(DT, truths[b].box, truths.values(), a) == WRONG
