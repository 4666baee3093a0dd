"""What a run looked like from outside (an ``eval follow`` hook): walls touched, people crowded,
how the base faced the person, stuck spells, recoveries. Every ``eval follow`` (and so ``eval
suite``) carries its summary."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from follower.behaviors import keys
from follower.config import Profile

STUCK_S = 10.0
RECOVERY_LEAVES = ("RotateSearch", "Speak", "WaitForHeadTouch", "Retarget", "Search")  # not the hold (GoToLastSeen, LookWhereLastSeen)


def too_close(world, min_m: float) -> list[tuple[int, float, float, float]]:
    """The suite's ``person_distance_violations`` test for this tick: ``(person id, gap m, the
    base's speed toward them, theirs toward the base)`` for everyone closer than ``min_m`` while
    the base moves toward them faster than 2 cm/s (m/s, measured, not commanded)."""
    st = world.robot_state()
    x, y, th = world.robot_pose()
    vw = np.array([st.vx * math.cos(th) - st.vy * math.sin(th), st.vx * math.sin(th) + st.vy * math.cos(th)])
    out = []
    for person in world.people:
        if not person.present:
            continue
        gap = world.distance_to(person.person_id)
        to = person.xy - np.array([x, y])
        u = to / max(float(np.linalg.norm(to)), 1e-9)
        toward = float(vw @ u)
        if gap < min_m and toward > 0.02:
            s = person.state
            theirs = -float(s.speed * (math.cos(s.yaw) * u[0] + math.sin(s.yaw) * u[1]))
            out.append((person.person_id, float(gap), toward, theirs))
    return out


class SuiteLog:
    """Per-tick observations of one run (an ``eval follow`` hook); ``summary()`` has the figures."""

    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        self.dt = profile.dt
        self.segments: np.ndarray | None = None
        self.traj: list[tuple[float, float, float, float]] = []  # robot x, y, target x, y
        self.min_person = math.inf
        self.violations = 0
        self.wall_contacts = 0
        self.bearings: list[float] = []
        self.lat = 0.0
        self.speed_sum = 0.0
        self.still_s = 0.0
        self.stuck_episodes = 0
        self.recoveries = 0
        self._in_recovery = False
        self._counted_stuck = False

    def __call__(self, app) -> None:
        w = app.world
        if self.segments is None:
            self.segments = w.segments.copy()
        st = w.robot_state()
        x, y, th = w.robot_pose()
        tgt = w.person(w.target_id)
        self.traj.append((x, y, tgt.state.x, tgt.state.y))
        lim = self.profile.distances
        for person in w.people:
            if person.present:
                self.min_person = min(self.min_person, w.distance_to(person.person_id))
        self.violations += len(too_close(w, lim.min_m))
        self.wall_contacts = int(getattr(w, "contact_steps", 0))
        self.lat += abs(st.vy)
        self.speed_sum += abs(st.vx) + abs(st.vy)
        seen = app.blackboard(keys.TARGET) is not None
        if seen and tgt.present:
            bx, by = w.to_base(tgt.xy)
            self.bearings.append(abs(math.degrees(math.atan2(by, bx))))
        d = w.distance_to(w.target_id) if tgt.present else math.nan
        out_of_range = seen and math.isfinite(d) and not (lim.min_m <= d <= lim.max_m)
        still = math.hypot(st.vx, st.vy) < 0.02 and abs(st.vtheta) < 0.05
        if out_of_range and still:
            self.still_s += self.dt
            if self.still_s > STUCK_S and not self._counted_stuck:
                self.stuck_episodes += 1
                self._counted_stuck = True
        else:
            self.still_s = 0.0
            self._counted_stuck = False
        ticked = app.leaf_statuses()
        rec = any(any(k in name for k in RECOVERY_LEAVES) for name in ticked)
        if rec and not self._in_recovery:
            self.recoveries += 1
        self._in_recovery = rec

    def summary(self) -> dict[str, Any]:
        return {
            "wall_contacts": self.wall_contacts,
            "min_person_distance_m": round(self.min_person, 4) if math.isfinite(self.min_person) else None,
            "person_distance_violations": self.violations,
            "stuck_episodes": self.stuck_episodes,
            "recoveries": self.recoveries,
            "mean_abs_base_bearing_deg": round(float(np.mean(self.bearings)), 2) if self.bearings else None,
            "lateral_fraction": round(self.lat / self.speed_sum, 4) if self.speed_sum > 1e-9 else 0.0,
        }
