"""The one exception every navscore rclpy node raises when it cannot start.

``NodeStartupError``
    A bad parameter, a missing or corrupt input: :func:`navscore_ros.ros.lifecycle.run_node` prints it as
    one ``cannot start: ...`` line and exits with status 2 instead of a traceback.
"""

from __future__ import annotations


class NodeStartupError(RuntimeError):
    """A node cannot start (bad parameter, missing or corrupt input); the message says what to fix."""
