"""Running the scoring graph without ``ros2 launch``: ``navscore run-pipeline`` and ``navscore bench pipeline``.

:func:`run_pipeline` starts, each as its own process from the colcon workspace (``install/``), on a private
ROS domain (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)::

    selection_recorder_node  (records /navscore/scene, /candidates, /selection to OUT/bag; exits by itself
                              once the replay is done and every sent scene's selection is recorded)
    scorer_node              (/navscore/candidates -> /navscore/selection)
    planner_node             (/navscore/scene -> /navscore/candidates)
    scene_replay_node        (the scene bag; paced by the selections, or at a fixed rate; it waits until
                              the graph is up before its first scene)

waits for the recorder to finish, then up to ``REPLAY_EXIT_S`` for the replay to exit by itself (it has
finished: the recorder only stops after its status), then stops every process: SIGINT, wait, SIGINT again (a
first one can be lost), then SIGKILL; also on a failure, a timeout or Ctrl-C. A node that has finished its
work ignores a stop request during its teardown (``lifecycle.run_node``), so it exits 0 however loaded the
machine is. The processes' logs are ``OUT/logs/*.log``,
their counts ``OUT/stats/*.json``, and :class:`PipelineResult` adds them up (sent, pooled, selected,
recorded, lost). Nothing here imports rclpy: the nodes do.

Check first: :func:`check_config` validates every argument and input before anything starts or is written
(the scene bag readable, the scorer checkpoint loadable and trained on the planner's pools, the device there,
numbers in range, ``--out`` free of an earlier run's files, the workspace built) and raises
:class:`PipelineStartError` naming the problem; :func:`run_pipeline` calls it first. An earlier run's files
(``bag/``, a killed recorder's ``.bag.partial/``, ``logs/``, ``stats/``, ``pipeline.json``) are never touched:
such an ``--out`` is refused, naming what is there and how to recover it.

Private domain: :func:`reserve_domain` takes a ROS_DOMAIN_ID in 1..101 no other navscore pipeline on this
machine holds (an exclusive ``flock`` on ``$TMPDIR/navscore-ros-domain-<id>.lock``, held for the run), so two
pipelines at once never hear each other; the ROS tests hold their session's domain with the same lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import math
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from navscore_ros.foundation.checks import OutputPathError, check_output_dir
from navscore_ros.foundation.compute import device_problem
from navscore_ros.foundation.paths import CHECKOUT

INSTALL = CHECKOUT / "install"
DOMAINS = range(1, 102)  # the Linux-safe ROS_DOMAIN_ID range
NODES = ("selection_recorder_node", "scorer_node", "planner_node", "scene_replay_node")
REPLAY_EXIT_S = 30.0  # a finished replay lingers (linger_s) and exits; seconds on a loaded machine


class PipelineError(RuntimeError):
    """The pipeline could not run (workspace missing, a node failed to start, timeout); the message says why."""


class PipelineStartError(PipelineError):
    """An argument or input is wrong (found by :func:`check_config`): nothing was started or written."""


#: The files a run writes under ``--out``; any of them there means an earlier run, whose files are kept.
RUN_FILES = ("bag", ".bag.partial", "logs", "stats", "pipeline.json")
#: The shortest ``--timeout``: the four nodes alone take about 10 s to start (more on a loaded machine).
MIN_TIMEOUT_S = 30.0


@functools.cache
def workspace_env() -> tuple[tuple[str, str], ...]:
    """The environment of ``source install/setup.bash`` (colcon's own script, after the venv's activate when
    there is one), so the nodes run exactly as from a user's sourced shell."""
    setup = INSTALL / "setup.bash"
    if not setup.is_file():
        raise PipelineError(f"{setup} not found: build the workspace first (`make setup`)")
    activate = CHECKOUT / ".venv" / "bin" / "activate"
    script = (f"set +u; {f'source {activate} && ' if activate.is_file() else ''}"
              f"source {setup} && env -0")
    proc = subprocess.run(["bash", "-c", script], cwd=CHECKOUT, capture_output=True, timeout=60, env=dict(os.environ))
    if proc.returncode != 0:
        raise PipelineError(f"sourcing {setup} failed: {proc.stderr.decode(errors='replace').strip()}")
    pairs = [item.split("=", 1) for item in proc.stdout.decode().split("\0") if "=" in item]
    return tuple((k, v) for k, v in pairs)


def ros_env(domain_id: int) -> dict[str, str]:
    """The workspace environment on a private, localhost-only ROS domain."""
    env = dict(workspace_env())
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0")
    env.pop("ROS_LOCALHOST_ONLY", None)  # ignored by Kilted; the discovery range is what counts
    return env


@contextlib.contextmanager
def reserve_domain(preferred: int | None = None) -> Iterator[int]:
    """Hold a ROS_DOMAIN_ID no other navscore pipeline on this machine holds (see the module docstring)."""
    start = preferred if preferred is not None else 1 + os.getpid() % len(DOMAINS)
    order = [d for d in DOMAINS if d >= start] + [d for d in DOMAINS if d < start]
    if preferred is not None:
        order = [preferred]
    lock_dir = Path(tempfile.gettempdir())
    for domain in order:
        f = (lock_dir / f"navscore-ros-domain-{domain}.lock").open("w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        return
    raise PipelineError(f"no free ROS domain ({'domain ' + str(preferred) if preferred else 'all of 1..101'} "
                        "held by other navscore pipelines)")


def executable(name: str) -> Path:
    path = INSTALL / "navscore_ros" / "lib" / "navscore_ros" / name
    if not os.access(path, os.X_OK):
        raise PipelineError(f"{path} not found: build the workspace (`make setup`)")
    return path


def stop(procs: dict[str, subprocess.Popen], grace_s: float = 10.0) -> list[str]:
    """SIGINT every live process, wait up to ``grace_s``, resend SIGINT (a first one can be lost), wait,
    then SIGKILL what is left (after a SIGUSR1 that dumps its stacks to its log). Never waits unbounded.
    Returns the names of the processes that had to be killed."""
    for sig in (signal.SIGINT, signal.SIGINT, signal.SIGKILL):
        alive = {n: p for n, p in procs.items() if p.poll() is None}
        if not alive:
            return []
        if sig == signal.SIGKILL:  # leave the stacks of the hung nodes in their logs (lifecycle.run_node)
            _signal_all(alive.values(), signal.SIGUSR1)
            time.sleep(0.3)
        _signal_all(alive.values(), sig)
        deadline = time.monotonic() + grace_s
        for p in alive.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
    return list(alive)


def _signal_all(procs, sig: int) -> None:
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(sig)


@dataclass
class PipelineConfig:
    """One run: which scenes, planner, scorer; paced (window ``max_in_flight``) or at ``rate_hz``."""

    scenes: str
    planner: str
    out: str
    scorer: str = ""  # '' = the shipped default scorer of the planner (runtime.shipped_scorer)
    paced: bool = True
    rate_hz: float = 10.0
    max_in_flight: int = 4
    max_scenes: int = 0
    timeout_s: float = 600.0
    domain: int | None = None
    device: str = "cpu"
    markers: bool = True


@dataclass
class PipelineResult:
    """Counts of a finished run (from the recorder's and scorer's stats) and where its files are."""

    out: Path
    domain: int
    seconds: float
    sent: int
    pooled: int
    selected: int
    recorded: int
    lost: int
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    recorder: dict = field(default_factory=dict)
    scorer: dict = field(default_factory=dict)
    cpu_samples: list[tuple[float, dict[str, float]]] = field(default_factory=list)  # (monotonic s, {node: CPU s})

    @property
    def bag(self) -> Path:
        return self.out / "bag"

    def counts(self) -> dict:
        return {"sent": self.sent, "pooled": self.pooled, "selected": self.selected, "recorded": self.recorded,
                "lost": self.lost}

    def line(self) -> str:
        return (f"sent {self.sent}, pooled {self.pooled}, selected {self.selected}, recorded {self.recorded}, "
                f"lost {self.lost} in {self.seconds:.1f} s ({self.sent / max(self.seconds, 1e-9):.1f} scenes/s "
                f"wall, startup included), ROS domain {self.domain}, bag {self.bag}")


def earlier_run(out: Path) -> str | None:
    """What an earlier run left in ``out`` (one phrase, with how to recover it), or None when nothing is there."""
    partial = out / ".bag.partial" / "bag"
    if (out / ".bag.partial").exists():
        mcaps = sorted(partial.glob("*.mcap"))
        src = mcaps[0] if mcaps else partial / "bag.mcap"
        return (f"{out} holds the partial recording of a run whose recorder was killed ({out / '.bag.partial'}); "
                f"it is kept: recover it with `navscore bags recover {src} NEW_BAG`, and give this run another --out")
    if (out / "bag").exists():
        return f"{out} holds a finished run (its bag {out / 'bag'} is kept): give this run another --out"
    there = [name for name in RUN_FILES if (out / name).exists()]
    if there:
        return (f"{out} holds an earlier run's {', '.join(there)} (kept as they are): give this run another --out "
                "or remove them")
    return None


def _check_numbers(cfg: PipelineConfig) -> None:
    if cfg.max_in_flight < 1:
        raise PipelineStartError(f"--max-in-flight {cfg.max_in_flight}: must be at least 1 (scenes awaiting "
                                 "their selection at once)")
    if cfg.max_scenes < 0:
        raise PipelineStartError(f"--max-scenes {cfg.max_scenes}: must be 0 (all) or more")
    if not cfg.paced and not (math.isfinite(cfg.rate_hz) and cfg.rate_hz > 0):
        raise PipelineStartError(f"--rate {cfg.rate_hz:g}: must be a positive number of scenes per second")
    if not (math.isfinite(cfg.timeout_s) and cfg.timeout_s >= MIN_TIMEOUT_S):
        raise PipelineStartError(f"--timeout {cfg.timeout_s:g}: must be at least {MIN_TIMEOUT_S:g} s (the four "
                                 "nodes alone take about 10 s to start)")
    if cfg.domain is not None and cfg.domain not in DOMAINS:
        raise PipelineStartError(f"--domain {cfg.domain}: must be a ROS_DOMAIN_ID in {DOMAINS.start}.."
                                 f"{DOMAINS.stop - 1}")


def _check_scenes(scenes: str) -> None:
    from navscore_ros.core.data.bags import BagError, message_counts, read_scenes
    from navscore_ros.wire.names import SCENE_TYPE

    path = Path(scenes)
    if not path.exists():
        raise PipelineStartError(f"--scenes {scenes}: scene bag does not exist")
    try:
        if not message_counts(path).get(SCENE_TYPE, 0):
            raise PipelineStartError(f"--scenes {scenes}: the bag holds no scene")
        next(iter(read_scenes(path)))  # the first scene decodes and validates
    except BagError as exc:
        raise PipelineStartError(f"--scenes {scenes}: {exc}") from exc


def _check_device_and_scorer(cfg: PipelineConfig) -> bool:
    """The device is there and the scorer loads for the planner; returns whether the scorer computes exact
    components (then scorer_node subscribes to the scenes too)."""
    # deferred: torch is loaded only by a run that is about to start, never by `navscore --help`

    from navscore_ros.core.scorer.model import ScorerCheckpointError
    from navscore_ros.core.scorer.runtime import PoolScorer, shipped_scorer

    if problem := device_problem(cfg.device):
        raise PipelineStartError(f"--device {problem}")
    path = cfg.scorer or str(shipped_scorer(cfg.planner))
    try:
        return PoolScorer.load(path, cfg.planner, device="cpu").needs_scene
    except ScorerCheckpointError as exc:
        raise PipelineStartError(f"--scorer: {exc}") from exc


def check_config(cfg: PipelineConfig) -> bool:
    """Everything a run needs, checked before anything starts or is written (see the module docstring):
    PipelineStartError naming the first problem. Returns whether the scorer needs the scenes (it computes
    exact components)."""
    from navscore_ros.core.planners.config import PROFILES

    if cfg.planner not in PROFILES:
        raise PipelineStartError(f"--planner {cfg.planner!r}: expected one of {', '.join(PROFILES)}")
    _check_numbers(cfg)
    out = Path(cfg.out)
    try:
        check_output_dir(out, "--out")
    except OutputPathError as exc:
        raise PipelineStartError(str(exc)) from None
    if (what := earlier_run(out)) is not None:
        raise PipelineStartError(what)
    _check_scenes(cfg.scenes)
    try:
        workspace_env()
        for name in NODES:
            executable(name)
    except PipelineError as exc:
        raise PipelineStartError(str(exc)) from exc
    return _check_device_and_scorer(cfg)


def _node_args(cfg: PipelineConfig, stats: Path, bag: Path, scorer_needs_scene: bool) -> dict[str, list[str]]:
    p = lambda **kw: [x for k, v in kw.items() for x in ("-p", f"{k}:={_ros_value(v)}")]  # noqa: E731
    # the recorder subscribes to all three topics: wait until it is seen on each, or it loses the first pools and
    # selections (seen under load: 4 of 6 pools, 2 of 6 selections sent before its subscriptions matched)
    # the replay waits as long as the run may take: starting before the graph is up would lose scenes
    # scene subscribers: the planner, the recorder and, for a scorer with exact components, the scorer
    scene_subscribers = 3 if scorer_needs_scene else 2
    replay = p(bag=cfg.scenes, wait_for_subscribers=scene_subscribers, wait_timeout_s=float(cfg.timeout_s), wait_for_scorer=True,
               linger_s=0.5,
               candidates_subscribers=2, selection_subscribers=2 if cfg.paced else 1,
               max_scenes=cfg.max_scenes, paced=cfg.paced, max_in_flight=cfg.max_in_flight, rate_hz=float(cfg.rate_hz))
    return {
        "selection_recorder_node": p(bag=str(bag), stop_after_replay=True, stats_json=str(stats / "recorder.json")),
        "scorer_node": p(checkpoint=cfg.scorer, planner=cfg.planner, device=cfg.device, markers=cfg.markers,
                         stats_json=str(stats / "scorer.json")),
        "planner_node": p(profile=cfg.planner, device=cfg.device),
        "scene_replay_node": replay,
    }


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if v else "''"
    return str(v)


def run_pipeline(cfg: PipelineConfig, say=print) -> PipelineResult:
    """Run the graph once (see the module docstring): :func:`check_config` first (PipelineStartError, nothing
    started or written); then PipelineError when it cannot run to the end (what was recorded is kept)."""
    scorer_needs_scene = check_config(cfg)
    out = Path(cfg.out)
    bag = out / "bag"
    logs, stats = out / "logs", out / "stats"
    logs.mkdir(parents=True, exist_ok=True)
    stats.mkdir(parents=True, exist_ok=True)
    args = _node_args(cfg, stats, bag, scorer_needs_scene)
    procs: dict[str, subprocess.Popen] = {}
    samples: list[tuple[float, dict[str, float]]] = []
    t0 = time.monotonic()
    try:
        with reserve_domain(cfg.domain) as domain:
            _run_nodes(cfg, args, procs, logs, t0, domain, say, samples)
    except PipelineError as exc:  # the nodes are stopped: say what the recorder left
        raise PipelineError(f"{exc}; {recorded_state(out)}") from None
    seconds = time.monotonic() - t0
    rec = _read_json(stats / "recorder.json")
    sco = _read_json(stats / "scorer.json")
    sent = int(rec.get("replay", {}).get("sent", 0))
    recorded = int(rec.get("selections", {}).get("recorded", 0))
    return PipelineResult(out=out, domain=domain, seconds=seconds, sent=sent,
                          pooled=int(rec.get("pools", {}).get("received", 0)),
                          selected=int(sco.get("selected", 0)), recorded=recorded, lost=max(sent - recorded, 0),
                          exit_codes={n: p.returncode for n, p in procs.items()}, recorder=rec, scorer=sco,
                          cpu_samples=samples)


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds a live process has used (Linux ``/proc``; None when it cannot be read)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _run_nodes(cfg: PipelineConfig, args: dict[str, list[str]], procs: dict[str, subprocess.Popen], logs: Path,
               t0: float, domain: int, say, samples: list) -> None:
    """Start the nodes, wait for the recorder to finish, stop them all (also on an error or Ctrl-C). While
    waiting, every 0.1 s, append (monotonic time, {node: CPU seconds used}) to ``samples``."""
    env = ros_env(domain)
    try:
        for name in NODES:  # the recorder first, the replay last (it waits for the others anyway)
            with (logs / f"{name}.log").open("w") as log:
                procs[name] = subprocess.Popen([str(executable(name)), "--ros-args", *args[name]], cwd=CHECKOUT,
                                               env=env, stdout=log, stderr=subprocess.STDOUT)
        say(f"pipeline: {', '.join(NODES)} on ROS domain {domain} (logs {logs}/)")
        recorder = procs["selection_recorder_node"]
        while recorder.poll() is None:
            cpu = {name: cpu_seconds(p.pid) for name, p in procs.items()}
            samples.append((time.monotonic(), {k: v for k, v in cpu.items() if v is not None}))
            if time.monotonic() - t0 > cfg.timeout_s:
                raise PipelineError(f"timeout after {cfg.timeout_s:g} s (logs: {logs}/)")
            for name in ("scorer_node", "planner_node", "scene_replay_node"):
                rc = procs[name].poll()
                if rc is not None and (rc != 0 or name != "scene_replay_node"):
                    raise PipelineError(_failed(name, rc, logs))
            time.sleep(0.1)
        if recorder.returncode != 0:
            raise PipelineError(_failed("selection_recorder_node", recorder.returncode, logs))
        with contextlib.suppress(subprocess.TimeoutExpired):  # it has finished: let it exit by itself
            procs["scene_replay_node"].wait(timeout=REPLAY_EXIT_S)
    finally:
        if killed := stop(procs):
            say(f"pipeline: warning: {', '.join(killed)} did not stop on SIGINT and was killed (stacks in "
                f"{logs}/)")


def _failed(name: str, rc: int, logs: Path) -> str:
    log = logs / f"{name}.log"
    return f"{name} exited with status {rc} (log {log}: {_tail(log)})"


def recorded_state(out: Path) -> str:
    """What a stopped run left in ``out``, in words: the bag and its counts, the killed recorder's partial
    recording (and how to recover it), or nothing."""
    from navscore_ros.core.data.bags import BagError, message_counts
    from navscore_ros.wire.names import SCENE_TYPE, SELECTION_TYPE

    bag = Path(out) / "bag"
    if bag.exists():
        try:
            counts = message_counts(bag)
        except BagError as exc:
            return f"the recording {bag} is kept but cannot be read ({exc})"
        return (f"recorded data kept: {bag} ({counts.get(SCENE_TYPE, 0)} scenes, {counts.get(SELECTION_TYPE, 0)} "
                "selections)")
    partial = Path(out) / ".bag.partial" / "bag"
    mcaps = sorted(partial.glob("*.mcap"))
    if mcaps:
        return (f"the recorder's partial recording is kept in {partial}: recover it with `navscore bags recover "
                f"{mcaps[0]} NEW_BAG`")
    return "nothing was recorded"


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no log)"
    return " | ".join(text[-lines:]) or "(empty log)"


def bench_pipeline(cfg: PipelineConfig, say=print) -> dict:
    """Run the pipeline once on a fixed slice and measure it from the recorder's arrival times (one clock):
    scenes/s from the first scene's arrival to the last selection recorded; per hop p50/p99: scene -> pool
    (planner: decode, plan, publish, transport), pool -> selection (scorer), selection -> recorded (decode,
    validate, write); and scorer_node's own pool -> selection time (its stats)."""
    import numpy as np

    res = run_pipeline(cfg, say)
    times = res.recorder.get("times", {})
    complete = [t for t in times.values() if {"scene", "pool", "selection", "recorded"} <= t.keys()]
    if not complete:
        raise PipelineError(f"no scene went through the whole pipeline (see {res.out / 'logs'}/)")
    hop = {"scene -> pool": ("scene", "pool"), "pool -> selection": ("pool", "selection"),
           "selection -> recorded": ("selection", "recorded")}
    hops = {}
    for name, (a, b) in hop.items():
        ms = np.array([(t[b] - t[a]) * 1e3 for t in complete])
        hops[name] = {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99))}
    start = min(t["scene"] for t in times.values() if "scene" in t)
    end = max(t["recorded"] for t in complete)
    lat = res.scorer.get("latency", {})
    return {"scenes_per_s": round(res.sent / max(end - start, 1e-9), 2), "sent": res.sent, "recorded": res.recorded,
            "lost": res.lost, "hops": hops, "scorer_p50_ms": lat.get("p50_ms", float("nan")),
            "scorer_p99_ms": lat.get("p99_ms", float("nan")),
            "cpu_ms_per_scene": cpu_per_scene(res.cpu_samples, start, end, res.sent), "result": res}


def cpu_per_scene(samples: list[tuple[float, dict[str, float]]], start: float, end: float,
                  scenes: int) -> dict[str, float]:
    """{node: CPU ms it used per scene}: its CPU rate between the first and the last sample inside [``start``
    (first scene), ``end`` (last selection recorded)] times that window's length, over ``scenes``; "all" their
    sum, "cores" the cores the graph kept busy (CPU / wall): where the graph's time goes. {} when fewer than
    two samples fall in the window."""
    inside = [s for s in samples if start <= s[0] <= end]
    if len(inside) < 2 or scenes < 1:
        return {}
    (ta, a), (tb, b) = inside[0], inside[-1]
    per_scene = (end - start) / (tb - ta) * 1e3 / scenes
    out = {n: round((b[n] - a[n]) * per_scene, 2) for n in NODES if n in a and n in b}
    out["all"] = round(sum(out.values()), 2)
    out["cores"] = round(sum(b[n] - a[n] for n in NODES if n in a and n in b) / (tb - ta), 2)
    return out
