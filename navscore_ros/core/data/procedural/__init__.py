"""Procedural NAVSIM-like driving logs (ROS-free, numpy, deterministic by seed).

A *log* is 20-40 s of 10 Hz driving on a freshly built map (:mod:`.road_map`) with traffic
(:mod:`.traffic`) simulated by a driver model (:mod:`.simulate`); scenes are cut from it at 2 Hz as
NAVSIM cuts OpenScene logs (:mod:`.cutting`). Splits are by whole logs: log ``i`` of split ``X`` with
seed ``S`` is drawn from ``numpy.random.SeedSequence([S, code(X), i])``, so splits never share a log and
the same (seed, split, i) always gives the same log, scene for scene. Some logs also get a near-standstill
situation for the ego (:mod:`.starts`: a queue start at a red light or behind stopped traffic, a stop-and-go
or a creeping leader); whether, and all their numbers, come from a second stream
``SeedSequence([S, code(X), i, 1])``, so a log without one is exactly the log generated before they existed
(``config/scenes_moving_starts.yaml`` turns them off and reproduces ``bags/procedural_test``).

Entry points: :func:`generate_log`, :func:`generate_scenes` (a generator over many logs that fills a
:class:`GenerationReport`), :func:`scene_stats` in :mod:`.stats`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from .config import ConfigError, ScenesConfig, load_config
from .cutting import CutReport, Log, cut_scenes, scene_token
from .road_map import build_map
from .simulate import DT, simulate_log
from .starts import plan_starts
from .traffic import nudge_profiles, spawn_movers, spawn_pedestrians, spawn_statics

__all__ = ["ConfigError", "GenerationReport", "Log", "ScenesConfig", "generate_log", "generate_scenes",
           "load_config", "log_name", "scene_token"]

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}
EGO_START_S = 40.0
BASE_TIMESTAMP_US = 1_700_000_000_000_000


class ProceduralError(ValueError):
    """Bad arguments to the generator (unknown split, negative counts)."""


@dataclass
class GenerationReport:
    logs: int = 0
    scenes: int = 0
    skipped_no_route: int = 0


def log_name(seed: int, split: str, index: int) -> str:
    return f"proc-{split}-s{seed}-{index:05d}"


def _split_code(split: str) -> int:
    if split not in SPLIT_CODES:
        raise ProceduralError(f"unknown split {split!r}: expected one of {sorted(SPLIT_CODES)}")
    return SPLIT_CODES[split]


def generate_log(seed: int, split: str, index: int, cfg: ScenesConfig | None = None) -> Log:
    """Build and simulate log ``index`` of ``split`` for ``seed`` (deterministic)."""
    cfg = cfg or ScenesConfig()
    ss = np.random.SeedSequence([int(seed), _split_code(split), int(index)])
    rng = np.random.default_rng(ss)
    name = log_name(seed, split, index)
    duration = float(rng.uniform(*cfg.log.duration_s))
    n_steps = int(round(duration / DT)) + 1
    warmup = int(round(cfg.log.warmup_s / DT))
    v_max = cfg.map.speed_limit_mps[1] * 1.15
    length = EGO_START_S + v_max * (duration + cfg.log.warmup_s + 4.0) + cfg.scenes.centerline_ahead_m + cfg.scenes.map_radius_m
    road_map = build_map(rng, cfg.map, length, cfg.lights, float(rng.uniform(-np.pi, np.pi)))
    movers = spawn_movers(rng, road_map, cfg.traffic, cfg.driver, EGO_START_S, duration)
    statics = spawn_statics(rng, road_map, cfg.traffic)
    peds = spawn_pedestrians(rng, road_map, cfg.traffic, duration)
    nudge = nudge_profiles(road_map, statics)
    # near-standstill situations: decided and drawn from the log's own stream, so the main stream (and a
    # log that gets none of them) is exactly what it was before they existed
    starts_rng = np.random.default_rng(np.random.SeedSequence([int(seed), _split_code(split), int(index), 1]))
    movers, plan = plan_starts(starts_rng, cfg, road_map, movers, statics)
    states = simulate_log(rng, road_map, movers, statics, peds, nudge, cfg, n_steps, warmup, plan)
    n_total = len(movers) + len(peds.s) + len(statics.x)
    kinds = ["m"] * len(movers) + ["p"] * len(peds.s) + ["s"] * len(statics.x)
    counters: dict[str, int] = {}
    ids = []
    for kind in kinds:
        counters[kind] = counters.get(kind, -1) + 1
        ids.append(hashlib.sha1(f"{name}/{kind}{counters[kind]}".encode()).hexdigest()[:16])
    mover_ids = ids[1:len(movers)]
    track_ids = tuple(mover_ids + ids[len(movers):])
    assert len(track_ids) == n_total - 1
    # distinct per log, and < 2^31 s so it fits a ROS header stamp (int32 seconds)
    start_us = BASE_TIMESTAMP_US + int(ss.generate_state(1, np.uint32)[0] % 300_000_000) * 1_000_000
    return Log(name, split, int(seed), start_us, road_map, states, statics, peds, movers.kind,
               np.stack([movers.length, movers.width, movers.height], axis=1), track_ids, plan)


def generate_scenes(split: str, n_logs: int, seed: int, cfg: ScenesConfig | None = None,
                    report: GenerationReport | None = None, first_log: int = 0, progress: bool = False) -> Iterator:
    """Scenes of logs ``first_log .. first_log + n_logs - 1`` of ``split``, log by log, in time order."""
    cfg = cfg or ScenesConfig()
    _split_code(split)
    if n_logs < 0:
        raise ProceduralError(f"--logs must be >= 0, got {n_logs}")
    report = report if report is not None else GenerationReport()
    indices = range(first_log, first_log + n_logs)
    if progress:
        indices = tqdm(indices, desc=f"logs ({split})", unit="log")
    for i in indices:
        log = generate_log(seed, split, i, cfg)
        cut = CutReport()
        yield from cut_scenes(log, cfg.scenes, cut)
        report.logs += 1
        report.scenes += cut.scenes
        report.skipped_no_route += cut.skipped_no_route
