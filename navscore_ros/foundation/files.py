"""Writing files whole and JSON strictly.

A reader (another process, a later run, a crash's survivor) sees the old file or the whole new one, never
half of one: every file is written to a temporary sibling, flushed and renamed into place. JSON is strict:
NaN and inf become ``null`` (JSON has no NaN; strict readers reject it) and numpy values become Python ones.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def write_atomic(path: str | os.PathLike, write: Callable[[Any], None], mode: str = "wb", *,
                 fsync: bool = True, permissions: int | None = None, newline: str | None = None) -> Path:
    """``write(file)`` into a temporary sibling of ``path`` (made, with its parent, here), flushed (and
    fsync'ed), then renamed over ``path``; on any error the temporary file is removed and ``path`` is left as
    it was. ``permissions``: chmod the file before the rename (a shared cache other users read); ``newline``:
    ``open``'s, for a text mode (``""`` for csv)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, mode, **({} if newline is None else {"newline": newline})) as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        if permissions is not None:
            os.chmod(tmp, permissions)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def jsonable(obj):
    """NaN and inf become None (JSON has no NaN); numpy scalars and arrays become Python numbers and lists."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def json_text(obj, **kwargs) -> str:
    """``json.dumps`` of :func:`jsonable` ``(obj)`` with ``allow_nan=False``: what every command prints or
    writes as JSON. NaN / inf come out as ``null``, and anything :func:`jsonable` missed raises instead of
    writing invalid JSON. ``kwargs`` go to ``json.dumps`` (``indent``, ``sort_keys``, ``default``)."""
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)


def write_json(path: str | os.PathLike, data, *, fsync: bool = True) -> Path:
    """``data`` as strict JSON (indent 1, one trailing newline) written atomically to ``path``."""
    text = json_text(data, indent=1) + "\n"
    return write_atomic(path, lambda f: f.write(text), "w", fsync=fsync)
