"""README.md's Executables table agrees with the nodes' parameter dataclasses (``ros/params.py``).

Each node declares its parameters once, as a frozen dataclass of ``params.param`` fields in its node file. The
table's last column must name exactly those fields, each as ```name``` or ```name` (note)``; a note must begin
with the field's default as ``params.default_text`` prints it (``required``, ``''``, ``true``, ``2.0``,
``1000``, ``dd20``), up to the first space, ``:``, ``;`` or ``,``. ``python -m navscore_ros.ros.params``
prints each node's list in that form.

Importing the node modules needs navscore_msgs from ``install/``: the dataclasses are read in a subprocess.
"""

from __future__ import annotations

import json
import re

import pytest

from tests.rosutil import REPO, ros_env, start_python, wait_output

pytestmark = pytest.mark.ros

NODES = sorted(p.stem for p in (REPO / "navscore_ros" / "ros" / "nodes").glob("*_node.py"))

DUMP = """
import dataclasses, json
from navscore_ros.ros import params
print("PARAMS " + json.dumps({
    node: {"fields": [(f.name, f.type, type(f.default).__name__, params.default_text(f))
                      for f in dataclasses.fields(cls)],
           "markdown": params.markdown(cls)}
    for node, cls in params.node_params().items()}))
"""


@pytest.fixture(scope="module")
def declared() -> dict:
    """node -> {"fields": [(name, annotation, type of the default, default as printed)], "markdown": ...}."""
    rc, out = wait_output(start_python(DUMP, env=ros_env()), timeout=120)
    assert rc == 0, out
    line = next((line for line in out.splitlines() if line.startswith("PARAMS ")), None)
    assert line is not None, out
    return json.loads(line.removeprefix("PARAMS "))


def readme_rows() -> dict[str, str]:
    """executable -> the parameter column of its row in README.md's Executables table."""
    section = (REPO / "README.md").read_text().split("### Executables", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        row = re.match(r"\| `(\w+)` \|", line)
        if row:
            rows[row.group(1)] = re.split(r"(?<!\\)\|", line)[-2].strip()  # an escaped \| is inside a cell
    return rows


def items(cell: str) -> dict[str, str | None]:
    """```a` (note), `b`, ...`` -> {"a": the note's first word, "b": None}; a comma inside a note is the note's."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(cell):
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            parts.append(cell[start:i])
            start = i + 1
    parts.append(cell[start:])
    out: dict[str, str | None] = {}
    for part in map(str.strip, parts):
        item = re.fullmatch(r"`(\w+)`(?: \((.*)\))?", part)
        assert item, f"not `name` or `name` (default ...): {part!r}"
        name, note = item.groups()
        assert name not in out, f"{name!r} listed twice"
        out[name] = None if note is None else re.match(r"[^\s:;,)]*", note).group()
    return out


def test_items_reads_names_and_the_leading_default():
    assert items("`a` (2.0), `b`, `c` ('' = x, y (z)), `d` (dd20 \\| mf8)") == \
        {"a": "2.0", "b": None, "c": "''", "d": "dd20"}


def test_every_node_has_a_readme_row_and_a_parameter_dataclass(declared):
    assert sorted(readme_rows()) == NODES
    assert sorted(declared) == NODES


@pytest.mark.parametrize("node", NODES)
def test_the_readme_lists_the_parameters_of(node, declared):
    fields = {name: printed for name, _, _, printed in declared[node]["fields"]}
    listed = items(readme_rows()[node])
    assert sorted(listed) == sorted(fields), (
        f"{node}: README.md lists {sorted(set(listed) - set(fields))} that the node lacks and lacks "
        f"{sorted(set(fields) - set(listed))}; python -m navscore_ros.ros.params prints the list")
    wrong = {name: (note, fields[name]) for name, note in listed.items() if note is not None and note != fields[name]}
    assert not wrong, f"{node}: README.md default (printed, declared): {wrong}"


@pytest.mark.parametrize("node", NODES)
def test_each_parameter_is_annotated_with_its_defaults_type(node, declared):
    """``rate_hz: float = param(2, ...)`` would declare an integer parameter."""
    assert [(name, ann) for name, ann, kind, _ in declared[node]["fields"] if ann != kind] == []


def test_the_printer_writes_the_readme_form(declared):
    for node, found in declared.items():
        assert items(found["markdown"]) == {name: printed for name, _, _, printed in found["fields"]}, node
