"""Benchmark of the control layer: env step cost and policy inference, as a table.

    .venv/bin/python bench/policy.py [--model models/policy.onnx]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def _time(fn, n: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="models/policy.onnx")
    ap.add_argument("--n", type=int, default=2000, help="calls timed per row")
    ap.add_argument("--json", type=Path, default=None, help="also write the table as JSON here (what `make bench` passes)")
    args = ap.parse_args()

    from follower.training.kinematic_env import BatchedFollowVecEnv, FollowPersonEnv

    rows: list[tuple[str, float, str]] = []
    vec = BatchedFollowVecEnv(64, 0)
    vec.reset()
    a64 = np.zeros((64, 5), dtype=np.float32)
    t = _time(lambda: vec.step(a64), args.n)
    rows.append(("BatchedFollowVecEnv(64).step", t * 1e6, f"{64 / t:,.0f} env-steps/s"))
    env = FollowPersonEnv()
    env.reset(seed=0)
    a1 = np.zeros(5, dtype=np.float32)

    def one() -> None:
        _, _, term, trunc, _ = env.step(a1)
        if term or trunc:
            env.reset()

    t = _time(one, args.n)
    rows.append(("FollowPersonEnv.step", t * 1e6, f"{1 / t:,.0f} env-steps/s"))
    if Path(args.model).exists():
        from follower.control.ppo import PPOController

        ctl = PPOController(args.model)
        obs = vec.reset()
        t = _time(lambda: ctl.act(obs[0]), args.n)
        rows.append(("PPOController.act (1 obs)", t * 1e6, "onnxruntime, 1 thread"))
        t = _time(lambda: ctl.delta(obs), max(1, args.n // 2))
        rows.append(("PPOController.delta (64 obs)", t * 1e6, ""))
    print(f"{'what':34s} {'us/call':>10s}  note")
    for name, us, note in rows:
        print(f"{name:34s} {us:10.1f}  {note}")
    if args.json is not None:
        import json

        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": [{"what": n, "us_per_call": us, "note": note} for n, us, note in rows]}, indent=2) + "\n")


if __name__ == "__main__":
    main()
