"""EP (ego progress): raw progress along the route centerline and its normalisations (spec §4 EP).

EP normalisation is the metric's only cross-proposal step. :func:`ego_progress` normalises each candidate
against {reference, that candidate} only (NAVSIM scores one agent trajectory in a batch with the
reference), never against the rest of the pool; :func:`batch_ego_progress` is the batch-wide variant
that PDM-Closed uses to pick its proposal.
"""

from __future__ import annotations

import numpy as np
import shapely

from navscore_ros.core.backend import DEFAULT_BACKEND, Backend
from navscore_ros.core.geometry import CERTIFICATE_MAX_COORD
from navscore_ros.core.metric.areas import EgoAreas
from navscore_ros.core.metric.config import DEFAULT_CONFIG, EPDMSConfig
from navscore_ros.core.metric.maps import SceneMaps


def raw_progress(maps: SceneMaps, ego: EgoAreas, backend: Backend = DEFAULT_BACKEND) -> np.ndarray:
    """max(0, projection of the last centre - projection of the first) along the centerline [m].

    Projections in numpy (``Polyline.locate``; equal to shapely's ``line_locate_point`` up to rounding, and
    EP is a continuous score) for centerlines within 1e5 m, else with shapely. Simulated proposals all
    start at the same state, so a first centre shared by every proposal is projected once. ``backend``:
    the projection's kernel or its numpy baseline (the same bits)."""
    first, last = ego.centers[:, 0], ego.centers[:, -1]
    if (first == first[0]).all():
        first = first[:1]
    xy = np.concatenate([first, last])
    if max(np.abs(maps.centerline).max(), np.abs(xy).max()) < CERTIFICATE_MAX_COORD:
        proj = maps.polyline.locate(xy, backend)
    else:
        proj = shapely.line_locate_point(maps.centerline_geom, shapely.points(xy))
    start, end = proj[: len(first)], proj[len(first):]
    return np.maximum(0.0, end - start)


def ego_progress(progress: np.ndarray, mask: np.ndarray, reference_masked: float | None,
                 config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """EP of each candidate normalised against {reference, that candidate} only.

    progress, mask: (N,) raw progress and the candidate's masking product (v2: NC*DAC*DDC*TLC;
    v1: NC*DAC). reference_masked: the reference's masked progress (None: no reference, i.e. the
    candidate is scored alone, as NAVSIM scores the human). D_i = max(reference_masked, own masked).
    """
    own = progress * mask
    denom = own if reference_masked is None else np.maximum(own, reference_masked)
    numer = progress if config.ep_variant == "v2" else own
    with np.errstate(invalid="ignore", divide="ignore"):
        ep = np.clip(numer / denom, 0.0, 1.0)
    big = denom > config.progress_threshold
    fallback = np.ones_like(progress) if config.ep_variant == "v2" else np.where(mask == 0, 0.0, 1.0)
    return np.where(big, ep, fallback)


def batch_ego_progress(progress: np.ndarray, mask: np.ndarray, config: EPDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """NAVSIM's batch-wide EP (every proposal normalised by the batch's best masked progress)."""
    own = progress * mask
    denom = own.max() if len(own) else 0.0
    numer = progress if config.ep_variant == "v2" else own
    if denom > config.progress_threshold:
        return np.clip(numer / denom, 0.0, 1.0)
    return np.ones_like(progress) if config.ep_variant == "v2" else np.where(mask == 0, 0.0, 1.0)
