"""Multi-person tracking with re-identification and a target lock (StrongSORT family).

Per update:

1. **Predict** every track with a constant-velocity Kalman filter (filterpy) on the box state
   ``(cx, cy, w, h, vcx, vcy, vw, vh)``, velocities in px/s so that irregular frame times work.
2. **Camera-motion compensation** from the robot's *known* ego-motion (:class:`EgoMotion`: change of
   the camera's yaw and pitch since the previous update): a pure camera rotation maps pixels by the
   homography ``K R K^-1``; every predicted box is warped with it (a left turn moves the scene
   right: ``du ~ +fx tan(d_yaw)``) and its position covariance grows with the turn, for odometry
   error. Base translation is not compensated (its image motion depends on depth) but is small
   per frame and absorbed by the filter's process noise.
3. **Embed only the crops that need it**: a detection that overlaps exactly one track, which was
   matched last frame with a fresh feature and overlaps no other detection, is matched on motion
   alone; the rest are embedded in one batch (all of them while the target is lost).
4. **Stage 1**: confirmed tracks vs detections, one global assignment (scipy
   ``linear_sum_assignment``) on ``lambda * appearance + (1 - lambda) * motion`` where appearance is
   the cosine distance to the track's EMA feature and motion the Mahalanobis distance normalised by
   the chi-square 95 % gate; pairs outside the gate or with appearance distance above
   ``max_appearance_distance`` are forbidden.
5. **Stage 2**: tentative tracks and tracks missed for one frame vs the remaining detections on
   IoU (a confirmed track takes a *contested* detection, one overlapping another detection or
   several tracks, only within twice the motion gate).
6. **Update** with NSA (measurement noise ``R * (1 - score)``, score clamped; the width's noise is
   large because a walking person's box width swings with the gait), EMA of features (only from
   crops not overlapped by another detection, so an occluder does not pollute them), tentative ->
   confirmed after ``n_init`` hits, deletion after ``max_age_frames`` misses; a lost track sitting
   on a matched one with the same appearance is merged into it (duplicates from crossings).
7. **Target lock**: the target's clean features go into a long-term gallery, and those of the
   people seen beside it (provably someone else) into a gallery of *negatives*. While the target
   is lost, a confirmed track that never was visible at the same time as the target becomes the
   target again *and takes over the target's track id* only when, for ``reacquire_frames``
   frames in a row, it is (a) inside the region where the target can be, (b) within
   ``reacquire_distance`` of the gallery, (c) clearly nearer to it than to every negative
   (``negative_ratio``) and (d) clearly nearer than the second-best candidate (a ratio test,
   ``candidate_ratio``). A lost target track is only re-matched, and the target only takes a
   contested detection, under the same tests (and if the crop looks no more like a track
   overlapping it). When two candidates pass (a)-(c) and the ratio test between them fails, the
   tracker picks neither and :meth:`Tracker.ambiguity` says so. If no target is locked (at start
   or after :meth:`Tracker.release`) the most central confirmed track is locked automatically
   (``auto_lock=True``); the tree re-targets with :meth:`lock_most_central`.

**Where people can be (3-D gating).** Detections may carry their odometry-frame position from
depth (``Detection.xy``). Each track keeps its fixes and a velocity (:class:`PlanarMotion`); a
detection farther than ``xy_gate_m`` plus how far the person can have strayed while unmatched
from the track's predicted position (the line fitted to its fixes, coasted on its velocity for
at most ``coast_s``) cannot match it in either stage (a look-alike crossing 0.5 m in front does
not take the target's box, however much the boxes overlap), and a candidate outside the
target's region (the same test) is not the target. With the camera's position
(``EgoMotion.origin``) the margin along the line of sight is ``range_gate_m``; straying is
bounded by ``max_human_speed_mps`` and, while the velocity is fitted, by
``max_human_accel_mps2`` (:meth:`Tracker._admits`). Without ``xy`` (no depth) these gates are
open and the image-only rules decide.

**What the target wears.** Every box's clothes' colours are measured
(:mod:`follower.perception.clothes`, ``tracker.clothes_colour``); the target's go into a
:class:`~follower.perception.clothes.ColourGallery`, whose spread is the target's own view-to-view
variation. A detection whose clothes differ from the target's by more than ``clothes_veto`` times
that spread never takes the target's box nor becomes the target, and after a look around the loss
episode tells people apart by their clothes (``clothes_margin``).

:meth:`Tracker.update` returns the confirmed tracks matched in this frame (``time_since_update ==
0``) with the matched detection's box (the filter's box lags a walking person's changing width)
and the filter's velocity (px/s, ego-motion compensated); :meth:`Tracker.tracks` also gives lost
ones, with predicted boxes.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from follower.config import TrackerConfig
from follower.perception.boxes import covered_fraction, iou_matrix
from follower.perception.clothes import ClothesColour, ColourGallery, clothes_colours
from follower.perception.reid import Embedder
from follower.perception.target_identity import (
    CONTEST_DECIDE_S,
    CONTEST_M,
    CONTEST_MAX_S,
    PARTED_M,
    Ambiguity,
    Contest,
    Galleries,
    LossEpisode,
    PlanarMotion,
    ratio_ok,
)
from follower.types import CameraInfo, Detection, Track

__all__ = ["Ambiguity", "EgoMotion", "Tracker", "TrackerEvent", "covered_fraction", "iou_matrix"]

CHI2_95_4DOF = 9.4877
_INF = 1e5
NESTED = 0.9  # a box with this share of its area inside the target's may be a part of the target
TWIN_APART_M = 0.2  # a whole box in the target's look this far from the target's (depth position) is a second person
SAME_HEIGHT = 0.85  # ... whole: at least this share of the target's box height, and the target's of its
_UIDS = itertools.count(1)
TENTATIVE, CONFIRMED, DELETED = 0, 1, 2
_EYE8 = np.eye(8)
_SHIFT8 = np.eye(8, k=4)  # position += dt * velocity
# DeepSORT's process noise per frame at 30 fps: position 1/20 of the size, velocity 1/160 (in
# px/frame, so x30 for px/s), squared
_Q_WEIGHTS = np.array([(1 / 20) ** 2] * 4 + [(30 / 160) ** 2] * 4)


@dataclass(frozen=True)
class TrackerEvent:
    """A change of whom the tracker follows: ``lock`` (a new target, e.g. the head touch),
    ``release``, ``reacquire`` (a lost target given to a track), ``contest`` (a look-alike
    overlaps the target), ``contest_target`` / ``contest_gone`` (how the contest ended)."""

    t: float
    kind: str
    track_id: int | None  # the track given the target (before it took the target's id)
    uid: int | None
    detail: str


@dataclass(frozen=True)
class EgoMotion:
    """Change of the camera's orientation since the previous :meth:`Tracker.update`, and where it is.

    ``d_yaw``: rotation about the vertical (head yaw + base rotation), positive = turned left.
    ``d_pitch``: head pitch change, positive = looking further down. Radians.
    ``origin``: the camera's odometry-frame position (m), the frame of ``Detection.xy``; with it
    the 3-D gates are tight along the line of sight (see ``tracker.range_gate_m``).
    """

    d_yaw: float = 0.0
    d_pitch: float = 0.0
    origin: tuple[float, float] | None = None


def _xyxy_to_z(b: np.ndarray) -> np.ndarray:
    return np.array([(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, b[2] - b[0], b[3] - b[1]])


def _rotation_homography(ego: EgoMotion, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pixel map of a pure camera rotation (optical frame: X right, Y down, Z forward)."""
    cyaw, syaw = np.cos(ego.d_yaw), np.sin(ego.d_yaw)
    cp, sp = np.cos(ego.d_pitch), np.sin(ego.d_pitch)
    # A scene point's coordinates rotate opposite to the camera: turning left (about -Y) is
    # Ry(+d_yaw) on points, looking down (about +X by -d_pitch) is Rx(+d_pitch) on points.
    ry = np.array([[cyaw, 0.0, syaw], [0.0, 1.0, 0.0], [-syaw, 0.0, cyaw]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K @ rx @ ry @ np.linalg.inv(K)


class _Track:
    """Internal track: Kalman filter, life state, appearance, odometry-frame motion."""

    def __init__(self, track_id: int, z: np.ndarray, score: float, frame: int, t: float, max_speed: float) -> None:
        self.track_id = track_id
        self.uid = next(_UIDS)  # never reused or swapped (track ids are, by merges and re-acquisition)
        kf = KalmanFilter(dim_x=8, dim_z=4)
        kf.x = np.r_[z, np.zeros(4)].reshape(8, 1)
        kf.H = np.hstack([np.eye(4), np.zeros((4, 4))])
        size = np.array([z[2], z[3], z[2], z[3]])
        # DeepSORT's initial uncertainty (per frame at 30 fps), velocities converted to px/s.
        pos_std = 2.0 * Tracker.STD_POS * size
        vel_std = 10.0 * Tracker.STD_VEL * size * 30.0
        kf.P = np.diag(np.r_[pos_std, vel_std] ** 2)
        self.kf = kf
        self.state = TENTATIVE
        self.hits = 1
        self.time_since_update = 0
        self.score = score
        self.feature: np.ndarray | None = None
        self.feature_frame = -(10**9)
        self.recent_features: deque[np.ndarray] = deque(maxlen=10)
        self.colour: ClothesColour | None = None  # clothes' colours of the latest clean crop
        self.colour_d: float | None = None  # ... and their distance to the target's
        self.colour_frame = -(10**9)
        self.recent_colours: deque[ClothesColour] = deque(maxlen=10)
        self.first_frame = frame
        self.first_t = t
        self.last_t = t
        self.coexisted_with_target = False
        self.apart_from_target = False  # seen at the same time as the target, clearly apart: someone else for sure
        self.off_target_m = 0.0  # the farthest its depth position was from the target's, seen at the same time
        self.gallery_distances: deque[float] = deque(maxlen=5)
        self.reacquire_streak = 0  # consecutive frames passing every re-acquisition test
        self.negative_frame = -(10**9)  # last frame a feature went into the negatives
        # frames of the current loss (keyed by the time the target was last seen) in which it was
        # clearly unlike / as like someone seen beside the target
        self.negative_votes: tuple[float | None, int, int] = (None, 0, 0)
        self.det_box: np.ndarray | None = None
        self.det_xy: tuple[float, float] | None = None
        self.first_fix: tuple[float, tuple[float, float]] | None = None  # (t, xy) of its first depth fix
        self.motion = PlanarMotion(max_speed=max_speed)

    def add_fix(self, t: float, xy: tuple[float, float]) -> None:
        if self.first_fix is None:
            self.first_fix = (t, xy)
        self.motion.add(t, xy)

    @property
    def z(self) -> np.ndarray:
        return self.kf.x[:4, 0]

    def box(self) -> np.ndarray:
        cx, cy, w, h = self.kf.x[:4, 0]
        return np.array([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0])

    def to_track(self) -> Track:
        # matched now: the detection's box (the person's extent in this image; the filter's
        # box lags a walking person's changing width); otherwise the filter's prediction
        seen = self.time_since_update == 0
        b = self.det_box if seen and self.det_box is not None else self.box()
        return Track(
            track_id=self.track_id,
            box=(float(b[0]), float(b[1]), float(b[2]), float(b[3])),
            score=float(self.score),
            confirmed=self.state == CONFIRMED,
            time_since_update=int(self.time_since_update),
            velocity=(float(self.kf.x[4, 0]), float(self.kf.x[5, 0])),
            xy=self.det_xy if seen else None,
            xy_velocity=(float(self.motion.velocity[0]), float(self.motion.velocity[1])) if self.motion.fitted else None,
        )

    def add_feature(self, f: np.ndarray, alpha: float, frame: int) -> None:
        if self.feature is None:
            self.feature = f.copy()
        else:
            e = alpha * self.feature + (1.0 - alpha) * f
            self.feature = e / max(float(np.linalg.norm(e)), 1e-12)
        self.feature_frame = frame
        self.recent_features.append(f.copy())

    def fresh_feature(self, frame: int) -> np.ndarray | None:
        """The feature of this frame's crop, if it was embedded and clean."""
        return self.recent_features[-1] if self.feature_frame == frame and self.recent_features else None

    def add_colour(self, c: ClothesColour, d: float | None, frame: int) -> None:
        self.colour, self.colour_d, self.colour_frame = c, d, frame
        self.recent_colours.append(c)

    def fresh_colour(self, frame: int) -> ClothesColour | None:
        """The clothes' colours of this frame's crop, if measured on a clean crop."""
        return self.colour if self.colour_frame == frame else None

    def fresh_clothes_d(self, frame: int) -> float | None:
        """Their distance to the target's clothes (``None``: not measured now, or nothing to compare)."""
        return self.colour_d if self.colour_frame == frame else None


@dataclass
class _Frame:
    """One update's detections and the per-frame matrices every step reads."""

    t: float
    frame: int
    dets: list[Detection]
    boxes: np.ndarray  # (N, 4)
    scores: np.ndarray  # (N,)
    xy: np.ndarray  # (N, 2), NaN where the detection has no depth position
    target_lost: bool = False
    maha: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (T, N) squared Mahalanobis
    iou_dt: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (N, T)
    xy_ok: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))  # (T, N) 3-D gate passed
    covered: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clean: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    contested: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    easy_track: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    feats: list[np.ndarray | None] = field(default_factory=list)
    colours: list[ClothesColour | None] = field(default_factory=list)
    clothes_d: list[float | None] = field(default_factory=list)  # each colour's distance to the target's
    target_place: np.ndarray | None = None  # where the target should be now (seen within reacquire_continuity_s)
    ambiguous: int = 0  # candidates this frame that match the target and cannot be told apart
    ambiguous_reason: str = ""

    @property
    def n(self) -> int:
        return len(self.dets)

    def det_xy(self, i: int) -> tuple[float, float] | None:
        x, y = self.xy[i]
        return None if np.isnan(x) else (float(x), float(y))


class Tracker:
    """StrongSORT-style tracker with ego-motion compensation and a re-identifying target lock."""

    STD_POS = 1.0 / 20.0
    STD_VEL = 1.0 / 160.0
    # measurement noise, fractions of (w, h, w, h) for (cx, cy, w, h): a walking person's box
    # width changes a lot with the gait (legs apart or together), its height little
    MEAS_STD = np.array([0.15, 0.05, 0.3, 0.07])
    NSA_MIN = 0.1  # lower clamp of (1 - score) so a score of 1 does not make the filter blind
    FEATURE_REFRESH_FRAMES = 5  # re-embed an easy, isolated track at least this often
    CLEAN_OVERLAP = 0.3  # crops covered more than this by another box do not update features
    GALLERY_EVERY = 2  # add a clean target (or negative) feature to its gallery every N frames
    DUPLICATE_IOU = 0.8  # a lost track this close to a matched one is the same person
    AMBIGUITY_HOLD_S = 0.5  # an ambiguity missing for one or two frames is the same ambiguity
    EVENTS_KEPT = 64

    def __init__(self, cfg: TrackerConfig, embedder: Embedder, camera: CameraInfo, auto_lock: bool = True) -> None:
        self.cfg = cfg
        self.embedder = embedder
        self.camera = camera
        self.auto_lock = auto_lock
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._frame = 0
        self._last_t: float | None = None
        self._image_wh = (camera.width, camera.height)
        self.target_id: int | None = None
        self._galleries = Galleries(cfg.gallery_size, cfg.negative_gallery_size, getattr(embedder, "parts", None))
        self._colours = ColourGallery()
        self._gallery_added_frame = -(10**9)
        self._target_seen: tuple[float, tuple[float, float, float, float], tuple[float, float]] | None = None
        self._target_motion = PlanarMotion(max_speed=cfg.max_human_speed_mps)
        self._ambiguity: Ambiguity | None = None
        self._ambiguity_last_t = -float("inf")
        self._episode: LossEpisode | None = None  # while the target is lost: who was seen
        self._asked_ambiguity: Ambiguity | None = None  # the ambiguity it asked for help over, if any
        self._contest: Contest | None = None  # while a look-alike overlaps the target: who is who
        # the tracks seen clearly apart from the target that would have passed for it (twins): while
        # one is not in view, a lone look-alike found by the look around may be it, and the robot asks
        self._twins: set[int] = set()
        self._frame_dt = 0.0  # time between the last two updates
        self._origin: np.ndarray | None = None  # the camera's odometry-frame position this update
        self.embedded_last = 0  # crops embedded in the last update (for benchmarks)
        # what changed whom it follows, newest last (``eval follow --trace`` reads it)
        self.events: deque[TrackerEvent] = deque(maxlen=self.EVENTS_KEPT)
        self.events_total = 0  # events ever appended (the deque keeps the newest EVENTS_KEPT)

    # ------------------------------------------------------------------ public API

    def update(
        self, detections: Sequence[Detection], image: np.ndarray, t: float, ego: EgoMotion | None = None
    ) -> list[Track]:
        """Advance all tracks to time ``t`` with this frame's detections; the confirmed tracks seen now."""
        self._frame += 1
        H_img, W_img = image.shape[:2]
        self._image_wh = (W_img, H_img)
        origin = getattr(ego, "origin", None)
        self._origin = None if origin is None else np.asarray(origin, dtype=np.float64)
        fr = self._frame_data(detections, t)
        self._predict_all(t, ego, W_img, H_img)  # 1-2
        target = self._find(self.target_id)
        fr.target_lost = self.target_id is not None and (target is None or target.time_since_update > 1)
        last = self._target_motion.last
        if last is not None and t - last[0] <= self.cfg.reacquire_continuity_s:
            there = self._target_motion.region(fr.t, 0.0, self.cfg.coast_s)
            fr.target_place = None if there is None else there[0]
        self._gate(fr)
        self._embed(fr, image)  # 3
        matches = self._match_confirmed(fr)  # 4
        matches += self._match_iou(fr, {j for j, _ in matches}, {i for _, i in matches})  # 5
        self._apply_matches(fr, matches)  # 6
        self._age_and_delete()
        self._start_tracks(fr, {i for _, i in matches}, image)
        self._merge_duplicates()
        if self._contest is None:
            self._update_target(fr)  # 7
        self._update_contest(fr)
        if self._contest is None:
            self._update_ambiguity(fr)
        return [tr.to_track() for tr in self._tracks if tr.state == CONFIRMED and tr.time_since_update == 0]

    def tracks(self, include_lost: bool = False, include_tentative: bool = False) -> list[Track]:
        """All live tracks (for debugging and evaluation)."""
        return [
            tr.to_track()
            for tr in self._tracks
            if (include_tentative or tr.state == CONFIRMED) and (include_lost or tr.time_since_update == 0)
        ]

    def target(self) -> Track | None:
        """The target's track if it was matched in the latest frame (none while a look-alike
        overlaps it: see :class:`~follower.perception.target_identity.Contest`)."""
        if self._contest is not None:
            return None
        tr = self._find(self.target_id)
        if tr is None or tr.time_since_update != 0:
            return None
        return tr.to_track()

    def ambiguity(self) -> Ambiguity | None:
        """Why the lost target is not re-acquired although someone matches it, or ``None``.

        Set while two or more candidates (inside the target's region, within
        ``reacquire_distance`` of its gallery, never seen beside it) fail the ratio test between
        them, or while the only such candidate looks as much like someone seen beside the target
        (a negative) as like the target; ``since_t`` is the frame time it started (kept across a
        gap of up to ``AMBIGUITY_HOLD_S``). Cleared when the target is matched, locked or released.
        After a look around (:meth:`looked_around`), two people noted during the loss who cannot
        be told apart make the whole episode ambiguous until then (not while only views cut by the
        image border stand in the way: the search takes a closer look first).
        """
        ep = self._episode
        if ep is not None and ep.asked:
            return self._asked_ambiguity  # as it stood when the robot asked, until the head touch
        if ep is not None and ep.alike and not ep.waiting_for_view:
            since = self._ambiguity.since_t if self._ambiguity is not None else ep.t_lost
            why = "a twin of the target is out of view" if ep.twin_seen and ep.alike == 1 else "cannot tell"
            return Ambiguity(candidates=ep.alike, since_t=since, reason=f"{ep.alike} candidate{'s' if ep.alike > 1 else ''}, {why}")
        return self._ambiguity

    def looked_around(self) -> None:
        """The robot's gaze has swept the circle since the target was lost: decide among everyone
        noted (the best-looking if clearly best, else ambiguity). Called by the search."""
        if self._episode is not None:
            self._episode.looked_around()

    def asked_for_help(self) -> None:
        """The robot is asking for help (the second stage): from now on nobody is taken back on
        their own, only the head touch (:meth:`lock_most_central`, :meth:`lock`) picks the target.
        Asked because people noted during the loss could not be told apart, a better look or
        notes merged by position must not pick between them; asked because nobody was found, the
        first person seen afterwards is judged alone, as weakly as in the look around, while the
        helper is on the way (a look-alike walker was taken so, generated layout 3205)."""
        if self._episode is not None and not self._episode.asked:
            self._asked_ambiguity = self.ambiguity()
            self._episode.freeze()

    def chosen_candidate(self) -> tuple[float, float] | None:
        """Odometry-frame position of the person chosen after the look around, if any and known:
        the search turns there so that the tracker can lock them."""
        ep = self._episode
        return ep.chosen.xy if ep is not None and ep.chosen is not None else None

    def poorly_seen(self) -> list[tuple[float, float]]:
        """Odometry-frame positions of the people seen only cut by the image border who keep the
        look around from choosing (:meth:`LossEpisode.poorly_seen`): the search looks at each."""
        ep = self._episode
        return ep.poorly_seen() if ep is not None else []

    def target_region(self, t: float) -> tuple[tuple[float, float], float] | None:
        """``((x, y), radius)``: where the target can be at ``t`` (odometry frame, m), from its
        last depth fix; ``None`` without one."""
        r = self._target_motion.region(t, self.cfg.xy_gate_m, self.cfg.coast_s)
        if r is None:
            return None
        return (float(r[0][0]), float(r[0][1])), float(r[1])

    def lock(self, track_id: int) -> None:
        """Follow ``track_id`` from now on; its recent features start a fresh gallery, and those
        of the people in view beside it join the negatives."""
        tr = self._find(track_id)
        if tr is None:
            raise KeyError(f"no live track {track_id}")
        self.target_id = track_id
        self._event("lock", tr, "")
        self._galleries.relock(tr.uid)
        for f in tr.recent_features:
            self._galleries.add_target(f)
        if tr.feature is not None:
            self._galleries.add_target(tr.feature)
        self._colours.clear()
        for c in tr.recent_colours:
            self._colours.add(c)
        self._gallery_added_frame = self._frame
        self._target_motion.copy_from(tr.motion)
        self._clear_ambiguity()
        self._episode = None
        self._contest = None
        seen = tr.time_since_update == 0
        for other in self._tracks:  # whoever is in view beside the new target is someone else
            other.coexisted_with_target = other is not tr and other.time_since_update == 0 and seen
            other.gallery_distances.clear()
            other.reacquire_streak = 0
            if other.coexisted_with_target and self._clearly_apart(other, tr):
                for f in other.recent_features:
                    self._galleries.add_negative(f, other.uid)
                other.negative_frame = self._frame
        self._target_seen = (tr.last_t, tr.to_track().box, tr.to_track().velocity) if seen else None

    def lock_most_central(self) -> Track | None:
        """Lock the confirmed track seen now nearest the image centre horizontally (head-touch re-target)."""
        W = self._image_wh[0]
        best = None
        for tr in self._tracks:
            if tr.state != CONFIRMED or tr.time_since_update != 0:
                continue
            d = abs(float(tr.z[0]) - W / 2.0)
            if best is None or d < best[0]:
                best = (d, tr)
        if best is None:
            return None
        self.lock(best[1].track_id)
        return best[1].to_track()

    def most_like_target(self, track_ids: Sequence[int]) -> int | None:
        """Of these tracks, the one the lost target's gallery clearly prefers, else None.

        A head-touch tie-break (1036: the target stood within reach when a random walker walked
        up beside it and paused; the camera saw the walker walk up and it was taken): the best is
        within ``reacquire_distance``, not in clearly other clothes, and passes the ratio test
        against every other one; a look-alike among them, or one never embedded, leaves it None.
        """
        scored = []
        for tid in track_ids:
            tr = self._find(tid)
            if tr is None or tr.feature is None or not self._galleries:
                return None
            scored.append((self._galleries.target_distance(tr.feature), tid, tr))
        if len(scored) < 2:
            return None
        scored.sort(key=lambda c: c[0])
        g, tid, tr = scored[0]
        if g > self.cfg.reacquire_distance or self._clothes_differ(tr.colour_d) or not ratio_ok(g, scored[1][0], self.cfg.candidate_ratio):
            return None
        return tid

    def release(self) -> None:
        """Forget the target and its galleries (with ``auto_lock`` the next update locks the most central)."""
        self._event("release", None, "")
        self.target_id = None
        self._galleries.clear()
        self._colours.clear()
        self._target_seen = None
        self._target_motion.clear()
        self._clear_ambiguity()
        self._episode = None
        self._contest = None
        self._twins.clear()

    def target_lost_for(self, t: float) -> float:
        """Seconds since the target was last matched (``inf`` if never)."""
        if self._target_seen is None:
            return float("inf")
        if self._contest is not None:
            return max(0.0, t - self._target_seen[0])
        tr = self._find(self.target_id)
        if tr is not None and tr.time_since_update == 0:
            return 0.0
        return max(0.0, t - self._target_seen[0])

    def target_last_seen(self) -> tuple[float, tuple[float, float, float, float], tuple[float, float]] | None:
        """``(t, box, velocity px/s)`` of the target's last match, for the recovery behaviour.

        The velocity is the Kalman filter's, which is ego-motion compensated: it is the person's own
        motion across the image, so its sign says which way they were heading.
        """
        return self._target_seen

    def gallery_distance(self, feature: np.ndarray) -> float:
        """Cosine distance of ``feature`` to the target gallery: mean of the 5 nearest entries."""
        return self._galleries.target_distance(feature)

    def negative_distance(self, feature: np.ndarray) -> float:
        """Distance to the negatives (people seen beside the target); ``inf`` if none."""
        return self._galleries.negative_margin(feature)[1]

    # ------------------------------------------------------------------ the steps of update()

    def _frame_data(self, detections: Sequence[Detection], t: float) -> _Frame:
        dets = [d for d in detections if d.box[2] - d.box[0] > 1.0 and d.box[3] - d.box[1] > 1.0]
        xy = np.full((len(dets), 2), np.nan)
        for i, d in enumerate(dets):
            if d.xy is not None and np.all(np.isfinite(d.xy)):
                xy[i] = d.xy
        return _Frame(
            t=float(t),
            frame=self._frame,
            dets=dets,
            boxes=np.array([d.box for d in dets], dtype=np.float64).reshape(-1, 4),
            scores=np.array([d.score for d in dets], dtype=np.float64),
            xy=xy,
        )

    def _predict_all(self, t: float, ego: EgoMotion | None, W_img: int, H_img: int) -> None:
        """1-2. Kalman prediction to ``t`` and camera-motion compensation. The first update has
        no tracks to predict; afterwards ``dt`` is the time between frames."""
        last, self._last_t = self._last_t, t
        if last is None:
            return
        dt = float(np.clip(t - last, 1e-3, 2.0))
        Hrot = None
        if ego is not None and (ego.d_yaw != 0.0 or ego.d_pitch != 0.0):
            sx, sy = W_img / self.camera.width, H_img / self.camera.height
            Hrot = _rotation_homography(ego, self.camera.fx * sx, self.camera.fy * sy, W_img / 2.0, H_img / 2.0)
        for tr in self._tracks:
            self._predict(tr, dt)
            if Hrot is not None:
                self._compensate(tr, Hrot, ego, W_img)
        self._frame_dt = dt

    def _gate(self, fr: _Frame) -> None:
        """Motion (Mahalanobis), overlap and 3-D gates; which detections are easy / contested."""
        n = fr.n
        pred = np.array([tr.box() for tr in self._tracks]).reshape(-1, 4)
        fr.maha = self._mahalanobis_all(fr.boxes)  # (tracks, detections)
        fr.iou_dt = iou_matrix(fr.boxes, pred)
        fr.xy_ok = self._xy_gate(fr)
        fr.covered = covered_fraction(fr.boxes)
        fr.clean = fr.covered < self.CLEAN_OVERLAP
        fr.easy_track = np.full(n, -1)
        iou_dt = fr.iou_dt
        if not fr.target_lost:
            for i in range(n):
                over = np.nonzero(iou_dt[i] > 0.3)[0]
                if len(over) != 1 or fr.covered[i] > 0.1:
                    continue
                j = int(over[0])
                tr = self._tracks[j]
                if (
                    tr.state == CONFIRMED
                    and tr.time_since_update == 1
                    and iou_dt[i, j] > 0.5
                    and fr.xy_ok[j, i]
                    and fr.frame - tr.feature_frame < self.FEATURE_REFRESH_FRAMES
                    and np.count_nonzero(iou_dt[:, j] > 0.3) == 1
                ):
                    fr.easy_track[i] = j
        # a detection is contested when it overlaps another detection or several live tracks: its
        # crop may show two people, so the target takes it only if the gallery recognises it
        live = np.array([tr.state == CONFIRMED and tr.time_since_update <= 2 for tr in self._tracks], dtype=bool)
        n_near = (iou_dt[:, live] > 0.2).sum(axis=1) if n and len(live) else np.zeros(n, dtype=int)
        fr.contested = (fr.covered > 0.2) | (n_near >= 2)

    def _xy_gate(self, fr: _Frame) -> np.ndarray:
        """(T, N): False where the detection's depth position is out of the track's reach."""
        ok = np.ones((len(self._tracks), fr.n), dtype=bool)
        has = ~np.isnan(fr.xy[:, 0])
        if not has.any():
            return ok
        for j, tr in enumerate(self._tracks):
            ok[j, has] = self._admits(tr.motion, fr.xy[has], fr.t, self.cfg.xy_gate_m, grace_s=self._frame_dt)
        return ok

    VELOCITY_ERROR_MPS = 0.3  # how wrong a fitted walking velocity may be

    def _admits(self, m: PlanarMotion, pts: np.ndarray, t: float, margin: float, grace_s: float = 0.0) -> np.ndarray:
        """Mask of odometry-frame points ``pts`` (N, 2) where the person moving as ``m`` can be at ``t``.

        Around the line fitted to their fixes, at the latest fix, coasted on its velocity (for at
        most ``coast_s``): within ``margin``
        plus how far they can have strayed in the time unseen beyond ``grace_s``, and, with the
        camera's position known, within ``range_gate_m`` plus the same along the line of sight.
        Having strayed is bounded by the speed limit, and while the velocity is a fit to recent
        fixes also by the acceleration limit: someone standing 0.3 m behind a crosser does not
        reach the crosser's place in a frame (1046: the crosser, 0.35 m in front of the target
        and in one box with it, slid the target's fixes onto theirs at 1.5 m/s and took the box).
        """
        last = m.last
        if last is None:
            return np.ones(len(pts), dtype=bool)
        t0 = last[0]
        gap = max(0.0, t - t0)
        # from the fitted line, not the last fix: fixes that slide a little each frame (a box
        # turning into someone else's) drag a line less than they drag the last fix
        centre = m.smoothed + m.velocity * min(gap, self.cfg.coast_s)
        g = max(0.0, gap - grace_s)
        reach = self.cfg.max_human_speed_mps * g
        if m.fitted and gap <= self.cfg.coast_s:
            reach = min(reach, self.VELOCITY_ERROR_MPS * g + 0.5 * self.cfg.max_human_accel_mps2 * g * g)
        d = np.asarray(pts, dtype=np.float64).reshape(-1, 2) - centre
        ok = np.hypot(d[:, 0], d[:, 1]) <= margin + reach
        if self._origin is not None:
            ray = centre - self._origin
            n = float(np.hypot(*ray))
            if n > 1e-6:
                ok &= np.abs(d @ (ray / n)) <= self.cfg.range_gate_m + reach
        return ok

    def _embed(self, fr: _Frame, image: np.ndarray) -> None:
        """3. Embed the crops that are not easy (all of them while the target is lost)."""
        need = np.nonzero(fr.easy_track < 0)[0]
        fr.feats = [None] * fr.n
        if len(need):
            self._embed_some(fr, image, [int(i) for i in need])
        self.embedded_last = len(need)
        # the clothes' colours of the same crops and of the target's easy one (its gallery, and the
        # veto on someone stepping into its place); other easy crops are followed on motion alone
        fr.colours, fr.clothes_d = [None] * fr.n, [None] * fr.n
        if self.cfg.clothes_colour:
            tj = next((j for j, tr in enumerate(self._tracks) if tr.track_id == self.target_id), -1)
            idx = [i for i in range(fr.n) if fr.easy_track[i] < 0 or fr.easy_track[i] == tj]
            for i, c in zip(idx, clothes_colours(image, [fr.dets[i].box for i in idx])):
                if c:  # compared with the target's once per frame, for every test that asks
                    fr.colours[i], fr.clothes_d[i] = c, self._colours.distance(c)

    def _embed_some(self, fr: _Frame, image: np.ndarray, idx: list[int]) -> None:
        emb = self.embedder.embed(image, [fr.dets[i].box for i in idx])
        for k, i in enumerate(idx):
            fr.feats[i] = emb[k] if np.any(emb[k]) else None

    def _match_confirmed(self, fr: _Frame) -> list[tuple[int, int]]:
        """4. Stage 1: confirmed tracks vs detections on appearance + motion, one assignment."""
        confirmed = [j for j, tr in enumerate(self._tracks) if tr.state == CONFIRMED]
        if not confirmed or not fr.n:
            return []
        cost = np.full((len(confirmed), fr.n), _INF)
        lam = self.cfg.appearance_weight
        for r, j in enumerate(confirmed):
            tr = self._tracks[j]
            maha = fr.maha[j]
            for i in range(fr.n):
                if maha[i] > CHI2_95_4DOF or not fr.xy_ok[j, i]:
                    continue
                f = fr.feats[i]
                if f is None:
                    if fr.easy_track[i] != j:
                        continue
                    app = 0.0
                elif tr.feature is None:
                    app = 0.5 * self.cfg.max_appearance_distance
                else:
                    app = 1.0 - float(tr.feature @ f)
                    if app > self.cfg.max_appearance_distance:
                        continue
                if self._nearer_the_target(fr, i, j):
                    continue
                cost[r, i] = lam * app + (1.0 - lam) * maha[i] / CHI2_95_4DOF
            if tr.track_id == self.target_id:
                self._target_row(fr, j, cost[r])
        rows, cols = linear_sum_assignment(cost)
        return [(confirmed[r], int(c)) for r, c in zip(rows, cols) if cost[r, c] < _INF]

    def _target_row(self, fr: _Frame, j: int, row: np.ndarray, cols: Sequence[int] | None = None) -> None:
        """The target's row of a cost matrix, in place: a lost target comes back, and a contested
        crop goes to the target, only if the identity tests pass; while lost, it takes only the
        clear best of the detections that pass (none, and an ambiguity, if two cannot be told apart)."""
        cols = list(range(len(row))) if cols is None else list(cols)
        ok: list[tuple[float, int]] = []
        for c, i in enumerate(cols):
            if row[c] >= _INF and not fr.target_lost:
                continue
            if self._nearer_someone_else(fr, i, j) or self._clothes_differ(fr.clothes_d[i]):
                row[c] = _INF  # someone else's place, or someone dressed clearly otherwise
                continue
            if fr.target_lost and self._clothes_unlike(fr.clothes_d[i]):
                row[c] = _INF  # a lost target comes back only in its own colours (else: the look around)
                continue
            if fr.target_lost or fr.contested[i]:
                g = self._target_may_take(fr, i, j)
                if g is None or g > self.cfg.reacquire_distance:
                    row[c] = _INF
                if g is not None:
                    ok.append((g, c))
        if fr.target_lost and ok and not ratio_ok(min(g for g, _ in ok), self._second_on_target(), self.cfg.candidate_ratio):
            for _, c in ok:  # not clearly more like the target than what may be a second track on it
                row[c] = _INF
            return
        if not fr.target_lost or len(ok) < 2:
            return
        # every detection that passes the identity gates counts for the ratio test, also those
        # the image-motion gate (meaningless after a while lost) keeps from this track and
        # those a little beyond reacquire_distance
        ok.sort()
        if ok[0][0] > self.cfg.reacquire_distance:
            return
        if ratio_ok(ok[0][0], ok[1][0], self.cfg.candidate_ratio):
            for _, c in ok[1:]:
                row[c] = _INF
            return
        n_alike = sum(1 for g, _ in ok[1:] if not ratio_ok(ok[0][0], g, self.cfg.candidate_ratio)) + 1
        self._note_ambiguity(fr, n_alike, f"{n_alike} candidates, cannot tell")
        for _, c in ok:
            row[c] = _INF

    def _second_on_target(self, but: _Track | None = None) -> float:
        """The gallery distance of the most target-like track (other than ``but``) that may be a
        second track on the target itself: confirmed, seen this frame or the last, seen beside the
        target but never clearly apart from it (someone known to be apart is judged by the
        negatives instead); ``inf`` if none. A lost target is taken back only clearly more like
        the target than that. 1036: a twin walked between the robot and the target at 0.9 m; the
        target's track coasted, a second track took the target's own box (gallery distance 0.03)
        and the lost target's track took the twin's (0.16, within ``reacquire_distance``):
        followed for 111 ticks."""
        return min(
            (self._galleries.target_distance(o.feature) for o in self._tracks
             if o is not but and o.track_id != self.target_id and o.state == CONFIRMED and o.time_since_update <= 1
             and o.coexisted_with_target and not o.apart_from_target and o.feature is not None),
            default=float("inf"),
        )

    def _second_at_target(self, tr: _Track, t: float) -> bool:
        """With ``tracker.second_track_candidates`` (off: measured; README): whether ``tr`` may be
        a second track on the target — seen beside it, and each time at the target's own depth
        position (within ``TWIN_APART_M``: a duplicate box, a box over part of it) — and is where
        the lost target can be now, the target seen within
        ``reacquire_continuity_s``: then it is a re-acquisition candidate like someone new, judged
        by the same tests (the gallery, the other candidates, the other second tracks, the
        negatives). Someone seen beside the target is otherwise never taken for it; but a box that
        was never anywhere but on the target may be the target itself. A look-alike stepping in
        front of the target, 0.25 m nearer, was once seen 0.25 m off it: never a second track
        (``tests/test_tracker.py``, the look-alike who walks in front and stops). Traced in
        generated layout 1014 at 74.0 s (dcdfdd6): the target's track was lost 0.9 m off, a second
        track held the target for 7 s as it walked away in full view (gallery distance 0.03-0.06),
        barred, and the look around, with the target gone from view, chose a twin (355
        wrong-person ticks); there, a twin 0.3 m from the target, this does not act (the same
        355)."""
        if (not self.cfg.second_track_candidates or not tr.coexisted_with_target or tr.apart_from_target
                or tr.off_target_m >= TWIN_APART_M or tr.state != CONFIRMED or tr.det_xy is None):
            return False
        last = self._target_motion.last
        return last is not None and t - last[0] <= self.cfg.reacquire_continuity_s and self._in_target_region(tr.det_xy, t)

    def _match_iou(self, fr: _Frame, matched_tracks: set[int], matched_dets: set[int]) -> list[tuple[int, int]]:
        """5. Stage 2: tentative tracks and tracks missed for one frame vs the rest, on IoU."""
        cand = [
            j
            for j, tr in enumerate(self._tracks)
            if j not in matched_tracks and (tr.state == TENTATIVE or tr.time_since_update == 1)
        ]
        rest = [i for i in range(fr.n) if i not in matched_dets]
        if not cand or not rest:
            return []
        cost = 1.0 - fr.iou_dt[np.ix_(rest, cand)].T
        for r, j in enumerate(cand):
            tr = self._tracks[j]
            # IoU alone is weak evidence where people overlap: a confirmed track takes a
            # contested detection here only if the motion model finds it plausible
            maha = fr.maha[j, rest] if tr.state == CONFIRMED else None
            for c, i in enumerate(rest):
                if not fr.xy_ok[j, i] or self._nearer_the_target(fr, i, j):
                    cost[r, c] = _INF
                if maha is not None and fr.contested[i] and maha[c] > 2.0 * CHI2_95_4DOF:
                    cost[r, c] = _INF
                if tr.feature is not None and fr.feats[i] is not None:
                    if 1.0 - float(tr.feature @ fr.feats[i]) > self.cfg.max_appearance_distance:
                        cost[r, c] = _INF
            if tr.track_id == self.target_id:
                self._target_row(fr, j, cost[r], rest)
        cost[cost > self.cfg.max_iou_distance] = _INF
        rows, cols = linear_sum_assignment(cost)
        return [(cand[r], rest[c]) for r, c in zip(rows, cols) if cost[r, c] < _INF]

    def _apply_matches(self, fr: _Frame, matches: list[tuple[int, int]]) -> None:
        """6a. Kalman update (NSA), features from clean crops, depth fixes, confirmation."""
        for j, i in matches:
            tr = self._tracks[j]
            self._kf_update(tr, fr.boxes[i], fr.scores[i])
            tr.det_box = fr.boxes[i].copy()
            tr.det_xy = fr.det_xy(i)
            if tr.det_xy is not None:
                tr.add_fix(fr.t, tr.det_xy)
            tr.time_since_update = 0
            tr.hits += 1
            tr.score = fr.scores[i]
            tr.last_t = fr.t
            f = fr.feats[i]
            if f is not None and (fr.clean[i] or tr.feature is None):
                tr.add_feature(f, self.cfg.ema_alpha, fr.frame)
            c = fr.colours[i]
            if c is not None and fr.clean[i]:
                tr.add_colour(c, fr.clothes_d[i], fr.frame)
            if tr.state == TENTATIVE and tr.hits >= self.cfg.n_init:
                tr.state = CONFIRMED

    def _age_and_delete(self) -> None:
        """6b. Tentative tracks die at their first miss, confirmed ones after ``max_age_frames``."""
        for tr in self._tracks:
            if tr.time_since_update > 0:
                if tr.state == TENTATIVE or tr.time_since_update > self.cfg.max_age_frames:
                    tr.state = DELETED
        self._tracks = [tr for tr in self._tracks if tr.state != DELETED]

    def _start_tracks(self, fr: _Frame, matched_dets: set[int], image: np.ndarray) -> None:
        """6c. A new tentative track for every unmatched detection (embedded now if skipped)."""
        un = [i for i in range(fr.n) if i not in matched_dets]
        late = [i for i in un if fr.feats[i] is None]
        if late:  # a new track needs a feature; these crops were skipped as "easy"
            self._embed_some(fr, image, late)
        for i in un:
            tr = _Track(self._next_id, _xyxy_to_z(fr.boxes[i]), fr.scores[i], fr.frame, fr.t, self.cfg.max_human_speed_mps)
            tr.det_box = fr.boxes[i].copy()
            tr.det_xy = fr.det_xy(i)
            if tr.det_xy is not None:
                tr.add_fix(fr.t, tr.det_xy)
            self._next_id += 1
            if fr.feats[i] is not None:
                tr.add_feature(fr.feats[i], self.cfg.ema_alpha, fr.frame)
            if fr.colours[i] is not None and fr.clean[i]:
                tr.add_colour(fr.colours[i], fr.clothes_d[i], fr.frame)  # type: ignore[arg-type]
            if self.cfg.n_init <= 1:
                tr.state = CONFIRMED
            self._tracks.append(tr)

    def _update_target(self, fr: _Frame) -> None:
        """7. Target lock: galleries while the target is seen, re-acquisition while it is lost."""
        if self.target_id is None:
            if self.auto_lock:
                self.lock_most_central()
            return
        target = self._find(self.target_id)
        seen_now = [tr for tr in self._tracks if tr.time_since_update == 0]
        if target is not None and target.time_since_update == 0:
            self._target_matched(fr, target, seen_now)
            return
        if self._episode is None and self._target_seen is not None:
            self._episode = LossEpisode(self._target_seen[0], self.cfg.xy_gate_m, self.cfg.candidate_ratio,
                                        self._colours.spread, self.cfg.clothes_margin)
        if self._episode is not None and self._episode.asked:
            return  # asked for help: the head touch picks
        best = self._reacquisition_candidate(fr, seen_now)
        if best is None:
            return
        chosen = self._episode is not None and self._episode.is_chosen(best.uid, best.det_xy, fr.t)
        second = best.coexisted_with_target  # a second track on the target, handed it
        how = "chosen by the look around" if chosen else "a second track on the target" if second else "passed every test"
        self._event("reacquire", best, how)
        if target is not None:
            self._tracks.remove(target)
        best.track_id = self.target_id
        best.coexisted_with_target = False
        best.gallery_distances.clear()
        best.reacquire_streak = 0
        self._target_motion.copy_from(best.motion)
        self._target_seen = (fr.t, best.to_track().box, best.to_track().velocity)
        self._clear_ambiguity()
        self._episode = None
        for other in seen_now:
            if other is not best:
                other.coexisted_with_target = True

    def _target_matched(self, fr: _Frame, target: _Track, seen_now: list[_Track]) -> None:
        self._target_seen = (fr.t, target.to_track().box, target.to_track().velocity)
        self._episode = None
        self._target_motion.copy_from(target.motion)
        self._clear_ambiguity()
        for tr in seen_now:
            if tr is target:
                continue
            tr.coexisted_with_target = True
            tr.apart_from_target = tr.apart_from_target or (tr.det_xy is not None and self._clearly_apart(tr, target))
            if tr.det_xy is not None and target.det_xy is not None:
                tr.off_target_m = max(tr.off_target_m, float(np.hypot(tr.det_xy[0] - target.det_xy[0], tr.det_xy[1] - target.det_xy[1])))
            tr.gallery_distances.clear()
            tr.reacquire_streak = 0
            f = tr.fresh_feature(fr.frame)
            if f is not None and fr.frame - tr.negative_frame >= self.GALLERY_EVERY and self._clearly_apart(tr, target):
                if self._passes_for_target(f, tr.fresh_clothes_d(fr.frame)):
                    self._twins.add(tr.uid)
                self._galleries.add_negative(f, tr.uid)
                tr.negative_frame = fr.frame
        f = target.fresh_feature(fr.frame)
        if f is not None and fr.frame - self._gallery_added_frame >= self.GALLERY_EVERY:
            self._galleries.add_target(f)
            self._gallery_added_frame = fr.frame
        c = target.fresh_colour(fr.frame)
        if c is not None and fr.frame % self.GALLERY_EVERY == 0:
            self._colours.add(c)

    def _reacquisition_candidate(self, fr: _Frame, seen_now: list[_Track]) -> _Track | None:
        """The track that passes every test for ``reacquire_frames`` frames in a row, if any.

        Someone first seen within ``reacquire_continuity_s`` of the loss (the target stepping out
        of an occlusion or back into the image) is judged at once; anyone first seen later is
        noted in the loss episode and locked only once the look around has chosen them.
        """
        ep = self._episode
        if ep is not None and self.cfg.ask_when_twin_seen:
            in_view = {o.uid for o in seen_now}
            ep.twin_out_of_view(any(uid not in in_view for uid in self._twins))
        cands: list[tuple[float, float, _Track]] = []
        for tr in seen_now:
            if tr.track_id == self.target_id or (tr.coexisted_with_target and not self._second_at_target(tr, fr.t)):
                continue
            f = tr.fresh_feature(fr.frame)
            if f is None or not self._in_target_region(tr.det_xy, fr.t):
                tr.reacquire_streak = 0
                tr.gallery_distances.clear()
                continue
            if not self._could_have_been_target(tr):
                tr.coexisted_with_target = True  # where the target could not have been: someone else
                continue
            if self._clothes_differ(tr.fresh_clothes_d(fr.frame)):
                tr.reacquire_streak = 0  # dressed clearly otherwise than the target
                tr.gallery_distances.clear()
                if ep is not None:
                    ep.judged(tr.uid)
                continue
            elsewhere = {o.uid for o in seen_now if o is not tr}
            g_k, neg = self._galleries.negative_margin(f, elsewhere)
            if self._where_target_should_be(tr, fr.t):
                neg = float("inf")  # the target stepping out of an occlusion, where its motion said
            unlike_negatives = self._vote_unlike_negatives(tr, ratio_ok(g_k, neg, self.cfg.negative_ratio))
            cands.append((self._galleries.target_distance(f), neg if unlike_negatives else -1.0, tr))
        if not cands:
            return None
        cands.sort(key=lambda c: c[0])
        if ep is not None:
            for g_c, neg_c, other in cands:
                if other.state != CONFIRMED:
                    continue
                if g_c <= self.cfg.reacquire_distance and neg_c >= 0.0:
                    f_c = other.fresh_feature(fr.frame)
                    cues = self._galleries.cue_distances(f_c) if f_c is not None else None
                    ep.note(other.uid, g_c, other.det_xy, fr.t, not self._cut_by_border(other), cues,
                            other.fresh_clothes_d(fr.frame))
                elif self._cut_by_border(other):
                    ep.note_unjudged(other.uid, other.det_xy, fr.t, other.fresh_clothes_d(fr.frame))
                else:
                    ep.judged(other.uid)
                    if g_c <= self.cfg.reacquire_distance:  # like the target, and as like someone else
                        self._note_ambiguity(fr, 1, "1 candidate, as like someone seen beside the target")
        # the person the look around chose (on the clothes' colours too) is judged, not the one
        # nearest the gallery now, and the comparison with the others has been made
        chosen = [c for c in cands if ep is not None and ep.is_chosen(c[2].uid, c[2].det_xy, fr.t)]
        g, neg, tr = chosen[0] if chosen else cands[0]
        for _, _, other in cands:
            if other is not tr:
                other.reacquire_streak = 0
                other.gallery_distances.clear()
        second = float("inf") if chosen else cands[1][0] if len(cands) > 1 else float("inf")
        if g > self.cfg.reacquire_distance:
            tr.reacquire_streak = 0
            tr.gallery_distances.clear()
            return None
        picked = ep is not None and ep.is_chosen(tr.uid, tr.det_xy, fr.t)
        if not picked and (self._late(tr) or self._clothes_unlike(tr.fresh_clothes_d(fr.frame))):
            # noted; the look around decides (two late look-alikes in one view are no ambiguity
            # yet: holding for them would stop the search before it has seen everyone). Someone
            # not in the target's colours is left to it too, however soon after the loss they came.
            tr.reacquire_streak = 0
            return None
        if not ratio_ok(g, second, self.cfg.candidate_ratio):
            n_alike = sum(1 for c in cands if c[2] is not tr and not ratio_ok(g, c[0], self.cfg.candidate_ratio)) + 1
            self._note_ambiguity(fr, n_alike, f"{n_alike} candidates, cannot tell")
            tr.reacquire_streak = 0
            tr.gallery_distances.clear()
            return None
        if neg < 0.0:  # not clearly nearer the target than someone seen beside it
            self._note_ambiguity(fr, 1, "1 candidate, as like someone seen beside the target")
            tr.reacquire_streak = 0
            tr.gallery_distances.clear()
            return None
        if not picked and not ratio_ok(g, self._second_on_target(tr), self.cfg.candidate_ratio):
            tr.reacquire_streak = 0  # the target may be in view under a second track
            tr.gallery_distances.clear()
            return None
        tr.reacquire_streak += 1
        tr.gallery_distances.append(g)
        if tr.state != CONFIRMED or tr.reacquire_streak < self.cfg.reacquire_frames:
            return None
        if float(np.mean(tr.gallery_distances)) > self.cfg.reacquire_distance:
            return None
        return tr

    def _vote_unlike_negatives(self, tr: _Track, passed: bool) -> bool:
        """Whether ``tr`` is clearly unlike the negatives in most of this loss's frames, this one
        included. A twin's views pass the test now and then on noise (5004: one passing frame
        noted it, the look around chose it, three more made the streak), and the target's own
        views fail it now and then; judged frame by frame either is taken for the other, judged
        "failed once, failed for good" the target is never given back and the robot asks."""
        loss_t = self._target_seen[0] if self._target_seen is not None else None
        key, passes, fails = tr.negative_votes
        if key != loss_t:
            passes = fails = 0
        passes, fails = passes + passed, fails + (not passed)
        tr.negative_votes = (loss_t, passes, fails)
        return passes > fails

    def _cut_by_border(self, tr: _Track, margin: float = 2.0) -> bool:
        """Whether the track's box touches the image's side (a partial body, too poor to judge).

        Top and bottom do not count: at the following distance the top camera sees a person from
        the thighs to the shoulders, and the gallery is made of such views."""
        b = tr.det_box if tr.det_box is not None else tr.box()
        return bool(b[0] <= margin or b[2] >= self._image_wh[0] - margin)

    def _late(self, tr: _Track) -> bool:
        """Whether ``tr`` was first seen too long after the loss to be taken without a look around."""
        ep = self._episode
        if not self.cfg.look_before_reacquire or ep is None:
            return False
        t_first = tr.first_fix[0] if tr.first_fix is not None else tr.first_t
        return t_first - ep.t_lost > self.cfg.reacquire_continuity_s

    def _could_have_been_target(self, tr: _Track) -> bool:
        """Whether the target could have been where ``tr`` was first seen, when it was first seen
        (a person appearing 1 m from where the target vanished one frame earlier is someone else)."""
        ep = self._episode
        if tr.first_fix is None or ep is None:
            return True
        t_first, xy = tr.first_fix
        if t_first <= ep.t_lost:
            return True
        return self._in_target_region(xy, t_first)

    # ------------------------------------------------------------------ identity tests

    def _target_may_take(self, fr: _Frame, i: int, j: int) -> float | None:
        """The gallery distance of detection ``i`` if it passes the target's identity gates, else
        None (the caller compares it with ``reacquire_distance`` and the other candidates).

        With depth, a detection inside the (followed) target's tight gate and no one else's is
        the target's whatever it looks like, and one inside the tight gate of another track seen
        in the previous frame is that person's, not a lost target's. Otherwise (no depth, or both
        near) the crop must be in the target's region, near its gallery, no nearer a track
        overlapping it, and clearly nearer the gallery than any negative not seen elsewhere now.
        """
        feature = fr.feats[i]
        if feature is None:
            return None
        if not self._galleries:
            return 0.0
        ep = self._episode
        if fr.target_lost and ep is not None and self.cfg.look_before_reacquire and fr.t - ep.t_lost > self.cfg.reacquire_continuity_s:
            if not ep.is_chosen(self._tracks[j].uid, fr.det_xy(i), fr.t):
                return None  # lost too long to be taken back on sight: the look around decides
        g = self._galleries.target_distance(feature)
        if fr.det_xy(i) is not None:
            claimed = [
                k for k, o in enumerate(self._tracks)
                if k != j and o.state == CONFIRMED and o.time_since_update == 1 and o.motion and fr.xy_ok[k, i]
            ]
            mine = bool(self._tracks[j].motion) and fr.xy_ok[j, i]
            if not fr.target_lost and mine and not claimed:
                return 0.0  # where the target is and no one else: appearance does not matter
            if fr.target_lost and claimed:
                return None
        if not self._in_target_region(fr.det_xy(i), fr.t):
            return None
        for k, other in enumerate(self._tracks):
            if k == j or other.feature is None or other.state != CONFIRMED or fr.iou_dt[i, k] < 0.1:
                continue
            if 1.0 - float(other.feature @ feature) < g:
                return None  # the crop looks more like the person overlapping it
        elsewhere = {
            o.uid for k, o in enumerate(self._tracks) if k != j and o.time_since_update == 1 and fr.iou_dt[i, k] < 0.1
        }
        if not ratio_ok(*self._galleries.negative_margin(feature, elsewhere), self.cfg.negative_ratio):
            return None  # as like someone seen beside the target as like the target
        return g

    def _passes_for_target(self, f: np.ndarray, clothes_d: float | None) -> bool:
        """Whether a view of someone else would pass for the target: within ``reacquire_distance``
        of its gallery and not in other colours (a twin, as the generator's look-alikes are)."""
        return self._galleries.target_distance(f) <= self.cfg.reacquire_distance and not self._clothes_unlike(clothes_d)

    def _clothes_differ(self, d: float | None) -> bool:
        """Whether clothes ``d`` from the target's differ by ``clothes_veto`` times the target's own
        view-to-view variation: someone else, however alike the rest (False without a gallery)."""
        return self._clothes_beyond(d, self.cfg.clothes_veto)

    def _clothes_unlike(self, d: float | None) -> bool:
        """Whether clothes ``d`` are beyond ``clothes_margin`` times the target's own variation:
        not enough to refuse someone (that is the veto), enough not to take them back unasked."""
        return self._clothes_beyond(d, self.cfg.clothes_margin)

    def _clothes_beyond(self, d: float | None, times: float) -> bool:
        spread = self._colours.spread
        return d is not None and spread is not None and d > times * spread

    NEARER_M = 0.1  # how much nearer another person's predicted place a detection must be to be theirs

    def _where_target_should_be(self, tr: _Track, t: float) -> bool:
        """Whether ``tr`` was first seen, within ``coast_s`` of the loss, inside ``xy_gate_m`` of
        where the target's motion carried it, and no other live person should be nearer there.

        That is the target reappearing from behind whoever hid it (the crosser is tracked
        elsewhere): it is taken back on appearance alone, without the test against the negatives
        (which a look-alike crosser, seen beside the target in several short tracks, would fail)."""
        ep = self._episode
        if tr.first_fix is None or ep is None:
            return False
        t_first, xy = tr.first_fix
        if not 0.0 <= t_first - ep.t_lost <= self.cfg.coast_s:
            return False
        r = self._target_motion.region(t_first, self.cfg.xy_gate_m, self.cfg.coast_s, grace_s=float("inf"))
        if r is None:
            return False
        d = float(np.hypot(xy[0] - r[0][0], xy[1] - r[0][1]))
        inside = bool(self._admits(self._target_motion, np.array([xy]), t_first, self.cfg.xy_gate_m, grace_s=float("inf"))[0])
        return inside and self._nearest_other(xy, t_first, {id(tr), *(id(o) for o in self._tracks if o.track_id == self.target_id)}) >= d + self.NEARER_M

    def _nearest_other(self, xy: tuple[float, float], t: float, exclude: set[int]) -> float:
        """Distance from ``xy`` to the nearest place where a live, confirmed person (not in
        ``exclude``, by ``id``) should be at ``t``; inf if none. A tentative track seen in the
        last frame counts once it is known to be someone else (seen beside the target, or first
        seen where the target could not have been): 1046, a look-alike stepping in front of the
        target, 0.35 m nearer, hid it; its third box went to the target's coasting track, the
        newcomer's own track not yet confirmed."""
        best = float("inf")
        for o in self._tracks:
            if id(o) in exclude or o.time_since_update > 2:
                continue
            if o.state != CONFIRMED and not (o.coexisted_with_target and o.time_since_update <= 1):
                continue
            r = o.motion.region(t, 0.0, self.cfg.coast_s)
            if r is not None:
                best = min(best, float(np.hypot(xy[0] - r[0][0], xy[1] - r[0][1])))
        return best

    def _nearer_someone_else(self, fr: _Frame, i: int, j: int) -> bool:
        """Whether detection ``i``'s depth position is clearly nearer where another live, confirmed
        person should be now than where the target (track ``j``) should be: then it is theirs,
        whatever the boxes and clothes say (a look-alike crossing in front of the target, one box
        over both, its depth the crosser's)."""
        xy = fr.det_xy(i)
        if xy is None:
            return False
        me = self._tracks[j].motion.region(fr.t, 0.0, self.cfg.coast_s)
        if me is None:
            return False
        d_me = float(np.hypot(xy[0] - me[0][0], xy[1] - me[0][1]))
        return self._nearest_other(xy, fr.t, {id(self._tracks[j])}) + self.NEARER_M < d_me

    def _nearer_the_target(self, fr: _Frame, i: int, j: int) -> bool:
        """Whether detection ``i`` is where the target should be now (within ``range_gate_m``,
        the target seen at most ``reacquire_continuity_s`` ago) and clearly nearer there than
        where track ``j``, someone else's, should be: it is the target's (stepping out from
        behind whoever hid it), not theirs. The mirror of :meth:`_nearer_someone_else`. 1046:
        the look-alike who had hidden the target walked on; its track, coasting the wrong way
        with a widening gate, took the target's box 0.06 m from where the target's motion
        carried it and 0.25 m from its own prediction, and again the frame after the target was
        taken back (its long-unseen Kalman box the looser fit). Anywhere in the target's gate
        was too loose: a bystander seen again after 3 s, 0.41 m from the target's place, was
        kept from their own track (1025)."""
        there = fr.target_place
        if there is None or self._tracks[j].track_id == self.target_id:
            return False
        xy = fr.det_xy(i)
        me = self._tracks[j].motion.region(fr.t, 0.0, self.cfg.coast_s)
        if xy is None or me is None:
            return False
        d_there = float(np.hypot(xy[0] - there[0], xy[1] - there[1]))
        return d_there <= self.cfg.range_gate_m and d_there + self.NEARER_M < float(np.hypot(xy[0] - me[0][0], xy[1] - me[0][1]))

    def _in_target_region(self, xy: tuple[float, float] | None, t: float) -> bool:
        """Whether a person at ``xy`` can be the target (True without depth, or without a fix)."""
        if xy is None:
            return True
        return bool(self._admits(self._target_motion, np.array([xy]), t, self.cfg.xy_gate_m)[0])

    def _clearly_apart(self, other: _Track, target: _Track) -> bool:
        """Whether ``other`` is surely not a second track on the target (then it is a negative).

        A box lying within the target's (``NESTED``) is not: it may be a part of the target (a
        sliver of its arm where it leaves the image, 8406), and its depth, read inside it, may be
        the target's or the wall seen past its edge, so its distance from the target says
        nothing. Someone really behind the target is judged once their box leaves the target's.
        Otherwise: farther than ``xy_gate_m`` in depth position, or (``tracker.twin_beside``)
        ``TWIN_APART_M`` for a whole second body in the target's look (:meth:`_twin_beside`)."""
        if self._nested(other, target):
            return False
        if other.det_xy is not None and target.det_xy is not None:
            sep = float(np.hypot(other.det_xy[0] - target.det_xy[0], other.det_xy[1] - target.det_xy[1]))
            return sep > self.cfg.xy_gate_m or (self.cfg.twin_beside and sep >= TWIN_APART_M and self._twin_beside(other, target))
        return float(iou_matrix(other.box()[None], target.box()[None])[0, 0]) < 0.1

    def _twin_beside(self, other: _Track, target: _Track) -> bool:
        """With ``tracker.twin_beside`` (off: measured, it makes more contests and the robot asks
        more; README): whether ``other``, seen now beside the target (and at least
        ``TWIN_APART_M`` from it in depth position), is a whole second body in the target's look:
        a box as tall as the target's (``SAME_HEIGHT``, either way), neither box lying within the
        other (a part of the target, or one box over both), not cut by the image's side, as like
        the target's gallery as a re-acquisition needs and not in other colours. Then it is someone else, a twin,
        though nearer than ``xy_gate_m``: a duplicate box on the target reads the target's depth
        and is a part of it (of the 27 boxes seen within 0.7 m of the target on 12 generated
        layouts with nobody else, none passed; the nearest to it was a box over the target's legs
        and back, 0.27 m off and 61 % of its height). Untuned layout 9403 at 41.6 s: a twin
        walking up behind the target showed one box of its own 0.23 m beside it, then the two were
        one box, whose depth slid onto the twin's; when they were two boxes again the target's
        track took the twin's, and was not given back (94 wrong-person ticks). Seen apart, the
        twin makes a contest (:class:`~follower.perception.target_identity.Contest`) from that
        first box on."""
        a, b = other.det_box, target.det_box
        if a is None or b is None or other.time_since_update != 0 or target.time_since_update != 0:
            return False
        ha, hb = float(a[3] - a[1]), float(b[3] - b[1])
        if min(ha, hb) < SAME_HEIGHT * max(ha, hb) or self._nested(target, other) or self._cut_by_border(other):
            return False
        return other.feature is not None and self._passes_for_target(other.feature, other.colour_d)

    @staticmethod
    def _nested(other: _Track, target: _Track) -> bool:
        """Whether ``other``'s box lies within the target's (at least ``NESTED`` of its area)."""
        a = other.det_box if other.det_box is not None else other.box()
        b = target.det_box if target.det_box is not None else target.box()
        return float(covered_fraction(np.stack([a, b]))[0]) >= NESTED

    def _update_contest(self, fr: _Frame) -> None:
        """A look-alike overlapping the target: withhold the target until they part, then give it
        to whoever its motion says (:class:`~follower.perception.target_identity.Contest`)."""
        c = self._contest
        target = self._find(self.target_id)
        if c is None:
            if target is None or target.time_since_update != 0 or target.det_xy is None or not self._target_motion:
                return
            rivals = {o.uid: o.motion for o in self._tracks if o is not target and self._overlaps_alike(fr, o, target)}
            if rivals:
                self._contest = Contest.start(fr.t, self._target_motion, target.uid, rivals)
                self._event("contest", target, f"{len(rivals)} look-alike(s) overlap")
                for o in self._tracks:  # where each was last seen (a rival may be hidden already)
                    if o.uid in self._contest.uids:
                        self._contest.saw(o.uid, o.motion)
                self._set_ambiguity(fr.t, fr.t, 1 + len(rivals), "a look-alike overlaps the target: waiting for them to part")
            return
        centre = Contest.predict(c.target, fr.t)
        for tr in self._tracks:  # someone appearing where they were may be either of them
            if (tr.uid not in c.uids and tr.first_t >= c.t0 and tr.det_xy is not None and centre is not None
                    and float(np.hypot(tr.det_xy[0] - centre[0], tr.det_xy[1] - centre[1])) < 2.0 * PARTED_M):
                c.uids.add(tr.uid)
        members = [tr for tr in self._tracks if tr.uid in c.uids]
        seen = [m for m in members if m.time_since_update == 0 and m.det_xy is not None]
        for m in seen:
            c.saw(m.uid, m.motion)
        together = (not seen or any(self._together(a, b) for a, b in itertools.combinations(seen, 2))
                    or c.hidden_near(fr.t, {m.uid: m.det_xy for m in seen if m.det_xy is not None}, self.cfg.coast_s,
                                     self._origin if self.cfg.contest_shadow else None))
        # past CONTEST_DECIDE_S the motions decide nothing: the ambiguity runs from then on, and the
        # robot asks after recovery.ambiguity_timeout_s instead of waiting for a parting that can no
        # longer tell them apart (1037: a twin looping round the target held the base still 8-10 s
        # a time, 11 times, while the target walked 5 m off)
        undecidable = c.t0 + CONTEST_DECIDE_S
        if together and fr.t - c.t0 <= CONTEST_MAX_S:
            c.parted_t = None
            self._set_ambiguity(fr.t, min(fr.t, undecidable), max(2, len(seen)), "a look-alike overlaps the target: waiting for them to part")
            return
        if c.parted_t is None:
            c.parted_t = fr.t
        verdict, uid = c.decide(fr.t, {m.uid: m.det_xy for m in seen if m.det_xy is not None})
        if verdict == "target":
            heir = next(m for m in seen if m.uid == uid)
            self._event("contest_target", heir, "its motion continues the target's")
            if heir.track_id != self.target_id:
                if target is not None and target.time_since_update > 0:
                    self._tracks.remove(target)  # the target's old track, coasting: the heir is that person
                elif target is not None:
                    target.track_id = heir.track_id  # seen now elsewhere: someone else
                heir.track_id = self.target_id
            for m in members:
                m.coexisted_with_target = m is not heir
            self._target_motion.copy_from(heir.motion)
            self._target_seen = (fr.t, heir.to_track().box, heir.to_track().velocity)
            self._contest = None
            self._clear_ambiguity()
            return
        if verdict == "gone":  # everyone seen is where the look-alikes went: the target is elsewhere
            self._event("contest_gone", None, "everyone seen is where the look-alikes went")
            for m in seen:
                m.coexisted_with_target = True
                if m.track_id == self.target_id:
                    m.track_id = self._next_id
                    self._next_id += 1
            self._contest = None
            self._clear_ambiguity()
            return
        self._set_ambiguity(fr.t, min(c.parted_t, undecidable), max(2, len(seen)), "a look-alike crossed the target: cannot tell who is who")

    def _overlaps_alike(self, fr: _Frame, o: _Track, target: _Track) -> bool:
        """Whether ``o`` is someone else (seen beside the target, clearly apart from it: not a
        second track on the target), looks like the target, stands within ``CONTEST_M`` of it and
        its box overlaps the target's (one in front of the other). ``o`` may be unseen now for up
        to ``coast_s`` (then where its motion carried it): a look-alike walking behind the target
        vanishes before it comes near, and when the target's box is contested next, the
        look-alike's track may take it and the target's track the look-alike's."""
        if fr.t - o.last_t > self.cfg.coast_s or not o.motion or target.det_xy is None or not o.apart_from_target:
            return False
        if o.time_since_update == 0 and o.det_xy is not None:
            xy = np.asarray(o.det_xy)
        else:
            r = o.motion.region(fr.t, 0.0, self.cfg.coast_s)
            if r is None:
                return False
            xy = r[0]
        if float(np.hypot(xy[0] - target.det_xy[0], xy[1] - target.det_xy[1])) >= CONTEST_M:
            return False
        tb = target.det_box if target.det_box is not None else target.box()
        if float(iou_matrix(o.box()[None], np.asarray(tb)[None])[0, 0]) < 0.1:
            return False
        d = o.colour_d
        if d is None and o.feature is None:
            return False
        if self._clothes_unlike(d):
            return False
        return o.feature is None or not self._galleries or self._galleries.target_distance(o.feature) <= self.cfg.reacquire_distance

    def _together(self, a: _Track, b: _Track) -> bool:
        """Whether two people of a contest have not yet parted (near, or their boxes overlap)."""
        if a.det_xy is None or b.det_xy is None:
            return True
        near = float(np.hypot(a.det_xy[0] - b.det_xy[0], a.det_xy[1] - b.det_xy[1])) < PARTED_M
        ba = a.det_box if a.det_box is not None else a.box()
        bb = b.det_box if b.det_box is not None else b.box()
        return near or float(iou_matrix(np.asarray(ba)[None], np.asarray(bb)[None])[0, 0]) > 0.05

    def _set_ambiguity(self, t: float, since: float, candidates: int, reason: str) -> None:
        self._ambiguity = Ambiguity(candidates=candidates, since_t=since, reason=reason)
        self._ambiguity_last_t = t

    def _note_ambiguity(self, fr: _Frame, candidates: int, reason: str) -> None:
        if candidates >= fr.ambiguous:
            fr.ambiguous, fr.ambiguous_reason = candidates, reason

    def _update_ambiguity(self, fr: _Frame) -> None:
        if self.target() is not None:
            self._clear_ambiguity()
            return
        if fr.ambiguous == 0:
            if self._ambiguity is not None and fr.t - self._ambiguity_last_t > self.AMBIGUITY_HOLD_S:
                self._ambiguity = None
            return
        since = self._ambiguity.since_t if self._ambiguity is not None else fr.t
        self._ambiguity = Ambiguity(candidates=max(fr.ambiguous, 1), since_t=since, reason=fr.ambiguous_reason)
        self._ambiguity_last_t = fr.t

    def _clear_ambiguity(self) -> None:
        self._ambiguity = None
        self._ambiguity_last_t = -float("inf")

    # ------------------------------------------------------------------ internals

    def _event(self, kind: str, tr: _Track | None, detail: str) -> None:
        t = self._last_t if self._last_t is not None else 0.0
        self.events.append(TrackerEvent(t, kind, None if tr is None else tr.track_id, None if tr is None else tr.uid, detail))
        self.events_total += 1

    def _find(self, track_id: int | None) -> _Track | None:
        if track_id is None:
            return None
        for tr in self._tracks:
            if tr.track_id == track_id:
                return tr
        return None

    def _predict(self, tr: _Track, dt: float) -> None:
        kf = tr.kf
        if tr.time_since_update >= 1:
            kf.x[6:8] = 0.0  # a lost box keeps its size
        F = _EYE8 + dt * _SHIFT8
        w, h = max(kf.x[2, 0], 1.0), max(kf.x[3, 0], 1.0)
        scale = dt * 30.0  # noise was specified per frame at 30 fps
        size2 = np.array([w * w, h * h, w * w, h * h, w * w, h * h, w * w, h * h])
        q = size2 * _Q_WEIGHTS * scale
        kf.predict(F=F, Q=np.diag(q))
        kf.x[2, 0] = max(kf.x[2, 0], 2.0)
        kf.x[3, 0] = max(kf.x[3, 0], 2.0)
        tr.time_since_update += 1

    def _compensate(self, tr: _Track, Hrot: np.ndarray, ego: EgoMotion, width: int) -> None:
        b = tr.box()
        corners = np.array([[b[0], b[1], 1.0], [b[2], b[1], 1.0], [b[0], b[3], 1.0], [b[2], b[3], 1.0]])
        p = corners @ Hrot.T
        p = p[:, :2] / p[:, 2:3]
        x1, y1 = p.min(axis=0)
        x2, y2 = p.max(axis=0)
        kf = tr.kf
        kf.x[:4, 0] = [(x1 + x2) / 2.0, (y1 + y2) / 2.0, x2 - x1, y2 - y1]
        # odometry is not exact: 10 % of the rotation plus 1 px of extra position uncertainty
        fx = Hrot[0, 0]
        su = 0.1 * abs(np.tan(ego.d_yaw)) * fx + 1.0
        sv = 0.1 * abs(np.tan(ego.d_pitch)) * fx + 1.0
        kf.P[0, 0] += su * su
        kf.P[1, 1] += sv * sv

    def _measurement_cov(self, tr: _Track, score: float | None) -> np.ndarray:
        w, h = max(tr.kf.x[2, 0], 1.0), max(tr.kf.x[3, 0], 1.0)
        r = (self.MEAS_STD * np.array([w, h, w, h])) ** 2
        if score is not None:  # NSA: confident detections are trusted more
            r = r * max(1.0 - float(score), self.NSA_MIN)
        return np.diag(r)

    def _mahalanobis_all(self, boxes: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of every detection to every track's prediction, (T, N),
        in one batched solve (per-track calls cost more in numpy overhead than in arithmetic)."""
        T, N = len(self._tracks), len(boxes)
        if T == 0 or N == 0:
            return np.zeros((T, N))
        X = np.stack([tr.kf.x[:4, 0] for tr in self._tracks])  # (T, 4)
        P = np.stack([tr.kf.P[:4, :4] for tr in self._tracks])  # (T, 4, 4)
        size = np.maximum(np.stack([X[:, 2], X[:, 3], X[:, 2], X[:, 3]], axis=1), 1.0)
        S = P.copy()
        idx = np.arange(4)
        S[:, idx, idx] += (self.MEAS_STD * size) ** 2
        z = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2, boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]], axis=1)
        d = z[None, :, :] - X[:, None, :]  # (T, N, 4)
        sol = np.linalg.solve(S, d.transpose(0, 2, 1))  # (T, 4, N)
        return np.einsum("tni,tin->tn", d, sol)

    def _kf_update(self, tr: _Track, box: np.ndarray, score: float) -> None:
        tr.kf.update(_xyxy_to_z(box).reshape(4, 1), R=self._measurement_cov(tr, score))

    def _merge_duplicates(self) -> None:
        """Two confirmed tracks on one person (one born while the other coasted, or two that take
        turns on a walking person's box as its width swings with the gait): drop the lost one
        when it sits on the matched one (IoU, or same centre and height) and looks the same.

        The matched track keeps its id, except that the older id survives when both are not the
        target; a lost *target* is never merged into another track (that is re-acquisition's job),
        nor is anyone once seen clearly apart from the target merged into it (a look-alike walking
        behind the target is not the target's second track: it makes a contest when it steps out),
        nor two tracks seen in the same frame farther apart than ``xy_gate_m`` (1046: the target's
        new track, merged into a look-alike's that had walked behind it, took its id and its
        "seen beside the target", and the look-alike was re-acquired in its place).
        """
        conf = [tr for tr in self._tracks if tr.state == CONFIRMED]
        matched = [tr for tr in conf if tr.time_since_update == 0]
        lost = [tr for tr in conf if 0 < tr.time_since_update <= 3 and tr.track_id != self.target_id]
        if not matched or not lost:
            return
        mb = np.array([tr.box() for tr in matched])
        lb = np.array([tr.box() for tr in lost])
        iou = iou_matrix(lb, mb)
        drop: set[int] = set()
        for a, other in enumerate(lost):
            for b, keep in enumerate(matched):
                if id(keep) in drop:
                    continue
                zl, zm = other.z, keep.z
                h = max(zm[3], 1.0)
                same_place = abs(zl[0] - zm[0]) < 0.25 * h and abs(zl[1] - zm[1]) < 0.1 * h and abs(zl[3] - zm[3]) < 0.15 * h
                if not (iou[a, b] > self.DUPLICATE_IOU or same_place):
                    continue
                if keep.track_id == self.target_id and other.apart_from_target:
                    continue  # seen beside the target, clearly apart: someone else, hidden behind it now (1036)
                if keep.motion.apart(other.motion, self.cfg.xy_gate_m):
                    continue  # seen at the same time, apart: two people, one hidden behind the other now (1046)
                if other.feature is not None and keep.feature is not None:
                    if 1.0 - float(other.feature @ keep.feature) > 0.5 * self.cfg.max_appearance_distance:
                        continue
                if keep.track_id != self.target_id and other.first_frame < keep.first_frame:
                    keep.track_id, other.track_id = other.track_id, keep.track_id
                    keep.first_frame = other.first_frame
                    keep.coexisted_with_target = keep.coexisted_with_target or other.coexisted_with_target
                drop.add(id(other))
                break
        if drop:
            self._tracks = [tr for tr in self._tracks if id(tr) not in drop]
