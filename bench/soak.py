"""Soak: a long simulated run (default 30 min of robot time) with random walkers and distractors.

Samples resident memory (peak and current) and the tick rate once per simulated minute, and
reports how much the peak grew between minute 5 and the end (target: < 5 %) and whether the
tick rate degraded.

    python bench/soak.py [--minutes 30] [--distractors 3] [--json out/bench/soak.json] [--set KEY=VALUE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rich.console import Console
from rich.progress import Progress
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from follower.app import FollowerApp  # noqa: E402
from follower.config import load_profile  # noqa: E402
from follower.sim.scenario import load_scenario  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="sim")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--distractors", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="profile override, e.g. detector.model=PATH")
    args = ap.parse_args()
    profile = load_profile(args.profile, args.overrides)
    sc = load_scenario("3")
    sc.target.behaviour = "random"  # the paper's random walker, for as long as the soak lasts
    sc.target.start = tuple(sc.target.path[0])
    app = FollowerApp(profile, scenario=sc, seed=args.seed)
    app.setup()
    world = app.world
    for _ in range(args.distractors):
        world._spawn_distractor()
    samples = []
    console = Console()
    total = int(args.minutes * 60 * profile.control_rate_hz)
    per_min = int(60 * profile.control_rate_hz)
    t_wall = time.perf_counter()
    with Progress(console=console) as bar:
        task = bar.add_task("soak", total=total)
        done = 0
        while done < total:
            chunk = min(per_min, total - done)
            t0 = time.perf_counter()
            for _ in range(chunk):
                app.tick()
                app.robot.advance(profile.dt)
            wall = time.perf_counter() - t0
            done += chunk
            samples.append({"minute": done / per_min, "rss_mb": rss_mb(), "peak_mb": peak_mb(), "ticks_per_s": chunk / wall})
            bar.update(task, advance=chunk, description=f"soak: {samples[-1]['rss_mb']:.0f} MB, {samples[-1]['ticks_per_s']:.1f} ticks/s")
    app.shutdown()
    at5 = next((s for s in samples if s["minute"] >= 5), samples[0])
    end = samples[-1]
    growth = (end["peak_mb"] - at5["peak_mb"]) / at5["peak_mb"]
    first = [s["ticks_per_s"] for s in samples[1:6]] or [samples[0]["ticks_per_s"]]
    last = [s["ticks_per_s"] for s in samples[-5:]]
    rate_change = (sum(last) / len(last)) / (sum(first) / len(first)) - 1.0
    table = Table(title=f"soak: {args.minutes:g} min simulated, {args.distractors} distractors")
    for col in ("minute", "rss MB", "peak MB", "ticks/s"):
        table.add_column(col, justify="right")
    for s in samples:
        table.add_row(f"{s['minute']:.0f}", f"{s['rss_mb']:.1f}", f"{s['peak_mb']:.1f}", f"{s['ticks_per_s']:.1f}")
    console.print(table)
    console.print(f"peak memory growth minute 5 -> end: {growth:+.2%} (target < 5 %); tick rate change: {rate_change:+.1%}")
    out = {
        "minutes": args.minutes,
        "peak_growth_fraction_5_to_end": growth,
        "tick_rate_change_fraction": rate_change,
        "wall_time_s": time.perf_counter() - t_wall,
        "samples": samples,
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
