"""Parameter declaration and checks of the navscore rclpy nodes (``navscore_ros/ros/nodes/*_node.py``).

Each node's parameters are written once, as a frozen dataclass in its node file; the node declares them with
one call and reads typed values::

    @dataclass(frozen=True)
    class CounterParams:
        topic: str = params.param(SCENE_TOPIC, "Scene topic", params.topic_name)
        timeout_s: float = params.param(30.0, "exit 1 after this long", params.above(0))

    self.params = params.declare_all(self, CounterParams)   # then self.params.timeout_s

README.md's Executables table lists them; ``tests/ros/test_ros_params_readme.py`` checks that it names every field
and prints its default as :func:`default_text` does (``python -m navscore_ros.ros.params`` prints each node's
list in the README's form).

API
---
``param(default, description, check=None, required="")``
    A field of a parameter dataclass: its default (which sets the ROS type), the one-line description ROS
    shows for it and its check (below). ``required``: an example value; the parameter must then be given
    (a default '' means "not given"): ``parameter 'bag' is required (-p bag:=PATH)``.

``declare_all(node, params_class) -> params_class instance``
    :func:`declare` for every field, in field order (so every parameter is declared whatever the others
    say), then :func:`refuse_unknown_parameters`, then the required check; returns the values.

``node_params()``, ``default_text(field)``, ``markdown(params_class)``
    Executable name -> its parameter dataclass (imports every node module); a field's default as the README
    prints it; a dataclass's parameter list in the README's form.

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
    node calls it before it opens or starts anything; ``lifecycle.run_node`` calls it again after construction.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node

from navscore_ros.foundation.compute import device_problem
from navscore_ros.ros.errors import NodeStartupError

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
    the expected type and the value given, which ``lifecycle.run_node`` prints as one ``cannot start: ...`` line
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


# -- a node's parameters, written once: a frozen dataclass of param() fields ------------------------------

P = TypeVar("P")


def param(default, description: str, check: Check | None = None, required: str = ""):
    """A field of a node's parameter dataclass (see the module docstring)."""
    return dataclasses.field(default=default,
                             metadata={"description": description, "check": check, "required": required})


def declare_all(node: Node, params_class: type[P]) -> P:
    """Declare every field of ``params_class`` on ``node`` and return their values (see the module docstring)."""
    fields = dataclasses.fields(params_class)
    values = {f.name: declare(node, f.name, f.default, f.metadata["description"], f.metadata["check"])
              for f in fields}
    refuse_unknown_parameters(node)
    for f in fields:
        if f.metadata["required"] and values[f.name] == f.default:
            raise NodeStartupError(f"parameter {f.name!r} is required (-p {f.name}:={f.metadata['required']})")
    return params_class(**values)


def is_params_class(obj) -> bool:
    """A dataclass whose fields are all :func:`param` fields."""
    return (isinstance(obj, type) and dataclasses.is_dataclass(obj) and bool(dataclasses.fields(obj))
            and all("description" in f.metadata for f in dataclasses.fields(obj)))


def default_text(f: dataclasses.Field) -> str:
    """A field's default as README.md prints it: required, '' (an empty string), true / false, 2.0, 1000, dd20."""
    if f.metadata.get("required"):
        return "required"
    if isinstance(f.default, bool):
        return str(f.default).lower()
    if isinstance(f.default, str):
        return f.default or "''"
    return repr(f.default)


def node_params() -> dict[str, type]:
    """Executable name -> its parameter dataclass, for every ``nodes/*_node.py`` (imports them: needs
    ``install/`` sourced, for navscore_msgs)."""
    out = {}
    for path in sorted((Path(__file__).parent / "nodes").glob("*_node.py")):
        module = importlib.import_module(f"navscore_ros.ros.nodes.{path.stem}")
        found = [v for v in vars(module).values() if is_params_class(v) and v.__module__ == module.__name__]
        if len(found) != 1:
            raise RuntimeError(f"{path.name}: {len(found)} parameter dataclasses, expected one")
        out[path.stem] = found[0]
    return out


def markdown(params_class: type) -> str:
    """The README's parameter list of ``params_class``: ```name` (default), ...`` in field order."""
    return ", ".join(f"`{f.name}` ({default_text(f)})" for f in dataclasses.fields(params_class))


if __name__ == "__main__":  # python -m navscore_ros.ros.params: each node's parameters as README.md lists them
    for name, cls in node_params().items():
        print(f"{name}: {markdown(cls)}")
