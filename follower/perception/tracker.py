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
7. **Target lock**: the target's clean features go into a long-term gallery. While the target is
   lost, a confirmed track that never was visible at the same time as the target (so it is
   provably a different person if it was) and whose recent features match the gallery within
   ``reacquire_distance`` becomes the target again *and takes over the target's track id*. A lost
   target track is only re-matched, and the target only takes a contested detection, if the crop
   matches the gallery (and looks no more like a track overlapping it). If no
   target is locked (at start or after :meth:`Tracker.release`) the most central confirmed track is
   locked automatically (``auto_lock=True``); the tree re-targets with :meth:`lock_most_central`.

:meth:`Tracker.update` returns the confirmed tracks matched in this frame (``time_since_update ==
0``) with the matched detection's box (the filter's box lags a walking person's changing width)
and the filter's velocity (px/s, ego-motion compensated); :meth:`Tracker.tracks` also gives lost
ones, with predicted boxes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from follower.config import TrackerConfig
from follower.perception.reid import Embedder
from follower.types import CameraInfo, Detection, Track

CHI2_95_4DOF = 9.4877
_INF = 1e5
TENTATIVE, CONFIRMED, DELETED = 0, 1, 2
_EYE8 = np.eye(8)
_SHIFT8 = np.eye(8, k=4)  # position += dt * velocity
# DeepSORT's process noise per frame at 30 fps: position 1/20 of the size, velocity 1/160 (in
# px/frame, so x30 for px/s), squared
_Q_WEIGHTS = np.array([(1 / 20) ** 2] * 4 + [(30 / 160) ** 2] * 4)


@dataclass(frozen=True)
class EgoMotion:
    """Change of the camera's orientation since the previous :meth:`Tracker.update`.

    ``d_yaw``: rotation about the vertical (head yaw + base rotation), positive = turned left.
    ``d_pitch``: head pitch change, positive = looking further down. Radians.
    """

    d_yaw: float = 0.0
    d_pitch: float = 0.0


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a`` (N, 4 xyxy) with every box in ``b`` (M, 4)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def covered_fraction(boxes: np.ndarray) -> np.ndarray:
    """For each box, the largest fraction of its area covered by any one other box."""
    n = len(boxes)
    out = np.zeros(n)
    if n < 2:
        return out
    x1 = np.maximum(boxes[:, None, 0], boxes[None, :, 0])
    y1 = np.maximum(boxes[:, None, 1], boxes[None, :, 1])
    x2 = np.minimum(boxes[:, None, 2], boxes[None, :, 2])
    y2 = np.minimum(boxes[:, None, 3], boxes[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    np.fill_diagonal(inter, 0.0)
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-9)
    return inter.max(axis=1) / area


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
    """Internal track: Kalman filter, life state, appearance."""

    def __init__(self, track_id: int, z: np.ndarray, score: float, frame: int, t: float) -> None:
        self.track_id = track_id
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
        self.first_frame = frame
        self.last_t = t
        self.coexisted_with_target = False
        self.gallery_distances: deque[float] = deque(maxlen=5)
        self.det_box: np.ndarray | None = None

    @property
    def z(self) -> np.ndarray:
        return self.kf.x[:4, 0]

    def box(self) -> np.ndarray:
        cx, cy, w, h = self.kf.x[:4, 0]
        return np.array([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0])

    def to_track(self) -> Track:
        # matched now: the detection's box (the person's extent in this image; the filter's
        # box lags a walking person's changing width); otherwise the filter's prediction
        b = self.det_box if self.time_since_update == 0 and self.det_box is not None else self.box()
        return Track(
            track_id=self.track_id,
            box=(float(b[0]), float(b[1]), float(b[2]), float(b[3])),
            score=float(self.score),
            confirmed=self.state == CONFIRMED,
            time_since_update=int(self.time_since_update),
            velocity=(float(self.kf.x[4, 0]), float(self.kf.x[5, 0])),
        )

    def add_feature(self, f: np.ndarray, alpha: float, frame: int) -> None:
        if self.feature is None:
            self.feature = f.copy()
        else:
            e = alpha * self.feature + (1.0 - alpha) * f
            self.feature = e / max(float(np.linalg.norm(e)), 1e-12)
        self.feature_frame = frame
        self.recent_features.append(f.copy())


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
    GALLERY_EVERY = 2  # add a clean target feature to the gallery every N frames
    DUPLICATE_IOU = 0.8  # a lost track this close to a matched one is the same person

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
        self._gallery: deque[np.ndarray] = deque(maxlen=cfg.gallery_size)
        self._gallery_mat: np.ndarray | None = None
        self._gallery_added_frame = -(10**9)
        self._target_seen: tuple[float, tuple[float, float, float, float], tuple[float, float]] | None = None
        self.embedded_last = 0  # crops embedded in the last update (for benchmarks)

    # ------------------------------------------------------------------ public API

    def update(
        self, detections: Sequence[Detection], image: np.ndarray, t: float, ego: EgoMotion | None = None
    ) -> list[Track]:
        """Advance all tracks to time ``t`` with this frame's detections; the confirmed tracks seen now."""
        self._frame += 1
        frame = self._frame
        H_img, W_img = image.shape[:2]
        self._image_wh = (W_img, H_img)
        dt = 1.0 / 15.0 if self._last_t is None else float(np.clip(t - self._last_t, 1e-3, 2.0))
        self._last_t = t

        dets = [d for d in detections if d.box[2] - d.box[0] > 1.0 and d.box[3] - d.box[1] > 1.0]
        boxes = np.array([d.box for d in dets], dtype=np.float64).reshape(-1, 4)
        scores = np.array([d.score for d in dets], dtype=np.float64)
        n_det = len(dets)

        # 1-2. predict + camera-motion compensation
        Hrot = None
        if ego is not None and (ego.d_yaw != 0.0 or ego.d_pitch != 0.0):
            sx, sy = W_img / self.camera.width, H_img / self.camera.height
            Hrot = _rotation_homography(ego, self.camera.fx * sx, self.camera.fy * sy, W_img / 2.0, H_img / 2.0)
        for tr in self._tracks:
            self._predict(tr, dt)
            if Hrot is not None:
                self._compensate(tr, Hrot, ego, W_img)

        target = self._find(self.target_id)
        target_lost = self.target_id is not None and (target is None or target.time_since_update > 1)

        # 3. which crops to embed
        pred = np.array([tr.box() for tr in self._tracks]).reshape(-1, 4)
        maha_all = self._mahalanobis_all(boxes)  # (tracks, detections)
        iou_dt = iou_matrix(boxes, pred)
        covered = covered_fraction(boxes)
        clean = covered < self.CLEAN_OVERLAP
        easy_track = np.full(n_det, -1)
        if not target_lost:
            for i in range(n_det):
                over = np.nonzero(iou_dt[i] > 0.3)[0]
                if len(over) != 1 or covered[i] > 0.1:
                    continue
                j = int(over[0])
                tr = self._tracks[j]
                if (
                    tr.state == CONFIRMED
                    and tr.time_since_update == 1
                    and iou_dt[i, j] > 0.5
                    and frame - tr.feature_frame < self.FEATURE_REFRESH_FRAMES
                    and np.count_nonzero(iou_dt[:, j] > 0.3) == 1
                ):
                    easy_track[i] = j
        # a detection is contested when it overlaps another detection or several live tracks: its
        # crop may show two people, so the target takes it only if the gallery recognises it
        live = np.array([tr.state == CONFIRMED and tr.time_since_update <= 2 for tr in self._tracks], dtype=bool)
        n_near = (iou_dt[:, live] > 0.2).sum(axis=1) if n_det and len(live) else np.zeros(n_det, dtype=int)
        contested = (covered > 0.2) | (n_near >= 2)
        need = np.nonzero(easy_track < 0)[0]
        feats: list[np.ndarray | None] = [None] * n_det
        if len(need):
            emb = self.embedder.embed(image, [dets[i].box for i in need])
            for k, i in enumerate(need):
                if np.any(emb[k]):
                    feats[i] = emb[k]
        self.embedded_last = len(need)

        # 4. stage 1: confirmed tracks, appearance + motion
        matches: list[tuple[int, int]] = []
        un_dets = set(range(n_det))
        confirmed = [j for j, tr in enumerate(self._tracks) if tr.state == CONFIRMED]
        if confirmed and n_det:
            cost = np.full((len(confirmed), n_det), _INF)
            lam = self.cfg.appearance_weight
            for r, j in enumerate(confirmed):
                tr = self._tracks[j]
                maha = maha_all[j]
                for i in range(n_det):
                    if maha[i] > CHI2_95_4DOF:
                        continue
                    if feats[i] is None:
                        if easy_track[i] != j:
                            continue
                        app = 0.0
                    elif tr.feature is None:
                        app = 0.5 * self.cfg.max_appearance_distance
                    else:
                        app = 1.0 - float(tr.feature @ feats[i])
                        if app > self.cfg.max_appearance_distance:
                            continue
                    if tr.track_id == self.target_id and (target_lost or contested[i]):
                        # a lost target comes back, and a contested crop goes to the target, only
                        # if the gallery recognises it better than any overlapping track's feature
                        if not self._target_may_take(feats[i], i, j, iou_dt):
                            continue
                    cost[r, i] = lam * app + (1.0 - lam) * maha[i] / CHI2_95_4DOF
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols):
                if cost[r, c] < _INF:
                    matches.append((confirmed[r], int(c)))
                    un_dets.discard(int(c))

        # 5. stage 2: IoU for tentative tracks and tracks missed for one frame
        matched_tracks = {j for j, _ in matches}
        cand = [
            j
            for j, tr in enumerate(self._tracks)
            if j not in matched_tracks and (tr.state == TENTATIVE or tr.time_since_update == 1)
        ]
        rest = sorted(un_dets)
        if cand and rest:
            cost = 1.0 - iou_dt[np.ix_(rest, cand)].T
            for r, j in enumerate(cand):
                tr = self._tracks[j]
                # IoU alone is weak evidence where people overlap: a confirmed track takes a
                # contested detection here only if the motion model finds it plausible
                maha = maha_all[j, rest] if tr.state == CONFIRMED else None
                for c, i in enumerate(rest):
                    if maha is not None and contested[i] and maha[c] > 2.0 * CHI2_95_4DOF:
                        cost[r, c] = _INF
                    if tr.feature is not None and feats[i] is not None:
                        if 1.0 - float(tr.feature @ feats[i]) > self.cfg.max_appearance_distance:
                            cost[r, c] = _INF
                    if tr.track_id == self.target_id and (target_lost or contested[i]) and not self._target_may_take(feats[i], i, j, iou_dt):
                        cost[r, c] = _INF
            cost[cost > self.cfg.max_iou_distance] = _INF
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols):
                if cost[r, c] < _INF:
                    matches.append((cand[r], rest[c]))
                    un_dets.discard(rest[c])

        # 6. update matched / missed / new
        for j, i in matches:
            tr = self._tracks[j]
            self._kf_update(tr, boxes[i], scores[i])
            tr.det_box = boxes[i].copy()
            tr.time_since_update = 0
            tr.hits += 1
            tr.score = scores[i]
            tr.last_t = t
            if feats[i] is not None and clean[i]:
                tr.add_feature(feats[i], self.cfg.ema_alpha, frame)
            elif feats[i] is not None and tr.feature is None:
                tr.add_feature(feats[i], self.cfg.ema_alpha, frame)
            if tr.state == TENTATIVE and tr.hits >= self.cfg.n_init:
                tr.state = CONFIRMED
        for tr in self._tracks:
            if tr.time_since_update > 0:
                if tr.state == TENTATIVE or tr.time_since_update > self.cfg.max_age_frames:
                    tr.state = DELETED
        late = [i for i in sorted(un_dets) if feats[i] is None]
        if late:  # a new track needs a feature; these crops were skipped as "easy"
            emb = self.embedder.embed(image, [dets[i].box for i in late])
            for k, i in enumerate(late):
                feats[i] = emb[k] if np.any(emb[k]) else None
        for i in sorted(un_dets):
            tr = _Track(self._next_id, _xyxy_to_z(boxes[i]), scores[i], frame, t)
            tr.det_box = boxes[i].copy()
            self._next_id += 1
            if feats[i] is not None:
                tr.add_feature(feats[i], self.cfg.ema_alpha, frame)
            if self.cfg.n_init <= 1:
                tr.state = CONFIRMED
            self._tracks.append(tr)
        self._tracks = [tr for tr in self._tracks if tr.state != DELETED]
        self._merge_duplicates()

        # 7. target lock
        self._update_target(t, frame)
        return [tr.to_track() for tr in self._tracks if tr.state == CONFIRMED and tr.time_since_update == 0]

    def tracks(self, include_lost: bool = False, include_tentative: bool = False) -> list[Track]:
        """All live tracks (for debugging and evaluation)."""
        return [
            tr.to_track()
            for tr in self._tracks
            if (include_tentative or tr.state == CONFIRMED) and (include_lost or tr.time_since_update == 0)
        ]

    def target(self) -> Track | None:
        """The target's track if it was matched in the latest frame."""
        tr = self._find(self.target_id)
        if tr is None or tr.time_since_update != 0:
            return None
        return tr.to_track()

    def lock(self, track_id: int) -> None:
        """Follow ``track_id`` from now on; its recent features start a fresh gallery."""
        tr = self._find(track_id)
        if tr is None:
            raise KeyError(f"no live track {track_id}")
        self.target_id = track_id
        self._gallery.clear()
        for f in tr.recent_features:
            self._gallery.append(f)
        if tr.feature is not None:
            self._gallery.append(tr.feature.copy())
        self._gallery_mat = None
        self._gallery_added_frame = self._frame
        for other in self._tracks:  # whoever is in view beside the new target is someone else
            other.coexisted_with_target = other is not tr and other.time_since_update == 0 and tr.time_since_update == 0
            other.gallery_distances.clear()
        if tr.time_since_update == 0:
            self._target_seen = (tr.last_t, tr.to_track().box, tr.to_track().velocity)
        else:
            self._target_seen = None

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

    def release(self) -> None:
        """Forget the target and its gallery (with ``auto_lock`` the next update locks the most central)."""
        self.target_id = None
        self._gallery.clear()
        self._gallery_mat = None
        self._target_seen = None

    def target_lost_for(self, t: float) -> float:
        """Seconds since the target was last matched (``inf`` if never)."""
        if self._target_seen is None:
            return float("inf")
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

    def _target_may_take(self, feature: np.ndarray | None, i: int, j: int, iou_dt: np.ndarray) -> bool:
        if feature is None or not self._gallery:
            return feature is not None
        g = self.gallery_distance(feature)
        if g > self.cfg.reacquire_distance:
            return False
        for k, other in enumerate(self._tracks):
            if k == j or other.feature is None or other.state != CONFIRMED or iou_dt[i, k] < 0.1:
                continue
            if 1.0 - float(other.feature @ feature) < g:
                return False  # the crop looks more like the person overlapping it
        return True

    def gallery_distance(self, feature: np.ndarray) -> float:
        """Cosine distance of ``feature`` to the target gallery: mean of the 5 nearest entries."""
        if not self._gallery:
            return float("inf")
        if self._gallery_mat is None:
            self._gallery_mat = np.stack(self._gallery)
        d = 1.0 - self._gallery_mat @ feature
        k = min(5, len(d))
        return float(np.mean(np.partition(d, k - 1)[:k]))

    # ------------------------------------------------------------------ internals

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
        target; a lost *target* is never merged into another track (that is re-acquisition's job).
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

    def _add_gallery(self, f: np.ndarray, frame: int) -> None:
        self._gallery.append(f.copy())
        self._gallery_mat = None
        self._gallery_added_frame = frame

    def _update_target(self, t: float, frame: int) -> None:
        if self.target_id is None:
            if self.auto_lock:
                self.lock_most_central()
            return
        target = self._find(self.target_id)
        seen_now = [tr for tr in self._tracks if tr.time_since_update == 0]
        if target is not None and target.time_since_update == 0:
            self._target_seen = (t, target.to_track().box, target.to_track().velocity)
            for tr in seen_now:
                if tr is not target:
                    tr.coexisted_with_target = True
                    tr.gallery_distances.clear()
            if (
                target.feature_frame == frame
                and frame - self._gallery_added_frame >= self.GALLERY_EVERY
                and target.recent_features
            ):
                self._add_gallery(target.recent_features[-1], frame)
            return
        # target not seen now: look for it among tracks that never coexisted with it
        best: tuple[float, _Track] | None = None
        for tr in seen_now:
            if tr.coexisted_with_target or tr is target:
                continue
            f = tr.recent_features[-1] if tr.feature_frame == frame and tr.recent_features else None
            if f is None:
                continue
            tr.gallery_distances.append(self.gallery_distance(f))
            if tr.state != CONFIRMED or len(tr.gallery_distances) < min(2, self.cfg.n_init):
                continue
            g = float(np.mean(tr.gallery_distances))
            if g <= self.cfg.reacquire_distance and (best is None or g < best[0]):
                best = (g, tr)
        if best is not None:
            tr = best[1]
            if target is not None:
                self._tracks.remove(target)
            tr.track_id = self.target_id
            tr.gallery_distances.clear()
            self._target_seen = (t, tr.to_track().box, tr.to_track().velocity)
            for other in seen_now:
                if other is not tr:
                    other.coexisted_with_target = True
