"""A plain ``colcon build`` (no ``--symlink-install``, as a ROS user builds) gives a working install.

The workspace ``make setup`` builds links back to this checkout, so a node finds the checkout's
``checkpoints/`` and ``config/`` whatever setup.py installs. Here the package is built once, plainly, into a
temporary directory; every node is started from that install with its working directory outside the
checkout, and the graph runs: replay -> planner -> scorer -> recorder, with the scene counter and the pool
inspector (calling the labeler and rung generator services) listening. The nodes must find their default
checkpoints and configs under ``share/navscore_ros`` (``navscore_ros/foundation/paths.py``).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

from navscore_ros.core.data.bags import read_scenes, read_selections
from tests.rosutil import REPO, session_domain_id, stop

pytestmark = pytest.mark.ros

VENV = REPO / ".venv"
SAMPLE_TINY = REPO / "bags" / "sample_tiny"


@pytest.fixture(scope="module")
def plain_install(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plain_install")
    script = (f"set +u; source {VENV / 'bin' / 'activate'} && export AMENT_PREFIX_PATH=\"$VIRTUAL_ENV\" && "
              f"colcon build --base-paths {REPO / 'msg_defs'} {REPO} --build-base {root / 'build'} "
              f"--install-base {root / 'install'}")
    proc = subprocess.run(["bash", "-c", script], cwd=root, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return root / "install"


@pytest.fixture(scope="module")
def install_env(plain_install) -> dict[str, str]:
    """``source .venv/bin/activate && source <plain install>/setup.bash``, on this session's ROS domain."""
    script = f"set +u; source {VENV / 'bin' / 'activate'} && source {plain_install / 'setup.bash'} && env -0"
    proc = subprocess.run(["bash", "-c", script], capture_output=True, timeout=60, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    env = dict(item.split("=", 1) for item in proc.stdout.decode().split("\0") if "=" in item)
    assert str(REPO) not in env.get("PYTHONPATH", ""), env.get("PYTHONPATH")
    env.update(ROS_DOMAIN_ID=str(session_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def test_plain_install_copies_the_package_and_its_data(plain_install, install_env, tmp_path):
    share = plain_install / "navscore_ros" / "share" / "navscore_ros"
    for rel in ("checkpoints/planners/dd20.pt", "checkpoints/planners/mf8.pt", "checkpoints/scorers/dd20_plain.pt", "checkpoints/scorers/dd20_default.pt",
                "checkpoints/scorers/mf8_design.pt", "config/rungs.yaml", "config/scorer_node.yaml"):
        assert (share / rel).is_file() and not (share / rel).is_symlink(), rel
    code = ("import navscore_ros.foundation.paths as p; from navscore_ros.core.scorer.runtime import shipped_scorer; "
            "from navscore_ros.core.planners.learned import default_checkpoint; "
            "print(p.PACKAGE_DIR); print(default_checkpoint('dd20')); print(shipped_scorer('mf8'))")
    proc = subprocess.run([str(VENV / "bin" / "python"), "-c", code], cwd=tmp_path, env=install_env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    package, planner, scorer = proc.stdout.split()
    assert Path(package).is_relative_to(plain_install) and not Path(package).is_relative_to(REPO)
    assert planner == str(share / "checkpoints/planners/dd20.pt")
    assert scorer == str(share / "checkpoints/scorers/mf8_default.pt")


def _start(install: Path, name: str, env: dict, cwd: Path, *params: str) -> tuple[subprocess.Popen, Path]:
    log = cwd / f"{name}.log"
    args = [x for p in params for x in ("-p", p)]
    exe = install / "navscore_ros" / "lib" / "navscore_ros" / name
    proc = subprocess.Popen([str(exe), "--ros-args", *args], cwd=cwd, env=env, text=True,
                            stdout=log.open("w"), stderr=subprocess.STDOUT)
    return proc, log


def _wait_line(log: Path, needle: str, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if needle in log.read_text():
            return
        assert proc.poll() is None, f"{log.stem} exited {proc.returncode}:\n{log.read_text()}"
        time.sleep(0.2)
    raise AssertionError(f"{log.stem}: no {needle!r} within {timeout} s:\n{log.read_text()}")


def test_every_node_runs_from_the_plain_install(plain_install, install_env, tmp_path):
    scenes = [s.token for s in read_scenes(SAMPLE_TINY)]
    bag = tmp_path / "recorded"
    procs: dict[str, tuple[subprocess.Popen, Path]] = {}
    ready = {  # node -> (parameters, the line it logs once started with its defaults resolved)
        "labeler_node": ((), "serving LabelCandidates"),
        "rung_generator_node": ((), f"config {plain_install}"),
        "planner_node": (("profile:=dd20",), "planner 'dd20'"),
        "scorer_node": ((), "scorer for dd20: dd20_default.pt"),
        "selection_recorder_node": ((f"bag:={bag}", "stop_after_replay:=true"), "recording"),
        "scene_counter_node": (("expect:=6", "timeout_s:=240.0"), "counting scenes"),
        "pool_inspector_node": (("expect:=6", "timeout_s:=240.0"), "inspecting pools"),
    }
    try:
        for name, (params, _) in ready.items():
            procs[name] = _start(plain_install, name, install_env, tmp_path, *params)
        for name, (_, line) in ready.items():
            _wait_line(procs[name][1], line, procs[name][0], 180)
        # the first scene waits for all five scene subscribers (planner, scorer with exact components, recorder,
        # counter, inspector): with four, a late-matched counter missed the first scenes on a loaded machine
        procs["scene_replay_node"] = _start(plain_install, "scene_replay_node", install_env, tmp_path,
                                            f"bag:={SAMPLE_TINY}", "wait_for_subscribers:=5", "wait_for_scorer:=true",
                                            "candidates_subscribers:=3", "selection_subscribers:=1")
        codes = {}
        for name in ("scene_replay_node", "selection_recorder_node", "scene_counter_node", "pool_inspector_node"):
            proc, log = procs[name]
            try:
                codes[name] = proc.wait(timeout=240)
            except subprocess.TimeoutExpired:
                codes[name] = None
        logs = {name: log.read_text() for name, (_, log) in procs.items()}
        assert all(code == 0 for code in codes.values()), (codes, {n: logs[n][-2000:] for n in codes})
    finally:
        for proc, _ in procs.values():
            stop(proc)
    assert [s.scene_token for s in read_selections(bag)] == scenes
    assert logs["scene_counter_node"].count("scene ") >= 6 and "cannot start" not in "".join(logs.values())
