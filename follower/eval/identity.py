"""Identity by truth: which simulated person the followed box actually covers, tick by tick.

One rule, used by ``follower run --metrics-out`` and by ``eval follow``, ``eval recovery`` and
``eval tracking``:

* The **followed box** is the box of the target the robot follows this tick (the blackboard's
  ``target`` Track; in ``eval tracking`` the tracker's ``target()``). No box: the tick is
  ``absent`` (lost), counted neither way.
* The **truth boxes** are every present person's visible box in the top camera (the bounding box of
  their pixels in the segmentation image, any visible pixels; ``SimWorld.truth()``, or the
  sequences' stored ground truth).
* The box **covers** the person whose truth box has the highest IoU with it, if that IoU is at
  least :data:`MATCH_IOU` (0.3); below it the box covers nobody (``unmatched``: background, a
  stale box). The tick is ``right`` if the covered person is the target, ``wrong`` if it is anyone
  else, except when the target's own IoU is within :data:`TIE_MARGIN` (0.1) of the best, which is
  ``ambiguous`` (two people overlapping in the image; boxes cannot say who is followed).
* A **wrong-person episode** runs from a ``wrong`` tick to the last ``wrong`` tick after it, with
  no ``right`` tick between and no gap of more than :data:`MAX_GAP_S` (0.25 s) between ``wrong``
  ticks (one missed detection does not end it). Its length is last - first + one tick.
  ``wrong_person_s`` is the longest episode, ``hijacks`` the number of episodes of at least
  :data:`HIJACK_S` (0.5 s).

``target_id_switches`` (changes of the followed track id) is kept beside these: a look-alike that
takes over the target's box without a new id changes no id, and only the truth sees it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from follower.perception.tracker import iou_matrix

MATCH_IOU = 0.3
TIE_MARGIN = 0.1
HIJACK_S = 0.5
MAX_GAP_S = 0.25
RULE = (
    f"followed box vs truth visible boxes: best IoU >= {MATCH_IOU} covers that person (target: right, other: wrong; "
    f"target's IoU within {TIE_MARGIN} of the best: ambiguous); hijack = wrong-person episode >= {HIJACK_S} s "
    f"(gaps <= {MAX_GAP_S} s without a right tick bridged)"
)

RIGHT, WRONG, AMBIGUOUS, UNMATCHED, ABSENT = "right", "wrong", "ambiguous", "unmatched", "absent"


def classify(box, truth_ids: Sequence[int], truth_boxes, target_id: int | None) -> tuple[str, int | None]:
    """``(label, covered person id)`` of one followed box against one frame's truth boxes."""
    if box is None:
        return ABSENT, None
    ids = [int(i) for i in truth_ids]
    if not ids:
        return UNMATCHED, None
    iou = iou_matrix(np.asarray(box, dtype=np.float64).reshape(1, 4), np.asarray(truth_boxes, dtype=np.float64).reshape(-1, 4))[0]
    j = int(np.argmax(iou))
    if iou[j] < MATCH_IOU:
        return UNMATCHED, None
    who = ids[j]
    if who == target_id:
        return RIGHT, who
    if target_id in ids and iou[ids.index(target_id)] >= iou[j] - TIE_MARGIN:
        return AMBIGUOUS, who
    return WRONG, who


def truth_boxes(truths: Iterable[Any]) -> tuple[list[int], np.ndarray]:
    """Person ids and visible boxes of ``SimWorld.truth()`` entries that have a box."""
    ids, boxes = [], []
    for tr in truths:
        if tr.box is not None:
            ids.append(int(tr.person_id))
            boxes.append(tr.box)
    return ids, np.asarray(boxes, dtype=np.float64).reshape(-1, 4)


@dataclass
class Episode:
    t_start: float  # time of the first wrong tick
    t_end: float  # time of the last wrong tick
    dt: float
    people: set[int] = field(default_factory=set)  # whom the box covered

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_start + self.dt


@dataclass
class IdentityLog:
    """Per-tick identity labels of one run (or sequence, or trial) and their summary."""

    dt: float
    t: list[float] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    who: list[int | None] = field(default_factory=list)

    def add(self, t: float, box, truth_ids: Sequence[int], truth_boxes_, target_id: int | None) -> str:
        label, who = classify(box, truth_ids, truth_boxes_, target_id)
        self.t.append(float(t))
        self.labels.append(label)
        self.who.append(who)
        return label

    def add_truth(self, t: float, box, truths: Iterable[Any], target_id: int | None) -> str:
        """:meth:`add` from ``SimWorld.truth()`` entries."""
        ids, boxes = truth_boxes(truths)
        return self.add(t, box, ids, boxes, target_id)

    def episodes(self, since: float = -np.inf) -> list[Episode]:
        """Wrong-person episodes among the ticks at or after ``since`` (see the module docstring)."""
        out: list[Episode] = []
        cur: Episode | None = None
        for t, label, who in zip(self.t, self.labels, self.who):
            if t < since - 1e-9:
                continue
            if label == WRONG:
                if cur is not None and t - cur.t_end <= MAX_GAP_S + 1e-9:
                    cur.t_end = t
                else:
                    cur = Episode(t, t, self.dt)
                    out.append(cur)
                if who is not None:
                    cur.people.add(who)
            elif label == RIGHT or cur is not None and t - cur.t_end > MAX_GAP_S + 1e-9:
                cur = None
        return out

    def first_hijack(self, since: float = -np.inf) -> Episode | None:
        return next((e for e in self.episodes(since) if e.duration_s >= HIJACK_S - 1e-9), None)

    def summary(self, since: float = -np.inf) -> dict[str, Any]:
        sel = [lb for t, lb in zip(self.t, self.labels) if t >= since - 1e-9]
        eps = self.episodes(since)
        return {
            "wrong_person_ticks": sum(lb == WRONG for lb in sel),
            "wrong_person_s": round(max((e.duration_s for e in eps), default=0.0), 3),
            "hijacks": sum(e.duration_s >= HIJACK_S - 1e-9 for e in eps),
            "right_person_ticks": sum(lb == RIGHT for lb in sel),
            "ambiguous_ticks": sum(lb == AMBIGUOUS for lb in sel),
            "unmatched_ticks": sum(lb == UNMATCHED for lb in sel),
            "wrong_people": sorted({p for e in eps for p in e.people}),
        }


def combine(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Totals over several runs: ticks and hijacks add up, ``wrong_person_s`` is the longest."""
    out: dict[str, Any] = {
        "wrong_person_ticks": sum(s["wrong_person_ticks"] for s in summaries),
        "wrong_person_s": max((s["wrong_person_s"] for s in summaries), default=0.0),
        "hijacks": sum(s["hijacks"] for s in summaries),
        "right_person_ticks": sum(s["right_person_ticks"] for s in summaries),
        "ambiguous_ticks": sum(s["ambiguous_ticks"] for s in summaries),
        "unmatched_ticks": sum(s["unmatched_ticks"] for s in summaries),
    }
    return out


def id_switches(ids: Iterable[int | None]) -> int:
    """Changes of the followed track id, ignoring ticks without a target."""
    seen = [i for i in ids if i is not None]
    return sum(1 for a, b in zip(seen, seen[1:]) if a != b)
