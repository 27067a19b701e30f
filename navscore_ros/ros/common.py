"""Shared plumbing for the navscore rclpy nodes (``navscore_ros/ros/nodes/*_node.py``).

Every node here is a thin adapter; this module holds what they all need, so each node file stays a
parameter block, a callback and ``main``.

Topic and service names are not here: they are defined once in ``navscore_ros.names``.

API
---
``reliable_qos(depth=10)``
    RELIABLE, VOLATILE, KEEP_LAST(depth): the profile of every navscore data topic.

``declare(node, name, default, description="", check=None)``
    Declare a parameter with a description and return its value (typed like ``default``). A value of
    another type (``-p loop:=maybe``, ``-p expect:=2.5``) is a NodeStartupError naming the parameter, the
    expected type and the value given (one ``cannot start: ...`` line, exit 2); an integer for a float
    parameter (``-p rate_hz:=4``) is taken as that float. ``check`` validates the value: a callable
    ``(node, value) -> problem | None`` (the problem, e.g. "must be > 0, got -1.0", follows "parameter 'name' ");
    the checks of every node are built here: ``above(x)``, ``at_least(x, zero=...)``, ``one_of(...)``,
    ``each_of(...)`` (a comma-separated list), ``topic_name``, ``service_name``, ``torch_device``,
    ``torch_threads``, ``inference_engine``.

``refuse_unknown_parameters(node)``
    After a node declared its parameters: a NodeStartupError for an override (``-p name:=value`` or a
    ``--params-file`` key for this node or ``/**``) that names no declared parameter, with the closest
    declared name (rclpy ignores undeclared overrides without a word). ROS's own parameters
    (``use_sim_time``, ``start_type_description_service``) are declared by rclpy and stay allowed. Every
    node calls it before it opens or starts anything; :func:`run_node` calls it again after construction.

``log_bad_request(node, what, exc) -> str``
    Log a rejected request/message as one ``warn`` line naming what failed and why (the exception type
    and message; SceneValidationError already names scene token and field) and return that message, so a
    service can answer ``success=False, message=...`` with the same text and keep serving.

``Counts(name)``
    What a node received, published, skipped (and why) and dropped (and where): ``counts.add("received")``,
    ``counts.skip("wrong context width")``, ``counts.drop("/navscore/scene: queue overflow", 3)``;
    ``counts.line()`` is the one-line summary, ``counts.write_json(path)`` writes it (with ``extra``
    fields) for a runner to read; ``write_json(path, data)`` writes any dict atomically. A node keeps its
    counts in ``self.counts`` (one Counts, or a dict of them); :func:`run_node` logs them at exit (a
    ``warn`` line when anything was dropped).

``subscribe_counted(node, counts, msg_type, topic, callback, qos, raw=False)``
    ``create_subscription`` whose messages are counted ``received`` and whose lost messages are counted
    ``dropped`` and warned, from gaps in each publisher's sequence numbers (rmw's message info): Fast DDS
    reports no ``message_lost`` event when a KEEP_LAST queue overflows (measured on Kilted), so a gap is
    the only sign. A first message numbered n > 1 means n - 1 were sent before this subscription matched
    (VOLATILE topics keep nothing), unless it was published well after the match (``MATCHED_MARGIN_S``,
    from the subscription's matched event): then they reached the queue and it overflowed before the node
    took its first message (see :class:`SequenceGaps`); a later jump means the queue overflowed (the node
    is slower than its input). Messages lost after the last one received leave no gap (the replay's
    ReplayStatus counts).

``qos_to_rosbags(profile)``
    An rclpy QoSProfile -> the rosbags ``Qos`` a bag's ``metadata.yaml`` records (offered_qos_profiles).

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
    exit the node's ``counts`` are logged (:func:`log_counts`), also after Ctrl-C or SIGTERM. Once the node is destroyed and rclpy shut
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

import difflib
import faulthandler
import gc
import os
import re
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from navscore_ros.foundation.compute import device_problem
from navscore_ros.foundation.files import write_json

SPIN_TIMEOUT_S = 0.25


class NodeStartupError(RuntimeError):
    """A node cannot start (bad parameter, missing or corrupt input); the message says what to fix."""


def reliable_qos(depth: int = 10) -> QoSProfile:
    """RELIABLE + VOLATILE + KEEP_LAST(depth): the QoS of the navscore data topics."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


_TYPE_NAMES = {bool: "a bool", int: "an integer", float: "a float", str: "a string"}


def _type_name(value) -> str:
    """'a bool', 'an integer', 'a float', 'a string', 'a list' for a parameter value (bool is tested
    before int: a Python bool is an int)."""
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return _TYPE_NAMES[kind]
    return f"a {type(value).__name__}"


def declare(node: Node, name: str, default, description: str = "", check: Check | None = None):
    """Declare parameter ``name`` (statically typed like ``default``) and return its current value.

    An override of another type (``-p name:=value`` or a params file) would make rclpy raise
    InvalidParameterTypeException, a 23-line traceback; here it is a NodeStartupError naming the parameter,
    the expected type and the value given, which :func:`run_node` prints as one ``cannot start: ...`` line
    with exit status 2. One exception, as a ROS user expects: an integer given for a float parameter
    (``-p rate_hz:=4``) is accepted as that float (4.0). rcl parses a value that is no YAML number or bool
    as a string (``-p loop:=maybe`` is the string 'maybe'), so it is rejected the same way.

    ``check(node, value)`` then returns what is wrong with a value of the right type (None: nothing), and a
    problem is a NodeStartupError ``parameter 'name' <problem>``."""
    value = _declared_value(node, name, default, description)
    problem = check(node, value) if check is not None else None
    if problem:
        raise NodeStartupError(f"parameter {name!r} {problem}")
    return value


def _declared_value(node: Node, name: str, default, description: str):
    """Declare ``name`` typed like ``default`` and return its value (see :func:`declare`)."""
    try:
        node.declare_parameter(name, default, ParameterDescriptor(description=description))
        return node.get_parameter(name).value
    except InvalidParameterTypeException:
        pass
    # read the value given without a type check, then declare the parameter again with its static type
    node.declare_parameter(name, descriptor=ParameterDescriptor(description=description, dynamic_typing=True))
    given = node.get_parameter(name).value
    node.undeclare_parameter(name)
    if isinstance(default, float) and isinstance(given, int) and not isinstance(given, bool):
        node.declare_parameter(name, float(given), ParameterDescriptor(description=description),
                               ignore_override=True)
        return node.get_parameter(name).value
    hint = " (true or false)" if isinstance(default, bool) else ""
    raise NodeStartupError(f"parameter {name!r} must be {_type_name(default)}{hint}, got {given!r} "
                           f"({_type_name(given)})")


# -- parameter checks: (node, value) -> what is wrong with the value (None: nothing) ----------------------

Check = Callable[[Node, Any], "str | None"]


def above(low: float) -> Check:
    """A value > ``low`` (a rate, a period or a timeout, where 0 and below mean nothing)."""
    return lambda _node, v: None if v > low else f"must be > {low:g}, got {v!r}"


def at_least(low: float, zero: str = "") -> Check:
    """A value >= ``low``; ``zero`` says what 0 means where it means something ("0 = no limit")."""
    note = f" ({zero})" if zero else ""
    return lambda _node, v: None if v >= low else f"must be >= {low:g}{note}, got {v!r}"


def one_of(*choices: str) -> Check:
    """One of ``choices`` ('' among them where '' means "the default")."""
    names = ", ".join(repr(c) for c in choices)
    return lambda _node, v: None if v in choices else f"must be one of {names}, got {v!r}"


def each_of(*choices: str) -> Check:
    """A comma-separated list of ``choices`` ('' = none)."""
    def check(_node: Node, v: str) -> str | None:
        bad = [x.strip() for x in v.split(",") if x.strip() and x.strip() not in choices]
        return f"has unknown {', '.join(map(repr, bad))} (known: {', '.join(choices)}), got {v!r}" if bad else None

    return check


_RCL_WHERE = re.compile(r"^failed to resolve name: |, at \S+:\d+$")


def _name_problem(node: Node, value: str, is_service: bool) -> str | None:
    """ROS's own rule for a topic or service name: rcl expands it for this node (``~``, ``{node}``) and
    validates the result (``Node.resolve_topic_name``, what ``create_publisher`` does), so a name refused
    here is one a publisher, subscription, service or client would refuse with a traceback."""
    kind = "service" if is_service else "topic"
    try:
        if is_service:
            node.resolve_service_name(value, only_expand=True)
        else:
            node.resolve_topic_name(value, only_expand=True)
    except RuntimeError as exc:  # rclpy's RCLError: "failed to resolve name: <rule>, at <rcl source>:<line>"
        return f"{value!r} is not a valid {kind} name ({_RCL_WHERE.sub('', str(exc))})"
    return None


def topic_name(node: Node, value: str) -> str | None:
    """A ROS topic name (see :func:`_name_problem`)."""
    return _name_problem(node, value, is_service=False)


def service_name(node: Node, value: str) -> str | None:
    """A ROS service name (see :func:`_name_problem`)."""
    return _name_problem(node, value, is_service=True)


def torch_device(_node: Node, value: str) -> str | None:
    """The check of planner_node's and scorer_node's ``device`` (``foundation.compute.device_problem``)."""
    return device_problem(value)


torch_threads = at_least(0, "0 = the libraries' defaults")  # planner_node's and scorer_node's ``threads``
#: planner_node's and scorer_node's ``engine``: core/inference.py's ENGINES or '' (the process's default); named
#: here because importing core/inference imports torch, which parameter checks do not need
inference_engine = one_of("", "auto", "onnx", "torch")


def refuse_unknown_parameters(node: Node) -> None:
    """NodeStartupError for a parameter override that names no declared parameter (see module docstring).

    rclpy keeps the overrides for this node (``-p``, and ``--params-file`` keys under the node's name or
    ``/**``) in ``Node._parameter_overrides`` (no public accessor) and silently ignores the undeclared ones."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    unknown = sorted(name for name in overrides if not node.has_parameter(name))
    if not unknown:
        return
    known = sorted(node.list_parameters([], 0).names)
    close = difflib.get_close_matches(unknown[0], known, n=1)
    hint = f"did you mean {close[0]!r}?" if close else f"known: {', '.join(known)}"
    more = f"; also unknown: {', '.join(map(repr, unknown[1:]))}" if len(unknown) > 1 else ""
    raise NodeStartupError(f"unknown parameter {unknown[0]!r} ({hint}){more}")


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
    """Counters of one node: named events (``received``, ``published``, ...), skips with their reason (a
    message the node looked at and set aside) and drops with where they happened (a message the node
    never got: see :func:`subscribe_counted`). The ``events`` named at construction are always reported,
    zero when they never happened."""

    def __init__(self, name: str, events: tuple[str, ...] = ()):
        self.name = name
        self.events: Counter[str] = Counter(dict.fromkeys(events, 0))
        self.skipped: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()

    def add(self, event: str, n: int = 1) -> None:
        self.events[event] += n

    def skip(self, reason: str) -> None:
        self.skipped[reason] += 1

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] += n

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def as_dict(self) -> dict:
        return {**dict(self.events), "skipped": sum(self.skipped.values()), "skipped_by_reason": dict(self.skipped),
                "dropped": self.total_dropped, "dropped_by_reason": dict(self.dropped)}

    def line(self) -> str:
        events = ", ".join(f"{k} {v}" for k, v in self.events.items()) or "nothing"
        return f"{self.name} counts: {events}, skipped {_with_reasons(self.skipped)}, dropped {_with_reasons(self.dropped)}"

    def write_json(self, path: str | os.PathLike, **extra) -> None:
        """Write the counts (and ``extra``) to ``path`` (see :func:`write_json`)."""
        write_json(path, {"node": self.name, **self.as_dict(), **extra})


def _with_reasons(counter: Counter) -> str:
    """'0', or '3 (reason a: 2; reason b: 1)'."""
    total = sum(counter.values())
    reasons = f" ({'; '.join(f'{k}: {v}' for k, v in counter.most_common())})" if total else ""
    return f"{total}{reasons}"


def node_counts(node) -> list[Counts]:
    """The node's ``counts`` attribute as a list: one Counts, a dict or a list of them, or none."""
    counts = getattr(node, "counts", None)
    if counts is None:
        return []
    if isinstance(counts, Counts):
        return [counts]
    return list(counts.values()) if isinstance(counts, dict) else list(counts)


def log_counts(node: Node) -> None:
    """Log every Counts of the node, one line each: ``warn`` when it dropped anything, else ``info``.
    Through rclpy.logging (stderr), not the node's /rosout logger: the context may be shutting down.
    One call site per severity: rclpy raises "Logger severity cannot be changed between calls" when one
    line of code logs at two severities (a recorder with drops on one topic and none on another)."""
    logger = rclpy.logging.get_logger(node.get_name())
    for counts in node_counts(node):
        if counts.total_dropped:
            logger.warning(counts.line())
        else:
            logger.info(counts.line())


# A first message published at least this long after the subscription matched: the ones before it (after the
# match too) reached the queue, which overflowed before the node took its first message (a busy machine).
MATCHED_MARGIN_S = 0.25


class SequenceGaps:
    """Messages a subscription never got, from each publisher's sequence numbers (1, 2, 3, ... per DDS
    writer, rmw's ``publication_sequence_number``). ``update(info)`` returns (missed before the subscription
    matched, missed in its full queue).

    The gap before a publisher's first message (numbered n > 1) has two causes that the numbers alone do
    not tell apart: sent before this subscription matched (VOLATILE keeps nothing), or sent after it and
    lost in the queue before the node took its first message (a loaded machine, a small queue: seen under
    load as "6 sent before this node matched" from a replay that had waited for this node). ``matched(t)``
    records when the subscription matched a publisher (its matched event, wall clock ns, the clock of the
    message's ``source_timestamp``); a first message published at least ``margin_s`` after the latest
    match before it means its predecessors came after the match too: a queue overflow. A first message
    published around or before the match (or before any match was seen), a sent-before-matched gap."""

    def __init__(self, margin_s: float = MATCHED_MARGIN_S):
        self._last: dict[str, int] = {}
        self._matched_ns: list[int] = []
        self._margin_ns = int(margin_s * 1e9)

    def matched(self, when_ns: int) -> None:
        self._matched_ns.append(when_ns)

    def _matched_long_before(self, published_ns: int | None) -> bool:
        if not published_ns:
            return False
        before = [t for t in self._matched_ns if t <= published_ns]
        return bool(before) and published_ns - max(before) >= self._margin_ns

    def update(self, info) -> tuple[int, int]:
        seq = info.get("publication_sequence_number") if info else None
        if not seq:  # an rmw without sequence numbers: nothing to compare
            return 0, 0
        gid = info.get("publisher_gid") or {}
        key = repr(gid.get("data", gid))
        last = self._last.get(key)
        self._last[key] = max(seq, last or 0)
        if last is None:
            if self._matched_long_before(info.get("source_timestamp")):
                return 0, seq - 1
            return seq - 1, 0
        return 0, max(seq - last - 1, 0)


def subscribe_counted(node: Node, counts: Counts, msg_type, topic: str, callback: Callable, qos: QoSProfile,
                      raw: bool = False, event: str = "received"):
    """``node.create_subscription`` that counts each message as ``event`` (default ``received``) and each
    lost one ``dropped`` (by reason) with a ``warn`` line when the loss is seen (see the module docstring),
    then calls ``callback(msg)``."""
    gaps = SequenceGaps()
    logger = node.get_logger()

    def on_matched(status) -> None:
        if status.current_count_change > 0:  # a publisher matched (not one that went away)
            gaps.matched(time.time_ns())

    def on_message(msg, info) -> None:
        counts.add(event)
        before, between = gaps.update(info)
        if before:
            counts.drop(f"{topic}: sent before this node matched", before)
            logger.warning(f"{topic}: {before} message(s) were published before this node's subscription "
                           f"matched and are lost (VOLATILE keeps nothing: start the subscribers first, or "
                           f"make the publisher wait, e.g. scene_replay_node -p wait_for_subscribers:=N)")
        if between:
            counts.drop(f"{topic}: queue overflow", between)
            logger.warning(f"{topic}: {between} message(s) dropped before this node took them (KEEP_LAST "
                           f"{qos.depth} queue overflowed: the node is slower than its input); "
                           f"{counts.total_dropped} dropped so far")
        callback(msg)

    return node.create_subscription(msg_type, topic, on_message, qos, raw=raw,
                                    event_callbacks=SubscriptionEventCallbacks(matched=on_matched))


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
