"""Scene scripting: the room, the people (clothes, paths) and the robot's motion of one sequence.

Kinds (cycling with the sequence index, see :data:`KINDS`):

* ``crossing``: people walk across between the robot and the target (and some behind it);
* ``occlusion``: the target walks behind a pillar or a standing person (hidden ~0.5-3 s);
* ``turn``: the robot's base and head turn quickly while people walk;
* ``lookalike``: someone in the target's shirt (trousers a little different) crosses it;
* ``crowd`` (timing only): the target and four others walking back and forth, all in view.

``lookalike_fraction`` F > 0: in ``crossing`` and ``lookalike`` sequences each crosser is a
look-alike with probability F (the ``lookalike`` kind's first crosser always is): shirt and pants
each within CIE76 ΔE < 15 of the target's, the target's height (and so its build: one body model
scaled by height). These draws come from their own random stream, so F = 0 gives exactly the
sequences of before.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from follower.sim.people import (
    RandomWalker,
    Static,
    WaypointWalker,
    lookalike_clothes,
    random_clothes,
)


def script_scene(
    kind: str, rng: np.random.Generator, lookalike_fraction: float = 0.0, la_rng: np.random.Generator | None = None
) -> tuple[dict, list[dict], dict]:
    """Scenario dict (walls, pillar), people specs (the target first) and robot motion script.

    A person spec: ``start``, ``yaw``, ``shirt``, ``pants``, ``behaviour``, and optionally
    ``lookalike: True`` (dressed like the target), ``target_height: True`` (given the target's
    height when spawned) and ``crosser: True``.
    """
    la_rng = la_rng if la_rng is not None else np.random.default_rng(0)
    walls = [[-3, -6, 14, -6], [-3, 6, 14, 6], [14, -6, 14, 6], [-3, -6, -3, 6]]
    sc: dict[str, Any] = {
        "name": f"track_{kind}",
        "walls": walls,
        "robot": {"x": 0, "y": 0, "theta": 0},
        "wall_color": [float(v) for v in rng.uniform(0.4, 0.95, 3)],
        "floor_color": [float(v) for v in rng.uniform(0.3, 0.75, 3)],
        "boxes": [],
    }
    d0 = float(rng.uniform(2.6, 4.0))
    y0 = float(rng.uniform(-0.3, 0.3))
    shirt, pants = random_clothes(rng)
    people: list[dict] = []
    robot: dict[str, Any] = {"follow_head": kind != "turn" and rng.random() < 0.5, "turns": []}

    def walker(path, speed, delay=0.0):
        return WaypointWalker([tuple(p) for p in path], speed, False, False, delay)

    side = float(rng.choice([-1.0, 1.0]))
    if kind == "crowd":
        tgt_beh = walker([(d0, -0.6), (d0, 0.6)], 0.3)
        tgt_beh.loop = True
        tgt_start = (d0, -0.6)
        for i in range(4):
            x = 2.2 + 0.7 * i
            half = 0.35 * x
            s2, p2 = random_clothes(rng)
            beh = walker([(x, half), (x, -half)], float(rng.uniform(0.3, 0.6)))
            beh.loop = True
            people.append({"start": (x, half * (1 if i % 2 else -1)), "yaw": 0.0, "shirt": s2, "pants": p2, "behaviour": beh})
        target = {"start": tgt_start, "yaw": np.pi, "shirt": shirt, "pants": pants, "behaviour": tgt_beh}
        return sc, [target, *people], robot
    if kind == "occlusion":
        v = float(rng.uniform(0.35, 0.8))
        span = 1.3
        tgt_beh = walker([(d0, side * span), (d0, -side * span)], v, delay=float(rng.uniform(0.3, 1.0)))
        tgt_start = (d0, side * span)
        xo = d0 - float(rng.uniform(0.9, 1.4))
        if rng.random() < 0.5:
            w = float(rng.uniform(0.4, 1.0))
            sc["boxes"].append({"center": [xo, 0.0], "size": [0.3, w], "height": 2.2, "color": [float(c) for c in rng.uniform(0.2, 0.8, 3)]})
        else:
            s2, p2 = random_clothes(rng)
            people.append({"start": (xo, float(rng.uniform(-0.2, 0.2))), "yaw": np.pi, "shirt": s2, "pants": p2, "behaviour": Static()})
        s3, p3 = random_clothes(rng)
        people.append({"start": (d0 + 1.5, -side * 1.8), "yaw": np.pi, "shirt": s3, "pants": p3, "behaviour": RandomWalker(np.random.default_rng(int(rng.integers(1 << 30))), 0.4)})
    else:
        if rng.random() < 0.5:
            tgt_beh = Static()
            tgt_start = (d0, y0)
        else:
            ty = float(rng.uniform(0.4, 0.9)) * side
            tgt_beh = walker([(d0, ty), (d0 + 0.4, -ty), (d0, ty)], float(rng.uniform(0.2, 0.45)))
            tgt_start = (d0, ty)
        crossing = kind in ("crossing", "lookalike")
        n_cross = int(rng.integers(1, 4)) if crossing else int(rng.integers(1, 3))
        for i in range(n_cross):
            front = kind == "lookalike" or rng.random() < 0.7
            x = float(rng.uniform(1.5, d0 - 0.6)) if front else d0 + float(rng.uniform(0.8, 2.0))
            s = float(rng.choice([-1.0, 1.0]))
            speed = float(rng.uniform(0.6, 1.1))
            delay = float(rng.uniform(0.3, 3.5))
            s2, p2 = random_clothes(rng)
            extra: dict[str, Any] = {}
            if kind == "lookalike" and i == 0:
                s2 = shirt
                p2 = tuple(float(c) for c in np.clip(np.array(pants) + rng.uniform(0.12, 0.25) * rng.choice([-1, 1], 3), 0.03, 0.97))
                extra["lookalike"] = lookalike_fraction <= 0.0  # the old kind: same shirt, other pants
            if crossing:
                extra["crosser"] = True
                if lookalike_fraction > 0.0 and ((kind == "lookalike" and i == 0) | bool(la_rng.random() < lookalike_fraction)):
                    s2, p2 = lookalike_clothes(shirt, pants, la_rng)
                    extra["lookalike"] = True
                    extra["target_height"] = True
            if kind == "turn":
                people.append({"start": (x, s * 2.0), "yaw": 0.0, "shirt": s2, "pants": p2, "behaviour": RandomWalker(np.random.default_rng(int(rng.integers(1 << 30))), 0.5), **extra})
            else:
                people.append({"start": (x, s * 3.0), "yaw": -s * np.pi / 2, "shirt": s2, "pants": p2, "behaviour": walker([(x, s * 3.0), (x, -s * 3.0)], speed, delay), **extra})
        if kind == "turn":
            # fast base turns away and back and head sweeps, keeping the target in view mostly
            t = float(rng.uniform(0.8, 2.0))
            for _ in range(3):
                vth = float(rng.uniform(0.5, 1.0)) * float(rng.choice([-1.0, 1.0]))
                dur = float(rng.uniform(0.3, 0.6))
                head = float(rng.uniform(-0.35, 0.35))
                robot["turns"].append((t, t + dur, vth, head))
                robot["turns"].append((t + dur, t + 2 * dur, -vth, 0.0))
                t += 2 * dur + float(rng.uniform(0.4, 1.0))
    target = {"start": tgt_start, "yaw": np.pi, "shirt": shirt, "pants": pants, "behaviour": tgt_beh}
    return sc, [target, *people], robot
