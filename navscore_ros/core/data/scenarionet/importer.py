"""Batch import of ScenarioNet files into a scene bag, and the ``python -m`` command line.

This module owns the many-files side: :func:`iter_import` streams the scenes of files and directories,
skipping (and recording in an :class:`ImportReport`) every bad file or window; :func:`import_scenarionet`
writes them to one bag with :class:`navscore_ros.core.data.bags.BagWriter`; :func:`regenerate_bag`
refreshes an existing bag directory in place (its README.md / NOTICE kept); :func:`main` is
``python -m navscore_ros.core.data.scenarionet``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from navscore_ros.core.data.bags import BagError, BagWriter, EmptyBagError
from navscore_ros.core.data.scenarionet.ego_point import EGO_REFERENCES, EgoReference
from navscore_ros.core.data.scenarionet.reading import (
    DEFAULT_OPTIONS,
    ImportOptions,
    ScenarioNetError,
    SkippedItem,
    iter_scenario_files,
    load_scenario,
)
from navscore_ros.core.data.scenarionet.scenes import convert_scenario, ego_reference
from navscore_ros.core.scene import Scene


@dataclass
class ImportReport:
    """What :func:`import_scenarionet` did: files read, scenes written, every skipped item with its reason."""

    out_dir: Path | None = None
    files: int = 0
    files_read: int = 0
    scenes_written: int = 0
    scenes_per_file: dict[str, int] = field(default_factory=dict)
    ego_references: dict[str, EgoReference] = field(default_factory=dict)  # file -> SDC reference point
    skipped: list[SkippedItem] = field(default_factory=list)

    @property
    def skipped_count(self) -> int:
        return len(self.skipped)

    def why_empty(self) -> str:
        """Why no scene came out, in one line: no input files, or the first skipped items' reasons."""
        if not self.files:
            return "no ScenarioNet .pkl file found"
        first = "; ".join(f"{Path(s.source).name} {s.item}: {s.reason}" for s in self.skipped[:2])
        more = f"; {self.skipped_count - 2} more" if self.skipped_count > 2 else ""
        return f"{self.files} file(s), {self.files_read} read, {self.skipped_count} item(s) skipped: {first}{more}"

    def summary(self) -> str:
        lines = [f"import-scenarionet: {self.files} file(s), {self.files_read} read, "
                 f"{self.scenes_written} scene(s) written to {self.out_dir}, {self.skipped_count} item(s) skipped"]
        lines += [f"  ego reference {Path(f).name}: {ref.describe()}" for f, ref in self.ego_references.items()]
        lines += [f"  skipped {s.source} {s.item}: {s.reason}" for s in self.skipped]
        return "\n".join(lines)


def iter_import(paths: Sequence[str | Path], report: ImportReport, options: ImportOptions = DEFAULT_OPTIONS,
                progress: bool = False) -> Iterator[Scene]:
    """Stream the scenes of many files; bad files and windows are skipped and recorded in ``report``.
    ``progress``: a tqdm bar over the files on stderr."""
    files = iter_scenario_files(paths)
    report.files = len(files)
    for path in tqdm(files, desc="files", unit="file", file=sys.stderr, disable=not progress):
        try:
            scenario = load_scenario(path)
            scenes, skipped = convert_scenario(scenario, str(path), options)
            report.ego_references[str(path)] = ego_reference(scenario, str(path), options)
        except ScenarioNetError as exc:
            report.skipped.append(SkippedItem(str(path), exc.item, f"field {exc.field!r}: {exc.problem}"))
            continue
        except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            report.skipped.append(SkippedItem(str(path), "file", f"cannot read: {exc}"))
            continue
        report.files_read += 1
        report.skipped += skipped
        report.scenes_per_file[str(path)] = len(scenes)
        yield from scenes


def import_scenarionet(paths: Sequence[str | Path] | str | Path, out_dir: str | Path, stride_s: float = DEFAULT_OPTIONS.stride_s,
                       *, replace: bool = False, progress: bool = False, **options) -> ImportReport:
    """Convert ScenarioNet files (or directories of them) into one scene bag at ``out_dir``.

    Skips and counts bad files / windows (see :class:`ImportReport`); never silently. ``options`` are
    :class:`ImportOptions` fields. The bag is written with ``navscore_ros.core.data.bags.BagWriter``, so
    ``out_dir`` appears only once complete; ``replace``: an existing bag there is swapped (its other files,
    README.md and NOTICE, kept). No scene at all raises :class:`EmptyBagError` naming why, and writes nothing.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    opts = ImportOptions(stride_s=stride_s, **options)
    report = ImportReport(out_dir=Path(out_dir))
    with BagWriter(out_dir, replace=replace) as writer:
        for scene in iter_import(paths, report, opts, progress):
            writer.write_scene(scene)
            report.scenes_written += 1
        if not report.scenes_written:
            raise EmptyBagError(out_dir, f"no scene to write ({report.why_empty()}); nothing written"
                                + (", the existing bag is left as it was" if Path(out_dir).exists() else ""))
    return report


def regenerate_bag(paths: Sequence[str | Path], out_dir: str | Path, stride_s: float = DEFAULT_OPTIONS.stride_s,
                   **options) -> ImportReport:
    """Import into ``out_dir``, replacing only its bag files (``metadata.yaml``, ``*.mcap``): other files
    there (README.md, NOTICE) are kept. The existing bag is untouched unless the import succeeds."""
    return import_scenarionet(paths, out_dir, stride_s, replace=True, **options)


def add_import_arguments(parser: argparse.ArgumentParser) -> None:
    """The conversion options both command lines share (``--stride``, ``--ego-reference``)."""
    parser.add_argument("--stride", type=float, default=DEFAULT_OPTIONS.stride_s,
                        help=f"seconds between windows (default {DEFAULT_OPTIONS.stride_s}: NAVSIM's 2 Hz frames, "
                             "EC defined)")
    parser.add_argument("--ego-reference", choices=EGO_REFERENCES, default=DEFAULT_OPTIONS.ego_reference,
                        help="which SDC point the file's positions are: auto (the track's position_reference, "
                             "else the dataset's default: nuScenes rear axle, Waymo centre, else a slip "
                             "regression), rear_axle or center")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m navscore_ros.core.data.scenarionet FILE_OR_DIR... --out DIR [--replace] [--stride S] [--ego-reference R]``.

    The same conversion as ``navscore scenes import-scenarionet``: an existing bag at ``--out`` is refused
    (before anything is read) unless ``--replace`` is given, then only its bag files are swapped (README.md,
    NOTICE kept) once the new bag is complete. Prints the report; exit code 0 when at least one scene was
    written, 1 otherwise.
    """
    parser = argparse.ArgumentParser(prog="python -m navscore_ros.core.data.scenarionet", description=main.__doc__)
    parser.add_argument("paths", nargs="+", help="ScenarioNet .pkl files or directories of them")
    parser.add_argument("--out", required=True, help="output bag directory (must not exist unless --replace)")
    parser.add_argument("--replace", action="store_true",
                        help="replace the bag files of an existing --out once the new bag is complete (README.md, "
                             "NOTICE and other files there kept)")
    add_import_arguments(parser)
    parser.add_argument("--split", default="test", choices=("train", "val", "test", ""))
    parser.add_argument("--quiet", action="store_true", help="no progress bar (none either when stderr is not a terminal)")
    args = parser.parse_args(argv)
    try:
        report = import_scenarionet(args.paths, args.out, args.stride, replace=args.replace, split=args.split,
                                    ego_reference=args.ego_reference, progress=not args.quiet and sys.stderr.isatty())
    except BagError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted; {args.out} left as it was", file=sys.stderr)
        return 130
    print(report.summary())
    return 0
