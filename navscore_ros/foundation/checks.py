"""Check first: what a long command writes at its end is tested before its work starts.

``navscore eval`` labelled a whole bag before it found that ``--csv`` pointed into a
read-only directory; a long command calls :func:`check_output_file` / :func:`check_output_dir` on each
output path first, so a path it cannot write is one error line before anything is computed. The test is
real, not a permission guess (``os.access`` says yes to root on a read-only directory, and knows nothing of
read-only mounts): a temporary file is created and removed in the nearest existing directory, and an
existing output file is opened for appending (its content and times are not changed). Nothing is created
that the command would not create anyway.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path a command cannot write; the message names the option and the path."""


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _probe(base: Path, flag: str, path: str | os.PathLike) -> None:
    if not base.is_dir():
        raise OutputPathError(f"{flag} {path}: cannot write there ({base} is not a directory)")
    try:
        with tempfile.NamedTemporaryFile(dir=base, prefix=".navscore-write-check-"):
            pass
    except OSError as exc:
        raise OutputPathError(f"{flag} {path}: cannot write in {base} ({exc.strerror or exc})") from None


def check_output_file(path: str | os.PathLike | None, flag: str) -> None:
    """OutputPathError unless ``path`` (None: not asked for) can be written as a file: not a directory, and
    its directory (created by the command when missing) writable."""
    if path is None or str(path) == "":
        return
    p = Path(path)
    if p.is_dir():
        raise OutputPathError(f"{flag} {path}: is a directory, expected a file name")
    if p.exists():
        try:
            with p.open("ab"):
                pass
        except OSError as exc:
            raise OutputPathError(f"{flag} {path}: cannot write it ({exc.strerror or exc})") from None
        return
    _probe(_nearest_existing(p.parent), flag, path)


def check_output_dir(path: str | os.PathLike | None, flag: str) -> None:
    """OutputPathError unless ``path`` (None: not asked for) is, or can be created as, a writable directory."""
    if path is None or str(path) == "":
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{flag} {path}: exists and is not a directory")
    _probe(_nearest_existing(p), flag, path)
