"""The behaviour tree as a picture: ``follower tree --format text|dot|png|svg``.

``dot`` is Graphviz source written here (no Graphviz needed to produce it; ``dot -Tpng`` draws
it). ``png`` and ``svg`` are drawn with matplotlib (already a dependency) from a simple layered
layout, so no Graphviz binary is needed either. Given a snapshot (a recorded or live tick), each
node is coloured by its status in that tick: :func:`picture_of_tick` is the replay's per-tick picture.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import py_trees

from follower.errors import FollowerError
from follower.record import RecordingError, load_recording
from follower.tree import build_tree
from follower.viz.scene import tree_text

FORMATS = ("text", "dot", "png", "svg")
FILL = {"SUCCESS": "#9be39b", "RUNNING": "#9cc3ff", "FAILURE": "#ff9c9c", "INVALID": "#eeeeee", None: "#ffffff"}


class TreePictureError(FollowerError):
    """An unknown format or an unwritable output."""


def _kind(node: Any) -> tuple[str, str]:
    """(symbol, graphviz shape) of a node by its type."""
    if isinstance(node, py_trees.composites.Selector):
        return "?", "octagon"
    if isinstance(node, py_trees.composites.Sequence):
        return "→", "box"
    if isinstance(node, py_trees.composites.Parallel):
        return "⇉", "parallelogram"
    if isinstance(node, py_trees.decorators.Decorator):
        return "◇", "ellipse"
    return "", "box"


def _status_of(s: dict[str, Any] | None) -> dict[str, str]:
    if not s:
        return {}
    status = dict(s.get("status") or {})
    visited = s.get("visited")
    if isinstance(visited, list):  # this tick's only: a node the tick did not reach is INVALID
        seen = set(visited)
        status = {k: (v if k in seen else "INVALID") for k, v in status.items()}
    return status


def _edges(tree: Any) -> list[tuple[Any, Any]]:
    out = []

    def walk(n):
        for c in n.children:
            out.append((n, c))
            walk(c)

    walk(tree.root)
    return out


def to_dot(tree: Any, s: dict[str, Any] | None = None) -> str:
    """Graphviz source of the tree; with a snapshot ``s``, nodes filled by that tick's status."""
    status = _status_of(s)
    fb = (s or {}).get("feedback") or {}
    lines = ["digraph behaviour_tree {", '  graph [rankdir=TB, fontname="Helvetica"];', '  node [style="filled,rounded", fontname="Helvetica", fontsize=11];']
    ids = {}
    for k, node in enumerate(n for n in _preorder(tree.root)):
        ids[node.id] = f"n{k}"
        sym, shape = _kind(node)
        st = status.get(node.name) if s else None
        label = f"{sym} {node.name}".strip() + f"\\n{type(node).__name__}"
        if st:
            label += f"\\n[{st}]"
        if s and status.get(node.name) not in (None, "INVALID") and fb.get(node.name):
            label += "\\n" + str(fb[node.name])[:40].replace('"', "'")
        lines.append(f'  n{k} [label="{label}", shape={shape}, fillcolor="{FILL.get(st, "#ffffff")}"];')
    for a, b in _edges(tree):
        lines.append(f"  {ids[a.id]} -> {ids[b.id]};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _preorder(n: Any):
    yield n
    for c in n.children:
        yield from _preorder(c)


def _layout(tree: Any) -> dict[Any, tuple[float, int]]:
    """x (leaf slots, parents centred over their children) and depth of each node."""
    pos: dict[Any, tuple[float, int]] = {}
    slot = [0]

    def place(n, depth):
        if not n.children:
            pos[n.id] = (float(slot[0]), depth)
            slot[0] += 1
        else:
            xs = [place(c, depth + 1) for c in n.children]
            pos[n.id] = ((xs[0] + xs[-1]) / 2.0, depth)
        return pos[n.id][0]

    place(tree.root, 0)
    return pos


def draw(tree: Any, out: Path, s: dict[str, Any] | None = None) -> Path:
    """Draw the tree to ``out`` (.png or .svg, by suffix) with matplotlib."""
    import matplotlib  # lazy: heavy, only for the picture

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use
    from matplotlib.patches import FancyBboxPatch  # lazy: with matplotlib

    status = _status_of(s)
    pos = _layout(tree)
    width = max(x for x, _ in pos.values()) + 1
    depth = max(d for _, d in pos.values()) + 1
    fig, ax = plt.subplots(figsize=(max(6.0, 2.3 * width), max(3.0, 1.25 * depth)))
    ax.set_xlim(-0.6, width - 0.4)
    ax.set_ylim(-depth + 0.4, 0.6)
    ax.axis("off")
    for a, b in _edges(tree):
        (xa, da), (xb, db) = pos[a.id], pos[b.id]
        ax.plot([xa, xb], [-da - 0.22, -db + 0.22], color="#777777", lw=1, zorder=1)
    for node in _preorder(tree.root):
        x, d = pos[node.id]
        sym, _shape = _kind(node)
        st = status.get(node.name) if s else None
        ax.add_patch(
            FancyBboxPatch((x - 0.44, -d - 0.22), 0.88, 0.44, boxstyle="round,pad=0.02", fc=FILL.get(st, "#ffffff"), ec="#333333", lw=1, zorder=2)
        )
        text = f"{sym} {node.name}".strip()
        sub = type(node).__name__ + (f" [{st}]" if st else "")
        ax.text(x, -d + 0.06, text, ha="center", va="center", fontsize=8, zorder=3)
        ax.text(x, -d - 0.1, sub, ha="center", va="center", fontsize=6, color="#444444", zorder=3)
    if s is not None:
        ax.set_title(f"tick {s.get('i')}  t={s.get('t', 0.0):.2f} s", fontsize=9)
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format=out.suffix.lstrip(".").lower(), bbox_inches="tight", dpi=110)
    except OSError as e:
        raise TreePictureError(f"cannot write {out}: {e.strerror or e}") from None
    finally:
        plt.close(fig)
    return out


def render(tree: Any, fmt: str, out: Path | None = None, s: dict[str, Any] | None = None) -> str | Path:
    """``text`` / ``dot``: the text (also written to ``out`` if given); ``png`` / ``svg``: written to ``out``."""
    if fmt not in FORMATS:
        raise TreePictureError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt in ("text", "dot"):
        if fmt == "text":
            if s is not None:
                txt = tree_text(tree, s) + "\n"
            else:
                txt = py_trees.display.unicode_tree(tree.root, show_status=False)
        else:
            txt = to_dot(tree, s)
        if out is not None:
            try:
                Path(out).write_text(txt, encoding="utf-8")
            except OSError as e:
                raise TreePictureError(f"cannot write {out}: {e.strerror or e}") from None
        return txt
    if out is None:
        raise TreePictureError(f"--format {fmt} needs --out FILE.{fmt}")
    if Path(out).suffix.lower() != f".{fmt}":
        out = Path(out).with_suffix(f".{fmt}")
    return draw(tree, Path(out), s)


def picture_of_tick(directory: Path, tick: int, fmt: str, out: Path | None = None) -> str | Path:
    """The tree of a flight recording's tick ``tick`` (its ``i``), coloured by that tick's statuses."""
    rec = load_recording(directory)
    for s in rec.ticks:
        if s.get("i") == tick:
            return render(build_tree(rec.profile), fmt, out, s)
    raise RecordingError(f"{rec.path} has no tick {tick} (it holds ticks {rec.ticks[0]['i'] if rec.ticks else '-'}..{rec.ticks[-1]['i'] if rec.ticks else '-'})")


__all__ = ["FORMATS", "draw", "picture_of_tick", "render", "to_dot"]
