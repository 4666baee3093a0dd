"""Generated layouts (``follower sim generate``): feasible, within the specified ranges, and a
function of their seed alone."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from follower.sim.generate import check_feasible, generate, scenario_dict, to_yaml, write
from follower.sim.scenario import load_scenario, scenario_from_dict

SEEDS = list(range(0, 24)) + [501, 777, 4242]  # a spread of seeds, some far from the usual ones


@pytest.mark.parametrize("seed", SEEDS)
def test_generated_layout_is_feasible_and_in_range(tmp_path, seed):
    path = tmp_path / f"g{seed}.yaml"
    d = write(seed, path, max_target_speed=0.5)
    sc = load_scenario(str(path))  # the file passes the loader's full checks (placement too)
    assert check_feasible(sc, 0.5) == []
    gen = d["generator"]
    assert gen["kind"] in ("corridor", "rooms")
    if gen["kind"] == "corridor":
        assert 1.2 <= gen["width_m"] <= 3.0 and 1 <= gen["turns"] <= 4
    else:
        assert 2 <= gen["rooms"] <= 4 and len(gen["doors_m"]) == gen["rooms"] - 1
    assert all(0.8 <= w <= 1.2 for w in gen["doors_m"])
    assert 0.3 <= sc.target.speed <= 0.5 and sc.target.out_and_back
    assert 0 <= len(sc.people) <= 4


def test_both_families_and_the_options_occur():
    gens = [generate(s) for s in range(40)]
    kinds = {g["generator"]["kind"] for g in gens}
    assert kinds == {"corridor", "rooms"}
    assert any(g["generator"]["kind"] == "corridor" and g["generator"]["doors_m"] for g in gens)  # partitions
    assert any(g["boxes"] for g in gens) and any(g["people"] for g in gens)
    assert len({len(g["people"]) for g in gens}) >= 3
    # turn-backs: the walker's path reverses direction somewhere
    def reverses(path):
        p = np.asarray(path)
        d = np.diff(p, axis=0)
        return any(np.dot(a, b) < -0.5 * np.linalg.norm(a) * np.linalg.norm(b) for a, b in zip(d, d[1:]))

    assert any(reverses(g["target"]["path"]) for g in gens)
    # the walker's speed follows the robot's limit it was generated for
    assert all(generate(s, max_target_speed=0.8)["target"]["speed"] <= 0.8 for s in range(5))


def test_same_seed_same_file_and_different_seeds_differ(tmp_path):
    a, b, c = tmp_path / "a.yaml", tmp_path / "b.yaml", tmp_path / "c.yaml"
    write(7, a)
    write(7, b)
    write(8, c)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    assert to_yaml(generate(7)) == a.read_text()


def test_feasibility_check_refuses_a_blocked_layout():
    d = scenario_dict(generate(3))
    sc = scenario_from_dict(d)
    assert check_feasible(sc) == []
    # a wall across the corridor between the robot and the target's path
    x = 0.5
    blocked = dict(d, walls=list(d["walls"]) + [[x, -2.0, x, 2.0]])
    problems = check_feasible(scenario_from_dict(blocked, check_layout=False))
    assert problems and "cannot be reached" in problems[0]
    # a walker faster than the robot
    fast = dict(d, target=dict(d["target"], speed=0.7))
    assert any("speed" in p for p in check_feasible(scenario_from_dict(fast), 0.5))


@pytest.mark.parametrize("seed", [2, 14, 21])
def test_the_target_walks_its_generated_path_in_the_simulator(sim_profile, seed):
    """The walker gets out and back through the doorways in pybullet (people's motion there
    respects walls): the layout is walkable, not just drawn."""
    from follower.sim.world import SimWorld

    sc = scenario_from_dict(scenario_dict(generate(seed)))
    with SimWorld(sim_profile, sc, seed=0) as w:
        w.set_robot_pose(-50.0, -50.0, 0.0)  # out of everybody's way
        walker = w.person(w.target_id).behaviour
        dt = 0.1
        length = sum(np.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(sc.target.path, sc.target.path[1:]))
        for _ in range(int((2 * length / sc.target.speed + 30) / dt)):
            w.step(dt)
            if walker.done:
                break
        assert walker.done and walker.reached_end


def test_cli_writes_the_file(tmp_path):
    out = tmp_path / "x.yaml"
    r = subprocess.run([sys.executable, "-m", "follower.cli", "sim", "generate", "--seed", "5", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert out.read_text() == to_yaml(generate(5))


@pytest.mark.slow
def test_eval_suite_writes_its_metrics_and_sheet(tmp_path):
    import json

    from follower.config import load_profile
    from follower.eval.suite import eval_suite

    prof = load_profile("sim", ["perception=oracle"])
    m = eval_suite(1, 3, "proportional", tmp_path, prof, max_sim_s=15.0, progress=False)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("completed_rate", "in_range_median", "in_range_p10", "wall_contacts", "min_person_distance_m", "person_distance_violations",
              "wrong_person_ticks", "stuck_episodes", "recoveries", "mean_abs_base_bearing_deg", "lateral_fraction"):
        assert k in saved, k
    assert saved["completed_rate"] == 0.0  # stopped at 15 s, before the walk's end
    assert saved["wall_contacts"] == 0 and len(saved["per_scenario"]) == 1 and "partial" not in saved
    assert 0.0 <= saved["lateral_fraction"] <= 1.0 and saved["min_person_distance_m"] > 0.0
    assert (tmp_path / "thumbnails.png").stat().st_size > 1000 and (tmp_path / "table.md").exists()
    assert m["per_scenario"][0]["layout_seed"] == 3


def test_a_parallel_eval_suite_gives_the_figures_of_a_sequential_one(tmp_path):
    """``jobs=2`` runs each layout in its own process; the rows come back in seed order and equal
    the one-after-another suite's, figure for figure (a run depends on its layout's seed alone)."""
    import json

    from follower.config import load_profile
    from follower.eval.suite import eval_suite

    prof = load_profile("sim", ["perception=oracle"])
    one = eval_suite(3, 3, "proportional", tmp_path / "one", prof, max_sim_s=3.0, progress=False)
    two = eval_suite(3, 3, "proportional", tmp_path / "two", prof, max_sim_s=3.0, progress=False, jobs=2)
    assert [r["layout_seed"] for r in two["per_scenario"]] == [3, 4, 5]
    assert two == one and json.loads((tmp_path / "two" / "metrics.json").read_text()) == one
    assert (tmp_path / "two" / "table.md").read_text() == (tmp_path / "one" / "table.md").read_text()
    assert all((tmp_path / "two" / "runs" / f"layout_{s}" / "metrics.json").exists() for s in (3, 4, 5))
    assert (tmp_path / "two" / "thumbnails.png").stat().st_size > 1000


def test_eval_suite_refuses_no_jobs(tmp_path):
    from follower.config import load_profile
    from follower.errors import ConfigError
    from follower.eval.suite import eval_suite

    with pytest.raises(ConfigError, match="--jobs must be at least 1"):
        eval_suite(2, 3, "proportional", tmp_path, load_profile("sim"), jobs=0)


def test_eval_suite_stopped_part_way_keeps_the_layouts_it_ran(tmp_path, monkeypatch):
    """metrics.json, table.md and the thumbnails are written after every layout (metrics marked
    partial): a suite that dies on its second layout still has the first one's figures."""
    import json

    import follower.eval.suite as suite
    from follower.config import load_profile

    real = suite.eval_follow
    calls: list[str] = []

    def second_fails(layout, *a, **kw):
        calls.append(layout)
        if len(calls) == 2:
            raise RuntimeError("the machine went away")
        return real(layout, *a, **kw)

    monkeypatch.setattr(suite, "eval_follow", second_fails)
    prof = load_profile("sim", ["perception=oracle"])
    with pytest.raises(RuntimeError):
        suite.eval_suite(3, 3, "proportional", tmp_path, prof, max_sim_s=5.0, progress=False)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["partial"] is True and saved["scenarios"] == 1
    assert [r["layout_seed"] for r in saved["per_scenario"]] == [3]
    assert saved["per_scenario"][0]["sim_time_s"] == pytest.approx(5.0, abs=0.2)
    assert "| 3 |" in (tmp_path / "table.md").read_text() and (tmp_path / "thumbnails.png").stat().st_size > 1000
