"""Progress bars of the long-running commands: one helper so every command behaves the same.

A bar goes to stderr (stdout stays the command's output, its last line JSON), and only when stderr is a
terminal and the command was not given ``--quiet``: piped or logged runs (tests, CI, ``| tee``) get no
bar characters in their output. Core functions that draw their own tqdm bar take a ``progress`` bool:
pass :func:`show_progress` so they follow the same rule.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable

from tqdm import tqdm

QUIET_HELP = "no progress bar (there is none either when stderr is not a terminal)"


def add_quiet_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--quiet`` flag of a command with a progress bar."""
    parser.add_argument("--quiet", action="store_true", help=QUIET_HELP)


def show_progress(quiet: bool) -> bool:
    """Whether a bar is drawn: not ``--quiet`` and stderr is a terminal."""
    return not quiet and sys.stderr.isatty()


def progress(iterable: Iterable | None = None, quiet: bool = False, **kwargs) -> tqdm:
    """A tqdm bar on stderr over ``iterable`` (or a manual one: ``iterable=None``, ``total=``, ``.update``),
    disabled by ``quiet`` and, through ``disable=None``, when stderr is not a terminal."""
    return tqdm(iterable, file=sys.stderr, disable=True if quiet else None, dynamic_ncols=True, **kwargs)
