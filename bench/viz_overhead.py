"""The run loop's rate with ``--rerun-save`` on and off: the closed loop in the simulator (rendering,
perception, control), runs alternated because the machine's load drifts, best of N each.
``bench/pipeline.py`` prints this figure too; it can run alone:

    python bench/viz_overhead.py [--seconds 10] [--repeats 3] [--json out/bench/viz_overhead.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from follower.app import FollowerApp  # noqa: E402
from follower.config import load_profile  # noqa: E402


def closed_loop(profile, seconds: float, rerun_save: Path | None = None, mcap: Path | None = None) -> dict:
    app = FollowerApp(profile, scenario="1", seed=0)
    app.setup()
    loggers: list = []
    if rerun_save is not None or mcap is not None:  # what `follower run --rerun-save / --record-mcap` attach
        from follower.viz.hooks import attach_loggers

        loggers = attach_loggers(app, rerun_save=rerun_save, record_mcap=mcap)
    cpu0 = time.process_time()  # every thread of this process; the writer processes report theirs
    try:
        m = app.run(seconds, fast=True).as_dict()
    finally:
        from follower.viz.hooks import close_all

        close_all(loggers)
    cpu = time.process_time() - cpu0 + sum(getattr(lg.writer, "cpu_s", None) or 0.0 for lg in loggers)
    return {"ticks": m["ticks"], "wall_time_s": m["wall_time_s"], "loop_hz": m["ticks"] / m["wall_time_s"], "cpu_loop_hz": m["ticks"] / cpu}


def overhead(profile, seconds: float = 10.0, repeats: int = 3, with_mcap: bool = True) -> dict:
    runs: dict[str, list[float]] = {"plain": [], "rerun_save": []}
    cpu: dict[str, list[float]] = {"plain": [], "rerun_save": []}
    if with_mcap:
        runs["record_mcap"], cpu["record_mcap"] = [], []
    size = {}
    with tempfile.TemporaryDirectory() as d:
        def one(key, **kw):
            r = closed_loop(profile, seconds, **kw)
            runs[key].append(r["loop_hz"])
            cpu[key].append(r["cpu_loop_hz"])

        for k in range(repeats):
            one("plain")
            rrd = Path(d) / f"b{k}.rrd"
            one("rerun_save", rerun_save=rrd)
            size["rrd_mb_per_robot_s"] = rrd.stat().st_size / 1e6 / seconds
            if with_mcap:
                mc = Path(d) / f"b{k}.mcap"
                one("record_mcap", mcap=mc)
                size["mcap_mb_per_robot_s"] = mc.stat().st_size / 1e6 / seconds
    best = {k: max(v) for k, v in runs.items()}
    best_cpu = {k: max(v) for k, v in cpu.items()}
    out = {"seconds": seconds, "repeats": repeats, "loop_hz": runs, "best_loop_hz": best, "cpu_loop_hz": cpu, "best_cpu_loop_hz": best_cpu, **size}
    for k in best:
        if k != "plain":
            out[f"{k}_drop"] = 1.0 - best[k] / best["plain"]
            out[f"{k}_cpu_drop"] = 1.0 - best_cpu[k] / best_cpu["plain"]
    return out


def table(res: dict) -> Table:
    t = Table(title=f"closed loop (scenario 1, rendering included), {res['seconds']:g} s simulated per run, best of {res['repeats']}, {os.cpu_count()} CPU cores")
    t.add_column("run")
    t.add_column("ticks / wall s", justify="right")
    t.add_column("drop", justify="right")
    t.add_column("ticks / CPU s", justify="right")
    t.add_column("drop", justify="right")
    t.add_column("file", justify="right")
    b, c = res["best_loop_hz"], res["best_cpu_loop_hz"]
    t.add_row("plain", f"{b['plain']:.1f}", "", f"{c['plain']:.1f}", "", "")
    for key, name, size in (("rerun_save", "--rerun-save FILE.rrd", "rrd"), ("record_mcap", "--record-mcap FILE.mcap", "mcap")):
        if key in b:
            t.add_row(
                name, f"{b[key]:.1f}", f"{100 * res[key + '_drop']:.1f} %", f"{c[key]:.1f}", f"{100 * res[key + '_cpu_drop']:.1f} %",
                f"{res[size + '_mb_per_robot_s']:.2f} MB / robot s",
            )
    t.caption = "target: --rerun-save drops the loop rate by <= 10 %; ticks / CPU s (all threads of the run, and its writer process after start-up) is the figure a loaded machine cannot skew"
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="sim")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-mcap", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    profile = load_profile(args.profile, ["perception=camera", "controller.kind=ppo"])
    console = Console()
    with console.status("closed loop with and without --rerun-save"):
        res = overhead(profile, args.seconds, args.repeats, with_mcap=not args.no_mcap)
    console.print(table(res))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
