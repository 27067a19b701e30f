""":class:`BagError`: the one exception of the scene bag layer (every module of ``core/data/bags`` raises it)
and of the wire room's message definitions (``msgtypes.py``: none found, none usable).

Every problem raises a :class:`BagError` (a ``ValueError``) naming the bag path and the problem: a missing
path or ``metadata.yaml``, a corrupt or truncated file, a topic holding an unexpected type, a
``navscore_msgs`` type this checkout does not define, a message definition that differs from ours (the
bag's embedded RIHS01 hash or text compared with ``msg_defs/``), and a message that fails to decode or
to validate as a scene (with its index).
"""

from __future__ import annotations

import os


class BagError(ValueError):
    """A bag cannot be read or written; the message names the bag path and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"bag {self.path!r}: {problem}")
