import py_trees
import pytest

from follower.config import Profile, load_profile


@pytest.fixture(autouse=True)
def _fresh_blackboard():
    """py_trees' blackboard is process-global: each test starts from an empty one."""
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture
def sim_profile() -> Profile:
    return load_profile("sim")


@pytest.fixture
def oracle_profile() -> Profile:
    return load_profile("sim", ["perception=oracle", "controller.kind=proportional"])
