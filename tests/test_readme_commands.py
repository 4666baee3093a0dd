"""Every command the README shows runs as written (at a tiny size), and `make bench`'s flags are
accepted by every script it runs (issue 19, item 17).

The commands are read from the README's ``bash`` blocks; each must have a row in ``TINY`` (how
to shrink it), so a command added to the README without a way to test it fails here. The quick
ones run in the default suite, the training / evaluation ones under ``-m slow``.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
FOLLOWER = str(Path(PY).with_name("follower"))


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    cmds = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith((".venv/bin/follower", "follower ")):
                cmds.append(line)
    return cmds


# command prefix -> (extra or replaced options for a tiny run, slow?)
TINY: dict[str, tuple[dict[str, str | None], bool]] = {
    "follower --help": ({}, False),
    "follower run": ({"--duration": "1", "--fast": None, "--no-live": None}, False),
    "follower tree": ({}, False),
    "follower check-profile": ({}, False),
    "follower train reid": ({"--identities": "4", "--iterations": "3"}, True),
    "follower train policy": ({"--steps": "512"}, True),
    "follower calibrate homography": ({}, True),
    "follower eval detector": ({"--images": "2"}, True),
    "follower eval tracking": ({"--sequences": "1"}, True),
    "follower eval distance": ({"--records": "2"}, True),
    "follower eval follow": ({"--set": "sim.distractors=0"}, True),
    "follower eval recovery": ({"--trials": "1"}, True),
    "follower sim generate": ({}, False),
    "follower eval suite": ({"--scenarios": "1", "--max-sim-s": "10"}, True),
    "follower eval trace": ({}, True),  # of a trace written first (see _run)
    "follower replay": ({}, True),  # of a recording made first (see _run)
}
NEEDS_DISPLAY = ("--gui", "--rerun ")  # a window: skipped without one (--rerun-save is headless)


def _rule(cmd: str) -> str:
    words = cmd.replace(".venv/bin/follower", "follower").split()
    for n in (3, 2):
        key = " ".join(words[:n])
        if key in TINY:
            return key
    raise KeyError(f"README command without a tiny form in TINY: {cmd}")


def tiny(cmd: str, tmp: Path) -> list[str]:
    """``cmd`` as argv at a tiny size, every output under ``tmp``."""
    argv = shlex.split(cmd.replace(".venv/bin/follower", "follower"))
    opts, _ = TINY[_rule(cmd)]
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in ("--out", "--metrics-out"):
            out += [a, str(tmp / Path(argv[i + 1]).name)]
            i += 2
            continue
        if a in opts and opts[a] is not None and a != "--set":
            out += [a, opts[a]]  # type: ignore[list-item]
            i += 2
            continue
        out.append(a)
        i += 1
    for k, v in opts.items():
        if k not in out or k == "--set":
            out += [k] if v is None else [k, v]
    return [FOLLOWER, *out[1:]]


def test_every_readme_command_has_a_tiny_form():
    cmds = readme_commands()
    assert len(cmds) >= 10
    for c in cmds:
        _rule(c)  # KeyError: add the command to TINY


def _cases(slow: bool) -> list:
    out = []
    for c in readme_commands():
        try:
            is_slow = TINY[_rule(c)][1]
        except KeyError:
            continue  # test_every_readme_command_has_a_tiny_form fails on it
        if is_slow == slow:
            out.append(pytest.param(c, id=c.replace(".venv/bin/", "")[:60]))
    return out


def _run(cmd: str, tmp_path: Path, timeout: float) -> None:
    if any(flag in cmd + " " for flag in NEEDS_DISPLAY) and not os.environ.get("DISPLAY"):
        pytest.skip("needs a display")
    argv = tiny(cmd, tmp_path)
    if argv[1] == "replay":  # the README's recording path, made by a tiny recorded run
        rec = argv[2]
        made = subprocess.run([FOLLOWER, "run", "--profile", "sim", "--fast", "--no-live", "--duration", "10", "--record", rec,
                               "--record-frames", "5"], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
        assert made.returncode == 0, made.stderr[-2000:]
    if argv[1:3] == ["eval", "trace"]:  # the README's trace (or suite folder), written by a tiny traced suite run
        target = Path(argv[3])
        one = target.name == "trace.jsonl"
        run_dir = target.parent.parent.parent if one else target
        seed = target.parent.name.removeprefix("layout_") if one else "0"
        made = subprocess.run([FOLLOWER, "eval", "suite", "--scenarios", "1", "--seed", seed, "--max-sim-s", "10", "--out", str(run_dir),
                               "--trace"], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
        assert made.returncode == 0, made.stderr[-2000:]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    assert r.returncode == 0, f"{shlex.join(argv)}\n{r.stderr[-2000:]}"
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("cmd", _cases(slow=False))
def test_readme_command_runs(tmp_path, cmd):
    _run(cmd, tmp_path, 300)


@pytest.mark.slow
@pytest.mark.parametrize("cmd", _cases(slow=True))
def test_readme_command_runs_slow(tmp_path, cmd):
    _run(cmd, tmp_path, 1800)


def _make_bench_flags() -> list[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    recipe = text[text.index("\nbench:"):].split("\n\n", 1)[0]
    line = next(ln for ln in recipe.splitlines() if "bench/*.py" in ln)
    return sorted(set(re.findall(r"\$\$b (--[a-z-]+)", line)))


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "bench").glob("*.py")))
def test_every_bench_script_takes_what_make_bench_passes(script):
    flags = _make_bench_flags()
    assert flags == ["--json"]
    r = subprocess.run([PY, str(ROOT / "bench" / script), "--help"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    for flag in flags:
        assert flag in r.stdout, f"bench/{script} does not take {flag} (make bench passes it)"
