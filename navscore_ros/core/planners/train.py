"""Imitation training of the built-in planners, readable in one sitting.

1. featurise every training scene once (numpy) and stack the human trajectories (S, 8, 3);
2. fit the anchors: k-means of the human trajectories (x, y and heading x ``HEADING_WEIGHT``), K = N,
   expressed in the anchor frame (``cfg.anchor_frame``: by default, pose by pose, in the local frame of
   the route rollout, i.e. as along-route / lateral / heading offsets from driving the route at the
   current speed); each cluster also gives its per-pose std
   (mf8's mixture components);
3. AdamW with a linear warm-up + cosine decay, ``epochs`` passes over shuffled mini-batches; fresh
   standard-normal generation noise for every sample of every batch (a seeded torch.Generator);
4. report: loss per epoch, and with the inference noise (seeded from the scene tokens) the pools'
   minADE (best of N), the own pick's ADE (argmax confidence) and how often the pick is the best mode.

Everything is seeded (``cfg.seed``): the same scenes and config give the same checkpoint on the same
machine and torch build.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from tqdm import tqdm

from navscore_ros.core.planners.config import PlannerConfig
from navscore_ros.core.planners.encoder import features_to_tensors
from navscore_ros.core.planners.features import SceneFeatures, anchor_frame_poses, featurize, to_local
from navscore_ros.core.planners.learned import LearnedPlanner, build_model
from navscore_ros.core.scene import Scene

HEADING_WEIGHT = 5.0  # metres per radian in the k-means distance
MIN_ANCHOR_STD = 0.05  # floor of a mixture component's per-pose std [m | rad]


def featurize_training_set(scenes: Sequence[Scene], cfg: PlannerConfig, chunk: int = 512):
    """Features, human trajectories (S, 8, 3) and tokens of the scenes that have a human trajectory."""
    usable = [s for s in scenes if s.human_trajectory is not None]
    if not usable:
        raise ValueError("train-planner: no scene with a human trajectory to imitate")
    feats = SceneFeatures.concatenate([featurize(usable[i:i + chunk], cfg.features) for i in range(0, len(usable), chunk)])
    humans = np.stack([s.human_trajectory for s in usable]).astype(np.float32)
    return feats, humans, [s.token for s in usable]


def data_hash(feats: SceneFeatures, humans: np.ndarray, tokens: Sequence[str]) -> str:
    """sha256 of the training tensors (tokens, features, human trajectories, in scene order)."""
    h = hashlib.sha256()
    h.update("\n".join(tokens).encode())
    for arr in (*feats.arrays().values(), humans):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def fit_anchors(humans: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """k-means anchors (k, 8, 3) of human trajectories (S, 8, 3) and each cluster's per-pose std."""
    if len(humans) < k:
        raise ValueError(f"train-planner: {len(humans)} human trajectories cannot make {k} anchors")
    x = humans.astype(np.float64).copy()
    x[..., 2] *= HEADING_WEIGHT
    flat = x.reshape(len(x), -1)
    _, labels = kmeans2(flat, k, iter=50, minit="++", seed=np.random.default_rng(seed), missing="raise")
    means = np.zeros((k, *humans.shape[1:]))
    std = np.full((k, *humans.shape[1:]), MIN_ANCHOR_STD)
    for c in range(k):
        members = humans[labels == c].astype(np.float64)
        means[c] = members.mean(0)
        if len(members) > 1:
            std[c] = np.maximum(members.std(0), MIN_ANCHOR_STD)
    # order the anchors by their final forward position (a stable, readable order: slow -> fast)
    order = np.lexsort((means[:, -1, 1], means[:, -1, 0]))
    return means[order].astype(np.float32), std[order].astype(np.float32)


def pool_quality(trajectories: np.ndarray, scores: np.ndarray, humans: np.ndarray) -> dict[str, float]:
    """ADE-based pool statistics against the human trajectories (B, 8, 3)."""
    ade = np.linalg.norm(trajectories[..., :2] - humans[:, None, :, :2], axis=-1).mean(-1)  # (B, N)
    pick = scores.argmax(1)
    rows = np.arange(len(ade))
    return {
        "min_ade_m": float(ade.min(1).mean()),
        "pick_ade_m": float(ade[rows, pick].mean()),
        "pick_is_best_mode": float((pick == ade.argmin(1)).mean()),
        "mean_ade_m": float(ade.mean()),
    }


def train_planner(scenes: Sequence[Scene], cfg: PlannerConfig, device: str | torch.device = "cpu",
                  log: Callable[[str], None] = print, progress: bool = False):
    """Train ``cfg.profile`` on ``scenes`` -> (LearnedPlanner, stats dict for the sidecar). ``progress``: a
    tqdm bar over the batches on stderr (pass ``log=tqdm.write`` with it so lines do not break the bar)."""
    t_start = time.perf_counter()
    device = torch.device(device)
    feats, humans, tokens = featurize_training_set(scenes, cfg)
    t_feat = time.perf_counter() - t_start
    frame = anchor_frame_poses(feats, cfg.features, cfg.anchor_frame)
    anchors, anchor_std = fit_anchors(to_local(frame, humans.astype(np.float64)), cfg.num_proposals, cfg.seed)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, anchors, anchor_std if cfg.profile == "mf8" else None).to(device)
    n_params = sum(p.numel() for p in model.parameters())
    log(f"train-planner {cfg.profile}: {len(tokens)} scenes, {n_params} parameters, "
        f"features in {t_feat:.1f}s, device {device}")

    tensors = features_to_tensors(feats, device)
    human_t = torch.from_numpy(humans).to(device)
    s = len(tokens)
    steps_per_epoch = max(1, math.ceil(s / cfg.batch_size))
    total = cfg.epochs * steps_per_epoch
    warmup = max(1, total // 20)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: min(1.0, (i + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(i, total) / total)))
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    model.train()
    bar = tqdm(total=total, desc=f"train {cfg.profile}", unit="batch", file=sys.stderr, disable=not progress)
    for epoch in range(cfg.epochs):
        perm = torch.randperm(s, generator=gen)
        sums = {"loss": 0.0, "reg": 0.0, "soft": 0.0, "cls": 0.0, "reverse": 0.0}
        for i in range(steps_per_epoch):
            idx = perm[i * cfg.batch_size:(i + 1) * cfg.batch_size].to(device)
            batch = {k: v[idx] for k, v in tensors.items()}
            noise = torch.randn(model.noise_shape(len(idx)), generator=gen).to(device)
            loss, parts, _, _ = model.loss(batch, noise, human_t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            sums["loss"] += loss.item()
            for key, value in parts.items():
                sums[key] += value
            bar.update(1)
        row = {k: v / steps_per_epoch for k, v in sums.items()}
        history.append(row)
        log(f"  epoch {epoch + 1}/{cfg.epochs}: loss {row['loss']:.4f} (reg {row['reg']:.4f}, soft {row['soft']:.4f}, "
            f"cls {row['cls']:.4f}, reverse {row['reverse']:.4f})  {time.perf_counter() - t_start:.0f}s")

    bar.close()
    planner = LearnedPlanner(model, cfg, device)
    trajs, scores = [], []
    for i in range(0, s, 512):
        t, sc, _ = planner.infer(feats.take(slice(i, i + 512)), tokens[i:i + 512])
        trajs.append(t)
        scores.append(sc)
    quality = pool_quality(np.concatenate(trajs), np.concatenate(scores), humans)
    log("  train pools: " + ", ".join(f"{k} {v:.3f}" for k, v in quality.items()))
    stats = {
        "num_scenes": s,
        "num_parameters": n_params,
        "data_hash": data_hash(feats, humans, tokens),
        "epochs": history,
        "final_loss": history[-1]["loss"] if history else float("nan"),
        "train_pool_quality": quality,
        "train_seconds": round(time.perf_counter() - t_start, 1),
        "torch_version": str(torch.__version__),
    }
    return planner, stats
