"""Executors for the dataset builder: run one worker function over many independent tasks.

The protocol is one method, ``map_unordered(fn, tasks) -> Iterator[result]``: results come back as
their tasks finish (not in task order), so the parent can write each one as soon as it exists. ``fn``
must be a module-level function and tasks / results picklable (they cross process and machine
boundaries).

- :class:`LocalExecutor` ``(workers)``: ``workers == 1`` (or a single task) runs in this process; ``> 1`` runs a
  ``concurrent.futures.ProcessPoolExecutor`` with the "spawn" start method (no forked torch / BLAS
  state) whose initializer pins every worker to one torch thread and one BLAS thread.
- :class:`RayExecutor` ``(address)``: the same worker function as a ``ray.remote`` task, one CPU each,
  results collected with ``ray.wait``. A task whose worker process or node dies is retried on another
  worker (``max_retries``, default :data:`RAY_TASK_RETRIES`; the tasks are pure, so a retry gives the same
  result); a task that raises is not retried. Any Ray failure that remains is one :class:`ExecutorError`
  line. ``ray`` is an optional dependency (``requirements-ray.txt``), imported only here.

Every executor runs the worker function single-threaded (torch and BLAS), the in-process one included,
so the same task gives bit-identical results on every executor and for any number of workers.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol, runtime_checkable

from navscore_ros.foundation.compute import THREAD_VARS, cpu_threads
from navscore_ros.foundation.paths import CHECKOUT

RAY_VERSION = "2.61.0"  # the version the Ray executor is tested with (requirements-ray.txt; see docs)
RAY_TASK_RETRIES = 3  # re-runs of a task whose worker or node died (system failures only)
_PACKAGE_ROOT = str(CHECKOUT)  # the directory holding navscore_ros/

_worker_ready = False
_worker_limits = None  # threadpoolctl limiter kept alive for the life of a worker process


class ExecutorError(ValueError):
    """An executor cannot be created (unknown kind, bad worker count, optional package missing)."""


@runtime_checkable
class Executor(Protocol):
    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        """Apply ``fn`` to every task; yield the results as they finish."""
        ...

    def close(self) -> None:
        ...


def init_worker() -> None:
    """Process initializer: one torch thread, one BLAS thread (idempotent)."""
    global _worker_ready, _worker_limits
    if _worker_ready:
        return
    for var in THREAD_VARS:
        os.environ[var] = "1"
    import torch  # deferred: torch only in processes that run a planner
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    with contextlib.suppress(RuntimeError):  # only settable before any inter-op work
        torch.set_num_interop_threads(1)
    _worker_limits = threadpool_limits(1)
    _worker_ready = True


@contextlib.contextmanager
def _importable_in_local_workers(local: bool):
    """A local Ray instance's processes inherit this environment when ``ray.init`` starts them: the checkout
    joins ``$PYTHONPATH`` for that call only, so navscore_ros imports there and this process's environment is
    left as it was (a child started later, e.g. from another install, must not see this checkout)."""
    path = os.environ.get("PYTHONPATH")
    if not local or _PACKAGE_ROOT in (path or "").split(os.pathsep):
        yield
        return
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, path) if p)
    try:
        yield
    finally:
        if path is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = path


class LocalExecutor:
    """``workers`` == 1: in this process; > 1: a spawn-context process pool of that many workers."""

    def __init__(self, workers: int = 1, start_method: str = "spawn"):
        if int(workers) < 1:
            raise ExecutorError(f"workers must be >= 1, got {workers}")
        self.workers = int(workers)
        self.start_method = start_method

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        tasks = list(tasks)
        if not tasks:
            return
        if self.workers == 1 or len(tasks) == 1:  # one task: a worker process would only add its start-up
            for task in tasks:
                with cpu_threads(1):
                    result = fn(task)
                yield result
            return
        ctx = mp.get_context(self.start_method)
        with cf.ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)), mp_context=ctx,
                                    initializer=init_worker) as pool:
            futures = [pool.submit(fn, t) for t in tasks]
            try:
                for fut in cf.as_completed(futures):
                    yield fut.result()
            finally:
                for fut in futures:
                    fut.cancel()

    def close(self) -> None:
        pass

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ray_call(fn: Callable[[Any], Any], task: Any) -> Any:
    init_worker()
    return fn(task)


def current_worker() -> str:
    """Where the calling code runs: ``ray node <node id, 12 hex digits>`` in a Ray worker, else ``""``."""
    ray = sys.modules.get("ray")  # never imported here: only a Ray worker has it loaded and initialised
    if ray is None or not ray.is_initialized():
        return ""
    ctx = ray.get_runtime_context()
    if ctx.worker.mode != ray.WORKER_MODE:
        return ""
    return f"ray node {ctx.get_node_id()[:12]}"


def _ray_failure(ray, exc: Exception) -> ExecutorError:
    """One line for a Ray failure: a task's own error (its message), or what Ray reports (first line)."""
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, Exception):
        cause = exc.cause
        what = f"a Ray task raised {type(cause).__name__}: {cause}"
    else:
        first = (str(exc).strip().splitlines() or [""])[0]
        what = f"Ray failed ({type(exc).__name__}: {first})"
    return ExecutorError(f"{what}; the results delivered before it are kept: run the same command again to "
                         "compute the rest")


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError(f"--executor ray needs the optional 'ray' package (pip install 'ray=={RAY_VERSION}')") from None
    return ray


class RayExecutor:
    """Tasks as ``ray.remote`` calls (one CPU each), collected with ``ray.wait`` as they finish.

    address: a running cluster (``ray://host:10001``, ``auto``, ``host:6379``), or None to start a local
    instance with ``num_cpus`` CPUs (default: all). A Ray session started here is shut down by
    :meth:`close`; one the caller started is reused and left running. On a cluster every node needs
    navscore_ros importable by its Ray workers (``PYTHONPATH=<checkout> ray start ...``), the pinned
    requirements and the planner checkpoint at the same path; the workers only read, the parent writes
    every file. max_retries: re-runs of a task whose worker or node died (docs/SCORER.md, "Ray").
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_in_flight: int | None = None,
                 max_retries: int = RAY_TASK_RETRIES):
        if int(max_retries) < 0:
            raise ExecutorError(f"max_retries must be >= 0, got {max_retries}")
        self.ray = ray = _import_ray()
        self._owned = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:
                kwargs["address"] = address
            elif num_cpus is not None:
                kwargs["num_cpus"] = int(num_cpus)
            try:
                with _importable_in_local_workers(not address):
                    ray.init(**kwargs)
            except Exception as exc:  # ConnectionError, AuthenticationError, RuntimeError, ValueError, ...
                first = (str(exc).strip().splitlines() or [""])[0]
                where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
                raise ExecutorError(f"cannot connect to {where}: {type(exc).__name__}: {first}") from None
            self._owned = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.max_in_flight = max_in_flight or max(2 * cpus, 2)
        # system failures (worker or node died) are retried, a task's own exception is not (it would recur)
        self._remote = ray.remote(num_cpus=1, max_retries=int(max_retries), retry_exceptions=False)(_ray_call)

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        ray = self.ray
        queue = list(tasks)
        queue.reverse()
        pending: list = []
        fn_ref = ray.put(fn)
        try:
            while queue or pending:
                while queue and len(pending) < self.max_in_flight:
                    pending.append(self._remote.remote(fn_ref, queue.pop()))
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise _ray_failure(ray, exc) from None
                    yield result
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)

    def close(self) -> None:
        if self._owned and self.ray.is_initialized():
            self.ray.shutdown()
        self._owned = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


EXECUTORS = ("local", "ray")


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None) -> LocalExecutor | RayExecutor:
    """``local`` -> LocalExecutor(workers); ``ray`` -> RayExecutor(address; a local instance gets
    ``workers`` CPUs, a cluster's size is its own)."""
    if kind == "local":
        if address:
            raise ExecutorError("--address is for --executor ray only")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, num_cpus=None if address else max(int(workers), 1))
    raise ExecutorError(f"unknown executor {kind!r} (known: {', '.join(EXECUTORS)})")
