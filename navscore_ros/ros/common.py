"""Shared plumbing for the navscore rclpy nodes (``navscore_ros/ros/nodes/*_node.py``).

Every node here is a thin adapter; this module holds what they all need, so each node file stays a
parameter block, a callback and ``main``.

Topic and service names are not here: they are defined once in ``navscore_ros.names``.

API
---
``reliable_qos(depth=10)``
    RELIABLE, VOLATILE, KEEP_LAST(depth): the profile of every navscore data topic.

``declare(node, name, default, description="")``
    Declare a parameter with a description and return its value (typed like ``default``).

``log_bad_request(node, what, exc) -> str``
    Log a rejected request/message as one ``warn`` line naming what failed and why (the exception type
    and message; SceneValidationError already names scene token and field) and return that message, so a
    service can answer ``success=False, message=...`` with the same text and keep serving.

``Counts(name)``
    What a node received, published and skipped (and why): ``counts.add("received")``,
    ``counts.skip("wrong context width")``; ``counts.line()`` is the one-line summary a node logs at exit,
    ``counts.write_json(path)`` writes it (with ``extra`` fields) for a runner to read;
    ``write_json(path, data)`` writes any dict atomically.

``qos_to_rosbags(profile)``
    An rclpy QoSProfile -> the rosbags ``Qos`` a bag's ``metadata.yaml`` records (offered_qos_profiles).

``spin(node, executor=None, until=None)``
    The bounded spin loop: ``while rclpy.ok() and not until(): executor.spin_once(timeout_sec=0.25)``.
    Returns when rclpy is shut down or ``until()`` becomes true.

``run_node(node_factory, args=None, executor=None)``
    ``main()`` for a node: ``rclpy.init``, build the node (a startup error, e.g. a missing bag, is logged
    as one clear line and exits with status 2 instead of a traceback), spin it with :func:`spin`, then
    destroy the node and shut rclpy down cleanly (also on Ctrl-C or SIGTERM, which stop the spin loop
    within 0.25 s; a repeated signal during cleanup is ignored). Returns the process exit status. If the
    node has a ``done()`` method, spinning stops when it returns true (e.g. the replay node at the end of
    its bag) and ``exit_code`` (attribute, default 0) becomes the status.

    def main(args=None) -> int:
        return run_node(lambda: MyNode(), args)
"""

from __future__ import annotations

import faulthandler
import json
import os
import signal
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

SPIN_TIMEOUT_S = 0.25


class NodeStartupError(RuntimeError):
    """A node cannot start (bad parameter, missing or corrupt input); the message says what to fix."""


def reliable_qos(depth: int = 10) -> QoSProfile:
    """RELIABLE + VOLATILE + KEEP_LAST(depth): the QoS of the navscore data topics."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def declare(node: Node, name: str, default, description: str = ""):
    """Declare parameter ``name`` (type from ``default``) and return its current value."""
    node.declare_parameter(name, default, ParameterDescriptor(description=description))
    return node.get_parameter(name).value


def log_bad_request(node: Node, what: str, exc: BaseException) -> str:
    """Log a rejected request or message (one warn line) and return the text for a service answer."""
    message = f"{what}: {type(exc).__name__}: {exc}"
    node.get_logger().warning(message)
    return message


def transient_local_qos(depth: int = 1) -> QoSProfile:
    """RELIABLE + TRANSIENT_LOCAL + KEEP_LAST(depth): a latched topic (a late subscriber gets the last message)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Counts:
    """Counters of one node: named events (``received``, ``published``, ...) and skips with their reason.
    The ``events`` named at construction are always reported, zero when they never happened."""

    def __init__(self, name: str, events: tuple[str, ...] = ()):
        self.name = name
        self.events: Counter[str] = Counter(dict.fromkeys(events, 0))
        self.skipped: Counter[str] = Counter()

    def add(self, event: str, n: int = 1) -> None:
        self.events[event] += n

    def skip(self, reason: str) -> None:
        self.skipped[reason] += 1

    def as_dict(self) -> dict:
        return {**dict(self.events), "skipped": sum(self.skipped.values()), "skipped_by_reason": dict(self.skipped)}

    def line(self) -> str:
        events = ", ".join(f"{k} {v}" for k, v in self.events.items()) or "nothing"
        skips = sum(self.skipped.values())
        reasons = f" ({'; '.join(f'{k}: {v}' for k, v in self.skipped.most_common())})" if skips else ""
        return f"{self.name} counts: {events}, skipped {skips}{reasons}"

    def write_json(self, path: str | os.PathLike, **extra) -> None:
        """Write the counts (and ``extra``) to ``path`` (see :func:`write_json`)."""
        write_json(path, {"node": self.name, **self.as_dict(), **extra})


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as JSON to ``path`` atomically (a temporary sibling renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def qos_to_rosbags(profile: QoSProfile):
    """An rclpy QoSProfile -> ``rosbags.interfaces.Qos`` (what rosbag2 writes as an offered QoS profile)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(d) -> QosTime:
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        if sec >= 0x7FFFFFFF:  # rmw's "infinite" (the default): written as rosbag2 writes it
            return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
        return QosTime(sec, nsec)

    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)), durability=QosDurability(int(profile.durability)),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def set_torch_threads(threads: int) -> None:
    """torch CPU threads for this process (0 = leave torch's default); imports torch."""
    if threads < 0:
        raise NodeStartupError(f"parameter 'threads' must be >= 0 (0 = torch's default), got {threads}")
    if threads:
        import torch

        torch.set_num_threads(threads)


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
    code = 0
    try:
        try:
            node = node_factory()
        except NodeStartupError as exc:
            rclpy.logging.get_logger("navscore").error(f"cannot start: {exc}")
            return 2
        done = getattr(node, "done", None)
        spin(node, executor, until=lambda: stopping.is_set() or (callable(done) and done()))
        code = int(getattr(node, "exit_code", 0))
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(uninstall_handlers=False)
    return code
