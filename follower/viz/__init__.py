"""Looking at a run in the tools robotics people already use (all optional, imported only when asked).

* :mod:`follower.viz.scene` — one tick as plain values (images, boxes, positions, tree), built from
  the per-tick snapshot of :mod:`follower.view` plus, live, what only the app holds (the full-size
  camera images, the laser, detector/tracker times). Both writers below draw from it; live, each
  runs in its own process (``WriterProcess``), off the run loop.
* :mod:`follower.viz.rerun_log` — Rerun: a live viewer (``follower run --rerun``) or an ``.rrd``.
* :mod:`follower.viz.mcap_log` — MCAP with Foxglove's well-known schemas (JSON-schema encoded).
* :mod:`follower.viz.tree_picture` — the behaviour tree as text, Graphviz dot, PNG or SVG.

Nothing here is imported by ``follower run`` unless one of its options asks for it.
"""
