"""``navscore run-pipeline`` checks first and speaks in one line (issue 22, items 7, 8 and 10).

1. Every bad argument or input (the 8 probes of item 8, a finished run's and a killed run's ``--out``) is one
   ``cannot start: ...`` line on stderr and exit 2, found before any node starts: the run directory is not
   created, an earlier run's files stay byte-identical. These run in-process, without a graph.
2. Two live runs (real nodes in real processes, each on a domain run-pipeline reserves): the recorder
   SIGKILLed mid-run is one ``error: ...`` line naming the node and its log, exit 2, the partial recording
   kept; a restart into that ``--out`` is refused before anything starts and touches none of its files, and
   the ``bags recover`` command it names works. SIGINT to run-pipeline says what was recorded (the bag and
   its counts), not that outputs were discarded.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest

from navscore_ros.cli import main
from navscore_ros.core.data.bags import read_scenes, read_selections
from tests.cliutil import NAVSCORE, navscore

REPO = Path(__file__).resolve().parents[2]
SAMPLE_TINY = REPO / "bags" / "sample_tiny"
PROCEDURAL = REPO / "bags" / "procedural_test"
SCORERS = REPO / "checkpoints" / "scorers"


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (relative path -> digest)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------------------------ part 1: check first
@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory) -> Path:
    """A truncated scorer checkpoint and a bag whose .mcap was cut in half (a writer that died midway)."""
    root = tmp_path_factory.mktemp("bad")
    ckpt = (SCORERS / "dd20_plain.pt").read_bytes()
    (root / "truncated.pt").write_bytes(ckpt[: len(ckpt) // 3])
    half = root / "half"
    shutil.copytree(SAMPLE_TINY, half)
    mcap = half / "sample_tiny.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return root


def _cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


# (extra arguments, words the one line must hold); BAD is replaced by the bad_inputs directory
PROBES = {
    "missing scenes": (["--scenes", "BAD/no_such_bag"], ["--scenes", "does not exist"]),
    "truncated scorer": (["--scorer", "BAD/truncated.pt"], ["--scorer", "truncated.pt", "corrupt"]),
    "other planner's scorer": (["--scorer", str(SCORERS / "mf8_plain.pt")], ["--scorer", "'mf8' pools, not 'dd20'"]),
    "device cuda": (["--device", "cuda"], ["--device is 'cuda'", "CUDA is not available"]),
    "unknown device": (["--device", "tpu"], ["--device must be cpu, cuda, cuda:N or auto", "got 'tpu'"]),
    "timeout 5": (["--timeout", "5"], ["--timeout 5", "at least 30"]),
    "rate -3": (["--rate", "-3"], ["--rate -3", "positive"]),
    "rate 0": (["--rate", "0"], ["--rate 0", "positive"]),  # was taken as 10 Hz
    "max scenes -1": (["--max-scenes", "-1"], ["--max-scenes -1", "0 (all) or more"]),
    "max in flight 0": (["--max-in-flight", "0"], ["--max-in-flight 0", "at least 1"]),
    "half mcap": (["--scenes", "BAD/half"], ["--scenes", "half", "truncated"]),
    "domain 0": (["--domain", "0"], ["--domain 0", "1..101"]),
    "out under a file": (["--out", "BAD/truncated.pt/run"], ["--out", "truncated.pt is not a directory"]),
}


@pytest.mark.parametrize("name", list(PROBES))
def test_a_bad_argument_is_one_cannot_start_line_before_anything_starts(name, bad_inputs, tmp_path, capsys):
    extra, needles = PROBES[name]
    if name == "device cuda" and _cuda_available():
        pytest.skip("this machine has CUDA: --device cuda is valid here")
    extra = [a.replace("BAD", str(bad_inputs)) for a in extra]
    out = tmp_path / "run"
    argv = ["run-pipeline", "--scenes", str(SAMPLE_TINY), "--planner", "dd20", "--out", str(out), *extra]
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("navscore run-pipeline: cannot start: "), line
    for needle in needles:
        assert needle in line, line
    assert not out.exists()  # nothing started, nothing written


def _earlier_run(root: Path, killed: bool) -> Path:
    """The files a finished (or a killed) run leaves in its --out."""
    run = root / ("killed" if killed else "finished")
    if killed:
        staged = run / ".bag.partial" / "bag"
        staged.mkdir(parents=True)
        (staged / "bag.mcap").write_bytes((SAMPLE_TINY / "sample_tiny.mcap").read_bytes()[:20000])
    else:
        shutil.copytree(SAMPLE_TINY, run / "bag")
        (run / "pipeline.json").write_text('{"sent": 6}\n')
    for name in ("selection_recorder_node", "scorer_node", "planner_node", "scene_replay_node"):
        (run / "logs").mkdir(parents=True, exist_ok=True)
        (run / "logs" / f"{name}.log").write_text(f"{name}: the earlier run's log\n")
    (run / "stats").mkdir()
    (run / "stats" / "recorder.json").write_text('{"scenes": {"recorded": 6}}\n')
    return run


@pytest.mark.parametrize("killed", [False, True], ids=["finished", "killed"])
def test_an_earlier_runs_out_is_refused_and_left_as_it_was(killed, tmp_path, capsys):
    run = _earlier_run(tmp_path, killed)
    before = snapshot(run)
    assert main(["run-pipeline", "--scenes", str(SAMPLE_TINY), "--planner", "dd20", "--out", str(run)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("navscore run-pipeline: cannot start: "), line
    assert "another --out" in line, line
    if killed:
        assert "recorder was killed" in line and f"navscore bags recover {run}/.bag.partial/bag/bag.mcap" in line
    else:
        assert f"finished run (its bag {run / 'bag'} is kept)" in line, line
    assert snapshot(run) == before


def test_logs_or_stats_of_an_earlier_run_are_not_overwritten(tmp_path, capsys):
    run = _earlier_run(tmp_path, killed=False)
    shutil.rmtree(run / "bag")
    before = snapshot(run)
    assert main(["run-pipeline", "--scenes", str(SAMPLE_TINY), "--planner", "dd20", "--out", str(run)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "earlier run's logs, stats, pipeline.json" in line, line
    assert snapshot(run) == before


def test_help_names_the_default_scorer(capsys):
    with pytest.raises(SystemExit):
        main(["run-pipeline", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "<planner>_default.pt" in text and "design scorer" not in text, text


# ------------------------------------------------------------------------------------ part 2: live runs
def _start(out: Path, *extra: str) -> subprocess.Popen:
    return navscore("run-pipeline", "--scenes", str(PROCEDURAL), "--planner", "dd20", "--out", str(out),
                    "--timeout", "300", *extra, cwd=REPO)


def _flushed_selections(mcap_file: Path) -> int:
    """Selections readable in a .mcap that is still being written (complete chunks only)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels, count = set(), 0
    if not mcap_file.is_file():
        return 0
    with mcap_file.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel) and record.topic == "/navscore/selection":
                    channels.add(record.id)
                count += isinstance(record, Message) and record.channel_id in channels
        except (McapError, EOFError, struct.error):
            pass
    return count


def _wait_for_selections(proc: subprocess.Popen, out: Path, n: int, timeout: float = 120) -> None:
    staged = out / ".bag.partial" / "bag" / "bag.mcap"
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None and _flushed_selections(staged) < n:
        time.sleep(0.2)
    assert proc.poll() is None and _flushed_selections(staged) >= n, (proc.poll(), staged)


def _recorder_pid(proc: subprocess.Popen) -> int:
    """The selection_recorder_node process run-pipeline started (a child of it)."""
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    for pid in children:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            if b"selection_recorder_node" in f.read():
                return int(pid)
    raise AssertionError(f"no selection_recorder_node among {children}")


def _finish(proc: subprocess.Popen, timeout: float = 90) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        raise AssertionError(f"run-pipeline did not finish: {out}{err}") from None
    return proc.returncode, out, err


@contextlib.contextmanager
def _live_run(out: Path):
    """A run into ``out`` that has recorded 3 selections: yields its process; on leaving, one still running
    is stopped (SIGINT, SIGKILL past 60 s)."""
    proc = _start(out)
    try:
        _wait_for_selections(proc, out, 3)
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate(timeout=30)


@pytest.mark.ros
def test_killed_recorder_is_one_error_line_and_a_restart_touches_nothing(tmp_path):
    out = tmp_path / "run"
    with _live_run(out) as proc:
        os.kill(_recorder_pid(proc), signal.SIGKILL)
        rc, stdout, stderr = _finish(proc)
    assert rc == 2, stdout + stderr
    assert "on ROS domain" in stdout, stdout  # the line a run says when it starts its nodes
    line = one_line(stderr)
    log = out / "logs" / "selection_recorder_node.log"
    assert line.startswith("navscore run-pipeline: error: selection_recorder_node exited with status -9 "
                           f"(log {log}"), line
    staged = out / ".bag.partial" / "bag" / "bag.mcap"
    assert f"partial recording is kept in {staged.parent}" in line and staged.is_file(), line

    before = snapshot(out)  # the restart: refused before any node starts, nothing touched
    rc, stdout, stderr = _finish(_start(out))
    assert rc == 2, stdout + stderr
    line = one_line(stderr)
    assert "cannot start" in line and "recorder was killed" in line and f"bags recover {staged}" in line, line
    assert snapshot(out) == before
    assert not (out / "bag").exists()
    assert "on ROS domain" not in stdout + stderr, stdout  # no node was started (the line run_pipeline says then)

    recovered = tmp_path / "recovered"  # the command the line names works
    rec = subprocess.run([str(NAVSCORE), "bags", "recover", str(staged), str(recovered)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert rec.returncode == 0, rec.stdout + rec.stderr
    assert len(list(read_selections(recovered))) >= 3


@pytest.mark.ros
def test_sigint_says_the_recording_was_kept(tmp_path):
    out = tmp_path / "run"
    with _live_run(out) as proc:
        proc.send_signal(signal.SIGINT)
        rc, stdout, stderr = _finish(proc)
    assert rc == 130, stdout + stderr
    line = one_line(stderr)
    selections = len(list(read_selections(out / "bag")))
    scenes = len(list(read_scenes(out / "bag")))
    assert selections >= 3
    assert line == (f"navscore run-pipeline: interrupted (no node left running); recorded data kept: {out / 'bag'} "
                    f"({scenes} scenes, {selections} selections)"), line
    assert "discarded" not in line
