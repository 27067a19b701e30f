"""Long commands check their inputs and outputs before the work (issue 22, item 9).

``navscore eval --scorer missing.pt`` labelled the whole bag (68 s on nuScenes) before it found the path
was wrong, and ``--csv`` into a read-only directory failed after the table was computed. The same flaw was
in ``eval-bag --csv/--figure``, ``train-scorer --out``, ``train-planner --out``, ``experiment --export``,
``planners stats --json`` and ``rungs stats --json``. Each case here is one error line (exit 1) with
nothing computed: nothing printed on stdout, no dataset directory, no run directory created.

Commands run in-process through ``navscore_ros.cli.main``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from navscore_ros.cli import main

REPO = Path(__file__).resolve().parents[2]
SAMPLE_TINY = REPO / "bags" / "sample_tiny"
SCORERS = REPO / "checkpoints" / "scorers"


@pytest.fixture
def read_only(tmp_path) -> Path:
    """A directory nothing can be written in: a chmod 555 directory, or (root ignores modes) /proc."""
    if os.geteuid() == 0:
        yield Path("/proc")
        return
    ro = tmp_path / "read_only"
    ro.mkdir()
    ro.chmod(0o555)
    yield ro
    ro.chmod(0o755)


def one_error_line(capsys, *needles: str) -> str:
    captured = capsys.readouterr()
    assert captured.out == "", captured.out  # nothing was computed (no table, no report, no training log)
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _eval(tmp_path: Path, *extra: str) -> list[str]:
    return ["eval", "--planner", "dd20", "--scenes", str(SAMPLE_TINY), "--dataset", str(tmp_path / "ds"), *extra]


def test_eval_missing_scorer_is_found_before_labelling(tmp_path, capsys):
    assert main(_eval(tmp_path, "--scorer", str(tmp_path / "missing.pt"))) == 1
    one_error_line(capsys, "missing.pt", "not found")
    assert not (tmp_path / "ds").exists()  # no pool was labelled


def test_eval_against_another_planners_scorer_is_found_before_labelling(tmp_path, capsys):
    assert main(_eval(tmp_path, "--against", str(SCORERS / "mf8_design.pt"))) == 1
    one_error_line(capsys, "mf8_design.pt", "'mf8' pools, not 'dd20'")
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("where", ["read-only directory", "a directory", "under a file"])
def test_eval_csv_that_cannot_be_written_is_found_before_labelling(where, tmp_path, read_only, capsys):
    (tmp_path / "file").write_text("x")
    csv = {"read-only directory": read_only / "scenes.csv", "a directory": tmp_path,
           "under a file": tmp_path / "file" / "scenes.csv"}[where]
    assert main(_eval(tmp_path, "--csv", str(csv))) == 1
    one_error_line(capsys, "--csv", str(csv))
    assert not (tmp_path / "ds").exists()


def test_eval_bag_csv_and_figure_are_checked_before_labelling(tmp_path, read_only, capsys):
    for flag in ("--csv", "--figure"):
        assert main(["eval-bag", str(SAMPLE_TINY), flag, str(read_only / "out.file")]) == 1
        one_error_line(capsys, flag, str(read_only / "out.file"))


def test_planners_and_rungs_stats_json_is_checked_first(tmp_path, read_only, capsys):
    target = str(read_only / "summary.json")
    assert main(["planners", "stats", "--planner", "dd20", "--scenes", str(SAMPLE_TINY), "--json", target]) == 1
    one_error_line(capsys, "--json", target)
    assert main(["rungs", "stats", str(SAMPLE_TINY), "--planner", "dd20", "--json", target]) == 1
    one_error_line(capsys, "--json", target)


def test_train_planner_out_is_checked_before_training(read_only, capsys):
    target = str(read_only / "planner.pt")
    assert main(["train-planner", "--profile", "dd20", "--scenes", str(SAMPLE_TINY), "--epochs", "1",
                 "--out", target]) == 1
    one_error_line(capsys, "--out", target)


def test_train_scorer_out_is_checked_before_loading_and_training(read_only, capsys):
    target = str(read_only / "scorer.pt")
    assert main(["train-scorer", "--config", str(REPO / "config" / "scorer" / "cpu.yaml"), "--out", target]) == 1
    one_error_line(capsys, "--out", target)


def test_experiment_export_is_checked_before_the_run(tmp_path, read_only, capsys):
    out = tmp_path / "smoke"
    assert main(["experiment", "--config", str(REPO / "config" / "experiments" / "smoke.yaml"), "--out", str(out),
                 "--export", str(read_only / "scorers")]) == 1
    one_error_line(capsys, "--export", str(read_only / "scorers"))
    assert not out.exists()
