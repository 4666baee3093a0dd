"""Who the target is: where it can be, what it looks like, and what the others look like.

Used by :class:`follower.perception.tracker.Tracker`; no state of the tracker's Kalman filters.

* :class:`PlanarMotion`: a person's odometry-frame position (m, from depth: ``Detection.xy``)
  and a least-squares velocity over the last ``window_s``; :meth:`PlanarMotion.region` is where
  they can be ``t`` later: a centre that coasts on the velocity for at most ``coast_s`` and a
  radius ``margin + max_speed * time since the last fix``. A person cannot be outside it.
* :class:`Galleries`: the target's long-term gallery and a gallery of *negatives* (features of
  people seen at the same time as the target, so provably someone else). A candidate is the
  target only when it is within ``reacquire_distance`` of the target's gallery and clearly
  nearer to it than to any negative (``d_target <= negative_ratio * d_negative``).
* :class:`Ambiguity`: what the tracker reports when two candidates pass every gate and the
  ratio test between them fails (it then does not pick either).
* :class:`Contest`: a look-alike overlapping the target (one in front of the other, within
  ``CONTEST_M``): no cue in the image says who is who, so the target is withheld until they part,
  then given to whoever is where the target's own motion carried it, clearly nearer there than
  where the look-alike's motion carried them; if no one is, it stays an ambiguity (the tree asks).
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from follower.config import TrackerConfig
from follower.geometry import BODY_HALF_DEPTH


@dataclass(frozen=True)
class Ambiguity:
    """The tracker cannot tell which of several candidates is the target (it picks none)."""

    candidates: int  # how many tracks/detections match the target and cannot be told apart
    since_t: float  # frame time when this ambiguity started
    reason: str  # e.g. "2 candidates, cannot tell"


class PlanarMotion:
    """Odometry-frame position fixes of one person and a constant-velocity estimate."""

    def __init__(self, window_s: float = 0.6, max_speed: float = 1.5) -> None:
        self.window_s = window_s
        self.max_speed = max_speed
        self._fixes: deque[tuple[float, float, float]] = deque(maxlen=32)
        self.velocity = np.zeros(2)
        self.fitted = False  # the velocity was fitted to fixes (not zero for want of them)
        self.smoothed = np.zeros(2)  # the fitted line's place at the latest fix (that fix without a fit)

    def __bool__(self) -> bool:
        return bool(self._fixes)

    @property
    def last(self) -> tuple[float, np.ndarray] | None:
        """``(t, xy)`` of the latest fix."""
        if not self._fixes:
            return None
        t, x, y = self._fixes[-1]
        return t, np.array([x, y])

    def apart(self, other: PlanarMotion, m: float) -> bool:
        """Whether the two were fixed at the same frame time more than ``m`` apart: two people
        (within the last ``window_s`` of fixes each keeps)."""
        mine = {t: (x, y) for t, x, y in self._fixes}
        return any(t in mine and float(np.hypot(x - mine[t][0], y - mine[t][1])) > m for t, x, y in other._fixes)

    def add(self, t: float, xy: tuple[float, float]) -> None:
        if self._fixes and t <= self._fixes[-1][0]:
            self._fixes.pop()  # same frame time again: keep the newer fix
        self._fixes.append((float(t), float(xy[0]), float(xy[1])))
        while len(self._fixes) > 2 and t - self._fixes[0][0] > self.window_s:
            self._fixes.popleft()
        a = np.asarray(self._fixes)
        self.fitted = len(a) >= 3 and a[-1, 0] - a[0, 0] >= 0.15
        self.smoothed = a[-1, 1:].copy()
        if not self.fitted:
            self.velocity = np.zeros(2)
            return
        tt = a[:, 0] - a[:, 0].mean()
        mean = a[:, 1:].mean(axis=0)
        v = (tt @ (a[:, 1:] - mean)) / max(float(tt @ tt), 1e-9)
        self.smoothed = mean + v * tt[-1]
        speed = float(np.hypot(*v))
        self.velocity = v * (min(speed, self.max_speed) / speed) if speed > 1e-9 else np.zeros(2)

    def copy_from(self, other: PlanarMotion) -> None:
        self._fixes = deque(other._fixes, maxlen=other._fixes.maxlen)
        self.velocity = other.velocity.copy()
        self.fitted = other.fitted
        self.smoothed = other.smoothed.copy()

    def clear(self) -> None:
        self._fixes.clear()
        self.velocity = np.zeros(2)
        self.fitted = False
        self.smoothed = np.zeros(2)

    def region(self, t: float, margin: float, coast_s: float, grace_s: float = 0.0) -> tuple[np.ndarray, float] | None:
        """``(centre, radius)`` of where the person can be at ``t``; ``None`` without a fix.

        The centre coasts on the velocity for at most ``coast_s``; the radius is ``margin`` plus
        ``max_speed`` times the time since the last fix beyond ``grace_s`` (one frame period for
        a track's association gate, so a track matched in the previous frame is gated at
        ``margin`` around its prediction)."""
        last = self.last
        if last is None:
            return None
        t0, xy = last
        gap = max(0.0, t - t0)
        centre = xy + self.velocity * min(gap, coast_s)
        return centre, margin + self.max_speed * max(0.0, gap - grace_s)


class Galleries:
    """The target's gallery and the negatives' (people seen beside the target, each feature
    tagged with the internal id of the track it came from)."""

    K_NEAREST = 5

    def __init__(self, size: int, negative_size: int, parts: tuple[tuple[int, int, float], ...] | None = None) -> None:
        self.parts = parts  # the embedder's cue slices (cnn+colour), for per-cue distances
        self.target: deque[np.ndarray] = deque(maxlen=size)
        self.negatives: deque[tuple[int, np.ndarray]] = deque(maxlen=negative_size)
        self._tmat: np.ndarray | None = None
        self._nmat: np.ndarray | None = None
        self._nown: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.target)

    def clear(self) -> None:
        self.target.clear()
        self.negatives.clear()
        self._tmat = self._nmat = self._nown = None

    def relock(self, owner: int) -> None:
        """A new target (a head-touch re-lock): its gallery starts afresh, the negatives stay but
        the new target's own (``owner``): a twin seen beside the last target is still around, and a
        lone person like it must keep the robot asking, not be taken (1001: a re-lock forgot the
        twin, and the search took it as the only candidate)."""
        self.target.clear()
        self.negatives = deque(((o, f) for o, f in self.negatives if o != owner), maxlen=self.negatives.maxlen)
        self._tmat = self._nmat = self._nown = None

    def add_target(self, f: np.ndarray) -> None:
        self.target.append(np.asarray(f, dtype=np.float32).copy())
        self._tmat = None

    def add_negative(self, f: np.ndarray, owner: int) -> None:
        self.negatives.append((owner, np.asarray(f, dtype=np.float32).copy()))
        self._nmat = None

    @staticmethod
    def _knn(mat: np.ndarray, f: np.ndarray, k: int) -> float:
        d = 1.0 - mat @ f
        k = min(k, len(d))
        return float(np.mean(np.partition(d, k - 1)[:k]))

    def target_distance(self, f: np.ndarray, k: int = K_NEAREST) -> float:
        """Cosine distance of ``f`` to the target gallery: mean of the ``k`` nearest entries."""
        if not self.target:
            return float("inf")
        if self._tmat is None:
            self._tmat = np.stack(self.target)
        return self._knn(self._tmat, f, k)

    def cue_distances(self, f: np.ndarray, k: int = K_NEAREST) -> tuple[float, ...] | None:
        """Each cue's own distance of ``f`` to the target gallery (cnn+colour: the CNN's, the
        colours'), or None for a single-cue embedder."""
        if not self.parts or not self.target:
            return None
        if self._tmat is None:
            self._tmat = np.stack(self.target)
        out = []
        for a, b, w in self.parts:
            if w <= 0.0:
                continue
            d = 1.0 - (self._tmat[:, a:b] @ f[a:b]) / w
            kk = min(k, len(d))
            out.append(float(np.mean(np.partition(d, kk - 1)[:kk])))
        return tuple(out)

    def negative_margin(self, f: np.ndarray, exclude: set[int] = frozenset()) -> tuple[float, float]:
        """``(d_target, d_negative)`` compared like with like: the mean of the same number of
        nearest entries on both sides (the negatives are fewer). Negatives of the tracks in
        ``exclude`` (people seen elsewhere right now, so not this candidate) do not count."""
        if self._nmat is None and self.negatives:
            self._nmat = np.stack([v for _, v in self.negatives])
            self._nown = np.array([o for o, _ in self.negatives])
        if self._nmat is None or not self.target:
            return self.target_distance(f), float("inf")
        mat = self._nmat
        if exclude:
            keep = ~np.isin(self._nown, list(exclude))
            if not keep.any():
                return self.target_distance(f), float("inf")
            mat = mat[keep]
        k = min(self.K_NEAREST, len(mat))
        return self.target_distance(f, k), self._knn(mat, f, k)


RATIO_FLOOR = 0.1  # cosine distance added to both sides of a ratio test


def ratio_ok(best: float, second: float, ratio: float, floor: float = RATIO_FLOOR) -> bool:
    """Lowe's ratio test on distances, regularised: ``best + floor <= ratio * (second + floor)``.

    The floor keeps two near-zero distances (two people in the same clothes, 0.02 and 0.03) from
    passing on noise; for distances well above it the test is the plain ratio.
    """
    return not np.isfinite(second) or best + floor <= ratio * (second + floor)


@dataclass
class CandidateNote:
    """One person seen while the target was lost who passed every identity gate."""

    uid: int  # the internal id of the track it was seen as
    g: float  # lowest gallery distance seen (the best look it gave)
    xy: tuple[float, float] | None  # last odometry-frame position
    t: float  # when it was last seen
    full_view: bool = True  # seen at least once whole (not cut by the image border)
    cues: tuple[float, ...] | None = None  # each cue's lowest distance (cnn+colour), if the embedder has cues
    clothes: float | None = None  # lowest ΔE of its clothes' colours to the target's (None: not measured)


def _lowest(a: tuple[float, ...] | None, b: tuple[float, ...] | None) -> tuple[float, ...] | None:
    if a is None or b is None:
        return a if b is None else b
    return tuple(min(x, y) for x, y in zip(a, b))


def _lowest_value(a: float | None, b: float | None) -> float | None:
    return a if b is None else b if a is None else min(a, b)


def _cues_disagree(best: CandidateNote, other: CandidateNote) -> bool:
    """Whether some cue finds ``other`` nearer the target than ``best`` (two witnesses: the
    choice is made only when the CNN and the part colours both point at the same person)."""
    if best.cues is None or other.cues is None:
        return False
    return any(b > o for b, o in zip(best.cues, other.cues))


class LossEpisode:
    """What the tracker saw of possible targets since the target was lost.

    First come is not first served: a candidate first seen more than ``continuity_s`` after the
    loss is only *noted* until the robot has looked around (:meth:`looked_around`, called by the
    search once its gaze has swept the circle). Then the decision is comparative: the best-looking
    person is chosen only if it passes the ratio test against every other person noted; if two
    cannot be told apart, the episode is ambiguous and the robot asks instead of guessing. With
    an embedder of several cues (``cnn+colour``) the best must also be best by each cue alone. So is
    it when someone was seen only in views too poor to judge (cut by the image border, e.g. a
    person so close that only the torso shows): the best of the others is not clearly the target.
    A track's notes are one person only while it stays in one place: when it jumps (two look-alikes,
    the head sweeping between them), the sightings before the jump are kept as a note of their own.
    Notes of one person (two tracks at the same place, e.g. before and after a head sweep) are
    merged by position: within ``same_m`` plus a slow walk between the two sightings, at most
    ``2 * same_m`` (a chosen person who walked further is not taken back on position alone).
    While a twin of the target is out of view (:meth:`twin_out_of_view`: someone seen apart from
    it who would have passed for it), nobody is chosen: the one person found, however like the
    target, may be the twin (generated layout 1014: after a re-lock the twin, closer to the new
    gallery than to its own old negatives, was the only one the look around saw, and was
    followed 355 ticks).
    Once the robot has asked for help, the episode decides nothing more (:meth:`freeze`): while
    it waits for the head touch, notes merged by position or a better look at one twin must not
    pick between the same people (a head touch or a re-lock ends the episode).
    """

    SLOW_WALK = 0.3  # m/s: how far one person plausibly moved between two notes

    def __init__(self, t_lost: float, same_m: float, ratio: float, clothes_spread: float | None = None,
                 clothes_margin: float = TrackerConfig.model_fields["clothes_margin"].default) -> None:
        self.t_lost = t_lost
        self.twin_seen = False  # a twin of the target seen apart from it is out of view: nobody is chosen
        self.same_m = same_m
        self.ratio = ratio
        self.clothes_spread = clothes_spread  # the target's own view-to-view clothes ΔE (None: no colours)
        self.clothes_margin = clothes_margin
        self.notes: dict[int, CandidateNote] = {}
        self.looked = False
        self.chosen: CandidateNote | None = None
        self.alike = 0  # people that could not be told apart at the last decision (0: decided)
        self.unjudged: dict[int, CandidateNote] = {}  # seen only in views too poor to judge
        # undecided only because of views cut by the border (no ambiguity yet: the search looks closer)
        self.waiting_for_view = False
        self._split = 0  # keys (negative) of sightings a track left behind when it jumped to someone else
        self.asked = False  # the robot asked for help: only the head touch picks now

    def note(self, uid: int, g: float, xy: tuple[float, float] | None, t: float, full_view: bool = True,
             cues: tuple[float, ...] | None = None, clothes: float | None = None) -> None:
        n = self.notes.get(uid)
        if n is not None and not self._same(n, CandidateNote(uid, g, xy, t)) and xy is not None and n.xy is not None:
            # the track jumped to someone else (two look-alikes, a head sweep between them): what it
            # saw until now stays a sighting of its own, at its own place, and may still be chosen
            self._split -= 1
            self.notes[self._split] = CandidateNote(self._split, n.g, n.xy, n.t, n.full_view, n.cues, n.clothes)
            n = None
        if n is None:
            self.notes[uid] = CandidateNote(uid, g, xy, t, full_view, cues, clothes)
        else:
            n.g, n.t = min(n.g, g), t
            n.cues = _lowest(n.cues, cues)
            n.clothes = _lowest_value(n.clothes, clothes)
            n.xy = xy if xy is not None else n.xy
            n.full_view = n.full_view or full_view
        self.unjudged.pop(uid, None)
        if self.looked:
            self.decide()

    def note_unjudged(self, uid: int, xy: tuple[float, float] | None, t: float, clothes: float | None = None) -> None:
        """Someone seen in a poor view (cut by the border) who did not match: not ruled out (unless
        their clothes' colours tell them apart from the chosen one)."""
        if uid not in self.notes:
            old = self.unjudged.get(uid)
            self.unjudged[uid] = CandidateNote(uid, float("inf"), xy, t, False, None,
                                               _lowest_value(old.clothes if old else None, clothes))
            if self.looked:
                self.decide()

    def judged(self, uid: int) -> None:
        """Seen in a full view and not the target: ruled out."""
        if self.unjudged.pop(uid, None) is not None and self.looked:
            self.decide()

    def _same(self, a: CandidateNote, b: CandidateNote) -> bool:
        if a.xy is None or b.xy is None:
            return False  # without depth, two tracks are two people (the safe side)
        slack = min(self.SLOW_WALK * abs(a.t - b.t), self.same_m)
        return float(np.hypot(a.xy[0] - b.xy[0], a.xy[1] - b.xy[1])) <= self.same_m + slack

    def people(self) -> list[CandidateNote]:
        """The notes merged into people, best-looking first (each person keeps its best note)."""
        out: list[CandidateNote] = []
        for n in sorted(self.notes.values(), key=lambda n: n.g):
            same = next((p for p in out if self._same(n, p)), None)
            if same is None:
                out.append(CandidateNote(n.uid, n.g, n.xy, n.t, n.full_view, n.cues, n.clothes))
            else:
                same.full_view = same.full_view or n.full_view
                same.cues = _lowest(same.cues, n.cues)
                same.clothes = _lowest_value(same.clothes, n.clothes)
        return out

    def twin_out_of_view(self, out: bool) -> None:
        """Whether a twin of the target (a track seen apart from it that would have passed for it)
        is out of view now; while one is, nobody is chosen (re-decided when that changes)."""
        if out != self.twin_seen:
            self.twin_seen = out
            if self.looked:
                self.decide()

    def looked_around(self) -> None:
        self.looked = True
        self.decide()

    def freeze(self) -> None:
        """The robot asked for help: decide nothing more (only the head touch picks now)."""
        self.asked = True
        self.chosen = None

    def _told_apart_by_clothes(self, best: CandidateNote, other: CandidateNote) -> bool:
        """Whether the clothes' colours say ``best`` is the target and ``other`` is not: ``best``
        within the target's own view-to-view variation, ``other`` beyond ``clothes_margin`` times
        it and a whole variation further than ``best`` (tests of one yardstick: consistent with the
        target, inconsistent with it, and not close to each other)."""
        s, m = self.clothes_spread, self.clothes_margin
        if s is None or best.clothes is None or other.clothes is None:
            return False
        return best.clothes <= s and other.clothes >= max(m * s, best.clothes + s)

    def _alike(self, best: CandidateNote, other: CandidateNote) -> bool:
        """Whether ``other`` cannot be told from ``best``. The clothes' colours, measured finely,
        tell look-alikes apart that the appearance embedding cannot; then only an embedding that
        clearly prefers ``other`` (two witnesses in conflict) keeps them alike."""
        if self._told_apart_by_clothes(best, other):  # colours hold in a view cut by the border too
            return ratio_ok(other.g, best.g, self.ratio)
        if not other.full_view:
            return True  # a view cut by the border is no fair comparison for the embedding
        return not ratio_ok(best.g, other.g, self.ratio) or _cues_disagree(best, other)

    def _like_the_target(self, best: CandidateNote) -> bool:
        """Whether the best person's clothes are within ``clothes_margin`` times the target's own
        variation (a view cut by the image border shows the colours as well as a whole one)."""
        s = self.clothes_spread
        return s is not None and best.clothes is not None and best.clothes <= self.clothes_margin * s

    def _unlike_the_target(self, best: CandidateNote) -> bool:
        """Whether even the best person's clothes are beyond ``clothes_margin`` times the target's
        own variation: the one person found is not the target's colours, so not chosen."""
        s = self.clothes_spread
        return s is not None and best.clothes is not None and best.clothes > self.clothes_margin * s

    def decide(self) -> None:
        if self.asked:
            return  # frozen: only the head touch chooses now
        people = self.people()
        self.chosen, self.alike, self.waiting_for_view = None, 0, False
        if not people:
            return
        if self.clothes_spread is not None and all(p.clothes is not None for p in people):
            people.sort(key=lambda p: p.clothes)  # type: ignore[arg-type, return-value]
        best = people[0]
        alike = [p for p in people[1:] if self._alike(best, p)]
        alike += [u for u in self.unjudged.values() if not self._same(u, best) and not self._told_apart_by_clothes(best, u)]
        seen_enough = best.full_view or self._like_the_target(best)  # a cut view in the target's colours will do
        unlike = self._unlike_the_target(best)
        if alike or not seen_enough or unlike or self.twin_seen:
            self.alike = len(alike) + 1  # (1: only one person, seen too poorly or not in the target's colours)
            # only views cut by the border stand in the way: a closer look may still decide
            poor = [p for p in alike + ([] if seen_enough else [best]) if not p.full_view and p.xy is not None]
            self.waiting_for_view = not unlike and not self.twin_seen and len(poor) == len(alike) + (0 if seen_enough else 1)
            return
        self.chosen = best

    def poorly_seen(self) -> list[tuple[float, float]]:
        """Where the people are who keep the decision open because they were seen only cut by the
        image border (and so could not be judged, or judged only on their colours): after the look
        around, the search turns to them for a whole view. Empty once someone is chosen."""
        if not self.looked or self.chosen is not None or (self.alike and not self.waiting_for_view):
            return []
        poor = [p for p in self.people() if not p.full_view] + list(self.unjudged.values())
        return [p.xy for p in poor if p.xy is not None]

    def is_chosen(self, uid: int, xy: tuple[float, float] | None, t: float) -> bool:
        """Whether a track (``uid`` at ``xy`` now) is the chosen person: at the chosen one's place
        (with depth; the same track and a track that moved away are not enough), or without
        depth the same track."""
        c = self.chosen
        if c is None:
            return False
        if xy is None or c.xy is None:
            return uid == c.uid
        return self._same(c, CandidateNote(uid, c.g, xy, t))


CONTEST_M = 0.7  # a look-alike whose box overlaps the target's, this near it (m), makes a contest
PARTED_M = 0.9  # ... that lasts until everyone involved is this far apart and no boxes overlap
SHADOW_HALF_WIDTH_M = 0.22  # half a person's width, arms in: someone farther on a bearing within it is hidden by them
CONTEST_PREDICT_S = 2.0  # how far ahead the motions before the contest are carried
CONTEST_MARGIN_M = 0.35  # the target's heir is this much nearer its prediction than anyone else ...
CONTEST_DRIFT_MPS = 0.3  # ... plus this per second since the contest began: how far a walk may depart
# from the steady one it was (a stop, a start, a turn); 5004: the target stood at a turn when a twin
# reached it and walked on 2 m during the contest; the twin, looping, was nearer where it had stood
CONTEST_MAX_S = 8.0  # together longer than this (walking side by side): motion is no guide
CONTEST_DECIDE_S = 4.0  # ... nor is it this long after the contest began (a looping walker comes back)


@dataclass
class Contest:
    """Who is the target after a look-alike overlapped it; decided on motion (see module doc).

    ``target`` and ``rivals`` (track uid -> motion) are copies of the motions before the
    contest; ``uids`` every track that may be the target now (the two, and anyone who appeared
    where they were during it).
    """

    t0: float
    target: PlanarMotion
    rivals: dict[int, PlanarMotion]
    uids: set[int]
    parted_t: float | None = None
    # uid -> (t, xy, velocity) of each member's latest sighting: a member unseen now (hidden behind
    # another, its track perhaps already deleted) is still somewhere near there
    last: dict[int, tuple[float, np.ndarray, np.ndarray]] = field(default_factory=dict)

    @classmethod
    def start(cls, t: float, target: PlanarMotion, target_uid: int, rivals: dict[int, PlanarMotion]) -> Contest:
        return cls(t, copy.deepcopy(target), {u: copy.deepcopy(m) for u, m in rivals.items()}, {target_uid, *rivals})

    def saw(self, uid: int, m: PlanarMotion) -> None:
        """Note a member's latest fix (and velocity)."""
        last = m.last
        if last is not None:
            self.last[uid] = (last[0], last[1], m.velocity.copy())

    def hidden_near(self, t: float, seen: dict[int, tuple[float, float]], within_s: float,
                    origin: np.ndarray | None = None) -> bool:
        """Whether a member seen during the contest but not now may be hidden by someone seen now,
        so that the two have not parted: for at most ``within_s``, right beside them (within
        ``PARTED_M`` of where its motion carried it); with the camera's place ``origin`` known,
        for up to ``CONTEST_DECIDE_S``, behind them (a body's depth farther at least, on a bearing
        within their silhouette, ``SHADOW_HALF_WIDTH_M``: someone walking away behind another
        stays hidden as long as they do; a fragment of a track at the same depth is no one).
        1014: the twin, hidden behind the target for a moment, was taken for gone; when it
        stepped out beside the target, the target's track took its box. 1045: a look-alike
        weaving in front of the walking target hid it 0.93 m behind, on its bearing to within a
        degree, and was given the target's place (where the target's walk before the contest
        led): 384 wrong-person ticks."""
        for uid, (t_last, xy, v) in self.last.items():
            if uid in seen or t - t_last > max(within_s, CONTEST_DECIDE_S if origin is not None else 0.0):
                continue
            p = xy + v * min(max(0.0, t - t_last), CONTEST_PREDICT_S)
            for s in seen.values():
                s = np.asarray(s, dtype=np.float64)
                if t - t_last <= within_s and float(np.hypot(*(s - p))) < PARTED_M:
                    return True
                if origin is not None:
                    to_s, to_p = s - origin, p - origin
                    r_s, r_p = float(np.hypot(*to_s)), float(np.hypot(*to_p))
                    if r_s > 1e-6 and r_p > r_s + 2.0 * BODY_HALF_DEPTH:  # a body's depth behind them at least
                        off = abs(float(np.arctan2(to_s[0] * to_p[1] - to_s[1] * to_p[0], to_s @ to_p)))
                        if off < np.arctan2(SHADOW_HALF_WIDTH_M, r_s):
                            return True
        return False

    @staticmethod
    def predict(m: PlanarMotion, t: float) -> np.ndarray | None:
        last = m.last
        if last is None:
            return None
        t0, xy = last
        return xy + m.velocity * min(max(0.0, t - t0), CONTEST_PREDICT_S)

    def decide(self, t: float, seen: dict[int, tuple[float, float]]) -> tuple[str, int | None]:
        """``seen``: uid -> xy of the people involved seen now, all apart. Returns ``("target",
        uid)`` for the target's heir, ``("gone", None)`` when everyone seen is clearly a rival (the
        target is elsewhere), or ``("unsure", None)``. "Clearly" is a margin that grows with the
        time since the contest began (the motions before say less and less of where anyone is);
        ``CONTEST_DECIDE_S`` after the start they say nothing: always unsure. A member seen since
        they parted and out of view now (up to ``CONTEST_PREDICT_S``), unless clearly a look-alike
        walking on, still competes for the target's place from where its motion carried it: 1042, the target walked out of view
        past the base, and the look-alike, alone in view then, was given the target's place that
        the two had been too near alike to decide between a frame before."""
        p_t = self.predict(self.target, t)
        p_r = [p for p in (self.predict(m, t) for m in self.rivals.values()) if p is not None]
        if p_t is None or not seen or t - self.t0 > CONTEST_DECIDE_S:
            return "unsure", None
        d_t = {u: float(np.hypot(*(np.asarray(xy) - p_t))) for u, xy in seen.items()}
        d_r = {u: min((float(np.hypot(*(np.asarray(xy) - p))) for p in p_r), default=float("inf")) for u, xy in seen.items()}
        best = min(d_t, key=d_t.__getitem__)
        margin = CONTEST_MARGIN_M + CONTEST_DRIFT_MPS * (t - self.t0)
        others_t = [d for u, d in d_t.items() if u != best]
        for u, (t_last, xy, v) in self.last.items():
            if u in seen or self.parted_t is None or t_last < self.parted_t or t - t_last > CONTEST_PREDICT_S:
                continue
            p = xy + v * min(max(0.0, t - t_last), CONTEST_PREDICT_S)
            d_u = float(np.hypot(*(p - p_t)))
            if not min((float(np.hypot(*(p - q))) for q in p_r), default=float("inf")) + margin < d_u:
                others_t.append(d_u)  # not clearly a look-alike walking on where theirs went
        if d_t[best] + margin < d_r[best] and all(d > d_t[best] + margin for d in others_t):
            return "target", best
        if all(d_r[u] + margin < d_t[u] for u in seen):
            return "gone", None
        return "unsure", None
