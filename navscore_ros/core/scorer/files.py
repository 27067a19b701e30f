"""Paths and JSON shared by the scorer package: the repository root, paths recorded relative to it, and
JSON without NaN."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]  # the directory holding navscore_ros/, config/, checkpoints/


def repo_relative(path: str | os.PathLike) -> str:
    """Repo-relative path when inside the repository, else the absolute path (how files record paths)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def repo_path(path: str | os.PathLike) -> Path:
    """A path as recorded by :func:`repo_relative` (or a config's repo-relative path) back to a filesystem path."""
    p = Path(path)
    return p if p.is_absolute() else REPO / p


def jsonable(obj):
    """NaN and inf become null (JSON has no NaN); numpy scalars and arrays become Python numbers and lists."""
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
    writes as JSON. NaN / inf come out as ``null`` (strict JSON readers reject ``NaN``), and anything
    :func:`jsonable` missed raises instead of writing invalid JSON. ``kwargs`` go to ``json.dumps``
    (``indent``, ``sort_keys``, ``default``)."""
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)
