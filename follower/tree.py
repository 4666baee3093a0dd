"""The behaviour tree, built from the profile alone (no robot needed to build or draw it).

::

    Follower (Selector)
    ├── Follow (Sequence): Track → EstimatePose → PolicyStep
    ├── HoldOn: EternalGuard(lost < lost_timeout_s) → LookWhereLastSeen  # brief loss: base still, eyes on the last sighting
    ├── Recover: EternalGuard(lost ≥ lost_timeout_s) → Selector(memory)
    │   ├── RotateSearch
    │   └── SpeakAndWaitForHeadTouch (Sequence, memory): Speak → WaitForHeadTouch → Retarget
    └── Idle: StopBase

Track runs first on every tick (it is Follow's first child), so perception is fresh for every
branch; when the target is seen again Follow pre-empts whatever recovery was doing.
"""

from __future__ import annotations

import math

import py_trees
from py_trees.composites import Selector, Sequence
from py_trees.decorators import EternalGuard

from follower.behaviors import keys
from follower.behaviors.follow import EstimatePose, PolicyStep, StopBase, Track
from follower.behaviors.recovery import (
    LookWhereLastSeen,
    Retarget,
    RotateSearch,
    Speak,
    WaitForHeadTouch,
)
from follower.config import Profile

LOST_KEY = f"{keys.NAMESPACE}/{keys.LOST_FOR_S}"
LEAF_NAMES = ("Track", "EstimatePose", "PolicyStep", "RotateSearch", "Speak", "WaitForHeadTouch", "Retarget")


def _lost_for(blackboard) -> float:
    try:
        v = blackboard.get(LOST_KEY)
    except KeyError:
        return math.inf
    return math.inf if v is None else float(v)


def build_tree(profile: Profile) -> py_trees.trees.BehaviourTree:
    rec = profile.recovery
    timeout = rec.lost_timeout_s
    follow = Sequence("Follow", memory=False, children=[Track(), EstimatePose(), PolicyStep()])
    hold = EternalGuard(
        name="HoldOn",
        child=LookWhereLastSeen("Wait", reason="target briefly lost"),
        condition=lambda blackboard: _lost_for(blackboard) < timeout,
        blackboard_keys=[LOST_KEY],
    )
    ask = Sequence(
        "SpeakAndWaitForHeadTouch",
        memory=True,
        children=[Speak(text=rec.speech_text), WaitForHeadTouch(timeout_s=rec.head_touch_timeout_s), Retarget()],
    )
    search = RotateSearch(
        speed=rec.search_speed, timeout_s=rec.search_timeout_s, head_first=rec.head_first,
        drive_to_last_seen=rec.drive_to_last_seen,
    )
    recover = EternalGuard(
        name="Recover",
        child=Selector("Search", memory=True, children=[search, ask]),
        condition=lambda blackboard: _lost_for(blackboard) >= timeout,
        blackboard_keys=[LOST_KEY],
    )
    root = Selector("Follower", memory=False, children=[follow, hold, recover, StopBase("Idle")])
    tree = py_trees.trees.BehaviourTree(root)
    # RotateSearch aims at where the target was last seen: it notes the bearing after every tick
    tree.add_post_tick_handler(search.remember)
    return tree


def leaves(tree: py_trees.trees.BehaviourTree) -> list[py_trees.behaviour.Behaviour]:
    return [b for b in tree.root.iterate() if not b.children]


def render(tree: py_trees.trees.BehaviourTree, status: bool = True) -> str:
    return py_trees.display.unicode_tree(tree.root, show_status=status)
