"""Following in the space of layouts: ``follower eval suite``.

``N`` layouts are generated from seeds ``S, S+1, ...`` (:mod:`follower.sim.generate`), each is
run like ``eval follow`` (the same function, the full loop: cameras, perception, tree,
controller, safety layer) with a :class:`SuiteLog` hook that adds, per run:

* ``wall_contacts``: simulator steps in which the base touched a wall or furniture (pybullet
  contact of its collision cylinder, counted by the world),
* ``min_person_distance_m``: closest approach to anybody (front surface), and
  ``person_distance_violations``: ticks closer than ``distances.min_m`` to someone while the base
  was moving toward them (faster than 2 cm/s along the line to them),
* ``stuck_episodes``: stretches of more than 10 s with the base still (under 2 cm/s and
  0.05 rad/s) while the target was seen and out of range,
* ``recoveries``: times the tree entered the recovery branch (a recovery leaf was ticked after a
  tick without one),
* ``mean_abs_base_bearing_deg``: the target's bearing in the base frame, while seen;
  ``lateral_fraction``: sum of |vy| over sum of (|vx| + |vy|) of the measured base velocity.

``metrics.json`` (rewritten after every layout, ``"partial": true`` until the last, like
``table.md``; ``thumbnails.png`` at the end, or when the suite stops) has the suite's aggregates (``completed_rate``, ``in_range_median``,
``in_range_p10``, sums and worst cases of the above, ``wrong_person_ticks`` from the run
metrics' identity-by-truth log) and a per-scenario table (also ``table.md``); ``thumbnails.png``
is a sheet of each run's map and trajectories.

``jobs`` > 1 runs that many layouts at once, each in a process of its own (``spawn``: a fresh
interpreter, no simulator or model state shared), and gives the same figures as one after another:
a layout's run depends on its seed alone. Rows are kept in seed order whatever order the runs end
in. A signal or an error in any run stops the whole suite: the other runs are stopped (their base
commands ended by their own run loops), and what had ended is kept, as in the sequential suite.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import queue
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from follower import errors
from follower.config import Profile
from follower.errors import ConfigError, FollowerError, Interrupted, one_line
from follower.eval.follow import MAX_SIM_S, eval_follow
from follower.eval.motion import SuiteLog
from follower.progress import ProgressBar
from follower.sim.generate import write

WORKER_GONE_S = 5.0  # a worker that ended without a result, this long ago, has died (not just still flushing it)
STOP_S = 15.0  # a stopped worker gets this long to end its run (its loop stops the base) before it is killed


@dataclass
class Thumb:
    """What the sheet needs of one run: the walls and the trajectories (robot x, y, target x, y)."""

    segments: np.ndarray | None
    traj: list[tuple[float, float, float, float]] = field(default_factory=list)


def _agg(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def vals(k: str) -> np.ndarray:
        return np.asarray([r[k] for r in rows if r.get(k) is not None], dtype=np.float64)

    inr = vals("in_range_fraction")
    err = vals("mean_abs_distance_error_m")
    wrong = [r.get("wrong_person_ticks") for r in rows]
    out: dict[str, Any] = {
        "scenarios": len(rows),
        "completed_rate": round(float(np.mean([bool(r["completed"]) for r in rows])), 4) if rows else None,
        "in_range_median": round(float(np.median(inr)), 4) if len(inr) else None,
        "in_range_p10": round(float(np.percentile(inr, 10)), 4) if len(inr) else None,
        "error_median_m": round(float(np.median(err)), 4) if len(err) else None,
        "wall_contacts": int(sum(r["wall_contacts"] for r in rows)),
        "min_person_distance_m": round(float(vals("min_person_distance_m").min()), 4) if len(vals("min_person_distance_m")) else None,
        "person_distance_violations": int(sum(r["person_distance_violations"] for r in rows)),
        # identity by truth (follower.eval.identity, in the run metrics); null where a run has none
        "wrong_person_ticks": int(sum(wrong)) if rows and all(w is not None for w in wrong) else None,
        "stuck_episodes": int(sum(r["stuck_episodes"] for r in rows)),
        "recoveries": int(sum(r["recoveries"] for r in rows)),
        "mean_abs_base_bearing_deg": round(float(np.mean(vals("mean_abs_base_bearing_deg"))), 2) if len(vals("mean_abs_base_bearing_deg")) else None,
        "lateral_fraction": round(float(np.mean(vals("lateral_fraction"))), 4) if len(vals("lateral_fraction")) else None,
    }
    return out


TABLE_KEYS = ("layout_seed", "kind", "completed", "in_range_fraction", "mean_abs_distance_error_m", "wall_contacts", "min_person_distance_m",
              "person_distance_violations", "wrong_person_ticks", "stuck_episodes", "recoveries", "mean_abs_base_bearing_deg", "lateral_fraction",
              "sim_time_s")


def eval_suite(
    scenarios: int,
    seed: int,
    controller: str,
    out: Path,
    profile: Profile,
    max_sim_s: float | None = None,
    progress: bool = True,
    trace: bool = False,
    jobs: int = 1,
) -> dict[str, Any]:
    if scenarios < 1:
        raise ConfigError(f"--scenarios must be at least 1, got {scenarios}")
    if controller not in ("ppo", "proportional"):
        raise ConfigError(f"--controller must be ppo or proportional, got '{controller}'")
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    out = Path(out)
    (out / "layouts").mkdir(parents=True, exist_ok=True)
    seeds = [seed + i for i in range(scenarios)]
    rows: list[dict[str, Any]] = []
    thumbs: list[Thumb] = []
    result: dict[str, Any] = {}

    def keep(row: dict[str, Any], thumb: Thumb) -> None:
        nonlocal result
        at = sum(r["layout_seed"] < row["layout_seed"] for r in rows)  # seed order, whatever order the runs end in
        rows.insert(at, row)
        thumbs.insert(at, thumb)
        # after every layout, so that a long suite stopped part-way keeps what it measured
        result = _write_result(out, controller, profile, seed, rows, partial=len(rows) < scenarios)

    try:
        if jobs == 1 or scenarios == 1:
            for s in seeds:
                keep(*run_layout(s, controller, out, profile, max_sim_s, trace, progress))
        else:
            with ProgressBar(progress, f"eval suite: {controller}, {scenarios} layouts, {min(jobs, scenarios)} at once", scenarios) as bar:
                def done(row: dict[str, Any], thumb: Thumb) -> None:
                    keep(row, thumb)
                    bar.advance(info=f"layout {row['layout_seed']}: in range {row.get('in_range_fraction', 0):.2f}")

                _run_parallel(seeds, min(jobs, scenarios), (controller, out, profile, max_sim_s, trace), done)
    finally:  # the sheet once, at the end or when the suite stops part-way
        if rows:
            plot_thumbnails(thumbs, rows, out / "thumbnails.png", f"eval suite: {controller}, seeds {rows[0]['layout_seed']}..{rows[-1]['layout_seed']}")
    return result


def run_layout(s: int, controller: str, out: Path, profile: Profile, max_sim_s: float | None, trace: bool,
               progress: bool = False) -> tuple[dict[str, Any], Thumb]:
    """Generate layout ``s`` and run it (``out/layouts``, ``out/runs``): its table row and thumbnail."""
    layout = out / "layouts" / f"layout_{s}.yaml"
    gen = write(s, layout, max_target_speed=profile.limits.max_vx)["generator"]
    log = SuiteLog(profile)
    r = eval_follow(str(layout), controller, s, out / "runs" / f"layout_{s}", profile, max_sim_s=max_sim_s or MAX_SIM_S,
                    progress=progress, hooks=[log], trace=trace)
    return {"layout_seed": s, "kind": gen["kind"], **r}, Thumb(log.segments, log.traj)


def _worker(s: int, args: tuple[Any, ...], results: Any) -> None:
    """One layout in a worker process; its row, or what stopped it, goes back on ``results``."""
    try:
        results.put((s, "ok", run_layout(s, *args)))
    except FollowerError as e:  # a user-facing stop (a signal, a bad model file): the same error in the parent
        results.put((s, "error", (type(e).__name__, str(e), getattr(e, "exit_code", 1))))
    except BaseException as e:  # noqa: BLE001 - a bug, or a signal outside the run loop: reported, not lost
        results.put((s, "crash", f"{type(e).__name__}: {one_line(e)}"))


def _error_from(s: int, kind: str, payload: Any) -> Exception:
    """The parent's exception for a worker's report."""
    if kind == "error":
        name, message, code = payload
        if name == "Interrupted":
            return Interrupted(message, int(code) - 128)
        cls = getattr(errors, name, None)
        if not (isinstance(cls, type) and issubclass(cls, FollowerError)):
            cls = FollowerError
        return cls(f"layout {s}: {message}")
    return RuntimeError(f"layout {s}: {payload}")


class _Stop(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stop(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal handler signature
    raise _Stop(signum)


def _run_parallel(seeds: list[int], jobs: int, args: tuple[Any, ...], done: Callable[[dict[str, Any], Thumb], None]) -> None:
    """Run the layouts ``seeds``, ``jobs`` at a time, each in its own process; ``done(row, thumb)``
    in the parent as each ends. Any run's error, or a signal here, stops the others."""
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    todo = list(seeds)
    running: dict[int, Any] = {}
    ended_at: dict[int, float] = {}  # when a worker was first seen ended with no result read yet
    handlers = {}
    if threading.current_thread() is threading.main_thread():  # a signal here stops every run, not this loop alone
        handlers = {sig: signal.signal(sig, _raise_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while todo or running:
            while todo and len(running) < jobs:
                s = todo.pop(0)
                p = ctx.Process(target=_worker, args=(s, args, results), name=f"follower-suite-{s}")
                p.start()
                running[s] = p
            try:
                s, kind, payload = results.get(timeout=0.5)
            except queue.Empty:
                now = time.monotonic()
                for s, p in running.items():
                    if p.exitcode is not None and now - ended_at.setdefault(s, now) > WORKER_GONE_S:
                        raise RuntimeError(f"layout {s}: its process ended (exit code {p.exitcode}) without a result")
                continue
            running.pop(s).join(timeout=STOP_S)
            if kind != "ok":
                raise _error_from(s, kind, payload)
            done(*payload)
    except _Stop as e:
        name = signal.Signals(e.signum).name
        raise Interrupted(f"stopped by {name}: the {len(running)} layout(s) running were stopped, nothing written for them; "
                          f"the layouts that had ended are kept", e.signum) from None
    finally:
        for sig in handlers:  # a second Ctrl-C must not cut the stopping of the runs short
            signal.signal(sig, signal.SIG_IGN)
        for p in running.values():  # SIGTERM: each run loop stops its base and ends
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + STOP_S
        for p in running.values():
            p.join(timeout=max(0.1, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(timeout=5.0)
        results.close()
        for sig, h in handlers.items():
            signal.signal(sig, h)


def _write_result(out: Path, controller: str, profile: Profile, seed: int, rows: list[dict[str, Any]], partial: bool) -> dict[str, Any]:
    """metrics.json and table.md for the layouts run so far (``partial`` until the last)."""
    result = {"controller": controller, "perception": profile.perception, "seed": seed, **_agg(rows),
              "per_scenario": [{k: r.get(k) for k in TABLE_KEYS} for r in rows]}
    if partial:
        result["partial"] = True
    if result["wrong_person_ticks"] is None:
        result["wrong_person_ticks_note"] = "the run metrics carry no identity log (no simulator truth)"
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "table.md").write_text(_table(result["per_scenario"]))
    return result


def _table(rows: list[dict[str, Any]]) -> str:
    def f(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(TABLE_KEYS) + " |", "|" + "---|" * len(TABLE_KEYS)]
    lines += ["| " + " | ".join(f(r.get(k)) for k in TABLE_KEYS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def plot_thumbnails(thumbs: list[Thumb], rows: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib  # lazy: heavy, only for the plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    n = len(thumbs)
    cols = min(5, n)
    rws = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rws, cols, figsize=(3.2 * cols, 3.0 * rws), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, th, r in zip(axes.ravel(), thumbs, rows):
        if th.segments is not None:
            for x1, y1, x2, y2 in th.segments:
                ax.plot([x1, x2], [y1, y2], color="0.25", lw=1.2)
        if th.traj:
            t = np.asarray(th.traj)
            ax.plot(t[:, 2], t[:, 3], color="tab:blue", lw=1.2)
            ax.plot(t[:, 0], t[:, 1], color="tab:red", lw=1.0, ls="--")
            ax.plot(t[0, 0], t[0, 1], "ks", ms=3)
        faults = [f"{r[k]} {name}" for k, name in (("wall_contacts", "contacts"), ("person_distance_violations", "too close"),
                                                   ("wrong_person_ticks", "wrong"), ("stuck_episodes", "stuck")) if r.get(k)]
        if not r.get("completed"):
            faults.insert(0, "not completed")
        bad = bool(faults) or r.get("in_range_fraction", 0) < 0.9
        ax.set_title(f"{r['layout_seed']} {r['kind']}: in range {r.get('in_range_fraction', 0):.2f}" + "".join(f", {f}" for f in faults),
                     fontsize=7, color="tab:red" if bad else "black")
        ax.set_aspect("equal")
        ax.tick_params(labelsize=5)
    fig.suptitle(f"{title} (person blue, robot red dashed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
