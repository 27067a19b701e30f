"""`navscore rungs stats|figure` and `navscore bench rungs` end to end on the built-in scenes."""

from __future__ import annotations

import json
import subprocess
import sys

from navscore_ros.cli import main
from tests.cliutil import last_json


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
    written = last_json(capsys.readouterr().out)
    for name in ("png", "profile"):
        png = tmp_path / f"rungs_longitudinal{'_profile' if name == 'profile' else ''}.png"
        assert written["longitudinal"][name] == str(png)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_rungs_last_line_is_json():
    proc = subprocess.run([sys.executable, "-m", "navscore_ros", "bench", "rungs", "--scenes", "builtin",
                           "--max-scenes", "4", "--repeats", "1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    last = last_json(proc.stdout)
    assert last["ms_per_scene"] > 0 and last["sims_per_scene"] == 80.0  # 2 designs x 16 grid + 6 bisections x 8 targets


def test_rung_statistics_read_each_design_by_its_rule():
    from navscore_ros.core import rungs

    def row(design, k, masked=False, reason="", target=0.5, achieved=0.49, **labels):
        return {"design": design, "index": k, "masked": masked, "reason": reason, "target": target,
                "achieved": achieved, **labels}

    records = [row("lateral", 0, DAC=1.0, TTC=1.0), row("lateral", 0, DAC=0.0, TTC=0.0),
               row("lateral", 1, target=-0.2, achieved=-0.21, DAC=0.0, TTC=1.0),
               row("lateral", 1, masked=True, reason=rungs.HEADROOM, achieved=float("nan")),
               row("random_longitudinal", 0, target=float("nan"), NC=1.0, TTC=0.0)]
    stats = rungs.rung_statistics(records)
    assert list(stats) == ["lateral[0]", "lateral[1]", "random_longitudinal[0]"]
    assert stats["lateral[0]"]["near_miss_DAC_pass_rate"] == 0.5  # the near-miss should pass DAC
    assert stats["lateral[1]"]["violation_DAC_fail_rate"] == 1.0  # a violation should fail it
    assert stats["lateral[1]"]["masked_reasons"] == {rungs.HEADROOM: 1} and stats["lateral[1]"]["emitted"] == 1
    assert abs(stats["lateral[1]"]["achieved_minus_target"]["p50"] + 0.01) < 1e-12
    rand = stats["random_longitudinal[0]"]  # the random baseline reports its rule's pass rate, no margin error
    assert rand["NC_pass_rate"] == 1.0 and rand["TTC_pass_rate"] == 0.0 and "achieved_minus_target" not in rand
    assert rungs.percentiles([]) == {}
