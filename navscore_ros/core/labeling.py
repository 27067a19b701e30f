"""``label``: the single entry point that turns a scene and a candidate pool into EPDMS labels.

Dataset building, evaluation, the rung generator and the labeler node all call :func:`label`, so
training labels use exactly the evaluation semantics (same EP rule, same human filter, same metric
version).

What it does (NAVSIM v2.2 one-stage scoring, ``spec/epdms_navsim.md`` §1-5):

1. validates the pool with ``scene.validate_trajectories`` (errors name the candidate index);
2. simulates the candidates in one batched ``sim.simulate_poses`` call. The reference (EP normaliser)
   and the human trajectory (human filter) are simulated and scored once per scene, in the
   :class:`~navscore_ros.core.context.SceneContext`; simulator and metric rows never interact, so each
   candidate gets exactly what NAVSIM's per-candidate batch [reference, candidate] gives it;
3. scores everything with :func:`navscore_ros.core.metric.score`: every candidate's EP is normalised
   against {reference, that candidate} only, never against the rest of the pool.

Pass a ``SceneContext`` (``SceneContext.build(scene)``) when labeling several pools of one scene; a
plain Scene builds its context for the one call. :func:`score_states` scores states simulated elsewhere
(the golden tests feed it NAVSIM's own).
"""

from __future__ import annotations

import numpy as np

from navscore_ros.core import sim
from navscore_ros.core.context import SceneContext
from navscore_ros.core.metric import (
    DEFAULT_CONFIG,
    SUBSCORES,
    EPDMSConfig,
    Labels,
    build_scene_maps,
    check_states,
    proposal_metrics,
    score,
)
from navscore_ros.core.scene import Scene, SceneValidationError, validate_trajectories

__all__ = ["SUBSCORES", "EPDMSConfig", "Labels", "SceneContext", "label", "score_states"]


def label(subject: Scene | SceneContext, trajectories, *, previous=None, reference=None,
          config: EPDMSConfig | None = None) -> Labels:
    """EPDMS labels of a candidate pool, NAVSIM v2.2 semantics (post-#151 by default).

    subject: the scene (ego frame at t0), or its SceneContext. trajectories: (N, 8, 3) ego-frame poses
        at 0.5 s.
    previous: the previous frame's simulated states, (N, 41, 11) paired by index or (41, 11) for all
        candidates, for EC; None -> EC is NaN and EPDMS uses the /14 form.
    reference: (41, 3) ego-frame poses of the EP reference at 0.1 s (index 0 = t0), for a Scene only
        (a context already holds its reference); None -> the PDM-Closed reference planner's.
    config: scoring options (default: the context's, else ``DEFAULT_CONFIG``); ``Labels.metric_version``
        records them. A context built for another config is an error.

    Raises SceneValidationError naming the scene and the candidate index for NaN/inf poses or wrong
    shapes, and for an empty pool. Nothing is silently skipped.
    """
    if reference is not None:
        if isinstance(subject, SceneContext):
            raise ValueError(f"scene {subject.token!r}: a SceneContext holds its reference; build it with "
                             "SceneContext.build(scene, reference=...) instead of passing one to label()")
        ctx = SceneContext.build(subject, config=DEFAULT_CONFIG if config is None else config, reference=reference)
    else:
        ctx = SceneContext.of(subject, config)
    token = ctx.token
    trajs = validate_trajectories(token, trajectories)
    if len(trajs) == 0:
        raise SceneValidationError(token, "trajectories", "empty pool")
    states = sim.simulate_poses(sim.reference_poses(trajs, token=token), ctx.scene.ego.velocity,
                                ctx.scene.ego.acceleration, token=token)
    return score(ctx.maps, states, reference=ctx.reference_metrics, human=ctx.human_metrics, previous_states=previous)


def score_states(scene: Scene, states: np.ndarray, *, reference_states: np.ndarray | None,
                 human_states: np.ndarray | None = None, previous_states: np.ndarray | None = None,
                 config: EPDMSConfig = DEFAULT_CONFIG) -> Labels:
    """Labels of candidates' simulated states (N, 41, 11), simulated elsewhere.

    reference_states: (41, 11) the simulated EP reference, or None to normalise each candidate against
        itself alone. human_states: (41, 11) the simulated human trajectory for the human filter (None:
        no filter). previous_states: for EC, as in :func:`label`.
    """
    maps = build_scene_maps(scene, config)
    reference = human = None
    if reference_states is not None:
        reference = proposal_metrics(maps, check_states(scene.token, reference_states, "reference_states", 1))
    if human_states is not None and config.human_filter:
        human = proposal_metrics(maps, check_states(scene.token, human_states, "human_states", 1))
    states = check_states(scene.token, states, "states")  # simulated elsewhere: physical bounds too
    return score(maps, states, reference=reference, human=human, previous_states=previous_states)
