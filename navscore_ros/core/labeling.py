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

``backend="numba"`` (default) runs the simulator's step and the metric's hot loops as numba kernels;
``backend="numpy"`` is the batched numpy baseline. The labels are the same bits (``core.backend``,
``tests/core/test_labeling_dense.py``); ``navscore bench labeling`` times both in one run.
"""

from __future__ import annotations

import numpy as np

from navscore_ros.core import reference as reference_planner
from navscore_ros.core import sim
from navscore_ros.core.backend import DEFAULT_BACKEND, Backend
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

__all__ = ["SUBSCORES", "EPDMSConfig", "Labels", "SceneContext", "label", "score_states", "warm_up"]


def label(subject: Scene | SceneContext, trajectories, *, previous=None, reference=None,
          config: EPDMSConfig | None = None, backend: Backend = DEFAULT_BACKEND) -> Labels:
    """EPDMS labels of a candidate pool, NAVSIM v2.2 semantics (post-#151 by default).

    subject: the scene (ego frame at t0), or its SceneContext. trajectories: (N, 8, 3) ego-frame poses
        at 0.5 s.
    previous: the previous frame's simulated states, (N, 41, 11) paired by index or (41, 11) for all
        candidates, for EC; None -> EC is NaN and EPDMS uses the /14 form.
    reference: (41, 3) ego-frame poses of the EP reference at 0.1 s (index 0 = t0), for a Scene only
        (a context already holds its reference); None -> the PDM-Closed reference planner's.
    config: scoring options (default: the context's, else ``DEFAULT_CONFIG``); ``Labels.metric_version``
        records them. A context built for another config is an error.
    backend: "numba" (kernels, default) or "numpy" (the baseline) for the candidates' simulation and
        metrics; the same labels. A context's reference and human were simulated and scored when it was
        built (with the default backend).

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
    states = sim.simulate_poses(sim.reference_poses(trajs, token=token, backend=backend), ctx.scene.ego.velocity,
                                ctx.scene.ego.acceleration, token=token, backend=backend)
    return score(ctx.maps, states, reference=ctx.reference_metrics, human=ctx.human_metrics, previous_states=previous,
                 backend=backend)


def score_states(scene: Scene, states: np.ndarray, *, reference_states: np.ndarray | None,
                 human_states: np.ndarray | None = None, previous_states: np.ndarray | None = None,
                 config: EPDMSConfig = DEFAULT_CONFIG, backend: Backend = DEFAULT_BACKEND) -> Labels:
    """Labels of candidates' simulated states (N, 41, 11), simulated elsewhere.

    reference_states: (41, 11) the simulated EP reference, or None to normalise each candidate against
        itself alone. human_states: (41, 11) the simulated human trajectory for the human filter (None:
        no filter). previous_states: for EC, as in :func:`label`. backend: as in :func:`label`.
    """
    maps = build_scene_maps(scene, config)
    reference = human = None
    if reference_states is not None:
        reference = proposal_metrics(maps, check_states(scene.token, reference_states, "reference_states", 1), backend)
    if human_states is not None and config.human_filter:
        human = proposal_metrics(maps, check_states(scene.token, human_states, "human_states", 1), backend)
    states = check_states(scene.token, states, "states")  # simulated elsewhere: physical bounds too
    return score(maps, states, reference=reference, human=human, previous_states=previous_states, backend=backend)


def warm_up() -> float:
    """Run the fast path once on a small random junction scene (``oracle.random_scene``, a dense pool of
    64, a previous frame, and the reference planner's plan of it) so that numba is imported and the kernels are loaded from numba's cache (about
    0.5-0.9 s on the development machine) or, on a machine's first run, compiled and cached (about 18 s).
    A long-lived process (a node, a dataset worker) can call it at start so that its first real pool
    does not pay that (two small kernels that only run for map polygons without a rectangle certificate,
    ``kernels.undecided_corners`` / ``set_corner_bits``, load on their first use). Returns the seconds."""
    import time

    from navscore_ros.core import oracle

    start = time.perf_counter()
    rng = np.random.default_rng(0)
    scene, reference = oracle.random_scene(rng, "warm-up", n_agents=12)
    while not scene.map.traffic_lights:  # a junction: red lights, a non-rectangular lane connector
        scene, reference = oracle.random_scene(rng, "warm-up", n_agents=12)
    pool = oracle.dense_pool(scene, 64)
    label(scene, pool, previous=sim.simulate(pool, scene.ego.velocity, scene.ego.acceleration), reference=reference)
    reference_planner.plan_reference(scene)  # its IDM and corridor kernels (the scorer's exact EP needs them)
    return time.perf_counter() - start
