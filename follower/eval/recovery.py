"""The paper's recovery experiment (Fig. 17) in simulation, on the whole behaviour tree.

Each trial: a fresh world (a 12 m x 12 m room), the target standing ~1.2 m in front of the robot,
``SETTLE_S`` of following, then the target is teleported ("moved rapidly") to a random gap of
0.5-2 m (``SimWorld.distance_to`` convention) at a random angle of 60-180 deg on a random side of
the camera's gaze, facing the robot within +-20 deg: out of view. Optional distractors stand still
around the robot (1-3.5 m away, outside the first view, never where the target lands). Optional
**bystanders** appear at the move, 30-90 deg from the target's new bearing (either side) at a gap of
0.5-2.5 m, facing the robot within +-20 deg, standing or walking (the paper's random walker); with
``lookalike`` they wear the target's clothes within CIE76 ΔE < 15 (shirt and pants each) and have
its height (so its build: one body model scaled by height), else random clothes. The full
tree runs (:class:`FollowerApp`, ticked and stepped directly: fast, no sleeping) until the same
person is followed again or the trial's time is up. Time to re-acquire counts from the move, so it
includes ``recovery.lost_timeout_s`` of standing still before the search starts.

Per trial: whether the first stage (RotateSearch, before any speech) re-acquired the *same*
identity and after how long (from the move), whether the followed box covered another person for
at least 0.5 s at any time after the move (``wrong_person``: a hijack, with or without a loss
first), whether the robot asked for help (the second stage: speech, the world's scripted responder
walks in front and touches the head, Retarget) and whether that got the target back.

Identity is by truth at every tick (:mod:`follower.eval.identity`): the blackboard's target box
against every person's visible box in the same frame, best IoU >= 0.3.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from py_trees.common import Status
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeRemainingColumn,
)

from follower.app import FollowerApp
from follower.behaviors import keys
from follower.config import Profile
from follower.errors import ConfigError
from follower.eval import identity
from follower.geometry import BODY_HALF_DEPTH
from follower.sim.people import RandomWalker, Static, delta_e76, lookalike_clothes

SETTLE_S = 2.0  # following before the target is moved
CONFIRM_S = 1.0  # keep running after a re-acquisition, so that a swap right after it is seen
HELP_S = 8.0  # room for the second stage after the speech (responder delay, walk, touch)
ANGLE_DEG = (60.0, 180.0)
BYSTANDER_ANGLE_DEG = (30.0, 90.0)  # from the target's new bearing, either side
BYSTANDER_DISTANCE_M = (0.5, 2.5)  # gap, as DISTANCE_M
BYSTANDER_MOTIONS = ("standing", "walking", "mixed")
START_VIEW_CLEAR = 0.6  # rad: distractors stand at least this far off the robot's first view
DISTANCE_M = (0.5, 2.0)
HALF_ROOM = 6.0
ROOM = {
    "name": "recovery_eval",
    "walls": [
        [-HALF_ROOM, -HALF_ROOM, HALF_ROOM, -HALF_ROOM],
        [HALF_ROOM, -HALF_ROOM, HALF_ROOM, HALF_ROOM],
        [HALF_ROOM, HALF_ROOM, -HALF_ROOM, HALF_ROOM],
        [-HALF_ROOM, HALF_ROOM, -HALF_ROOM, -HALF_ROOM],
    ],
    "robot": {"x": 0.0, "y": 0.0, "theta": 0.0},
    "target": {"behaviour": "static", "start": [1.2, 0.0], "yaw": math.pi},
}
OUTCOMES = ("search", "help", "wrong_person", "not_recovered")
OUTCOME_LABELS = {
    "search": "re-acquired by the search",
    "help": "recovered by speech + head touch",
    "wrong_person": "another person taken",
    "not_recovered": "not recovered",
}


@dataclass
class TrialRecord:
    index: int
    angle_deg: float  # from the camera's gaze at the move, unsigned
    side: str  # "left" | "right"
    distance_m: float
    distractors: int
    locked_at_start: bool
    bystanders: int = 0  # placed at the move
    lookalike: bool = False
    bystander_motion: list[str] | None = None  # "standing" | "walking" per bystander
    bystander_de: list[list[float]] | None = None  # [shirt, pants] CIE76 ΔE from the target's, per bystander
    bystander_in_view: int = 0  # bystanders inside the camera's field of view at the move
    first_stage: bool = False  # same identity back before any speech
    time_to_reacquire_s: float | None = None  # from the move, first stage only
    before_search: bool = False  # re-acquired while still holding still (before RotateSearch)
    wrong_person: bool = False  # a hijack (>= 0.5 s on someone else) at any time after the move
    wrong_person_stage: str | None = None  # "search" | "help": before or after the speech
    hijack_without_loss: bool = False  # the box went to someone else before the target was ever lost
    time_to_wrong_person_s: float | None = None  # from the move to the start of the first hijack
    wrong_person_ticks: int = 0  # after the move
    wrong_person_s: float = 0.0
    hijacks: int = 0
    reached_second_stage: bool = False  # asked for help
    second_stage: bool | None = None  # recovered after the speech (None: not reached)
    time_to_second_stage_recovery_s: float | None = None
    outcome: str = "not_recovered"
    sim_s: float = 0.0


def choose_perception(profile: Profile, perception: str = "auto") -> tuple[Profile, str]:
    """The profile to run and a label saying which perception it uses.

    ``auto``: the project's detector + tracker (``perception: camera``) when their model files are
    there, else the simulator oracle, saying why.
    """
    if perception not in ("auto", "camera", "oracle"):
        raise ConfigError(f"perception must be auto, camera or oracle, got '{perception}'")
    det, trk = profile.detector, profile.tracker
    missing = []
    if det.kind != "hog" and not profile.resolve(det.model).exists():
        missing.append(det.model)
    if trk.embedder == "cnn" and not profile.resolve(trk.reid_model).exists():
        missing.append(trk.reid_model)
    camera_label = f"camera (detector {det.kind}{'' if det.kind == 'hog' else ' ' + det.model}, re-id {trk.embedder}" + (
        f" {trk.reid_model})" if trk.embedder == "cnn" else ")"
    )
    if perception == "oracle" or (perception == "auto" and missing):
        label = "oracle" + (f" (camera models missing: {', '.join(missing)})" if missing and perception == "auto" else "")
        return profile.model_copy(update={"perception": "oracle"}), label
    if missing:
        raise ConfigError(f"perception camera needs {', '.join(missing)} (train them first, or use --perception oracle)")
    return profile.model_copy(update={"perception": "camera"}), camera_label


def _free(xy: np.ndarray, others: list[np.ndarray], robot_xy: np.ndarray, clearance: float = 0.8) -> bool:
    if np.any(np.abs(xy) > HALF_ROOM - 0.6):
        return False
    if np.linalg.norm(xy - robot_xy) < 0.5:
        return False
    return all(np.linalg.norm(xy - o) >= clearance for o in others)


def _place_bystanders(world, rng: np.random.Generator, n: int, lookalike: bool, motion: str, target_xy: np.ndarray,
                      others: list[np.ndarray], rec: TrialRecord) -> None:
    """Spawn ``n`` bystanders 30-90 deg from the target's new bearing (see the module docstring)."""
    x, y, th = world.robot_pose()
    robot_xy = np.array([x, y])
    tgt = world.person(world.target_id)
    bearing = math.atan2(target_xy[1] - y, target_xy[0] - x)
    gaze = th + world.robot_state().head_yaw
    half_fov = math.radians(world.rgb_info.hfov_deg) / 2
    placed = [target_xy, *others]
    rec.bystander_motion, rec.bystander_de = [], []
    for _ in range(n):
        for _try in range(200):
            a = bearing + float(rng.choice([-1.0, 1.0])) * math.radians(float(rng.uniform(*BYSTANDER_ANGLE_DEG)))
            gap = float(rng.uniform(*BYSTANDER_DISTANCE_M))
            xy = robot_xy + (gap + BODY_HALF_DEPTH) * np.array([math.cos(a), math.sin(a)])
            if _free(xy, placed, robot_xy, clearance=0.8):
                break
        else:
            continue  # no room (recorded: rec.bystanders counts those placed)
        if lookalike:
            shirt, pants = lookalike_clothes(tgt.shirt, tgt.pants, rng)
            height = tgt.height
        else:
            shirt, pants, height = None, None, float(rng.uniform(1.6, 1.9))
        walking = motion == "walking" or (motion == "mixed" and rng.random() < 0.5)
        beh = RandomWalker(np.random.default_rng(int(rng.integers(1 << 30))), 0.5) if walking else Static()
        face = math.atan2(y - xy[1], x - xy[0]) + float(rng.uniform(-0.35, 0.35))
        pid = world.spawn_person(float(xy[0]), float(xy[1]), face, height, shirt, pants, beh)
        person = world.person(pid)
        placed.append(xy)
        rec.bystanders += 1
        rec.bystander_motion.append("walking" if walking else "standing")
        rec.bystander_de.append([round(delta_e76(person.shirt, tgt.shirt), 2), round(delta_e76(person.pants, tgt.pants), 2)])
        rel = math.atan2(math.sin(a - gaze), math.cos(a - gaze))
        rec.bystander_in_view += int(abs(rel) < half_fov)


def run_trial(
    profile: Profile,
    seed: int,
    index: int,
    distractors: int = 0,
    bystanders: int = 0,
    lookalike: bool = False,
    bystander_motion: str = "standing",
) -> TrialRecord:
    """One trial on a fresh world; ``profile`` already carries the perception to use."""
    rng = np.random.default_rng([seed, index])
    app = FollowerApp(profile, scenario=ROOM, seed=int(rng.integers(1 << 30)))
    app.setup()
    dt = profile.dt
    try:
        world = app.world
        tid = world.target_id
        robot_xy = np.array(world.robot_pose()[:2])
        angle = float(rng.uniform(*ANGLE_DEG))
        side = float(rng.choice([-1.0, 1.0]))
        dist = float(rng.uniform(*DISTANCE_M))
        placed: list[np.ndarray] = [np.array(world.person(tid).xy)]  # the landing spot avoids them later
        for _ in range(distractors):
            for _try in range(100):
                # outside the first view, so the start locks the target (they never share the view
                # with it before the move: the tracker cannot rule them out for having coexisted)
                r, a = rng.uniform(1.0, 3.5), rng.uniform(START_VIEW_CLEAR, 2 * math.pi - START_VIEW_CLEAR)
                xy = robot_xy + r * np.array([math.cos(a), math.sin(a)])
                if _free(xy, placed, robot_xy):
                    break
            yaw = math.atan2(*(robot_xy - xy)[::-1]) + rng.uniform(-0.8, 0.8)
            world.spawn_person(float(xy[0]), float(xy[1]), float(yaw), float(rng.uniform(1.6, 1.9)), behaviour=Static())
            placed.append(xy)
        # bystanders get their own random stream: the trial's moves stay those without them
        by_rng = np.random.default_rng([seed, index, 1])
        ident = identity.IdentityLog(dt)

        def tick() -> str:
            """Tick the tree, judge the followed box against the truth of the frame it came from, step."""
            app.tick()
            box = getattr(app.blackboard(keys.TARGET), "box", None)
            label = ident.add_truth(world.t, box, world.truth(), tid)
            app.robot.advance(dt)
            return label

        label = identity.ABSENT
        for _ in range(int(round(SETTLE_S / dt))):
            label = tick()
        locked = label == identity.RIGHT
        rec = TrialRecord(index, round(angle, 1), "left" if side > 0 else "right", round(dist, 3), distractors, bool(locked),
                          lookalike=lookalike)
        if not locked:
            rec.outcome = "not_locked"
            rec.sim_s = round(world.t, 2)
            return rec

        # move the target out of view, relative to where the camera looks now
        x, y, th = world.robot_pose()
        gaze = th + world.robot_state().head_yaw
        others = [p.xy for p in world.people if p.person_id != tid and p.present]
        for _try in range(200):
            a = gaze + side * math.radians(angle)
            xy = np.array([x, y]) + (dist + BODY_HALF_DEPTH) * np.array([math.cos(a), math.sin(a)])
            if _free(xy, others, np.array([x, y]), clearance=0.7):
                break
            angle = float(rng.uniform(*ANGLE_DEG))
            dist = float(rng.uniform(*DISTANCE_M))
        rec.angle_deg, rec.distance_m = round(angle, 1), round(dist, 3)
        face = math.atan2(y - xy[1], x - xy[0]) + float(rng.uniform(-0.35, 0.35))
        world.teleport_person(tid, float(xy[0]), float(xy[1]), face)
        if bystanders:
            _place_bystanders(world, by_rng, bystanders, lookalike, bystander_motion, xy, others, rec)
        t_move = world.t
        rec_cfg = profile.recovery
        limit = rec_cfg.lost_timeout_s + rec_cfg.search_timeout_s + HELP_S
        searched = False
        t_lost: float | None = None  # first tick after the move without a target box
        t_speech: float | None = None
        t_done: float | None = None
        while world.t - t_move < limit:
            t_now = world.t
            label = tick()
            now = t_now - t_move
            statuses = app.leaf_statuses()
            if statuses.get("RotateSearch", Status.INVALID) != Status.INVALID:
                searched = True
            if t_speech is None and world.spoken:
                t_speech = now
                rec.reached_second_stage = True
            if label == identity.ABSENT and t_lost is None:
                t_lost = now  # the first tick still shows the frame from before the move
            hijack = ident.first_hijack(since=t_move)
            if hijack is not None and not rec.wrong_person:
                rec.wrong_person = True
                start = hijack.t_start - t_move
                rec.time_to_wrong_person_s = round(start, 3)
                rec.wrong_person_stage = "search" if t_speech is None or start < t_speech else "help"
                rec.hijack_without_loss = t_lost is None or start < t_lost
                if rec.wrong_person_stage == "search":  # the search did not bring back the *same* person
                    rec.first_stage, rec.time_to_reacquire_s = False, None
                t_done = now if t_done is None else t_done
            if label == identity.RIGHT and t_lost is not None:
                if t_speech is None and not rec.first_stage and not rec.wrong_person:
                    rec.first_stage = True
                    rec.time_to_reacquire_s = round(now, 3)
                    rec.before_search = not searched
                if t_speech is not None and not rec.second_stage:
                    rec.second_stage = True
                    rec.time_to_second_stage_recovery_s = round(now - t_speech, 3)
                if t_done is None:
                    t_done = now
            if t_done is not None and now - t_done >= CONFIRM_S:
                break
        summ = ident.summary(since=t_move)
        rec.wrong_person_ticks, rec.wrong_person_s, rec.hijacks = summ["wrong_person_ticks"], summ["wrong_person_s"], summ["hijacks"]
        if rec.reached_second_stage and rec.second_stage is None:
            rec.second_stage = False
        if rec.wrong_person:
            rec.outcome = "wrong_person"
        elif rec.first_stage:
            rec.outcome = "search"
        elif rec.second_stage:
            rec.outcome = "help"
        rec.sim_s = round(world.t, 2)
        return rec
    finally:
        app.shutdown()


def summarise(records: list[TrialRecord], perception: str) -> dict[str, Any]:
    valid = [r for r in records if r.locked_at_start]
    n = len(valid)
    times = [r.time_to_reacquire_s for r in valid if r.first_stage and r.time_to_reacquire_s is not None]
    second = [r for r in valid if r.reached_second_stage]
    counts = {o: sum(1 for r in valid if r.outcome == o) for o in OUTCOMES}
    neither = [r for r in valid if not r.first_stage and not r.wrong_person]
    return {
        "trials": len(records),
        "valid_trials": n,
        "not_locked_at_start": len(records) - n,
        "first_stage_success_rate": round(sum(r.first_stage for r in valid) / n, 4) if n else None,
        "wrong_person_rate": round(sum(r.wrong_person for r in valid) / n, 4) if n else None,
        "median_time_to_reacquire_s": round(statistics.median(times), 3) if times else None,
        "second_stage_success_rate": round(sum(bool(r.second_stage) for r in second) / len(second), 4) if second else None,
        "second_stage_trials": len(second),
        "asked_for_help": len(second),
        "second_stage_rate": round(len(second) / n, 4) if n else None,
        "neither_found_nor_mistaken": len(neither),
        "neither_asked_for_help": sum(r.reached_second_stage for r in neither),
        "wrong_person_trials": sum(r.wrong_person for r in valid),
        "hijack_without_loss": sum(r.hijack_without_loss for r in valid),
        "wrong_person_ticks": sum(r.wrong_person_ticks for r in valid),
        "wrong_person_s": max((r.wrong_person_s for r in valid), default=0.0),
        "hijacks": sum(r.hijacks for r in valid),
        "reacquired_before_search": sum(r.before_search for r in valid),
        "outcomes": counts,
        "perception": perception,
    }


def plot(records: list[TrialRecord], path: Path, title: str = "") -> None:
    import matplotlib  # lazy: heavy, only for the plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    valid = [r for r in records if r.locked_at_start]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.6))
    counts = [(OUTCOME_LABELS[o], sum(1 for r in valid if r.outcome == o)) for o in OUTCOMES]
    counts = [(lbl, c) for lbl, c in counts if c]
    colours = {"re-acquired by the search": "#4c9f70", "recovered by speech + head touch": "#e0a030",
               "another person taken": "#c0392b", "not recovered": "#7f8c8d"}
    if counts:
        ax1.pie([c for _, c in counts], labels=[f"{lbl}\n{c}" for lbl, c in counts], autopct="%1.1f%%",
                colors=[colours[lbl] for lbl, _ in counts], startangle=90, counterclock=False)
    ax1.set_title(f"Outcomes of {len(valid)} trials")
    edges = np.arange(ANGLE_DEG[0], ANGLE_DEG[1] + 1e-6, 20.0)
    centres, rates, ns = [], [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [r for r in valid if lo <= r.angle_deg < hi or (hi == edges[-1] and r.angle_deg == hi)]
        centres.append((lo + hi) / 2)
        ns.append(len(sel))
        rates.append(sum(r.first_stage for r in sel) / len(sel) if sel else 0.0)
    ax2.bar(centres, rates, width=16, color="#4c9f70", alpha=0.8, label="first-stage success")
    for cx, rt, k in zip(centres, rates, ns):
        ax2.text(cx, rt + 0.02, f"n={k}", ha="center", fontsize=8)
    ax2.set_ylim(0, 1.15)
    ax2.set_xlabel("angle of the target from the gaze at the move (deg)")
    ax2.set_ylabel("first-stage success rate")
    tw = ax2.twinx()
    pts = [(r.angle_deg, r.time_to_reacquire_s) for r in valid if r.first_stage and r.time_to_reacquire_s is not None]
    if pts:
        tw.scatter(*zip(*pts), s=12, color="#2c3e50", label="time to re-acquire")
    tw.set_ylabel("time to re-acquire (s, dots)")
    ax2.set_title("Search success against angle")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def eval_recovery(
    trials: int,
    seed: int,
    out: Path,
    profile: Profile,
    distractors: int = 0,
    progress: bool = True,
    perception: str = "auto",
    bystanders: int = 0,
    lookalike: bool = False,
    bystander_motion: str = "standing",
) -> dict:
    """Run ``trials`` recovery trials; write ``out/metrics.json`` and ``out/recovery.png``."""
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    if distractors < 0 or distractors > 12:
        raise ConfigError(f"distractors must be 0-12, got {distractors}")
    if bystanders < 0 or bystanders > 6:
        raise ConfigError(f"bystanders must be 0-6, got {bystanders}")
    if bystander_motion not in BYSTANDER_MOTIONS:
        raise ConfigError(f"bystander motion must be one of {', '.join(BYSTANDER_MOTIONS)}, got '{bystander_motion}'")
    if lookalike and not bystanders:
        raise ConfigError("--lookalike dresses the bystanders like the target: give --bystanders N (N >= 1)")
    run_profile, label = choose_perception(profile, perception)
    sim = run_profile.sim.model_copy(update={"touch_responder": True, "gui": False, "distractors": 0})
    run_profile = run_profile.model_copy(update={"sim": sim})
    if run_profile.robot.backend != "sim":
        run_profile = run_profile.model_copy(update={"robot": run_profile.robot.model_copy(update={"backend": "sim"})})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records: list[TrialRecord] = []
    t0 = time.perf_counter()

    def one(i: int) -> TrialRecord:
        r = run_trial(run_profile, seed, i, distractors, bystanders, lookalike, bystander_motion)
        records.append(r)
        return r

    if progress:
        with Progress(TextColumn("recovery"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                      TimeRemainingColumn()) as bar:
            task = bar.add_task("trials", total=trials, info="")
            for i in range(trials):
                one(i)
                ok = sum(r.first_stage for r in records)
                bad = sum(r.wrong_person for r in records)
                asked = sum(r.reached_second_stage for r in records)
                bar.update(task, advance=1, info=f"search {ok}/{len(records)}  wrong {bad}  asked {asked}")
    else:
        for i in range(trials):
            one(i)
    metrics = summarise(records, label)
    metrics.update(
        {
            "seed": seed,
            "distractors": distractors,
            "bystanders": bystanders,
            "lookalike": lookalike,
            "bystander_motion": bystander_motion,
            "identity_rule": identity.RULE,
            "profile": profile.name,
            "controller": run_profile.controller.kind,
            "protocol": {
                "settle_s": SETTLE_S,
                "angle_deg": list(ANGLE_DEG),
                "distance_m": list(DISTANCE_M),
                "move": "teleport, out of view, facing the robot +-20 deg",
                "lost_timeout_s": run_profile.recovery.lost_timeout_s,
                "search_timeout_s": run_profile.recovery.search_timeout_s,
                "drive_to_last_seen": run_profile.recovery.drive_to_last_seen,
                "bystanders": "at the move, 30-90 deg from the target's new bearing, gap 0.5-2.5 m, facing the robot +-20 deg"
                + ("; clothes within CIE76 dE < 15 of the target's, its height" if lookalike else "; random clothes"),
                "wrong_person": "a hijack (>= 0.5 s on someone else) at any tick after the move",
            },
            "wall_time_s": round(time.perf_counter() - t0, 1),
            "records": [asdict(r) for r in records],
        }
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    fs = metrics["first_stage_success_rate"]
    crowd = f"{distractors} distractors" + (f", {bystanders} {'look-alike ' if lookalike else ''}bystanders ({bystander_motion})" if bystanders else "")
    title = f"{label}; seed {seed}, {crowd}; first stage {fs if fs is None else f'{fs:.0%}'}"
    plot(records, out / "recovery.png", title)
    return metrics
