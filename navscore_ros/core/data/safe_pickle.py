"""A restricted unpickler for untrusted ScenarioNet scenario files.

``pickle.load`` on a file from elsewhere can run any code: a pickle names globals (``os.system``,
``builtins.eval``, any class) that the unpickler imports and calls. ScenarioNet scenario descriptions are
plain dicts, lists, strings and numbers plus numpy arrays, so the only globals they need are the three
that numpy's array pickling names. :class:`RestrictedUnpickler` resolves exactly those and refuses every
other global with :class:`UnsafePickleError` *before* anything is imported or called.

The allowed set was found by listing the ``STACK_GLOBAL`` opcodes of the 10 nuScenes files in
``shared/data/scenarionet_nuscenes_mini/`` (``pickletools.genops``): every file names only
``numpy.core.multiarray._reconstruct``, ``numpy.ndarray`` and ``numpy.dtype``. Files written by numpy >= 2
spell the first one ``numpy._core.multiarray._reconstruct``; both spellings map to the same function.
Scalars (``numpy.core.multiarray.scalar``) are deliberately not allowed: the files hold none, and each extra
global widens what a crafted file can reach.

Usage::

    data = load_restricted("scene.pkl")         # a path
    data = load_restricted(raw_bytes)           # or the bytes themselves
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np
from numpy._core import multiarray as _multiarray


class UnsafePickleError(ValueError):
    """A pickle names a global outside the allow-list; nothing from it was imported or executed."""


class CorruptPickleError(ValueError):
    """A pickle cannot be read: truncated, corrupt, or not a pickle at all."""


#: (module, name) -> the object it resolves to. Nothing else is ever imported.
ALLOWED_GLOBALS: dict[tuple[str, str], object] = {
    ("numpy.core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
}


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` only resolves :data:`ALLOWED_GLOBALS`.

    ``source`` names the file in error messages. Persistent ids are refused as well (the default
    ``persistent_load`` already raises; we turn it into our error type).
    """

    def __init__(self, file, *, source: str = "<bytes>"):
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        try:
            return ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise UnsafePickleError(
                f"{self.source}: refused to load global {module}.{name}: only numpy array globals "
                f"({', '.join(sorted({m + '.' + n for m, n in ALLOWED_GLOBALS}))}) are allowed in scenario files"
            ) from None

    def persistent_load(self, pid):
        raise UnsafePickleError(f"{self.source}: refused persistent id {pid!r}: not allowed in scenario files")


def load_restricted(path_or_bytes: str | Path | bytes | bytearray | memoryview):
    """Load one pickle from a path or from bytes, allowing only numpy array globals.

    Raises :class:`UnsafePickleError` for a disallowed global, :class:`CorruptPickleError` for a truncated
    or corrupt file (both name the file), ``FileNotFoundError`` for a missing path.
    """
    if isinstance(path_or_bytes, (bytes, bytearray, memoryview)):
        data, source = bytes(path_or_bytes), "<bytes>"
    else:
        path = Path(path_or_bytes)
        data, source = path.read_bytes(), str(path)
    if not data:
        raise CorruptPickleError(f"{source}: empty file, not a pickle")
    try:
        return RestrictedUnpickler(io.BytesIO(data), source=source).load()
    except UnsafePickleError:
        raise
    except EOFError:
        raise CorruptPickleError(f"{source}: truncated pickle (ran out of data after {len(data)} bytes)") from None
    except (pickle.UnpicklingError, ValueError, TypeError, KeyError, IndexError, AttributeError,
            MemoryError, OverflowError, UnicodeDecodeError) as exc:
        raise CorruptPickleError(f"{source}: corrupt pickle: {type(exc).__name__}: {exc}") from None
