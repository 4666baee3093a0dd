"""The layout is the architecture: the runtime packages import nothing from the simulator or the
training stack, and a simulated run loads neither torch nor gymnasium."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import follower

PKG = Path(follower.__file__).parent
RUNTIME = ("perception", "control", "hw", "behaviors")
FORBIDDEN = ("follower.sim", "follower.training", "follower.eval", "torch", "gymnasium", "stable_baselines3")
# The one import from the runtime back up: the simulated backend is the simulator seen through the HAL.
ALLOWED = {("hw/sim.py", "follower.sim.world")}


def _imports(path: Path) -> list[str]:
    """Every module a file imports, at any depth (function-level imports too)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
            out += [f"{node.module}.{a.name}" for a in node.names]
    return out


def test_runtime_packages_import_no_simulator_or_training_code() -> None:
    bad = []
    n_files = 0
    for pkg in RUNTIME:
        for path in sorted((PKG / pkg).rglob("*.py")):
            n_files += 1
            rel = path.relative_to(PKG).as_posix()
            for mod in _imports(path):
                hit = next((f for f in FORBIDDEN if mod == f or mod.startswith(f + ".")), None)
                if hit and (rel, mod) not in ALLOWED and not any(rel == a and mod.startswith(m) for a, m in ALLOWED):
                    bad.append(f"{rel} imports {mod}")
    assert n_files > 15  # the walk found the packages
    assert bad == [], "\n".join(bad)


def test_the_walk_sees_function_level_imports(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from follower.sim.world import SimWorld\n    import torch\n", encoding="utf-8")
    assert {"follower.sim.world", "torch"} <= set(_imports(f))


def test_a_simulated_run_imports_neither_torch_nor_gymnasium() -> None:
    code = (
        "import sys\n"
        "from follower.cli import main\n"
        "sys.argv = ['follower', 'run', '--profile', 'sim', '--duration', '1', '--fast', '--no-live']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print('LOADED', sorted(m for m in ('torch', 'gymnasium', 'stable_baselines3', 'rerun', 'mcap') if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "LOADED []" in r.stdout, r.stdout[-2000:]


def test_top_level_cli_runs_from_a_checkout() -> None:
    root = PKG.parent
    r = subprocess.run([sys.executable, str(root / "cli.py"), "tree", "--profile", "sim"], capture_output=True, text=True, timeout=120, cwd=root)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Follow" in r.stdout and "RotateSearch" in r.stdout
