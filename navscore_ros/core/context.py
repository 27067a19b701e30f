"""``SceneContext``: everything about one scene that labeling and rung generation reuse, built once.

Labeling a pool needs, besides the candidates themselves, things that depend on the scene only: the
metric's map tests and track tables (:class:`~navscore_ros.core.metric.SceneMaps`, including the one
drivable-area representation that DAC and the lateral rung margin share), the PDM-Closed reference
trajectory that normalises EP, and the simulated reference and human trajectories with their metrics
(EP normaliser and human filter). A :class:`SceneContext` holds all of them for one scene and one
:class:`~navscore_ros.core.metric.EPDMSConfig`.

It is explicit state: built by :meth:`SceneContext.build`, immutable afterwards (numpy arrays are not
written; the drivable area's union is computed on first use), picklable (a process pool or a Ray worker
receives it whole instead of rebuilding hidden caches). ``labeling.label`` and ``rungs.generate_rungs``
accept a Scene or a SceneContext; a caller that labels several pools of one scene (pool + rungs, many
planners, a benchmark) builds the context once and passes it. No module keeps a cache of contexts; the
only cache is the reference planner's optional on-disk one (``reference.reference_trajectory``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from navscore_ros.core import reference as reference_planner
from navscore_ros.core import sim
from navscore_ros.core.metric import (
    DEFAULT_CONFIG,
    DrivableArea,
    EPDMSConfig,
    ProposalMetrics,
    SceneMaps,
    build_scene_maps,
    proposal_metrics,
)
from navscore_ros.core.scene import SIM_STEPS, Scene, SceneValidationError


def _check_reference(token: str, reference) -> np.ndarray:
    try:
        ref = np.asarray(reference, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SceneValidationError(token, "reference", f"cannot be read as float64: {exc}") from None
    if ref.shape != (SIM_STEPS, 3):
        raise SceneValidationError(token, "reference", f"shape {ref.shape}, expected ({SIM_STEPS}, 3) ego-frame poses")
    if not np.all(np.isfinite(ref)):
        raise SceneValidationError(token, "reference", "non-finite pose (NaN or inf)")
    return ref


@dataclass(frozen=True)
class SceneContext:
    """One scene's reusable labeling state (see the module doc).

    reference: (41, 3) ego-frame poses of the EP reference at 0.1 s (index 0 = t0).
    reference_states / human_states: their simulated states (41, 11); ``human_states`` is None when the
        scene has no human trajectory or the config switches the human filter off.
    reference_metrics / human_metrics: :func:`~navscore_ros.core.metric.proposal_metrics` of them.
    """

    scene: Scene
    maps: SceneMaps
    reference: np.ndarray
    reference_states: np.ndarray
    human_states: np.ndarray | None
    reference_metrics: ProposalMetrics
    human_metrics: ProposalMetrics | None

    @staticmethod
    def build(scene: Scene, *, config: EPDMSConfig = DEFAULT_CONFIG, reference: np.ndarray | None = None,
              cache_dir: str | os.PathLike | None = None) -> SceneContext:
        """Build the context of ``scene`` for ``config``.

        reference: (41, 3) reference poses to use instead of the PDM-Closed reference planner's
            (``reference.reference_trajectory``, on-disk cached in ``cache_dir`` / ``$NAVSCORE_CACHE``).
        """
        maps = build_scene_maps(scene, config)
        if reference is None:
            reference = reference_planner.reference_trajectory(scene, maps, cache_dir=cache_dir)
        ref = _check_reference(scene.token, reference)
        # reference and human in one simulator call (rows never interact), apart from any candidates
        human = scene.human_trajectory if config.human_filter else None
        parts = [ref[None]] + ([sim.reference_poses(human[None], token=scene.token)] if human is not None else [])
        states = sim.simulate_poses(np.concatenate(parts, axis=0), scene.ego.velocity, scene.ego.acceleration,
                                    token=scene.token)
        human_states = states[1] if human is not None else None
        return SceneContext(scene, maps, ref, states[0], human_states, proposal_metrics(maps, states[0][None]),
                            None if human_states is None else proposal_metrics(maps, human_states[None]))

    @staticmethod
    def of(subject: Scene | SceneContext, config: EPDMSConfig | None = None) -> SceneContext:
        """``subject`` itself when it is a context (its config must be ``config``, if given), else the
        context built for the scene with ``config`` (default config when None)."""
        if isinstance(subject, SceneContext):
            if config is not None and config != subject.config:
                raise ValueError(f"scene {subject.token!r}: the SceneContext was built for metric "
                                 f"{subject.config.metric_version}, not {config.metric_version}: "
                                 "build one with that config")
            return subject
        if not isinstance(subject, Scene):
            raise TypeError(f"expected a Scene or a SceneContext, got {type(subject).__name__}")
        return SceneContext.build(subject, config=DEFAULT_CONFIG if config is None else config)

    @property
    def token(self) -> str:
        return self.scene.token

    @property
    def config(self) -> EPDMSConfig:
        return self.maps.config

    @property
    def drivable(self) -> DrivableArea:
        return self.maps.drivable
