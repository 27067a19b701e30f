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

``spin(node, executor=None, until=None)``
    The bounded spin loop: ``while rclpy.ok() and not until(): executor.spin_once(timeout_sec=0.25)``.
    A blocking ``executor.spin()`` sometimes misses the first SIGINT (Kilted wheels); this loop does not.
    Returns when rclpy is shut down (SIGINT/SIGTERM) or ``until()`` becomes true.

``run_node(node_factory, args=None, executor=None)``
    ``main()`` for a node: ``rclpy.init``, build the node (a startup error, e.g. a missing bag, is logged
    as one clear line and exits with status 2 instead of a traceback), spin it with :func:`spin`, then
    destroy the node and shut rclpy down cleanly (also on Ctrl-C). Returns the process exit status. If the
    node has a ``done()`` method, spinning stops when it returns true (e.g. the replay node at the end of
    its bag) and ``exit_code`` (attribute, default 0) becomes the status.

    def main(args=None) -> int:
        return run_node(lambda: MyNode(), args)
"""

from __future__ import annotations

from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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
    """Init rclpy, build and spin a node, shut down cleanly; returns the exit status (see module docstring)."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = node_factory()
        except NodeStartupError as exc:
            rclpy.logging.get_logger("navscore").error(f"cannot start: {exc}")
            return 2
        done = getattr(node, "done", None)
        spin(node, executor, until=done if callable(done) else None)
        code = int(getattr(node, "exit_code", 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        # A signal that lands inside a callback invalidates the context under a publish/response:
        # that is shutdown, not a failure. While the context is still valid it is a real error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
