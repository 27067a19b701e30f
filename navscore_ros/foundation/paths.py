"""Where the package's data files are: ``config/``, ``checkpoints/`` and ``msg_defs/`` of a source checkout, or
``share/navscore_ros/`` of an install; and paths recorded relative to the checkout.

``make setup`` builds the workspace with ``--symlink-install``: the installed Python package links back to
this checkout, so the checkout's files are found. A plain ``colcon build`` (as a ROS user builds) copies the
package into ``install/navscore_ros/lib/python3.X/site-packages`` and the data files (setup.py
``data_files``) into ``install/navscore_ros/share/navscore_ros``; :func:`data_path` finds them there. No
ROS import: the ROS-free core uses it too.
"""

from __future__ import annotations

import os
from pathlib import Path

from navscore_ros.wire.names import PACKAGE

#: The ``navscore_ros`` package directory and, in a source checkout, the directory holding it (with
#: ``config/``, ``checkpoints/``, ``bags/``, ``msg_defs/``).
PACKAGE_DIR = Path(__file__).resolve().parents[1]
CHECKOUT = PACKAGE_DIR.parent


def data_roots() -> list[Path]:
    """Directories that may hold ``config/`` and ``checkpoints/``, in lookup order: the checkout, then
    ``share/navscore_ros`` of the install prefix this module was loaded from (``<prefix>/lib/python3.X/
    site-packages/navscore_ros``), then of every ``$AMENT_PREFIX_PATH`` prefix."""
    roots = [CHECKOUT]
    if PACKAGE_DIR.parent.name == "site-packages" and len(PACKAGE_DIR.parents) > 3:
        roots.append(PACKAGE_DIR.parents[3] / "share" / PACKAGE)
    roots += [Path(p) / "share" / PACKAGE for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return list(dict.fromkeys(roots))


def data_path(relative: str) -> Path:
    """``relative`` (e.g. ``"checkpoints/planners"``, ``"config/rungs.yaml"``) under the first of
    :func:`data_roots` that has it; when none has it, the checkout's path (the one an error names)."""
    for root in data_roots():
        if (root / relative).exists():
            return root / relative
    return CHECKOUT / relative


def repo_relative(path: str | os.PathLike) -> str:
    """Checkout-relative path when inside the checkout, else the absolute path (how files record paths)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(CHECKOUT))
    except ValueError:
        return str(p)


def repo_path(path: str | os.PathLike) -> Path:
    """A path as recorded by :func:`repo_relative` (or a config's checkout-relative path) back to a path."""
    p = Path(path)
    return p if p.is_absolute() else CHECKOUT / p
