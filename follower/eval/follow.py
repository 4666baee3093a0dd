"""The paper's following experiment (its Figs. 13-14): the person walks the scenario out and back.

The full loop runs: rendered cameras, the profile's perception (the project's detector, tracker
and depth pose by default), the tree, the chosen controller and the safety layer. The figure
draws both paths over the map, outbound blue and return red, with grey lines joining the
person's and the robot's positions at the same instants.

``scenario`` is 1, 2, 3, a shipped scenario's name (``corridor_lookalike``, ``zigzag_lookalike``,
``home_lookalike``: the same walks with a person dressed like the target crossing between robot
and target) or a path. Identity is by truth at every tick (:mod:`follower.eval.identity`):
``wrong_person_ticks``, ``wrong_person_s``, ``hijacks`` beside ``target_id_switches``.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import Progress

from follower.app import FollowerApp
from follower.config import Profile
from follower.errors import ConfigError, Interrupted
from follower.eval.motion import SuiteLog

MAX_SIM_S = 400.0


def eval_follow(
    scenario: str,
    controller: str,
    seed: int,
    out: Path,
    profile: Profile,
    max_sim_s: float = MAX_SIM_S,
    progress: bool = True,
    hooks: list[Any] | None = None,
    trace: bool = False,
) -> dict[str, Any]:
    """``hooks``: more callables(app) run after every tick (``eval suite``'s logs); one with a
    ``summary()`` adds its figures to the result. ``trace``: also write ``out/trace.jsonl``
    (:mod:`follower.eval.trace`)."""
    if controller not in ("ppo", "proportional"):
        raise ConfigError(f"--controller must be ppo or proportional, got '{controller}'")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    app = FollowerApp(profile, scenario=scenario, seed=seed, controller=controller)
    app.setup()
    world = app.world
    if world is None or world.target_id is None:
        app.shutdown()
        raise ConfigError("eval follow needs the simulator and a scenario with a target path")
    target = world.person(world.target_id)
    walker = target.behaviour  # kept: the scripted helper may swap the behaviour for a while
    if not hasattr(walker, "returning"):
        app.shutdown()
        raise ConfigError(f"scenario {scenario}: the target must be a waypoint walker (out_and_back) for eval follow")
    traj: list[tuple[float, float, float, float, float, bool]] = []

    def log(a: FollowerApp) -> None:
        x, y, _ = world.robot_pose()
        traj.append((world.t, x, y, target.state.x, target.state.y, bool(walker.returning)))

    app.on_tick.append(log)
    hooks = list(hooks or [])
    if not any(isinstance(h, SuiteLog) for h in hooks):
        hooks.append(SuiteLog(profile))  # bearing, lateral share, walls, stuck spells: every run
    if trace:
        from follower.eval.trace import TRACE_FILE, TraceLog  # lazy: only when asked

        hooks.append(TraceLog(out / TRACE_FILE))
    app.on_tick.extend(hooks)
    bar = None
    if progress:
        bar = Progress(transient=True)
        task = bar.add_task(f"scenario {scenario}, {controller}", total=None)
        app.on_tick.append(lambda a: bar.update(task, description=f"scenario {scenario}, {controller}: t={a.robot.now():.0f} s"))
        bar.start()

    timed_out = []

    def guard(a: FollowerApp) -> None:
        if a.robot.now() >= max_sim_s:
            timed_out.append(True)
            raise KeyboardInterrupt  # run() treats this as a clean stop; `completed` stays false

    app.on_tick.append(guard)
    segments = world.segments.copy()
    try:
        m = app.run(None, fast=True)  # ends by itself 3 s after the walk is done
    finally:
        if bar is not None:
            bar.stop()
        for h in hooks:
            if hasattr(h, "close"):
                h.close()
    if m.extra.get("ended") == "signal" and not timed_out:  # a real signal: the evaluation stops too
        name = str(m.extra.get("signal") or "SIGINT")
        raise Interrupted(f"stopped by {name} during {scenario} after {m.sim_time_s:.1f} s robot time: nothing written for it",
                          int(getattr(signal, name, signal.SIGINT)))
    metrics = m.as_dict()
    result = {
        "scenario": scenario,
        "controller": controller,
        "perception": profile.perception,
        "seed": seed,
        "completed": bool(m.completed) and metrics["in_range_fraction"] > 0.0,
        "in_range_fraction": metrics["in_range_fraction"],
        "mean_abs_distance_error_m": metrics["mean_abs_distance_error_m"],
        "min_distance_m": metrics["min_distance_m"],
        "max_distance_m": metrics["max_distance_m"],
        "lost_events": metrics["lost_events"],
        "target_id_switches": metrics["target_id_switches"],
        **{k: metrics.get(k) for k in ("wrong_person_ticks", "wrong_person_s", "hijacks", "right_person_ticks", "ambiguous_ticks",
                                       "unmatched_ticks", "wrong_people", "identity_rule")},
        "sim_time_s": metrics["sim_time_s"],
        "wall_time_s": metrics["wall_time_s"],
        "status_counts": metrics["status_counts"],
    }
    for h in hooks:
        if hasattr(h, "summary"):
            result.update(h.summary())
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    plot_trajectory(np.asarray(traj, dtype=np.float64), segments, out / "trajectory.png", f"scenario {scenario} — {controller}")
    return result


def plot_trajectory(traj: np.ndarray, segments: np.ndarray, path: Path, title: str) -> None:
    import matplotlib  # lazy: heavy, only for the plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    fig, ax = plt.subplots(figsize=(7, 6))
    for x1, y1, x2, y2 in segments:
        ax.plot([x1, x2], [y1, y2], color="0.2", lw=2)
    if len(traj):
        ret = traj[:, 5] > 0.5
        for mask, colour, label in ((~ret, "tab:blue", "outbound"), (ret, "tab:red", "return")):
            if mask.any():
                ax.plot(traj[mask, 3], traj[mask, 4], color=colour, lw=2, label=f"person ({label})")
                ax.plot(traj[mask, 1], traj[mask, 2], color=colour, lw=1.2, ls="--", label=f"robot ({label})")
        step = max(1, len(traj) // 40)
        for row in traj[::step]:
            ax.plot([row[1], row[3]], [row[2], row[4]], color="0.6", lw=0.6)
        ax.plot(traj[0, 1], traj[0, 2], "ks", label="robot start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
