"""The foundation: the jobs every floor of the package needs, each in one place, with no navscore import
above ``wire/names.py``:

- ``paths``    where ``config/``, ``checkpoints/`` and ``msg_defs/`` are; paths recorded relative to the checkout
- ``files``    atomic writes (a temporary sibling renamed into place) and strict JSON (NaN -> null, numpy ->
               Python)
- ``compute``  CPU threads (torch + the BLAS / OpenMP pools of numpy and scipy) and the torch device
- ``config``   dataclass configs from YAML mappings (an unknown key is an error naming it) and ``--set KEY=VALUE``
               overrides
- ``checks``   check first: an output path a long command writes at its end is tried before the work

Nothing here imports torch at module level: a process that never runs a network does not pay for it.
"""
