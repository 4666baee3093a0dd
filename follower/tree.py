"""The behaviour tree, built from the profile alone (no robot needed to build or draw it).

::

    Follower (Selector)
    ├── Follow (Sequence): Track → NoteSighting → EstimatePose → FollowTrail → PolicyStep
    ├── GiveWay                    # someone walked up against the base, unseen: back away from them
    ├── HoldOn: EternalGuard(holding) → Hold (Selector)
    │   ├── GoToLastSeen           # drive to the last sighting (people vanish round corners), eyes on it
    │   └── LookWhereLastSeen      # there, or look-alikes in view: base still, eyes on the last sighting
    ├── Recover: EternalGuard(not holding, target lost) → Search (Selector, memory)
    │   ├── SearchUnlessAmbiguous: EternalGuard(no ambiguity) → RotateSearch
    │   └── SpeakAndWaitForHeadTouch (Sequence, memory): Speak → WaitForHeadTouch → Retarget
    └── Idle: StopBase

*holding*: the target has been lost for less than ``recovery.lost_timeout_s``, or the tracker
reports an ambiguity (the target lost among 2+ look-alikes it cannot tell apart) that has lasted
less than ``recovery.ambiguity_timeout_s``. An ambiguity that lasts longer goes straight to
asking for help: a search would only find the same look-alikes.

GiveWay fails (and the tree goes on) unless someone walked up against the base: too close for the
camera, they are lost to the tracker, and a search turning in place never sees them.

FollowTrail picks the point the base heads for: the person, or, when the straight line to them
is blocked (a corner, a doorway), the farthest point of their trail in straight reach.

Track runs first on every tick (it is Follow's first child), so perception is fresh for every
branch; when the target is seen again Follow pre-empts whatever recovery was doing.
"""

from __future__ import annotations

import math
from typing import Any

import py_trees
from py_trees.composites import Selector, Sequence
from py_trees.decorators import EternalGuard

from follower.behaviors import keys
from follower.behaviors.follow import EstimatePose, PolicyStep, StopBase, Track
from follower.behaviors.give_way import GiveWay
from follower.behaviors.recovery import (
    GoToLastSeen,
    LookWhereLastSeen,
    NoteSighting,
    Retarget,
    RotateSearch,
    Speak,
    WaitForHeadTouch,
)
from follower.behaviors.trail import FollowTrail
from follower.config import Profile

LOST_KEY = f"{keys.NAMESPACE}/{keys.LOST_FOR_S}"
AMBIGUITY_KEY = f"{keys.NAMESPACE}/{keys.AMBIGUITY}"
AMBIGUOUS_FOR_KEY = f"{keys.NAMESPACE}/{keys.AMBIGUOUS_FOR_S}"
GUARD_KEYS = [LOST_KEY, AMBIGUITY_KEY, AMBIGUOUS_FOR_KEY]
LEAF_NAMES = (
    "Track", "NoteSighting", "EstimatePose", "FollowTrail", "PolicyStep", "GiveWay", "GoToLastSeen", "LookWhereLastSeen", "RotateSearch", "Speak",
    "WaitForHeadTouch", "Retarget",
)


def _read(blackboard: Any, key: str) -> Any:
    try:
        return blackboard.get(key)
    except KeyError:
        return None


def target_lost_s(blackboard: Any) -> float:
    """The blackboard's lost_for_s as a float (inf when never written)."""
    v = _read(blackboard, LOST_KEY)
    return math.inf if v is None else float(v)


def ambiguous_s(blackboard: Any) -> float | None:
    """How long the tracker has been unable to tell the target from look-alikes (None: it can)."""
    if _read(blackboard, AMBIGUITY_KEY) is None:
        return None
    v = _read(blackboard, AMBIGUOUS_FOR_KEY)
    return 0.0 if v is None else float(v)


def holding(blackboard: Any, lost_timeout_s: float, ambiguity_timeout_s: float) -> bool:
    """Hold on (base stopped, head at the last sighting) rather than search or ask."""
    amb = ambiguous_s(blackboard)
    if amb is not None:
        return amb < ambiguity_timeout_s
    return target_lost_s(blackboard) < lost_timeout_s


def build_tree(profile: Profile) -> py_trees.trees.BehaviourTree:
    rec = profile.recovery
    lost_timeout, amb_timeout = rec.lost_timeout_s, rec.ambiguity_timeout_s
    trail = FollowTrail(enabled=profile.controller.follow_trail, max_gap_s=lost_timeout, walker_echoes=profile.safety.walker_echoes,
                        graze=profile.controller.trail_graze)
    follow = Sequence("Follow", memory=False, children=[Track(), NoteSighting(), EstimatePose(), trail, PolicyStep()])
    look = LookWhereLastSeen("LookWhereLastSeen", reason="target briefly lost")
    hold = EternalGuard(
        name="HoldOn",
        child=Selector("Hold", memory=False, children=[GoToLastSeen(look_ahead=rec.look_ahead), look]) if rec.go_to_last_seen else look,
        condition=lambda blackboard: holding(blackboard, lost_timeout, amb_timeout),
        blackboard_keys=GUARD_KEYS,
    )
    wait = WaitForHeadTouch(timeout_s=rec.head_touch_timeout_s)
    ask = Sequence("SpeakAndWaitForHeadTouch", memory=True, children=[Speak(text=rec.speech_text), wait, Retarget()])
    search = EternalGuard(
        name="SearchUnlessAmbiguous",
        child=RotateSearch(
            speed=rec.search_speed, timeout_s=rec.search_timeout_s, head_first=rec.head_first,
            drive_to_last_seen=rec.drive_to_last_seen, resume=rec.resume_search,
        ),
        condition=lambda blackboard: ambiguous_s(blackboard) is None,
        blackboard_keys=GUARD_KEYS,
    )
    recover = EternalGuard(
        name="Recover",
        child=Selector("Search", memory=True, children=[search, ask]),
        condition=lambda blackboard: not holding(blackboard, lost_timeout, amb_timeout),
        blackboard_keys=GUARD_KEYS,
    )
    give_way = [GiveWay()] if rec.give_way else []
    root = Selector("Follower", memory=False, children=[follow, *give_way, hold, recover, StopBase("Idle")])
    tree = py_trees.trees.BehaviourTree(root)
    tree.add_post_tick_handler(lambda _tree: wait.watch())  # who walks up while asked, whichever branch ran
    for leaf in give_way:
        tree.add_post_tick_handler(lambda _tree, leaf=leaf: leaf.watch())  # where echoes walked to, whichever branch ran
    return tree


def leaves(tree: py_trees.trees.BehaviourTree) -> list[py_trees.behaviour.Behaviour]:
    return [b for b in tree.root.iterate() if not b.children]


def render(tree: py_trees.trees.BehaviourTree, status: bool = True) -> str:
    return py_trees.display.unicode_tree(tree.root, show_status=status)
