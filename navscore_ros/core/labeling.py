"""``label``: the single entry point that turns a scene and a candidate pool into EPDMS labels.

Dataset building, evaluation and the labeler node all call :func:`label`, so training labels use
exactly the evaluation semantics (same EP rule, same human filter, same metric version).

What it does (NAVSIM v2.2 one-stage scoring, ``spec/epdms_navsim.md`` §1-5):

1. validates the pool with ``scene.validate_trajectories`` (errors name the candidate index);
2. simulates the candidates in one batched ``sim.simulate_poses`` call, and the PDM-Closed reference
   (``reference=None`` -> ``reference.reference_trajectory(scene)``, cached per scene by that module)
   and the human trajectory (for the human filter) once per scene (:func:`scene_constant_states`).
   Rows of the simulator never interact, so each row gets exactly what NAVSIM's per-candidate batch
   [reference, candidate] gives it;
3. scores everything with :func:`navscore_ros.core.epdms.score_states`: every candidate's EP is
   normalised against {reference, that candidate} only, never against the rest of the pool (the
   reference's and the human's own scores are scene constants, computed once per scene there).
"""

from __future__ import annotations

import weakref
from collections import OrderedDict

import numpy as np

from navscore_ros.core import sim
from navscore_ros.core.epdms import DEFAULT_CONFIG, SUBSCORES, EPDMSConfig, Labels, score_states
from navscore_ros.core.scene import SIM_STEPS, Scene, SceneValidationError, validate_trajectories

__all__ = ["SUBSCORES", "EPDMSConfig", "Labels", "label", "simulate_pool"]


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


def simulate_pool(scene: Scene, trajectories: np.ndarray, reference: np.ndarray | None = None,
                  with_human: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Simulate a validated pool (N, 8, 3), the reference (41, 3) and the human (8, 3) in one call.

    Returns (candidate states (N, 41, 11), reference states (41, 11) or None, human states or None).
    """
    parts = [sim.reference_poses(trajectories, token=scene.token)] if len(trajectories) else []
    if reference is not None:
        parts.append(reference[None])
    human = scene.human_trajectory if with_human else None
    if human is not None:
        parts.append(sim.reference_poses(human[None], token=scene.token))
    states = sim.simulate_poses(np.concatenate(parts, axis=0), scene.ego.velocity, scene.ego.acceleration,
                                token=scene.token)
    n = len(trajectories)
    ref_states = states[n] if reference is not None else None
    human_states = states[-1] if human is not None else None
    return states[:n], ref_states, human_states


_CONSTANT_STATES: OrderedDict[tuple, tuple[weakref.ref, np.ndarray, np.ndarray | None]] = OrderedDict()
_CONSTANT_STATES_SIZE = 64


def scene_constant_states(scene: Scene, reference: np.ndarray, with_human: bool = True
                          ) -> tuple[np.ndarray, np.ndarray | None]:
    """Simulated reference (41, 11) and human (41, 11) states (or None) of a scene, remembered per scene.

    They are the same for every pool of the scene, and simulator rows never interact, so simulating
    them once, apart from the candidates, gives every pool the states a stacked simulation gives. Keyed
    on the scene token, the identity of the Scene object (a new object with the same token is
    simulated again) and the exact bytes of the reference poses.
    """
    ref = np.ascontiguousarray(reference, dtype=np.float64)
    key = (scene.token, ref.tobytes(), with_human)
    hit = _CONSTANT_STATES.get(key)
    if hit is not None and hit[0]() is scene:
        _CONSTANT_STATES.move_to_end(key)
        return hit[1], hit[2]
    _, ref_states, human_states = simulate_pool(scene, np.zeros((0, 8, 3)), ref, with_human=with_human)
    _CONSTANT_STATES[key] = (weakref.ref(scene), ref_states, human_states)
    while len(_CONSTANT_STATES) > _CONSTANT_STATES_SIZE:
        _CONSTANT_STATES.popitem(last=False)
    return ref_states, human_states


def label(scene: Scene, trajectories, *, previous=None, reference=None,
          config: EPDMSConfig = DEFAULT_CONFIG) -> Labels:
    """EPDMS labels of a candidate pool, NAVSIM v2.2 semantics (post-#151 by default).

    scene: the scene (ego frame at t0). trajectories: (N, 8, 3) ego-frame poses at 0.5 s.
    previous: the previous frame's simulated states, (N, 41, 11) paired by index or (41, 11) for all
        candidates, for EC; None -> EC is NaN and EPDMS uses the /14 form.
    reference: (41, 3) ego-frame poses of the PDM-Closed reference at 0.1 s (index 0 = t0);
        None -> ``reference.reference_trajectory(scene)`` (cached per scene).
    config: scoring options; ``Labels.metric_version`` records them.

    Raises SceneValidationError naming the scene and the candidate index for NaN/inf poses or wrong
    shapes, and for an empty pool. Nothing is silently skipped.
    """
    token = scene.token
    trajs = validate_trajectories(token, trajectories)
    if len(trajs) == 0:
        raise SceneValidationError(token, "trajectories", "empty pool")
    if reference is None:
        from navscore_ros.core import reference as reference_planner  # SIM's PDM-Closed reference

        reference = reference_planner.reference_trajectory(scene)
    ref = _check_reference(token, reference)
    states = sim.simulate_poses(sim.reference_poses(trajs, token=token), scene.ego.velocity, scene.ego.acceleration,
                                token=token)
    ref_states, human_states = scene_constant_states(scene, ref, with_human=config.human_filter)
    return score_states(scene, states, reference_states=ref_states, human_states=human_states,
                        previous_states=previous, config=config)
