"""Training of the re-id CNN on person crops rendered by the simulator (``follower train reid``).

Data: identities are simulated people with random shirt/trousers colours and heights, a third of
them *look-alikes* (same shirt as another identity, trousers at least a bit different, or the
other way round), so the network must look at both. Each identity is rendered several times in
rooms of random wall/floor colour, at 1.2-6 m, any body orientation, random gait phase and light
direction, beside other people (partial occlusions), and cropped by the segmentation box.

Model: four 3x3 conv layers (16-32-48-64 channels, BN, ReLU, three with stride 2) on a 64x32 RGB
crop, average-pooled into an upper and a lower half (so the shirt/trousers layout survives),
a linear layer to 64-d and L2 normalisation; about 60 k parameters (~250 KB as ONNX). Trained
with batch-hard triplet loss plus a cosine-softmax identity loss on P x K batches, single-threaded.

torch is imported here only; at run time the model runs in onnxruntime (see ``reid.OnnxEmbedder``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from follower.config import Profile
from follower.errors import ConfigError
from follower.perception.reid import HistogramEmbedder, OnnxEmbedder
from follower.sim.people import PersonState
from follower.sim.world import SimWorld

IN_H, IN_W = 64, 32
STORE_H, STORE_W = 80, 40  # stored crops keep some context for crop/scale augmentation
CONTEXT = 0.1


@dataclass
class ReidData:
    crops: np.ndarray  # (N, STORE_H, STORE_W, 3) uint8 RGB
    labels: np.ndarray  # (N,) int identity
    lookalike_of: dict[int, int]  # identity -> the identity it imitates


def _room(rng: np.random.Generator) -> dict:
    wall = [float(v) for v in rng.uniform(0.3, 0.95, 3)]
    floor = [float(v) for v in rng.uniform(0.25, 0.8, 3)]
    return {
        "name": "reid_room",
        "walls": [[-3, -7, 12, -7], [-3, 7, 12, 7], [12, -7, 12, 7], [-3, -7, -3, 7]],
        "robot": {"x": 0, "y": 0, "theta": 0},
        "wall_color": wall,
        "floor_color": floor,
    }


def _clothes(rng: np.random.Generator, n: int) -> tuple[list[tuple], list[tuple], dict[int, int]]:
    shirts, pants, like = [], [], {}
    for i in range(n):
        s = tuple(float(v) for v in rng.uniform(0.05, 0.95, 3))
        p = tuple(float(v) for v in rng.uniform(0.05, 0.6, 3))
        if i > 0 and rng.random() < 0.33:
            j = int(rng.integers(0, i))
            like[i] = j
            delta = rng.uniform(0.2, 0.4) * rng.choice([-1, 1], 3) * (rng.random(3) < 0.6)
            if not np.any(delta):
                delta[int(rng.integers(3))] = 0.3
            if rng.random() < 0.7:  # same shirt, other trousers
                s = shirts[j]
                p = tuple(float(v) for v in np.clip(np.array(pants[j]) + delta, 0.03, 0.97))
            else:  # same trousers, other shirt
                p = pants[j]
                s = tuple(float(v) for v in np.clip(np.array(shirts[j]) + delta, 0.03, 0.97))
        shirts.append(s)
        pants.append(p)
    return shirts, pants, like


def crop_with_context(image: np.ndarray, box: tuple[float, float, float, float], out_hw=(STORE_H, STORE_W)) -> np.ndarray:
    """The box grown by ``CONTEXT`` on each side (edge-padded), resized to ``out_hw``."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    x1, x2 = x1 - CONTEXT * w, x2 + CONTEXT * w
    y1, y2 = y1 - CONTEXT * h, y2 + CONTEXT * h
    H, W = image.shape[:2]
    pad = int(max(0, -x1, -y1, x2 - W, y2 - H)) + 1
    img = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE) if pad > 1 else image
    off = pad if pad > 1 else 0
    c = img[int(y1) + off : int(np.ceil(y2)) + off, int(x1) + off : int(np.ceil(x2)) + off]
    return cv2.resize(c, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_AREA)


def render_reid_data(
    n_ids: int, views: int, seed: int, per_world: int = 40, log: Callable[[str], None] = print
) -> ReidData:
    """Render ``views`` crops (at most) of each of ``n_ids`` simulated identities."""
    profile = Profile.model_validate({"sim": {"render_depth": False}, "depth": {"enabled": False}})
    rng = np.random.default_rng(seed)
    crops, labels, lookalike = [], [], {}
    next_id = 0
    while next_id < n_ids:
        n = min(per_world, n_ids - next_id)
        shirts, pants, like = _clothes(rng, n)
        lookalike.update({next_id + i: next_id + j for i, j in like.items()})
        world = SimWorld(profile, _room(rng), seed=int(rng.integers(1 << 30)), distractors=0)
        try:
            pids = [
                world.spawn_person(0.0, 20.0 + 2 * i, 0.0, float(rng.uniform(1.55, 1.9)), shirts[i], pants[i])
                for i in range(n)
            ]
            for pid in pids:
                world.set_present(pid, False)
            counts = np.zeros(n, dtype=int)
            rounds = 0
            while counts.min() < views and rounds < views * 4:
                rounds += 1
                order = rng.permutation(n)
                for g in range(0, n, 4):
                    group = [int(k) for k in order[g : g + 4]]
                    bearings = np.sort(rng.uniform(-0.42, 0.42, len(group)))
                    world.light_direction = [float(v) for v in rng.uniform([-2, -2, 1], [2, 2, 4])]
                    for k, b in zip(group, bearings):
                        d = float(rng.uniform(1.2, 6.0))
                        pid = pids[k]
                        world.set_present(pid, True)
                        person = world.person(pid)
                        walking = rng.random() < 0.7
                        person.state = PersonState(
                            d * np.cos(b), d * np.sin(b), float(rng.uniform(-np.pi, np.pi)),
                            float(rng.uniform(0.2, 0.8)) if walking else 0.0, float(rng.uniform(0, 2 * np.pi)),
                        )
                        world._pose_person(person)  # pose with gait phase without stepping time
                    world.steps += 1  # invalidate the render cache
                    rgb, _, _ = world.render(depth=False)
                    for tr in world.truth():
                        k = pids.index(tr.person_id) if tr.person_id in pids else -1
                        if k < 0 or tr.box is None or tr.visible_fraction < 0.35:
                            continue
                        if tr.box[3] - tr.box[1] < 24 or counts[k] >= views:
                            continue
                        crops.append(crop_with_context(rgb, tr.box))
                        labels.append(next_id + k)
                        counts[k] += 1
                    for k in group:
                        world.set_present(pids[k], False)
        finally:
            world.close()
        log(f"reid data: identities {next_id}..{next_id + n - 1}, {len(crops)} crops so far")
        next_id += n
    return ReidData(np.stack(crops), np.asarray(labels, dtype=np.int64), lookalike)


def _low_freq(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """Smooth random field in [-1, 1] (a coarse random grid, bilinearly upsampled)."""
    g = rng.uniform(-1.0, 1.0, (cells, max(2, cells // 2))).astype(np.float32)
    return cv2.resize(g, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _jitter_crop(crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Box jitter (as a detector's) and scale: the person's inner box, moved and resized at random, at the input size."""
    H, W = crop.shape[:2]
    inner_h, inner_w = H / (1 + 2 * CONTEXT), W / (1 + 2 * CONTEXT)
    cy, cx = H / 2 + rng.normal(0, 0.04) * inner_h, W / 2 + rng.normal(0, 0.06) * inner_w
    sh = inner_h * rng.uniform(0.9, 1.12)
    sw = inner_w * rng.uniform(0.85, 1.2)
    y1, y2 = int(max(0, cy - sh / 2)), int(min(H, cy + sh / 2))
    x1, x2 = int(max(0, cx - sw / 2)), int(min(W, cx + sw / 2))
    return cv2.resize(crop[y1:y2, x1:x2], (IN_W, IN_H), interpolation=cv2.INTER_LINEAR)


def _augment_heavy(crop: np.ndarray, rng: np.random.Generator, occluder: np.ndarray | None = None) -> np.ndarray:
    """Heavy appearance randomisation, so that the features hold on cameras and clothes the
    simulator does not render: box jitter (as a detector's), scale, flip; colour (white balance,
    gamma, saturation, a small hue shift), uneven light (gradient and shading), cloth texture
    (stripes, low-frequency blotches, pixel noise), blur / resolution loss, and partial
    occlusion (a patch of another crop — someone in front — a border cut, or a flat patch)."""
    c = _jitter_crop(crop, rng)
    if rng.random() < 0.5:
        c = c[:, ::-1]
    if rng.random() < 0.5:  # hue shift and saturation change (another camera's colours)
        hsv = cv2.cvtColor(np.ascontiguousarray(c), cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-6, 6)) % 180
        hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(0.65, 1.3), 0, 255)
        c = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
    c = c.astype(np.float32) / 255.0
    c = c ** rng.uniform(0.7, 1.45)  # gamma
    c = c * rng.uniform(0.6, 1.35) * rng.uniform(0.85, 1.15, 3)  # exposure, white balance
    if rng.random() < 0.6:  # uneven light: a linear gradient plus soft shading
        yy, xx = np.mgrid[0:IN_H, 0:IN_W].astype(np.float32)
        a = rng.uniform(0, 2 * np.pi)
        grad = (np.cos(a) * (xx / IN_W - 0.5) + np.sin(a) * (yy / IN_H - 0.5)) * rng.uniform(0.0, 0.7)
        c = c * (1.0 + grad + 0.2 * _low_freq(rng, (IN_H, IN_W), 4))[..., None]
    if rng.random() < 0.3:  # cloth texture: stripes
        yy, xx = np.mgrid[0:IN_H, 0:IN_W].astype(np.float32)
        a, period = rng.uniform(0, np.pi), rng.uniform(3, 10)
        stripes = np.sin((np.cos(a) * xx + np.sin(a) * yy) * 2 * np.pi / period)
        c = c * (1.0 + rng.uniform(0.05, 0.25) * stripes)[..., None]
    if rng.random() < 0.4:  # cloth texture: blotches, coloured
        c = c * (1.0 + rng.uniform(0.05, 0.2) * np.stack([_low_freq(rng, (IN_H, IN_W), 8) for _ in range(3)], -1))
    c = c + rng.normal(0, rng.uniform(0.005, 0.04), c.shape)  # sensor noise
    c = np.clip(c * 255.0, 0, 255).astype(np.float32)
    r = rng.random()
    if r < 0.25:
        k = int(rng.choice([3, 5]))
        c = cv2.GaussianBlur(c, (k, k), 0)
    elif r < 0.4:  # resolution loss (a far person, a cheap camera)
        f = rng.uniform(0.3, 0.6)
        small = cv2.resize(c, (max(4, int(IN_W * f)), max(8, int(IN_H * f))), interpolation=cv2.INTER_AREA)
        c = cv2.resize(small, (IN_W, IN_H), interpolation=cv2.INTER_LINEAR)
    elif r < 0.5:  # horizontal motion blur
        k = int(rng.integers(3, 6))
        c = cv2.filter2D(c, -1, np.full((1, k), 1.0 / k, np.float32))
    r = rng.random()
    if r < 0.2 and occluder is not None:  # someone in front: a side strip of another person
        ow = int(rng.uniform(0.2, 0.5) * IN_W)
        o = cv2.resize(occluder, (IN_W, IN_H), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        if rng.random() < 0.5:
            c[:, :ow] = o[:, IN_W - ow :]
        else:
            c[:, IN_W - ow :] = o[:, :ow]
    elif r < 0.45:  # a partial occluder (furniture, a bag) or a cut-off edge
        eh, ew = int(rng.uniform(0.15, 0.4) * IN_H), int(rng.uniform(0.3, 1.0) * IN_W)
        ey, ex = int(rng.integers(0, IN_H - eh + 1)), int(rng.integers(0, IN_W - ew + 1))
        c[ey : ey + eh, ex : ex + ew] = rng.uniform(0, 255, 3)
    return np.clip(c, 0, 255).astype(np.uint8)


def _augment_standard(crop: np.ndarray, rng: np.random.Generator, occluder: np.ndarray | None = None) -> np.ndarray:
    """Random box jitter (as a detector's), scale, flip, brightness/colour gain, blur, erasing."""
    c = _jitter_crop(crop, rng).astype(np.float32)
    if rng.random() < 0.5:
        c = c[:, ::-1]
    c = c * rng.uniform(0.7, 1.3) * rng.uniform(0.92, 1.08, 3) + rng.normal(0, 4, c.shape)
    if rng.random() < 0.2:
        c = cv2.GaussianBlur(c, (3, 3), 0)
    if rng.random() < 0.3:  # a partial occluder or a cut-off edge
        eh, ew = int(rng.uniform(0.15, 0.4) * IN_H), int(rng.uniform(0.3, 1.0) * IN_W)
        ey, ex = int(rng.integers(0, IN_H - eh + 1)), int(rng.integers(0, IN_W - ew + 1))
        c[ey : ey + eh, ex : ex + ew] = rng.uniform(0, 255, 3)
    return np.clip(c, 0, 255).astype(np.uint8)


def center_crops(crops: np.ndarray) -> np.ndarray:
    """The stored crops cut back to the plain box and resized to the network input (evaluation)."""
    H, W = crops.shape[1:3]
    my, mx = int(round(H * CONTEXT / (1 + 2 * CONTEXT))), int(round(W * CONTEXT / (1 + 2 * CONTEXT)))
    return np.stack([cv2.resize(c[my : H - my, mx : W - mx], (IN_W, IN_H), interpolation=cv2.INTER_LINEAR) for c in crops])


def build_model(dim: int = 64):
    import torch  # lazy: torch, only to train
    from torch import nn  # lazy: torch, only to train

    class ReidNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()

            def block(i: int, o: int, s: int) -> nn.Sequential:
                return nn.Sequential(nn.Conv2d(i, o, 3, s, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True))

            self.features = nn.Sequential(block(3, 16, 2), block(16, 32, 2), block(32, 48, 2), block(48, 64, 1))
            self.pool = nn.AdaptiveAvgPool2d((2, 1))
            self.fc = nn.Linear(128, dim)
            self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
            self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

        def forward(self, x):  # x: (N, 3, 64, 32) float RGB in [0, 1]
            x = (x - self.mean) / self.std
            x = self.pool(self.features(x)).flatten(1)
            x = self.fc(x)
            return nn.functional.normalize(x, dim=1)

    return ReidNet()


def _batch_hard_triplet(f, y, margin: float):
    import torch  # lazy: torch, only to train

    d = 1.0 - f @ f.t()
    same = y[:, None] == y[None, :]
    pos = torch.where(same, d, torch.full_like(d, -1.0)).max(dim=1).values
    neg = torch.where(same, torch.full_like(d, 3.0), d).min(dim=1).values
    return torch.relu(pos - neg + margin).mean()


def evaluate_embeddings(feats: np.ndarray, labels: np.ndarray, lookalike: dict[int, int]) -> dict:
    """Rank-1 (leave-one-out nearest neighbour), mean same/different distance, look-alike margin."""
    d = 1.0 - feats @ feats.T
    np.fill_diagonal(d, np.inf)
    nn_idx = np.argmin(d, axis=1)
    rank1 = float(np.mean(labels[nn_idx] == labels))
    same = labels[:, None] == labels[None, :]
    finite = np.isfinite(d)
    out = {
        "rank1": rank1,
        "same_distance": float(d[same & finite].mean()),
        "different_distance": float(d[~same & finite].mean()),
    }
    la = [(a, b) for a, b in lookalike.items() if a in set(labels.tolist()) and b in set(labels.tolist())]
    if la:
        vals = []
        for a, b in la:
            ia, ib = labels == a, labels == b
            vals.append(float(d[np.ix_(ia, ib)].mean()))
        out["lookalike_distance"] = float(np.mean(vals))
    # fraction of same-identity pairs within the tracker's re-acquire distance, and of
    # different-identity pairs outside it
    out["same_within_0.25"] = float(np.mean(d[same & finite] <= 0.25))
    out["different_beyond_0.25"] = float(np.mean(d[~same & finite] > 0.25))
    return out


def train_reid(
    out: Path = Path("models/reid.onnx"),
    seed: int = 0,
    n_ids: int = 240,
    views: int = 12,
    iterations: int = 1500,
    dim: int = 64,
    log: Callable[[str], None] = print,
    augment: str = "standard",
) -> dict:
    """Render data, train, export ONNX to ``out``; returns held-out metrics (also ``out``.json).

    ``augment``: ``standard`` (the committed model) or ``heavy`` (:func:`_augment_heavy`: better
    separation on held-out and real crops, ROC AUC 0.971 -> 0.980 on vtest.avi, but it lost a
    target once in ``eval tracking``'s 52 sequences, so it is not the default).
    """
    aug = {"standard": _augment_standard, "heavy": _augment_heavy}.get(augment)
    if aug is None:
        raise ConfigError(f"train reid: augment must be standard or heavy, not {augment!r}")
    import torch  # lazy: torch, only to train

    if n_ids < 16 or views < 2 or iterations < 1:
        raise ConfigError("train reid: need at least 16 identities, 2 views and 1 iteration")
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    n_test = max(8, n_ids // 6)
    data = render_reid_data(n_ids + n_test, views, seed, log=log)
    t_render = time.perf_counter() - t0
    train_mask = data.labels < n_ids
    tr_crops, tr_labels = data.crops[train_mask], data.labels[train_mask]
    te_crops, te_labels = data.crops[~train_mask], data.labels[~train_mask]
    by_id = {int(i): np.nonzero(tr_labels == i)[0] for i in np.unique(tr_labels)}
    ids = np.array([i for i, v in by_id.items() if len(v) >= 2])
    model = build_model(dim)
    n_cls = int(tr_labels.max()) + 1
    classifier = torch.nn.Parameter(torch.randn(n_cls, dim) * 0.01)
    opt = torch.optim.AdamW(list(model.parameters()) + [classifier], lr=3e-3, weight_decay=5e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=iterations, pct_start=0.1)
    P, K = 16, 4
    model.train()
    for it in range(iterations):
        chosen = rng.choice(ids, size=min(P, len(ids)), replace=False)
        idx = np.concatenate([rng.choice(by_id[int(i)], size=K, replace=len(by_id[int(i)]) < K) for i in chosen])
        occ = rng.integers(0, len(tr_crops), len(idx)) if augment == "heavy" else idx  # the standard draws stay as they were
        x = np.stack([aug(tr_crops[i], rng, tr_crops[o] if tr_labels[o] != tr_labels[i] else None) for i, o in zip(idx, occ)])
        xt = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255.0
        yt = torch.from_numpy(tr_labels[idx])
        f = model(xt)
        logits = 16.0 * f @ torch.nn.functional.normalize(classifier, dim=1).t()
        loss = _batch_hard_triplet(f, yt, 0.3) + torch.nn.functional.cross_entropy(logits, yt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if it % 250 == 0 or it == iterations - 1:
            log(f"reid train: iteration {it}/{iterations} loss {loss.item():.3f}")
    model.eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, IN_H, IN_W)
    torch.onnx.export(
        model, dummy, str(out), input_names=["images"], output_names=["features"],
        dynamic_axes={"images": {0: "n"}, "features": {0: "n"}}, opset_version=17, dynamo=False,
    )
    # held-out identities through the exported model, against the histogram fallback
    emb = OnnxEmbedder(out)
    test_in = center_crops(te_crops)
    feats = np.concatenate([emb.embed(c, [(0, 0, IN_W, IN_H)]) for c in test_in])
    hist = HistogramEmbedder()
    hfeats = np.concatenate([hist.embed(c, [(0, 0, IN_W, IN_H)]) for c in test_in])
    metrics = {
        "seed": seed,
        "train_identities": int(n_ids),
        "test_identities": int(n_test),
        "train_crops": int(len(tr_crops)),
        "test_crops": int(len(te_crops)),
        "iterations": iterations,
        "augment": augment,
        "render_s": round(t_render, 1),
        "total_s": round(time.perf_counter() - t0, 1),
        "model_bytes": out.stat().st_size,
        "cnn": evaluate_embeddings(feats, te_labels, data.lookalike_of),
        "histogram": evaluate_embeddings(hfeats, te_labels, data.lookalike_of),
    }
    out.with_suffix(".json").write_text(json.dumps(metrics, indent=2))
    log(f"reid: wrote {out} ({metrics['model_bytes']} bytes); held-out {json.dumps(metrics['cnn'])}")
    return metrics
