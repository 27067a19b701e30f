"""`navscore rungs stats|figure` and `navscore bench rungs` end to end on the built-in scenes."""

from __future__ import annotations

import json
import subprocess
import sys

from navscore_ros.cli import main


def test_rungs_stats_reports_every_rung_and_a_json_summary(capsys):
    assert main(["rungs", "stats", "builtin", "--max-scenes", "3", "--no-labels"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["scenes"] == 3 and summary["evaluator"] == "sim"
    keys = [f"{d}[{k}]" for d in ("lateral", "longitudinal") for k in range(4)]
    assert sorted(summary["rungs"]) == sorted(keys)
    for key in keys:
        entry = summary["rungs"][key]
        assert entry["n"] == 3 and entry["emitted"] == 3  # the built-in scenes solve all 8 rungs
        err = entry["achieved_minus_target"]
        assert -0.02 < err["min"] <= err["max"] <= 0.0  # the emitted side of the bracket: achieved <= target
    assert any(line.startswith("lateral[0]") for line in out)


def test_rungs_figure_writes_the_scene_and_profile_pngs(tmp_path, capsys):
    assert main(["rungs", "figure", "builtin", "--designs", "longitudinal", "--max-scenes", "2",
                 "--out", str(tmp_path)]) == 0
    written = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("png", "profile"):
        png = tmp_path / f"rungs_longitudinal{'_profile' if name == 'profile' else ''}.png"
        assert written["longitudinal"][name] == str(png)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_rungs_last_line_is_json():
    proc = subprocess.run([sys.executable, "-m", "navscore_ros", "bench", "rungs", "--scenes", "builtin",
                           "--max-scenes", "4", "--repeats", "1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    assert last["ms_per_scene"] > 0 and last["sims_per_scene"] == 80.0  # 2 designs x 16 grid + 6 bisections x 8 targets
