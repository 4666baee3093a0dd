import pytest

from follower.errors import ConfigError
from follower.sim.scenario import load_scenario


@pytest.mark.parametrize("name", ["1", "2", "3"])
def test_builtin_scenarios_load(name):
    sc = load_scenario(name)
    assert sc.target is not None and len(sc.target.path) >= 2
    assert len(sc.walls) >= 4


def test_bad_scenario_names_the_problem(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("target: {behaviour: flying, path: [[0, 0]]}\n")
    with pytest.raises(ConfigError, match="behaviour"):
        load_scenario(str(f))
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("no-such-scenario")


def test_scenario_path_is_clear_of_walls():
    """The target's path in each shipped scenario keeps clear of walls and furniture."""
    import numpy as np

    from follower.sim.people import segment_blocked

    for name in "123":
        sc = load_scenario(name)
        pts = [np.array(p) for p in sc.target.path]
        segs = sc.segments()
        for a, b in zip(pts, pts[1:]):
            assert not segment_blocked(a, b, segs, 0.3), (name, a, b)
