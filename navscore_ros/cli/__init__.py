"""`navscore`: the command-line face of the ROS-free pipeline.

Each command group lives in its own module under ``navscore_ros.cli`` and exposes
``register(subparsers, bench)``: it adds its top-level subcommands to ``subparsers`` and its
benchmarks to ``bench`` (the ``navscore bench ...`` group). Command modules import the numeric core at
module top; only torch and matplotlib (and the modules that import them: the learned planners, training,
``core.render``) are imported inside the command functions that need them, so ``navscore --help`` never
loads either.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Command modules, in --help order. Add a module here to add a command group.
COMMAND_MODULES = (
    "navscore_ros.cli.bags",
    "navscore_ros.cli.scenes",
    "navscore_ros.cli.labeling",
    "navscore_ros.cli.rungs",
    "navscore_ros.cli.planners",
    "navscore_ros.cli.dataset",
    "navscore_ros.cli.scorer",
    "navscore_ros.cli.pipeline",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="navscore",
        description="Learned trajectory scoring on frozen planners: scenes, labels, rungs, planners, benchmarks.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench_parser = sub.add_parser("bench", help="speed benchmarks (last line of output is JSON)")
    bench = bench_parser.add_subparsers(dest="bench", metavar="BENCHMARK")
    bench_parser.set_defaults(func=lambda args: bench_parser.print_help() or 2)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a real import error inside the module: surface it
                raise
            continue  # command group not present in this checkout
        module.register(sub, bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, OSError) as exc:
        # Every core error type is a ValueError/OSError subclass with a message naming the problem.
        print(f"navscore: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Writers discard what they staged on the way out (BagWriter), so nothing half-written is left.
        print("navscore: interrupted; outputs not finished were discarded, existing files left as they were",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
