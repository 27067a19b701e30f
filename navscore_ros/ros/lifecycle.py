"""How a navscore rclpy node runs: its ``main``, its spin loop, its stop on a signal, its refused requests.

Every node is a thin adapter (a parameter block, a callback and ``main``); what they all need to run is here.

``log_bad_request(node, what, exc) -> str``
    Log a rejected request/message as one ``warn`` line naming what failed and why (the exception type
    and message; SceneValidationError already names scene token and field) and return that message, so a
    service can answer ``success=False, message=...`` with the same text and keep serving.

``spin(node, executor=None, until=None)``
    The bounded spin loop: ``while rclpy.ok() and not until(): executor.spin_once(timeout_sec=0.25)``.
    Returns when rclpy is shut down or ``until()`` becomes true.

``run_node(node_factory, args=None, executor=None)``
    ``main()`` for a node: ``rclpy.init``, build the node (a startup error, e.g. a missing bag or an unknown
    parameter, is logged as one clear line and exits with status 2 instead of a traceback), spin it with :func:`spin`, then
    destroy the node and shut rclpy down cleanly (also on Ctrl-C or SIGTERM, which stop the spin loop
    within 0.25 s; a repeated signal during cleanup is ignored). Returns the process exit status. If the
    node has a ``done()`` method, spinning stops when it returns true (e.g. the replay node at the end of
    its bag) and ``exit_code`` (attribute, default 0, read after ``destroy_node``) becomes the status. At
    exit the node's ``counts`` are logged (``counting.log_counts``), also after Ctrl-C or SIGTERM. Once the node is destroyed and rclpy shut
    down, SIGINT and SIGTERM are ignored: the interpreter's own teardown (modules, torch, the DDS
    participant; seconds on a loaded machine) runs with Python's handlers already removed, and a stop
    request arriving then killed a finished node with status -2 (``stop`` in ``ros/pipeline.py`` sends one
    to every node still alive). A process hung in that teardown still yields to SIGKILL. The objects alive
    then are frozen (``gc.freeze``) so that the teardown's collections skip them: with torch loaded they took
    15 s on a loaded machine (load 18 on 2 cores; 4 s frozen), and run-pipeline SIGKILLed nodes that had
    finished.

    def main(args=None) -> int:
        return run_node(lambda: MyNode(), args)
"""

from __future__ import annotations

import faulthandler
import gc
import signal
import threading
from collections.abc import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from navscore_ros.ros.counting import log_counts
from navscore_ros.ros.errors import NodeStartupError
from navscore_ros.ros.params import refuse_unknown_parameters

SPIN_TIMEOUT_S = 0.25


def log_bad_request(node: Node, what: str, exc: BaseException) -> str:
    """Log a rejected request or message (one warn line) and return the text for a service answer."""
    message = f"{what}: {type(exc).__name__}: {exc}"
    node.get_logger().warning(message)
    return message


def spin(node: Node, executor=None, until: Callable[[], bool] | None = None) -> None:
    """Bounded spin loop (see module docstring); returns on shutdown or when ``until()`` is true."""
    executor = executor if executor is not None else SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not (until is not None and until()):
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    finally:
        executor.remove_node(node)


def run_node(node_factory: Callable[[], Node], args: list[str] | None = None, executor=None) -> int:
    """Init rclpy, build and spin a node, shut down cleanly; returns the exit status (see module docstring).

    SIGINT/SIGTERM only set a flag that the spin loop reads (at most 0.25 s later); the node is then
    destroyed and rclpy shut down here, in this thread, one after the other. rclpy's own handlers are not
    installed: they shut the context down from rclpy's signal thread while this thread may already be
    destroying the node's publishers, which segfaulted in ``Publisher.destroy`` (about 1 stop in 15 under
    load). A repeated signal during cleanup just sets the flag again.
    SIGUSR1 dumps every thread's stack to stderr (``ros/pipeline.py::stop`` asks for it before a SIGKILL);
    so does a fatal signal (SIGSEGV, SIGABRT, ...) before the process dies."""
    faulthandler.enable(all_threads=True)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    stopping = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    node = None
    try:
        try:
            node = node_factory()
            refuse_unknown_parameters(node)  # each node checks before it starts anything; this catches the rest
        except NodeStartupError as exc:
            rclpy.logging.get_logger("navscore").error(f"cannot start: {exc}")
            return 2
        done = getattr(node, "done", None)
        spin(node, executor, until=lambda: stopping.is_set() or (callable(done) and done()))
    finally:
        if node is not None:
            try:
                log_counts(node)
            finally:
                node.destroy_node()
        rclpy.try_shutdown(uninstall_handlers=False)
        for sig in (signal.SIGINT, signal.SIGTERM):  # the work is done: a stop request now must not kill the exit
            signal.signal(sig, signal.SIG_IGN)
        gc.freeze()  # the teardown's collections skip what exists now (torch's objects: 15 s on a loaded machine)
    return int(getattr(node, "exit_code", 0))  # after destroy_node: closing an output can fail (an empty recording)
