"""Nodes refuse bad parameters in one line (issue 22, items 8 and 15).

Every node validates each parameter before it opens or starts anything (its parameter dataclass, declared by
``ros/params.py::declare_all``: each field's check, ``refuse_unknown_parameters``, required fields): a value
out of range, outside its enumeration, a topic or service name ROS would refuse, ``device:=cuda`` without
CUDA, a required parameter not given, or a parameter name the node does not declare (on the command line or
in a ``--params-file``) is one ``cannot start: ...`` line naming the parameter, and exit status 2. The
shipped parameter files still start their nodes.

ROS tests start real processes on the session's private domain (tests/rosutil.py).
"""

from __future__ import annotations

import queue
import threading
import time

import pytest
import torch

from tests.rosutil import REPO, ros_env, start_node, stop, wait_output

ros = pytest.mark.ros

BAG = ["-p", "bag:=bags/sample_tiny"]  # scene_replay_node needs one to get past 'bag is required'
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="refusing device:=cuda needs a machine without CUDA")

# (node, arguments after --ros-args, what the one 'cannot start:' line must say)
REFUSED = [
    # item 8: CUDA asked for where there is none (scorer_node did this already; planner_node printed 43 lines)
    pytest.param("planner_node", ["-p", "device:=cuda"],
                 "parameter 'device' is 'cuda' but CUDA is not available", marks=NO_CUDA, id="planner-cuda"),
    pytest.param("scorer_node", ["-p", "device:=cuda"],
                 "parameter 'device' is 'cuda' but CUDA is not available", marks=NO_CUDA, id="scorer-cuda"),
    pytest.param("planner_node", ["-p", "threads:=-1"], "parameter 'threads' must be >= 0 (0 = the libraries' defaults), got -1",
                 id="planner-threads"),
    pytest.param("planner_node", ["-p", "device:=gpu"], "parameter 'device' must be cpu, cuda, cuda:N or auto",
                 id="planner-device-gpu"),
    # item 8: topic and service names ROS refuses
    pytest.param("labeler_node", ["-p", "service:=bad name!"],
                 "parameter 'service' 'bad name!' is not a valid service name", id="labeler-service"),
    pytest.param("rung_generator_node", ["-p", "service:=bad name!"],
                 "parameter 'service' 'bad name!' is not a valid service name", id="rungs-service"),
    pytest.param("scene_counter_node", ["-p", "topic:=bad?topic"],
                 "parameter 'topic' 'bad?topic' is not a valid topic name", id="counter-topic"),
    pytest.param("scene_replay_node", [*BAG, "-p", "topic:=bad?topic"],
                 "parameter 'topic' 'bad?topic' is not a valid topic name", id="replay-topic"),
    pytest.param("scene_replay_node", [*BAG, "-p", "selection_topic:=/a//b"],
                 "parameter 'selection_topic' '/a//b' is not a valid topic name", id="replay-selection-topic"),
    pytest.param("planner_node", ["-p", "input_topic:=bad?topic"],
                 "parameter 'input_topic' 'bad?topic' is not a valid topic name", id="planner-topic"),
    pytest.param("scorer_node", ["-p", "output_topic:=bad?topic"],
                 "parameter 'output_topic' 'bad?topic' is not a valid topic name", id="scorer-topic"),
    pytest.param("pool_inspector_node", ["-p", "label_service:=bad name!"],
                 "parameter 'label_service' 'bad name!' is not a valid service name", id="inspector-service"),
    # item 15: values out of range or outside their enumeration
    pytest.param("scorer_node", ["-p", "markers_max_hz:=-1"], "parameter 'markers_max_hz' must be > 0, got -1.0",
                 id="scorer-markers-max-hz"),
    pytest.param("selection_recorder_node", ["-p", "bag:=BAG", "-p", "depth:=0"],
                 "parameter 'depth' must be >= 1, got 0", id="recorder-depth"),
    pytest.param("selection_recorder_node", ["-p", "bag:=BAG", "-p", "drain_timeout_s:=0"],
                 "parameter 'drain_timeout_s' must be > 0, got 0.0", id="recorder-drain-timeout"),
    pytest.param("scorer_node", ["-p", "composition:=bogus"], "parameter 'composition' must be one of ''",
                 id="scorer-composition"),
    pytest.param("scorer_node", ["-p", "exact:=DAC,NC"], "parameter 'exact' 'DAC,NC': exact components ['NC']: only "
                 "DAC, DDC, EP, LK, HC, EC are decidable at t0", id="scorer-exact"),
    pytest.param("pool_inspector_node", ["-p", "designs:=lateral,bogus"],
                 "parameter 'designs' has unknown 'bogus' (known: lateral, longitudinal", id="inspector-designs"),
    pytest.param("rung_generator_node", ["-p", "n_grid:=-3"], "parameter 'n_grid' must be 0 (the config's) or >= 2",
                 id="rungs-n-grid"),
    pytest.param("rung_generator_node", ["-p", "evaluator:=oracle"], "parameter 'evaluator' must be one of",
                 id="rungs-evaluator"),
    pytest.param("scene_counter_node", ["-p", "timeout_s:=0"], "parameter 'timeout_s' must be > 0, got 0.0",
                 id="counter-timeout"),
    pytest.param("scene_replay_node", [*BAG, "-p", "max_in_flight:=0"], "parameter 'max_in_flight' must be >= 1",
                 id="replay-max-in-flight"),
    # required parameters (params.param(..., required=EXAMPLE)), checked after the unknown names
    pytest.param("scene_replay_node", [], "parameter 'bag' is required (-p bag:=PATH)", id="replay-bag-required"),
    pytest.param("selection_recorder_node", [], "parameter 'bag' is required (-p bag:=runs/NAME/bag)",
                 id="recorder-bag-required"),
    pytest.param("scene_replay_node", ["-p", "rate:=4.0"], "unknown parameter 'rate' (did you mean 'rate_hz'?)",
                 id="replay-unknown-before-bag-required"),
    # item 15: misspelled parameter names, each answered with the closest declared one
    pytest.param("labeler_node", ["-p", "servce:=/x"], "unknown parameter 'servce' (did you mean 'service'?)",
                 id="labeler-unknown"),
    pytest.param("planner_node", ["-p", "profil:=mf8"], "unknown parameter 'profil' (did you mean 'profile'?)",
                 id="planner-unknown"),
    pytest.param("pool_inspector_node", ["-p", "expekt:=2"], "unknown parameter 'expekt' (did you mean 'expect'?)",
                 id="inspector-unknown"),
    pytest.param("rung_generator_node", ["-p", "n_gird:=4"], "unknown parameter 'n_gird' (did you mean 'n_grid'?)",
                 id="rungs-unknown"),
    pytest.param("scene_counter_node", ["-p", "expected:=2"], "unknown parameter 'expected' (did you mean 'expect'?)",
                 id="counter-unknown"),
    pytest.param("scene_replay_node", [*BAG, "-p", "rate:=4.0"], "unknown parameter 'rate' (did you mean 'rate_hz'?)",
                 id="replay-unknown"),
    pytest.param("scorer_node", ["-p", "markers_max_h:=5.0"],
                 "unknown parameter 'markers_max_h' (did you mean 'markers_max_hz'?)", id="scorer-unknown"),
    pytest.param("selection_recorder_node", ["-p", "bag:=BAG", "-p", "flush_period:=2.0"],
                 "unknown parameter 'flush_period' (did you mean 'flush_period_s'?)", id="recorder-unknown"),
]


def _refused(node: str, args: list[str]) -> tuple[int | None, str]:
    proc = start_node(node, "--ros-args", *args, env=ros_env())
    return wait_output(proc, timeout=60)


def _one_cannot_start_line(out: str) -> str:
    lines = [line for line in out.splitlines() if "cannot start:" in line]
    assert len(lines) == 1, out
    assert "Traceback" not in out, out
    return lines[0]


@ros
@pytest.mark.parametrize(("node", "args", "expected"), REFUSED)
def test_a_bad_parameter_is_one_cannot_start_line_and_exit_2(node, args, expected, tmp_path):
    args = [a.replace("bag:=BAG", f"bag:={tmp_path / 'out'}") for a in args]
    rc, out = _refused(node, args)
    assert rc == 2, out
    assert expected in _one_cannot_start_line(out), out
    assert list(tmp_path.iterdir()) == []  # the recorder refused before it staged anything


@ros
def test_an_unknown_key_in_a_params_file_is_refused(tmp_path):
    params = tmp_path / "replay.yaml"
    shipped = (REPO / "config" / "scene_replay_node.yaml").read_text()
    params.write_text(shipped + "    wait_for_subscriber: 1\n")  # the shipped file plus one misspelled key
    rc, out = _refused("scene_replay_node", ["--params-file", str(params)])
    assert rc == 2, out
    line = _one_cannot_start_line(out)
    assert "unknown parameter 'wait_for_subscriber' (did you mean 'wait_for_subscribers'?)" in line, out


@ros
def test_ros_own_parameters_stay_allowed():
    proc = start_node("scene_counter_node", "--ros-args", "-p", "use_sim_time:=false",
                      "-p", "start_type_description_service:=false", "-p", "timeout_s:=1.0", env=ros_env())
    rc, out = wait_output(proc, timeout=60)
    assert rc == 0 and "cannot start" not in out, out
    assert "timeout: received 0/? scenes" in out, out


@ros
def test_a_paced_replay_takes_the_wait_parameters_it_implies(tmp_path):
    """``paced`` implies ``wait_for_scorer`` and ``wait_for_candidates``; given too (as run-pipeline does),
    they are declared parameters, not unknown ones."""
    proc = start_node("scene_replay_node", "--ros-args", *BAG, "-p", "paced:=true", "-p", "wait_for_scorer:=true",
                      "-p", "wait_for_candidates:=true", "-p", "max_scenes:=1", "-p", "wait_timeout_s:=0.5",
                      "-p", "pace_timeout_s:=0.5", "-p", "final_drain_s:=0.5", "-p", "linger_s:=0.0",
                      env=ros_env())
    rc, out = wait_output(proc, timeout=180)
    assert "cannot start" not in out, out
    assert "paced by /navscore/selection" in out and rc is not None, out


def _start_until(node: str, args: list[str], ready: str, timeout: float = 90.0) -> str:
    """Start ``node``, wait until a line contains ``ready`` (or it exits), stop it; returns its output."""
    proc = start_node(node, "--ros-args", *args, env=ros_env())
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                continue
            if line is None or ready in line:
                if line:
                    seen.append(line)
                break
            seen.append(line)
    finally:
        stop(proc)
    return "".join(seen)


SHIPPED = [  # (node, parameters file, extra arguments, the line it logs once it is up)
    ("scene_replay_node", "scene_replay_node.yaml", [], "replaying bags/sample_tiny"),
    ("scorer_node", "scorer_node.yaml", [], "scorer for dd20"),
    ("selection_recorder_node", "selection_recorder_node.yaml", ["-p", "bag:=BAG"], "recording"),
    ("planner_node", "planners.yaml", [], "planner 'dd20'"),
]


@ros
@pytest.mark.parametrize(("node", "params", "extra", "ready"), SHIPPED, ids=[s[1] for s in SHIPPED])
def test_the_shipped_parameter_files_start_their_nodes(node, params, extra, ready, tmp_path):
    extra = [a.replace("bag:=BAG", f"bag:={tmp_path / 'out'}") for a in extra]
    out = _start_until(node, ["--params-file", str(REPO / "config" / params), *extra], ready)
    assert "cannot start" not in out, out
    assert ready in out, out
