"""Helpers for ROS integration tests and message/bag round-trip tests.

ROS environment (no ``source`` needed)::

    env = ros_env()                      # what `source install/setup.bash` gives (AMENT_PREFIX_PATH, PYTHONPATH, ...)
                                         # + a private ROS_DOMAIN_ID + ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    proc = start_node("scene_replay_node", "--ros-args", "-p", "bag:=...", env=env)
    out = stop(proc)                     # SIGINT, wait <= 5 s, resend SIGINT, then SIGKILL; returns output
    proc = start_node(name, *args, env=env, log=path)  # its output into a file, read while it runs:
    wait_for_line(path, "recording", proc, timeout=30)  # ... until a line holds the text (or it exits)
    helper = start_python(code, *args, env=env)  # a helper process (e.g. a subscriber) on a code string
    rc, out = wait_output(helper, timeout=30)
    report, node_out, node_rc = node_with_client("scorer_node", ["--ros-args", ...], CLIENT, [arg], timeout=90)
                                         # a node + a client process that prints "CLIENT <json>"
    answers, node_out = call_service_node("labeler_node", CLIENT, requests, tmp_path, timeout=180)
                                         # the same for a service node, the requests pickled for the client
    replay = replay_node(bag, env, linger_s=0.5)  # a 20 Hz replay that waits for one subscriber
    rc, out, rc_replay, out_replay = beside_replay(code, args, bag, env, linger_s=3.0, timeouts=(330, 60))

``ROS_DOMAIN_ID`` is one domain in 1..101 (the Linux-safe range) reserved for the whole session with the
lock ``navscore run-pipeline`` takes, so a node left over from another run on another domain cannot
answer and a pipeline a test starts gets a different domain; a test that needs its own domain passes
``domain_id=`` to :func:`ros_env`.

``require_workspace()`` skips nothing: it fails with the command to run when ``install/`` is missing
(``make test`` always builds it first).

Comparison: :func:`assert_same` compares dataclasses (Scene, CandidatePool, ...) field by field,
recursively, with exact numpy equality (NaN == NaN), naming the first differing field.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pickle
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.cliutil import tagged_json

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "install"
PYTHON = REPO / ".venv" / "bin" / "python"
PACKAGES = ("navscore_msgs", "navscore_ros")


@functools.cache
def session_domain_id() -> int:
    """A ROS_DOMAIN_ID in 1..101 private to this pytest session, held until the session ends with the lock
    ``navscore run-pipeline`` takes (``ros/pipeline.py::reserve_domain``), so a pipeline a test starts, or
    another pytest session, never shares it."""
    from navscore_ros.ros.pipeline import reserve_domain

    held = reserve_domain()
    _HELD_DOMAINS.append(held)
    return held.__enter__()  # released when the process exits


_HELD_DOMAINS: list = []


def require_workspace() -> None:
    """Fail (not skip) with a clear message when the colcon workspace is not built."""
    missing = [p for p in PACKAGES if not (INSTALL / p).is_dir()]
    if missing:
        pytest.fail(f"colcon workspace not built ({', '.join(missing)} missing under {INSTALL}): run `make setup`")


@functools.cache
def _sourced_env() -> tuple[tuple[str, str], ...]:
    """The environment after ``source .venv/bin/activate && source install/setup.bash`` (colcon's own
    scripts, so symlink-install develop paths and hooks are exactly what a user's shell gets)."""
    script = f"set +u; source {REPO / '.venv' / 'bin' / 'activate'} && source {INSTALL / 'setup.bash'} && env -0"
    proc = subprocess.run(["bash", "-c", script], cwd=REPO, capture_output=True, timeout=60, env=dict(os.environ))
    if proc.returncode != 0:
        pytest.fail(f"sourcing {INSTALL / 'setup.bash'} failed: {proc.stderr.decode(errors='replace')}")
    pairs = [item.split("=", 1) for item in proc.stdout.decode().split("\0") if "=" in item]
    return tuple((k, v) for k, v in pairs)


def ros_env(domain_id: int | None = None, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment ``source install/setup.bash`` gives (AMENT_PREFIX_PATH, PYTHONPATH, LD_LIBRARY_PATH,
    ...), as a dict, plus a private ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST."""
    require_workspace()
    env = dict(_sourced_env())
    for key in ("AMENT_PREFIX_PATH", "PYTHONPATH"):
        assert str(INSTALL / "navscore_ros") in env.get(key, ""), f"{key} lacks install/navscore_ros after sourcing"
    env["ROS_DOMAIN_ID"] = str(session_domain_id() if domain_id is None else domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # ignored by Kilted anyway; avoid confusion
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    if extra:
        env.update(extra)
    return env


def executable(name: str) -> Path:
    """``install/navscore_ros/lib/navscore_ros/<name>`` (where ``ros2 run navscore_ros <name>`` looks)."""
    path = INSTALL / "navscore_ros" / "lib" / "navscore_ros" / name
    if not os.access(path, os.X_OK):
        pytest.fail(f"executable {path} not found: is the node declared (navscore_ros/ros/nodes/{name}.py) "
                    "and the workspace rebuilt (`make setup`)?")
    return path


def start_node(name: str, *args: str, env: dict[str, str], log: Path | None = None) -> subprocess.Popen:
    """Start an installed executable as a subprocess (stdout+stderr captured as text, or written to the
    file ``log`` so a test can watch it while it runs)."""
    if log is None:
        return subprocess.Popen([str(executable(name)), *args], env=env, cwd=REPO, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    with log.open("w") as f:
        return subprocess.Popen([str(executable(name)), *args], env=env, cwd=REPO, text=True, stdout=f,
                                stderr=subprocess.STDOUT)


def wait_for_line(log: Path, text: str, proc: subprocess.Popen, timeout: float) -> bool:
    """Poll ``log`` until a line holds ``text`` (True), the process exits or ``timeout`` passes (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in log.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return text in log.read_text(errors="replace")
        time.sleep(0.05)
    return False


def start_python(code: str, *args: str, env: dict[str, str]) -> subprocess.Popen:
    """Start the venv's python on a code string (a helper subscriber/client process)."""
    return subprocess.Popen([str(PYTHON), "-c", code, *args], env=env, cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen, grace_s: float = 5.0) -> str:
    """Stop a process: SIGINT, wait up to ``grace_s``, resend SIGINT (a first one can be lost), then
    SIGKILL. Returns its captured output. Never waits without a timeout."""
    for sig in (signal.SIGINT, signal.SIGINT, signal.SIGKILL):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue
    out, _ = proc.communicate(timeout=grace_s)
    return out or ""


def wait_output(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str]:
    """Wait for a process to exit by itself within ``timeout`` (else stop it); returns (rc, output)."""
    try:
        out, _ = proc.communicate(timeout=timeout)
        return proc.returncode, out or ""
    except subprocess.TimeoutExpired:
        return None, stop(proc)


def node_with_client(name: str, node_args, client_code: str, client_args, timeout: float) -> tuple[Any, str, int]:
    """Start the node ``name`` (arguments ``node_args``), run ``client_code`` with ``client_args`` in a second
    process until it exits (within ``timeout``), then stop the node. The client must exit 0 (asserted, with
    both outputs) and print one line ``CLIENT <json>``; returns (that json, the node's output, its exit status)."""
    env = ros_env()
    node = start_node(name, *node_args, env=env)
    try:
        client = start_python(client_code, *client_args, env=env)
        rc, out = wait_output(client, timeout=timeout)
    finally:
        node_out = stop(node)
    assert rc == 0, out + node_out
    return tagged_json(out, "CLIENT"), node_out, node.returncode


def call_service_node(name: str, client_code: str, requests, tmp_path: Path, timeout: float) -> tuple[list, str]:
    """:func:`node_with_client` for a service node: the client's one argument is the path of the pickled
    ``requests``; returns (the client's json, the node's output)."""
    (tmp_path / "requests.pkl").write_bytes(pickle.dumps(requests))
    answers, node_out, _ = node_with_client(name, (), client_code, [str(tmp_path / "requests.pkl")], timeout)
    return answers, node_out


def assert_same(a, b, path: str = "") -> None:
    """Assert two values (dataclasses, tuples, arrays, scalars) are equal, recursively; NaN == NaN."""
    where = path or "<root>"
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}" if path else f.name)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a_arr, b_arr = np.asarray(a), np.asarray(b)
        assert a_arr.shape == b_arr.shape, f"{where}: shape {a_arr.shape} != {b_arr.shape}"
        assert a_arr.dtype == b_arr.dtype, f"{where}: dtype {a_arr.dtype} != {b_arr.dtype}"
        nan_ok = a_arr.dtype.kind in "fc"
        assert np.array_equal(a_arr, b_arr, equal_nan=nan_ok), f"{where}: arrays differ"
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"
        assert type(a) is type(b), f"{where}: type {type(a).__name__} != {type(b).__name__}"


COUNTS_LINE = re.compile(r"(\S+) counts: received (\d+),.* dropped (\d+)")


def node_counts(out: str, name: str) -> tuple[int, int]:
    """(received, dropped) of the last ``<name> counts: ...`` line in ``out`` (asserted present)."""
    found = [m for m in COUNTS_LINE.finditer(out) if m.group(1) == name]
    assert found, f"no '{name} counts:' line in:\n{out}"
    return int(found[-1].group(2)), int(found[-1].group(3))


def replay_node(bag: Path, env: dict[str, str], *extra: str, linger_s: float = 0.5) -> subprocess.Popen:
    """scene_replay_node on ``bag`` at 20 Hz, waiting for one subscriber, lingering ``linger_s`` (a float)
    after the end; ``extra``: more ``-p name:=value`` arguments."""
    return start_node("scene_replay_node", "--ros-args", "-p", f"bag:={bag}", "-p", "rate_hz:=20.0",
                      "-p", "wait_for_subscribers:=1", "-p", f"linger_s:={float(linger_s)}", *extra, env=env)


def beside_replay(code: str, args, bag: Path, env: dict[str, str], *, linger_s: float,
                  timeouts: tuple[float, float]) -> tuple[int | None, str, int | None, str]:
    """Start the subscriber ``code`` (arguments ``args``), then a :func:`replay_node` of ``bag`` that waits
    for it; wait for both to exit by themselves (``timeouts``: subscriber, replay), stop both. Returns
    (rc_subscriber, out_subscriber, rc_replay, out_replay)."""
    sub = start_python(code, *args, env=env)
    replay = replay_node(bag, env, linger_s=linger_s)
    try:
        rc, out = wait_output(sub, timeout=timeouts[0])
        rc_replay, out_replay = wait_output(replay, timeout=timeouts[1])
    finally:
        stop(sub)
        stop(replay)
    return rc, out, rc_replay, out_replay


def subscriber_beside_replay(code: str, bag: Path, last_token: str, env: dict[str, str]) -> tuple[str, str]:
    """Run the subscriber ``code`` (a script taking the last scene's token) beside a 20 Hz replay of ``bag``
    (:func:`beside_replay`, 330 s / 60 s); both must exit 0 by themselves (asserted). Returns (subscriber
    output, replay output)."""
    rc, out, rc_replay, out_replay = beside_replay(code, [last_token], bag, env, linger_s=3.0, timeouts=(330, 60))
    assert rc == 0 and rc_replay == 0, out + out_replay
    return out, out_replay
