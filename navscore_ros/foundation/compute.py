"""Where the numbers are computed: CPU threads and the torch device.

Thread counts matter twice here: the ROS nodes share a machine's few cores, and CPU kernels choose their
blocking by thread count (a pool worker and the in-process executor must compute the same bits). torch is
imported only by the functions that need it.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

#: Environment variables the BLAS / OpenMP libraries read when they load (set before numpy is imported in a
#: fresh process, e.g. a pool worker or a child the CLI starts).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")


def single_thread_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of ``env`` (default: this process's) with every :data:`THREAD_VARS` set to 1."""
    return {**(os.environ if env is None else env), **dict.fromkeys(THREAD_VARS, "1")}


def set_cpu_threads(threads: int) -> None:
    """CPU threads of this process's torch and of the BLAS / OpenMP pools numpy and scipy use (threadpoolctl),
    for the rest of its life (0 = leave their defaults); imports torch. Both matter: a node that pinned torch
    alone still ran the exact components' small matrix products on every core, against the other nodes."""
    if threads:
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(threads)
        threadpool_limits(threads)


@contextlib.contextmanager
def cpu_threads(threads: int = 1) -> Iterator[None]:
    """torch (when it is loaded) and the BLAS / OpenMP pools on ``threads`` threads inside
    the block, restored after."""
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        with threadpool_limits(threads):
            if torch is not None:
                torch.set_num_threads(threads)
            yield
    finally:
        if torch is not None and before is not None:
            torch.set_num_threads(before)


def device_problem(value: str) -> str | None:
    """Why ``value`` is no torch device this process can use, or None: cpu | cuda | cuda:N | auto (CUDA when
    present), and CUDA available when asked for. Imports torch only for a CUDA request."""
    if value in ("cpu", "auto", ""):
        return None
    head, _, index = value.partition(":")
    if head != "cuda" or (index and not index.isdigit()):
        return f"must be cpu, cuda, cuda:N or auto, got {value!r}"
    import torch

    if not torch.cuda.is_available():
        return f"is {value!r} but CUDA is not available (torch {torch.__version__}): use cpu or auto"
    if index and int(index) >= torch.cuda.device_count():
        return f"is {value!r} but this machine has {torch.cuda.device_count()} CUDA device(s)"
    return None


def pick_device(device: str | None = None):
    """A ``torch.device``: "cpu", "cuda", "cuda:1", or None / "auto" = CUDA when present, else CPU."""
    import torch

    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)
