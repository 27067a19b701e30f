"""`navscore render --planner P`: the pool comes from the bag, else from the shipped built-in planner."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from navscore_ros.cli import main
from navscore_ros.core.data.bags import read_scenes

BAG = Path(__file__).resolve().parents[2] / "bags" / "procedural_test"


def _colours(png: Path) -> int:
    return len(np.unique(np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3), axis=0))


def test_render_runs_a_builtin_planner_when_the_bag_has_no_pool(tmp_path, capsys):
    token = next(iter(read_scenes(BAG))).token
    plain, with_pool = tmp_path / "plain.png", tmp_path / "pool.png"
    assert main(["render", str(BAG), "--token", token, "--out", str(plain)]) == 0
    assert main(["render", str(BAG), "--token", token, "--planner", "dd20", "--select", "3", "--out", str(with_pool)]) == 0
    assert with_pool.stat().st_size > 0
    assert _colours(with_pool) > _colours(plain)  # the pool and the selection add colours


def test_render_names_an_unknown_planner(tmp_path, capsys):
    token = next(iter(read_scenes(BAG))).token
    assert main(["render", str(BAG), "--token", token, "--planner", "nope", "--out", str(tmp_path / "x.png")]) == 1
    err = capsys.readouterr().err
    assert "no 'nope' pool" in err and "not a built-in planner" in err
