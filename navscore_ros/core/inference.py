"""Inference engines of the learned networks (planners and scorers): torch, or ONNX Runtime on one thread.

torch is what the networks are defined and trained in, and what runs them on CUDA. On the CPU the runtime
path is ONNX Runtime: a network of these sizes costs per operation, not per FLOP, and a session's cost per
operation is a fraction of eager torch's (docs/ARCHITECTURE.md, "Inference engine", has the measurements;
``navscore bench scorer`` and ``navscore bench planner`` print both engines side by side).

The ONNX graph is never committed: it is exported from the loaded checkpoint on first use and cached on
disk under the checkpoint's sha256 (:func:`cache_dir`: ``$NAVSCORE_CACHE/onnx``, else
``$XDG_CACHE_HOME/navscore_ros/onnx`` or ``~/.cache/navscore_ros/onnx``). Every graph, fresh or cached,
is run on fixed probe inputs beside the torch network it came from before it is used; a cached file that
does not load, names another checkpoint or disagrees is exported again. Writers write a temporary file and
``os.replace`` it, so processes that export the same entry at once leave one whole file.

Choosing an engine (``engine`` arguments, :func:`choose_engine`): ``"auto"`` (the default) is ONNX Runtime
on the CPU and torch on CUDA; ``"torch"`` or ``"onnx"`` force one; ``$NAVSCORE_ENGINE`` sets the default
for a process (e.g. a ROS node). A model that does not come from a checkpoint file (one being trained)
runs torch under ``"auto"``.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import os
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from navscore_ros.foundation.files import write_atomic

ENGINES = ("auto", "torch", "onnx")
ENGINE_ENV = "NAVSCORE_ENGINE"
#: Part of every cache key: bump it when an exported graph's code changes, so older entries are not used.
GRAPH_VERSION = 1
OPSET = 18
#: How far a graph's outputs may be from torch's on the probe inputs (relative to the largest output, at
#: least 1). Real inputs agree within 1e-5 (tests/core/test_inference_engine.py); this catches a wrong graph.
PROBE_TOLERANCE = 1e-4


class EngineError(RuntimeError):
    """An exported graph that does not compute its checkpoint's function (after a fresh export)."""


def choose_engine(engine: str | None, device: str | torch.device = "cpu", from_checkpoint: bool = True) -> str:
    """``"torch"`` or ``"onnx"`` for ``engine`` (None: ``$NAVSCORE_ENGINE``, else "auto") on ``device``;
    "auto" is onnx for a CPU network whose weights are a checkpoint file's (``from_checkpoint``)."""
    engine = engine or os.environ.get(ENGINE_ENV) or "auto"
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")
    on_cpu = torch.device(device).type == "cpu"
    if engine == "auto":
        return "onnx" if on_cpu and from_checkpoint else "torch"
    if engine == "onnx" and not on_cpu:
        raise ValueError(f"the onnx engine runs on the CPU, not {device}; use engine 'torch' there")
    return engine


def cache_dir() -> Path:
    """Where exported graphs live: ``$NAVSCORE_CACHE/onnx``, else the user's cache (never the checkout)."""
    root = os.environ.get("NAVSCORE_CACHE")
    if root:
        return Path(root) / "onnx"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "navscore_ros" / "onnx"


@contextlib.contextmanager
def empty_cache():
    """Within it, the cache is an empty temporary directory (benchmarks of the first use: the export)."""
    previous = os.environ.get("NAVSCORE_CACHE")
    with tempfile.TemporaryDirectory(prefix="navscore-cache-") as tmp:
        os.environ["NAVSCORE_CACHE"] = tmp
        try:
            yield Path(tmp)
        finally:
            if previous is None:
                os.environ.pop("NAVSCORE_CACHE", None)
            else:
                os.environ["NAVSCORE_CACHE"] = previous


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def weights_version(module: torch.nn.Module) -> int:
    """A counter that moves whenever one of ``module``'s parameters or buffers is changed in place (an
    optimiser step, load_state_dict, copy_): a network whose weights moved is no longer its checkpoint's."""
    return sum(t._version for t in itertools.chain(module.parameters(), module.buffers()))


def checkpoint_of(mark: tuple[str, int] | None, module: torch.nn.Module) -> str | None:
    """The checkpoint sha256 of ``mark`` = (sha256 of the file, :func:`weights_version` when the weights were
    loaded from it) while ``module``'s weights have not moved since; None without a mark or after a change."""
    return mark[0] if mark is not None and mark[1] == weights_version(module) else None


def cached_network(cache: dict, engine: str | None, device: str | torch.device, module: torch.nn.Module,
                   checkpoint_sha256: str | None, build: Callable[[str], object]):
    """The network of ``engine`` (:func:`choose_engine`) for ``module`` on ``device``, from ``cache`` (a dict
    the owner keeps; sessions do not pickle, so it drops it when pickled), else ``build(engine name)`` and
    kept there. Entries built for weights the module no longer holds (another checkpoint, a training step)
    are dropped first."""
    name = choose_engine(engine, device, from_checkpoint=checkpoint_sha256 is not None)
    weights = (checkpoint_sha256, None if checkpoint_sha256 else weights_version(module))
    for stale in [k for k in cache if k[2:] != weights]:
        del cache[stale]
    key = (name, str(device), *weights)
    if key not in cache:
        cache[key] = build(name)
    return cache[key]


#: ONNX Runtime's graph optimisations: "extended" (constant folding, redundant-node removal, MatMul/Add
#: and LayerNorm fusions, ...). "all" adds layout transforms for convolutions: nothing here uses them, and
#: it measured no faster (`navscore bench scorer --engines all`).
OPTIMIZATION = "extended"


def session_options(optimization: str = OPTIMIZATION):
    """One thread (the nodes run their networks on one), sequential, graph optimisations ``optimization``
    (basic | extended | all)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = {"basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
                                   "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
                                   "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}[optimization]
    so.log_severity_level = 3  # errors only: constant folding reports ops it leaves alone as warnings
    return so


def export_onnx(module: torch.nn.Module, args: tuple, path: Path, input_names: list[str], output_names: list[str],
                dynamic_axes: dict | None = None, metadata: dict[str, str] | None = None) -> None:
    """Export ``module(*args)`` (eval mode, no grad) to an ONNX file at ``path``, with ``metadata`` in the
    model's metadata_props.

    The TorchScript-based exporter of the pinned torch: several times faster to export than the
    torch.export-based one, for a graph that runs as fast (docs/ARCHITECTURE.md, "Inference engine"). torch's
    fused encoder kernel (the MHA "fast path") has no ONNX form, so it is off while tracing."""
    import onnx

    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's deprecation notice and tracer warnings
            torch.onnx.export(module.eval(), args, str(path), input_names=input_names, output_names=output_names,
                              dynamic_axes=dynamic_axes, opset_version=OPSET, dynamo=False)
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    if metadata:
        model = onnx.load(str(path))
        for key, value in metadata.items():
            model.metadata_props.add(key=key, value=value)
        onnx.save(model, str(path))


@dataclass
class Graph:
    """An ONNX Runtime session of one exported graph."""

    session: object  # onnxruntime.InferenceSession
    path: Path | None  # the cached file (None: built in memory, not cached)
    exported: bool  # whether it was exported now (False: read from the cache)
    seconds: float  # what getting it took (export + checks, or load + checks)

    def __post_init__(self):
        self.inputs = [i.name for i in self.session.get_inputs()]

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The graph's outputs; ``feeds`` may hold more arrays than the graph reads."""
        return self.session.run(None, {name: feeds[name] for name in self.inputs})

    def with_optimization(self, optimization: str) -> Graph:
        """The same cached graph in a session with other graph optimisations (benchmarks)."""
        return Graph(_session(str(self.path), optimization), self.path, False, 0.0)


def _session(model: str | bytes, optimization: str = OPTIMIZATION):
    import onnxruntime as ort

    return ort.InferenceSession(model, session_options(optimization), providers=["CPUExecutionProvider"])


def check_agreement(got: list[np.ndarray], want: list[np.ndarray], what: str) -> None:
    """EngineError unless every output ``got`` is within PROBE_TOLERANCE of ``want`` (relative to its largest
    value, at least 1) and of the same shape."""
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        b = np.asarray(b)
        if a.shape != b.shape:
            raise EngineError(f"{what}: output {i} has shape {a.shape}, torch's {b.shape}")
        scale = max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)
        err = float(np.max(np.abs(a.astype(np.float64) - b))) if b.size else 0.0
        if not err <= PROBE_TOLERANCE * scale:  # also NaN
            raise EngineError(f"{what}: output {i} differs from torch by {err:.3g} on the probe inputs")


def build_graph(kind: str, checkpoint_sha256: str | None, export: Callable[[Path], None],
                check: Callable[[Graph], None]) -> Graph:
    """The ONNX Runtime graph of one network: read from the cache entry ``<kind>-<sha256>-g<GRAPH_VERSION>.onnx``
    when it loads, belongs to that checkpoint and passes ``check``; else exported by ``export(path)`` and
    written there (``checkpoint_sha256`` None, or a cache this process cannot write: exported to a temporary
    file and not cached). ``check(graph)`` raises (EngineError) when the graph disagrees with torch; a fresh
    export that fails it is an error."""
    t0 = time.perf_counter()
    key = graph_key(kind, checkpoint_sha256)
    path = cache_dir() / f"{key}.onnx"
    if checkpoint_sha256 is not None and path.is_file():
        try:
            graph = Graph(_session(str(path)), path, False, 0.0)
            if graph.session.get_modelmeta().custom_metadata_map.get("navscore.graph") != key:
                raise EngineError(f"{path} is not the graph {key}")
            check(graph)
            graph.seconds = time.perf_counter() - t0
            return graph
        except Exception:  # noqa: BLE001 - unreadable, truncated, another graph, or wrong: export it again
            pass
    with tempfile.TemporaryDirectory(prefix="navscore-export-") as scratch:
        tmp = Path(scratch) / f"{key}.onnx"
        export(tmp)
        graph = Graph(_session(tmp.read_bytes()), path if checkpoint_sha256 else None, True, 0.0)
        check(graph)
        if checkpoint_sha256 is not None:
            try:  # atomic: a reader sees the old file or the whole new one; 0644: other processes read the cache
                write_atomic(path, lambda f: f.write(tmp.read_bytes()), permissions=0o644)
            except OSError:  # a cache this process cannot write: use the graph, do not cache it
                graph.path = None
    graph.seconds = time.perf_counter() - t0
    return graph


def graph_key(kind: str, checkpoint_sha256: str | None) -> str:
    """A cache entry's name without ``.onnx``: ``<kind>-<sha256 of the checkpoint>-g<GRAPH_VERSION>``."""
    return f"{kind}-{checkpoint_sha256 or 'memory'}-g{GRAPH_VERSION}"


def graph_metadata(kind: str, checkpoint_sha256: str | None) -> dict[str, str]:
    """What an exported graph records about itself (checked when a cache entry is read)."""
    return {"navscore.graph": graph_key(kind, checkpoint_sha256), "navscore.checkpoint_sha256": checkpoint_sha256 or "",
            "navscore.torch": torch.__version__}


def interleaved_ms(calls: dict[str, Callable[[int], object]], items: int, seconds: float, block: int = 8,
                   warmup: int = 5, min_turns: int = 1) -> dict[str, np.ndarray]:
    """Per-call wall times (ms) of each of ``calls`` (``call(i)`` runs item ``i % items``), measured in turns
    of ``block`` calls each for ``seconds`` in all (at least ``min_turns`` turns): every engine sees the same
    machine load, so their ratio holds on a machine whose speed moves 2x between runs (or within one)."""
    for call in calls.values():
        for i in range(warmup):
            call(i % items)
    times: dict[str, list[float]] = {name: [] for name in calls}
    end, i = time.perf_counter() + seconds, 0
    while i < min_turns * block or time.perf_counter() < end:
        for name, call in calls.items():
            for j in range(i, i + block):
                t0 = time.perf_counter()
                call(j % items)
                times[name].append(time.perf_counter() - t0)
        i += block
    return {name: np.asarray(t) * 1e3 for name, t in times.items()}


#: torch's own compilers, timed beside the runtime's engines by ``navscore bench scorer`` / ``bench planner``.
TORCH_COMPILERS = ("jit", "compile")


def torch_compiled(module: torch.nn.Module, example: tuple[torch.Tensor, ...], compiler: str, *,
                   dynamic: bool | None = None, check_trace: bool = True) -> Callable:
    """``module`` (eval mode) compiled by torch and called once on ``example`` under no_grad, so the first
    timed call does not compile: ``jit`` = ``torch.jit.trace`` (``check_trace``) + ``freeze`` +
    ``optimize_for_inference``; ``compile`` = ``torch.compile`` (inductor; ``dynamic`` shapes as given).
    Benchmarks only: the runtime runs ONNX Runtime or eager torch (:func:`choose_engine`)."""
    if compiler not in TORCH_COMPILERS:
        raise ValueError(f"compiler {compiler!r}: expected one of {', '.join(TORCH_COMPILERS)}")
    module = module.eval()
    with torch.no_grad():
        if compiler == "jit":
            traced = torch.jit.trace(module, example, check_trace=check_trace)
            fn = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
        else:
            fn = torch.compile(module, dynamic=dynamic)
        fn(*example)  # compiles
    return fn
