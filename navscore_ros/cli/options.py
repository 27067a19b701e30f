"""Option values several commands parse the same way (no command of its own: not in ``COMMAND_MODULES``)."""

from __future__ import annotations


def parse_engines(text: str, known: tuple[str, ...], allow_none: bool = False, flag: str = "--engines") -> tuple[str, ...]:
    """The engines ``text`` names: a comma-separated list of ``known`` (in the given order, each once), or
    ``all`` (every one of ``known``); with ``allow_none``, ``none`` or nothing is () (the benchmark is
    skipped). ValueError naming the unknown ones, or an empty list where one is needed."""
    if text.strip() == "all":
        return tuple(known)
    engines = tuple(dict.fromkeys(e.strip() for e in text.split(",") if e.strip()))
    if allow_none and engines in ((), ("none",)):
        return ()
    unknown = sorted(set(engines) - set(known))
    if unknown or not engines:
        raise ValueError(f"{flag}: unknown {', '.join(unknown) or 'none given'} "
                         f"(expected {', '.join(known)}, all{', none' if allow_none else ''})")
    return engines
