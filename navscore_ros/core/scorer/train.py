"""Training the scorer (paper §3.2 and §5.1): one loop, readable in one sitting.

- Data: a training and a validation :class:`~navscore_ros.core.scorer.dataset.ScorerData` (whole logs,
  never the test logs). A training *example* is one scene: its planner pool (N rows) plus the extra rows
  of the selected ``sources`` (designed rungs or random samples), padded per batch with masks. Extra rows
  supervise only the components in ``extra_heads`` (default all nine); their other labels are masked.
- Loss: eq. (focal)/(loss) (``loss.scorer_loss``), all lambda_j = 1.
- Optimiser: AdamW, linear warm-up then cosine decay to ``lr * min_lr_ratio`` over all steps; gradient
  clipping. Deterministic by seed (torch and numpy generators; CPU; scenes shuffled per epoch).
- Checkpoint selection: after every epoch the scorer re-ranks the *validation pools* (planner candidates
  only, as at deployment) and the epoch with the best **realised** EPDMS of its picks (EC from its own
  previous picks, ``evaluate.evaluate``) is kept (the earliest on ties). A scorer with ``exact``
  components (``scorer/exact.py``) is validated deployed with them, as ``scorer_node`` deploys it.
- ``learn``: the components whose heads are trained (default all nine); the others' labels are masked,
  for components the deployment computes exactly (e.g. ``learn: [NC, TTC, TLC, EP]`` with ``exact: [DAC,
  DDC, LK, HC, EC]``: only what depends on other agents' futures is learned).
- Outputs: ``<out>.pt`` (``model.save_scorer``), ``<out>.json`` (command, config, seed, dataset manifest
  hashes, metric version, per-epoch history, the selected epoch) and ``<out>.epochs.csv``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from navscore_ros.core.metric import SUBSCORES, EPDMSConfig
from navscore_ros.core.scorer.evaluate import evaluate, scorer_predictions
from navscore_ros.core.scorer.exact import check_exact
from navscore_ros.core.scorer.loss import scorer_loss
from navscore_ros.core.scorer.model import Scorer, ScorerConfig, context_mask, save_scorer
from navscore_ros.foundation.config import check_keys
from navscore_ros.foundation.files import write_atomic


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (``config/scorer/<name>.yaml``, key ``scorer``)."""

    planner: str
    train: str  # dataset directory (navscore dataset build ...)
    val: str
    sources: tuple[str, ...] = ()  # extra rows: () = plain scorer; e.g. (lateral, longitudinal) = design
    extra_heads: tuple[str, ...] = SUBSCORES  # components the extra rows supervise
    learn: tuple[str, ...] = SUBSCORES  # components whose heads are trained at all (pool and extra rows)
    exact: tuple[str, ...] = ()  # components computed exactly at deployment (scorer/exact.py)
    model: dict = field(default_factory=dict)  # ScorerConfig fields except context_dim
    epochs: int = 20
    batch_scenes: int = 32
    lr: float = 1e-3
    min_lr_ratio: float = 0.05
    warmup_fraction: float = 0.05
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    composition: str = "epdms"
    max_train_scenes: int = 0  # 0 = all; else the first N scenes of the training set (for smoke runs)
    threads: int = 2
    device: str = "cpu"

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        check_keys(d, TrainConfig, "scorer config")
        d = dict(d)
        for k in ("sources", "extra_heads", "learn", "exact"):
            if k in d:
                d[k] = tuple(d[k] or ())
        for k in ("extra_heads", "learn"):
            bad = [h for h in d.get(k, ()) if h not in SUBSCORES]
            if bad:
                raise ValueError(f"scorer config: {k} {bad} are not EPDMS components ({', '.join(SUBSCORES)})")
        if "exact" in d:
            d["exact"] = check_exact(d["exact"])
        unlearned = [k for k in SUBSCORES if k not in d.get("learn", SUBSCORES) and k not in d.get("exact", ())]
        if unlearned:
            raise ValueError(f"scorer config: {unlearned} are neither learned nor exact: nothing would score them")
        return TrainConfig(**d)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("sources", "extra_heads", "learn", "exact"):
            d[k] = list(getattr(self, k))
        return d


@dataclass
class TrainResult:
    model: Scorer
    config: ScorerConfig
    best_epoch: int
    best_val_epdms: float
    history: list[dict]
    meta: dict


class SceneBatches:
    """Training examples: per scene the pool rows plus its extra rows, assembled into padded batches."""

    def __init__(self, data, extra_heads: tuple[str, ...], learn: tuple[str, ...] = SUBSCORES):
        self.data = data
        self.n = data.pool_traj.shape[1]
        order = np.argsort(data.extra_scene, kind="stable")
        self.extra_order = order
        self.extra_start = np.searchsorted(data.extra_scene[order], np.arange(data.num_scenes), side="left")
        self.extra_end = np.searchsorted(data.extra_scene[order], np.arange(data.num_scenes), side="right")
        labels = data.extra_labels.astype(np.float32).copy()
        off = [j for j, k in enumerate(SUBSCORES) if k not in extra_heads or k not in learn]
        labels[:, off] = np.nan
        self.extra_labels = labels
        self.unlearned = [j for j, k in enumerate(SUBSCORES) if k not in learn]

    def rows(self) -> int:
        return int(self.data.num_scenes * self.n + len(self.extra_order))

    def batch(self, scenes: np.ndarray) -> dict[str, torch.Tensor]:
        d, n = self.data, self.n
        counts = self.extra_end[scenes] - self.extra_start[scenes]
        r = n + int(counts.max(initial=0))
        b = len(scenes)
        traj = np.zeros((b, r, 8, 3), np.float32)
        labels = np.full((b, r, len(SUBSCORES)), np.nan, np.float32)
        mask = np.zeros((b, r), bool)
        traj[:, :n] = d.pool_traj[scenes]
        labels[:, :n] = d.pool_labels[scenes]
        labels[:, :n, self.unlearned] = np.nan
        mask[:, :n] = True
        for i, s in enumerate(scenes):
            idx = self.extra_order[self.extra_start[s]:self.extra_end[s]]
            traj[i, n:n + len(idx)] = d.extra_traj[idx]
            labels[i, n:n + len(idx)] = self.extra_labels[idx]
            mask[i, n:n + len(idx)] = True
        ctx = torch.from_numpy(d.context[scenes].astype(np.float32))
        return {"traj": torch.from_numpy(traj), "labels": torch.from_numpy(labels), "mask": torch.from_numpy(mask),
                "context": ctx, "context_mask": context_mask(ctx)}


def model_config(model: dict, context_dim: int) -> ScorerConfig:
    """The ScorerConfig of a training config's ``model`` mapping; ``width: context`` = the context width
    (the paper's configuration)."""
    model = dict(model)
    if model.get("width") == "context":
        model["width"] = context_dim
    return ScorerConfig(context_dim=context_dim, **model)


def normalisation(data) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (24,) of the flattened training trajectories (pool and extra rows together)."""
    flat = np.concatenate([data.pool_traj.reshape(-1, 24), data.extra_traj.reshape(-1, 24)]).astype(np.float64)
    return flat.mean(0), flat.std(0)


def lr_at(step: int, total: int, cfg: TrainConfig) -> float:
    warm = max(1, int(round(cfg.warmup_fraction * total)))
    if step < warm:
        return cfg.lr * (step + 1) / warm
    t = (step - warm) / max(1, total - warm)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def validate(model: Scorer, val, composition: str, device, exact: tuple[str, ...] = ()) -> dict:
    ev = evaluate(val, scorer_predictions(model, val, device=device), composition, exact)
    return ev.summary()


@dataclass
class _Loop:
    """The training state: model, optimiser, batches, the schedule's length, the shuffling generator and
    the optimiser steps taken so far."""

    model: Scorer
    mcfg: ScorerConfig
    opt: torch.optim.Optimizer
    batches: SceneBatches
    rng: np.random.Generator
    steps_per_epoch: int
    total_steps: int
    device: torch.device
    step: int = 0


@dataclass
class _Best:
    """The epoch kept so far: the best realised val EPDMS (the earliest on ties) and its weights."""

    val_epdms: float = -math.inf
    epoch: int = -1
    state: dict | None = None

    def offer(self, row: dict, model: Scorer) -> None:
        if row["val_epdms"] > self.val_epdms:
            self.val_epdms, self.epoch, self.state = row["val_epdms"], row["epoch"], copy.deepcopy(model.state_dict())


def _checked_train(train, val, cfg: TrainConfig):
    """The training data to use (the first ``max_train_scenes`` scenes when set), or ValueError for data of
    another planner or an empty set."""
    if train.planner != cfg.planner or val.planner != cfg.planner:
        raise ValueError(f"scorer config is for planner {cfg.planner!r}, but the datasets hold "
                         f"{train.planner!r} (train) and {val.planner!r} (val)")
    if train.num_scenes == 0 or val.num_scenes == 0:
        raise ValueError(f"empty dataset: {train.num_scenes} training and {val.num_scenes} validation scenes")
    if cfg.max_train_scenes:
        train = train.subset(np.arange(min(cfg.max_train_scenes, train.num_scenes)))
    return train


def _setup(train, cfg: TrainConfig, device) -> _Loop:
    """Seed, model (normalised on the training trajectories), optimiser and batches: deterministic by seed."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    mcfg = model_config(cfg.model, int(train.context.shape[-1]))
    model = Scorer(mcfg)
    model.set_normalisation(*normalisation(train))
    model.to(device)
    batches = SceneBatches(train, cfg.extra_heads, cfg.learn)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(train.num_scenes / cfg.batch_scenes)
    return _Loop(model, mcfg, opt, batches, rng, steps_per_epoch, steps_per_epoch * cfg.epochs, device)


def _train_step(loop: _Loop, scenes: np.ndarray, cfg: TrainConfig) -> tuple[float, dict[str, float]]:
    """One optimiser step on the given scenes at the scheduled learning rate; (loss, loss per component)."""
    b = {k: v.to(loop.device) for k, v in loop.batches.batch(scenes).items()}
    for g in loop.opt.param_groups:
        g["lr"] = lr_at(loop.step, loop.total_steps, cfg)
    logits = loop.model(b["traj"], b["mask"], b["context"], b["context_mask"])
    loss, parts = scorer_loss(logits, b["labels"], b["mask"])
    loop.opt.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip:
        torch.nn.utils.clip_grad_norm_(loop.model.parameters(), cfg.grad_clip)
    loop.opt.step()
    loop.step += 1
    return float(loss.detach()), {k: float(parts[k]) for k in SUBSCORES}


def _train_epoch(loop: _Loop, num_scenes: int, cfg: TrainConfig, epoch: int, progress: bool) -> dict[str, float]:
    """One pass over the training scenes in a fresh random order: the mean loss and mean loss per component."""
    loop.model.train()
    order = loop.rng.permutation(num_scenes)
    sums = dict.fromkeys(SUBSCORES, 0.0)
    total_loss = 0.0
    bar = tqdm(range(loop.steps_per_epoch), desc=f"{cfg.planner} epoch {epoch + 1}/{cfg.epochs}", unit="batch",
               disable=not progress, leave=False)
    for i in bar:
        loss, parts = _train_step(loop, order[i * cfg.batch_scenes:(i + 1) * cfg.batch_scenes], cfg)
        total_loss += loss
        for k in SUBSCORES:
            sums[k] += parts[k]
        bar.set_postfix(loss=f"{loss:.4f}")
    n = loop.steps_per_epoch
    return {"loss": total_loss / n, **{f"loss_{k}": sums[k] / n for k in SUBSCORES}}


def _epoch_row(epoch: int, loop: _Loop, cfg: TrainConfig, losses: dict[str, float], v: dict, train_s: float,
               t0: float) -> dict:
    """The history row of an epoch: learning rate, training losses, the validation summary, throughput."""
    return {"epoch": epoch + 1, "lr": lr_at(loop.step - 1, loop.total_steps, cfg), **losses,
            "val_epdms": v["scorer"]["EPDMS"], "val_own_pick_epdms": v["own_pick"]["EPDMS"],
            "val_best_of_n_epdms": v["best_of_n"]["EPDMS"], "val_gap_closed": v["gap_closed"],
            "val_fail_NC": v["scorer"]["fail_NC"], "val_fail_DAC": v["scorer"]["fail_DAC"],
            "train_rows_per_s": loop.batches.rows() / train_s, "seconds": time.perf_counter() - t0}


def _print_epoch(row: dict) -> None:
    tqdm.write(f"epoch {row['epoch']}: loss {row['loss']:.4f}  val EPDMS {row['val_epdms']:.4f} "
               f"(own pick {row['val_own_pick_epdms']:.4f}, best-of-N {row['val_best_of_n_epdms']:.4f})  "
               f"{row['train_rows_per_s']:.0f} rows/s")


def _threads(threads: int):
    """torch and the BLAS / OpenMP pools on ``threads`` threads for the block, restored after (0: as they are)."""
    from navscore_ros.foundation.compute import cpu_threads

    return cpu_threads(threads) if threads else contextlib.nullcontext()


def train_scorer(train, val, cfg: TrainConfig, out: str | Path | None = None, progress: bool = True,
                 command: str = "") -> TrainResult:
    """Train one scorer on ``train`` and select its epoch on ``val``; write ``out`` (.pt/.json/.epochs.csv).

    Setup, then per epoch: one pass over the training scenes, validation (the scorer deployed on the val
    pools), the epoch kept when its realised val EPDMS is the best so far; the kept weights are returned."""
    from navscore_ros.foundation.compute import pick_device

    train = _checked_train(train, val, cfg)
    device = pick_device(cfg.device)
    history: list[dict] = []
    best = _Best()
    with _threads(cfg.threads):
        loop = _setup(train, cfg, device)
        t_start = time.perf_counter()
        for epoch in range(cfg.epochs):
            t0 = time.perf_counter()
            losses = _train_epoch(loop, train.num_scenes, cfg, epoch, progress)
            train_s = time.perf_counter() - t0
            v = validate(loop.model, val, cfg.composition, device, cfg.exact)
            history.append(row := _epoch_row(epoch, loop, cfg, losses, v, train_s, t0))
            if progress:
                _print_epoch(row)
            best.offer(row, loop.model)
    model = loop.model
    model.load_state_dict(best.state)
    model.cpu()
    meta = _meta(cfg, loop, train, val, best, history, command, time.perf_counter() - t_start)
    if out is not None:
        write_outputs(out, model, loop.mcfg, meta)
    return TrainResult(model, loop.mcfg, best.epoch, best.val_epdms, history, meta)


def _meta(cfg: TrainConfig, loop: _Loop, train, val, best: _Best, history: list[dict], command: str,
          seconds: float) -> dict:
    """The run's record (the checkpoint's meta and the ``.json`` sidecar)."""
    return {
        "planner": cfg.planner,
        "context_dim": loop.mcfg.context_dim,
        "num_proposals": int(train.pool_traj.shape[1]),
        "sources": list(cfg.sources),
        "composition": cfg.composition,
        "learn": list(cfg.learn),
        "exact": list(cfg.exact),
        "command": command,
        "config": cfg.to_dict(),
        "model": loop.mcfg.to_dict(),
        "seed": cfg.seed,
        "metric_version": EPDMSConfig().metric_version,
        "train_dataset": {"path": cfg.train, "fingerprint": dataset_fingerprint(train.manifest),
                          "scenes": train.num_scenes, "rows": loop.batches.rows()},
        "val_dataset": {"path": cfg.val, "fingerprint": dataset_fingerprint(val.manifest), "scenes": val.num_scenes},
        "train_logs": train.logs(),  # every log it was trained on (navscore eval warns on a bag holding one)
        "val_logs": val.logs(),
        "best_epoch": best.epoch,
        "best_val_epdms": best.val_epdms,
        "train_seconds": seconds,
        "num_parameters": loop.model.num_parameters(),
        "epochs": history,
    }


def dataset_fingerprint(manifest: dict) -> str:
    """sha256 of what a dataset holds: format, planner, design and every shard's build key and file sha256
    (not where it lives or which command built it), so a copy or a rebuild of the same data matches."""
    shards = sorted((e.get("log", ""), e.get("key", ""), e.get("sha256", "")) for e in manifest.get("shards", []))
    what = {k: manifest.get(k) for k in ("format", "planner", "design")} | {"shards": shards}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def write_outputs(out: str | Path, model: Scorer, mcfg: ScorerConfig, meta: dict) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = json.loads(json.dumps(meta, default=_json_default))
    save_scorer(out, model, mcfg, meta)
    text = json.dumps(meta, indent=2) + "\n"  # as always written (NaN kept as NaN: not write_json's null)
    write_atomic(out.with_suffix(".json"), lambda f: f.write(text), "w")
    history = meta["epochs"]
    if history:
        write_atomic(out.with_suffix(".epochs.csv"), lambda f: _write_csv(f, history), "w", newline="")
    return out


def _write_csv(f, rows: list[dict]) -> None:
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    return str(x)
