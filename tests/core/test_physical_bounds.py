"""Physical bounds of the scene model (issue 22, item 15): headings, coordinates, speeds and accelerations
of scenes, trajectories and simulated states beyond their documented bounds are a SceneValidationError
naming the field, in the core validators every entry shares (bags, services, CLI). The ROS side (the
labeler and rung services answering success=false) is in tests/ros/test_ros_labeler.py and tests/ros/test_rungs_ros.py."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from navscore_ros.core.data.make_sample_tiny import sample_scenes
from navscore_ros.core.labeling import label, score_states
from navscore_ros.core.scene import MAX_HEADING, SceneValidationError, validate_trajectories


@pytest.fixture(scope="module")
def sample():
    scenes, pools = sample_scenes()
    return scenes[0], pools[0].trajectories[:3]


def test_trajectory_headings_beyond_the_bound_are_refused(sample):
    scene, trajs = sample
    ok = trajs.copy()
    ok[0, :, 2] = MAX_HEADING  # an unwrapped heading is taken as given (not normalised) up to the bound
    validate_trajectories("t", ok)
    for value in (1e300, -1e300, MAX_HEADING + 1e-6):
        bad = trajs.copy()
        bad[2, 5, 2] = value
        with pytest.raises(SceneValidationError, match=r"field 'trajectories\[2\]': heading .* beyond the physical "
                                                       r"bound 100 rad"):
            label(scene, bad)


@pytest.mark.parametrize("change, field", [
    (lambda s: dataclasses.replace(s, ego=dataclasses.replace(
        s.ego, history_poses=s.ego.history_poses + [0.0, 0.0, 1e300])), "ego.history_poses"),
    (lambda s: dataclasses.replace(s, ego=dataclasses.replace(s.ego, acceleration=np.array([1e300, 0.0]))),
     "ego.acceleration"),
    (lambda s: dataclasses.replace(s, ego=dataclasses.replace(
        s.ego, history_velocities=s.ego.history_velocities + [1e300, 0.0])), "ego.history_velocities"),
    (lambda s: dataclasses.replace(s, ego=dataclasses.replace(
        s.ego, history_accelerations=s.ego.history_accelerations + [0.0, 500.0])), "ego.history_accelerations"),
    (lambda s: dataclasses.replace(s, ego_pose_global=np.array([0.0, 0.0, 1e300])), "ego_pose_global"),
    (lambda s: dataclasses.replace(s, ego_pose_global=np.array([1e300, 0.0, 0.0])), "ego_pose_global"),
    (lambda s: dataclasses.replace(s, human_trajectory=s.human_trajectory + [0.0, 0.0, 1e300]), "human_trajectory"),
])
def test_scene_values_beyond_their_bounds_are_refused(sample, change, field):
    scene, _ = sample
    with pytest.raises(SceneValidationError, match=rf"field '{field}.*beyond the physical bound"):
        change(scene)


def test_agent_headings_beyond_the_bound_are_refused(sample):
    scene, _ = sample
    ag = scene.agents
    states = ag.states.copy()
    i, t = np.argwhere(ag.valid)[0]
    states[i, t, 2] = 1e300
    with pytest.raises(SceneValidationError, match=r"field 'agents.states': heading 1e\+300 rad"):
        dataclasses.replace(scene, agents=dataclasses.replace(ag, states=states))


def test_previous_states_beyond_their_bounds_are_refused_and_change_no_score(sample):
    scene, trajs = sample
    good = label(scene, trajs)
    with_prev = label(scene, trajs, previous=good.states)
    for col, name in ((2, "heading"), (3, "vx"), (0, "x"), (5, "ax")):
        prev = good.states.copy()
        prev[1, 7, col] = 1e300
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing may overflow on the way to the refusal
            with pytest.raises(SceneValidationError, match=rf"field 'previous\[1\]': {name} 1e\+300 at step 7 is "
                                                           "beyond the physical bound"):
                label(scene, trajs, previous=prev)
    assert np.array_equal(label(scene, trajs, previous=good.states).EC, with_prev.EC, equal_nan=True)
    far = good.states.copy()
    far[0, 0, 1] = 5e3
    with pytest.raises(SceneValidationError, match=r"field 'states\[0\]': y 5e\+03 at step 0"):
        score_states(scene, far, reference_states=None)
