"""Helpers for tests that run ``navscore`` commands and read what they print.

    rc, out, err = finish(navscore("eval-bag", str(bag), cwd=tmp_path), timeout=120)
    summary = last_json(out)              # the last line of the output, parsed as JSON (asserted)
    report = tagged_json(out, "CLIENT")   # the JSON after "CLIENT " on the first line that starts so

``last_json`` is what a command's "last line is a JSON summary" contract promises: the last non-blank line
must be JSON (a command whose last line is anything else fails the test), ``strict=True`` also refuses
NaN / Infinity (what most JSON readers do).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
NAVSCORE = REPO / ".venv" / "bin" / "navscore"


def strict_json(text: str) -> Any:
    """``json.loads`` that rejects NaN / Infinity."""
    def reject(name: str):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=reject)


def last_json(text: str, *, strict: bool = False) -> Any:
    """The last non-blank line of ``text`` (a command's output), parsed as JSON; fails the test, with the
    output's end, when there is none or it is not JSON."""
    lines = text.strip().splitlines()
    assert lines, "no output: expected a JSON last line"
    try:
        return strict_json(lines[-1]) if strict else json.loads(lines[-1])
    except ValueError as e:
        raise AssertionError(f"the last line is not {'strict ' if strict else ''}JSON ({e}):\n{text[-2000:]}") from e


def tagged_json(text: str, tag: str) -> Any:
    """The JSON after ``tag`` and one space on the first line of ``text`` that starts with them (a helper
    process's ``CLIENT {...}`` report); fails the test, with the output, when no line does."""
    prefix = tag + " "
    line = next((x for x in text.splitlines() if x.startswith(prefix)), None)
    assert line is not None, f"no line starting with {prefix!r} in:\n{text}"
    return json.loads(line[len(prefix):])


def navscore(*args: str, cwd: Path) -> subprocess.Popen:
    """``navscore ARGS`` (the venv's CLI wrapper) in ``cwd``, unbuffered, stdout and stderr captured apart."""
    return subprocess.Popen([str(NAVSCORE), *args], cwd=cwd, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str, str]:
    """(rc, stdout, stderr) of a process within ``timeout``; killed (rc None) past it."""
    try:
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
        return None, out, err
