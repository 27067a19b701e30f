"""Paths and JSON shared by the scorer package: the repository root, paths recorded relative to it, and
JSON without NaN."""

from __future__ import annotations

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
    """NaN and inf become null (JSON has no NaN); numpy scalars become Python numbers."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
