"""Real logs in the experiment (issue 21): k folds by log, the fold-disjointness proof from the run's
manifests, and the bootstrap over logs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from navscore_ros.core.scorer.folds import bootstrap_logs, make_folds
from navscore_ros.core.scorer.report import FAILING

REPO = Path(__file__).resolve().parents[3]


def test_folds_hold_whole_logs_out_and_validate_on_one_of_the_rest():
    logs = [f"log{i:02d}" for i in range(10)]
    folds = make_folds(reversed(logs), 5)
    assert [f.test for f in folds] == [(logs[f], logs[f + 5]) for f in range(5)]  # sorted, log i in fold i mod k
    tested = [x for f in folds for x in f.test]
    assert sorted(tested) == logs  # every log tested exactly once
    for f in folds:
        assert len(f.val) == 1 and len(f.train) == 7
        assert not set(f.test) & (set(f.train) | set(f.val)) and not set(f.val) & set(f.train)
    assert len({f.val for f in folds}) == 5  # each fold validates on another log
    with pytest.raises(ValueError, match="k must be"):
        make_folds(logs[:3], 4)
    with pytest.raises(ValueError, match="leaves 1 log"):
        make_folds(logs[:2], 2)


def test_bootstrap_resamples_logs_and_pairs_differences():
    logs = np.repeat(["a", "b", "c", "d"], [5, 5, 5, 50])
    x = np.where(logs == "d", 1.0, 0.0)  # one long log scores 1, the others 0
    iv = bootstrap_logs({"x": x, "zero": x - x, "same": np.full(len(x), 0.5)}, logs, resamples=500)
    assert iv["x"]["mean"] == pytest.approx(50 / 65)
    # logs, not windows, are resampled: a third of the draws miss "d" entirely (P = (3/4)^4), so lo is 0
    assert iv["x"]["lo"] == 0.0 and 0.9 < iv["x"]["hi"] <= 1.0
    assert iv["zero"]["lo"] == iv["zero"]["hi"] == 0.0  # a paired difference of equal series has no spread
    assert iv["same"]["lo"] == pytest.approx(0.5) and iv["same"]["hi"] == pytest.approx(0.5)
    assert iv["x"]["logs"] == 4 and iv["x"]["windows"] == 65
    assert bootstrap_logs({"x": x}, logs, resamples=500) == bootstrap_logs({"x": x}, logs, resamples=500)
    with pytest.raises(ValueError, match="windows"):
        bootstrap_logs({"x": x[:3]}, logs)


def _small_real_bag(path: Path, logs: int, per_log: int) -> Path:
    """The first ``per_log`` windows of the first ``logs`` nuScenes logs (nuScenes terms apply: a temp file)."""
    from navscore_ros.core.data.bags import BagWriter, read_scenes

    kept: dict[str, int] = {}
    with BagWriter(path) as w:
        for scene in read_scenes(REPO / "bags" / "nuscenes_mini"):
            if kept.get(scene.log_name, 0) < per_log and (scene.log_name in kept or len(kept) < logs):
                kept[scene.log_name] = kept.get(scene.log_name, 0) + 1
                w.write_scene(scene)
    return path


@pytest.fixture(scope="module")
def fold_run(tmp_path_factory):
    """A tiny experiment with folds over 4 real logs (3 windows each), run once for this module's tests."""
    from navscore_ros.cli import main

    tmp_path = tmp_path_factory.mktemp("folds")
    bag = _small_real_bag(tmp_path / "real_bag", logs=4, per_log=3)
    cfg = tmp_path / "folds.yaml"
    cfg.write_text(f"""experiment:
  name: folds_smoke
  planners: [mf8]
  variants: [plain, design, design+exact]
  seeds: [0]
  train_logs: 1
  val_logs: 1
  tests: {{procedural_test: bags/procedural_test}}
  max_test_scenes: 12
  folds: {{bags: [{bag}], k: 2, name: real}}
  workers: 1
  train_workers: 2
  switch_margins: [0.0, 0.05]
  train: {{model: {{width: 16, heads: 2, ffn: 32, layers: 1}}, epochs: 1, batch_scenes: 16, threads: 1}}
""")
    out = tmp_path / "run"
    assert main(["experiment", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return cfg, out


def test_experiment_with_folds_never_tests_a_window_on_a_scorer_that_saw_its_log(fold_run, capsys):
    from navscore_ros.cli import main

    cfg, out = fold_run
    capsys.readouterr()
    res = json.loads((out / "results.json").read_text())
    pr = res["planners"]["mf8"]
    logs = sorted({x for f in pr["folds"] for x in f["test"]})
    assert len(logs) == 4 and sorted(x for f in pr["folds"] for x in f["test"]) == logs  # each log tested once
    # the proof, from the manifests the run wrote: per fold, no shard of the test part is trained or validated on
    for fold in pr["folds"]:
        doc = json.loads((out / "folds" / f"mf8_f{fold['index']}.json").read_text())
        keys = {part: {(r["dataset"], r["log"], r["key"]) for r in doc[part]} for part in ("train", "val", "test")}
        test_keys = {k for _, _, k in keys["test"]}
        assert test_keys and not test_keys & {k for _, _, k in keys["train"] | keys["val"]}
        assert {log for _, log, _ in keys["test"]} == set(fold["test"])
        assert {log for _, log, _ in keys["train"]} & set(logs) == set(fold["train"])
        # and every scorer of the fold lists its training logs: none of them is a test log of the fold
        for ckpt in (out / "scorers").glob(f"mf8_*_s0_f{fold['index']}.json"):
            meta = json.loads(ckpt.read_text())
            assert meta["train_logs"] and not set(meta["train_logs"]) & set(fold["test"])
            assert not set(meta["val_logs"]) & set(fold["test"]) and fold["val"][0] in meta["val_logs"]
    # the pooled out-of-fold set scores every real window once; the headline rows carry intervals over logs
    assert pr["base"]["real"]["scenes"] == 12 and pr["base"]["real"]["logs"] == 4
    iv = res["aggregate"]["mf8"]["real"]["intervals"]
    assert {"own_pick", "plain", "design", "design - plain"} <= set(iv)
    assert iv["design"]["lo"] <= iv["design"]["mean"] <= iv["design"]["hi"] and iv["design"]["logs"] == 4
    assert len(pr["runs"]["design/s0"]["eval"]["real"]["window_epdms"]) == 12
    tables = (out / "tables.md").read_text()
    assert "## Test set `real` (pooled out-of-fold windows)" in tables and "90 % interval over logs" in tables
    # the scorer shipped from such a run trains on every real log
    if pr["default"]["variant"]:
        meta = json.loads(Path(pr["shipped"]["checkpoint"]).with_suffix(".json").read_text())
        assert set(logs) <= set(meta["train_logs"])
    # a rerun reuses every scorer, and exports the default trained on every real log with the folds' numbers
    exported = out.parent / "exported"
    assert main(["experiment", "--config", str(cfg), "--out", str(out), "--quiet", "--export", str(exported)]) == 0
    assert "training" not in capsys.readouterr().out
    if pr["default"]["variant"]:
        meta = json.loads((exported / "mf8_default.json").read_text())
        assert set(logs) <= set(meta["train_logs"]) and meta["variant"] == pr["default"]["variant"]
        assert meta["measured"]["real"]["default"]["windows"] == 12
    # navscore eval warns when the scorer saw the logs it is asked to evaluate
    fold = pr["folds"][0]
    ckpt = out / "scorers" / "mf8_design_s0_f0.pt"
    bag = out.parent / "real_bag"
    assert main(["eval", "--planner", "mf8", "--scorer", str(ckpt), "--scenes", str(bag), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"warning: scorer {ckpt.name} was trained (or its epoch chosen) on {len(fold['train']) + 1} of the 4 logs" in err
    assert all(log in err for log in (*fold["train"], *fold["val"])) and not any(log in err for log in fold["test"])


def _chromium() -> str | None:
    import os
    import shutil

    return os.environ.get("NAVSCORE_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_renders_in_a_real_browser_and_its_filter_works(fold_run):
    """The experiment's page (written at its end; ``navscore report`` writes the same) in headless Debian
    chromium: no console error, every window row present, the variant and failing filters keep only matching
    rows, a row click shows its window's figure; a screenshot is saved beside the page."""
    import os

    chromium = _chromium()
    if chromium is None:
        if os.environ.get("NAVSCORE_REQUIRE_BROWSER") == "1":
            pytest.fail("NAVSCORE_REQUIRE_BROWSER=1 but no chromium (.ci/run installs Debian's chromium)")
        pytest.skip("no chromium (apt-get install chromium; .ci/run installs it)")
    from playwright.sync_api import sync_playwright

    _, out = fold_run
    page_path = out / "report" / "index.html"
    assert page_path.is_file()
    res = json.loads((out / "results.json").read_text())
    with sync_playwright() as p:
        # timeout 0: no wall-clock bound on the launch or on any page action (a busy machine is slow, not wrong)
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=["--no-sandbox"], timeout=0)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.set_default_timeout(0)
            problems = []
            page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
            page.goto(page_path.as_uri())
            total = len(page.locator("#windows tbody tr").all())
            # 3 variants + the default (if any) on 12 real + 12 procedural windows, seed 0
            runs = 3 + bool(res["planners"]["mf8"]["default"]["variant"])
            assert total == 24 * runs
            assert page.inner_text("#count") == f"{total} of {total} rows"
            assert "Test set real" in page.inner_text("#tables")
            page.select_option("#f-variant", "design")
            page.select_option("#f-set", "real")
            rows = page.locator("#windows tbody tr")
            assert rows.count() == 12
            assert {r.locator("td.variant").inner_text() for r in rows.all()} == {"design"}
            # the failing filter, on the sub-score the design scorer's real picks fail most (from its CSV)
            with (out / "eval" / "mf8_design_s0_real.csv").open() as f:
                fails = [[k for k in FAILING if r[f"scorer_{k}"] and float(r[f"scorer_{k}"]) < 1]
                         for r in csv.DictReader(f)]
            worst = max(FAILING, key=lambda k: sum(k in x for x in fails))
            page.select_option("#f-failing", worst)
            kept = [r.locator("td.failing").inner_text().split() for r in rows.all()]
            assert len(kept) == sum(worst in x for x in fails) and all(worst in x for x in kept)
            assert page.inner_text("#count").startswith(f"{len(kept)} of {total}")
            page.select_option("#f-failing", "(none)")
            assert rows.count() == sum(not x for x in fails)
            page.select_option("#f-failing", "(all)")
            rows.first.click()
            img = page.locator("#figure img")
            img.wait_for()
            assert page.evaluate("(el) => el.complete && el.naturalWidth > 0", img.element_handle())
            page.screenshot(path=str(out / "report" / "screenshot.png"), full_page=True)
            assert problems == []
        finally:
            browser.close()
    assert (out / "report" / "screenshot.png").stat().st_size > 10_000


def test_readme_block_names_your_bag_in_the_real_config(tmp_path):
    """The README's "own logs" block: its sed line turns real.yaml into a config whose folds name the user's
    bag (and nothing else changes)."""
    import re
    import subprocess

    import yaml

    from navscore_ros.core.scorer.experiment import ExperimentConfig

    readme = (REPO / "README.md").read_text()
    block = readme.split("### The protocol on your own logs", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    sed = next(line for line in block.splitlines() if line.startswith("sed "))
    script = re.match(r"sed '([^']+)' config/experiments/real.yaml > runs/my_real.yaml", sed)[1]
    text = subprocess.run(["sed", script, str(REPO / "config/experiments/real.yaml")], check=True,
                          capture_output=True, text=True).stdout
    mine, real = yaml.safe_load(text)["experiment"], yaml.safe_load((REPO / "config/experiments/real.yaml").read_text())["experiment"]
    assert mine["folds"] == {"bags": ["bags/my_logs"], "k": 5, "name": "my_logs"}
    assert {k: v for k, v in mine.items() if k != "folds"} == {k: v for k, v in real.items() if k != "folds"}
    (tmp_path / "my_real.yaml").write_text(text)
    with pytest.raises(ValueError, match="folds.bags .*my_logs.* not found"):
        ExperimentConfig.load(tmp_path / "my_real.yaml")  # checked before anything runs
    assert ExperimentConfig.load(REPO / "config/experiments/real.yaml").real_set == "nuscenes"


@pytest.mark.parametrize("folds,message", [
    ("{bags: [bags/nuscenes_mini]}", "folds must be"),
    ("{bags: [], k: 5}", "folds.bags is empty"),
    ("{bags: [bags/nuscenes_mini], k: 1}", "folds.k must be an integer >= 2"),
    ("{bags: [bags/nuscenes_mini], k: 5, name: procedural_test}", "also a test set's name"),
    ("{bags: [bags/procedural_test], k: 3}", "is a fold bag and a test set"),
])
def test_a_bad_folds_section_is_refused_before_anything_runs(tmp_path, folds, message):
    from navscore_ros.core.scorer.experiment import ExperimentConfig

    cfg = tmp_path / "bad.yaml"
    cfg.write_text(f"experiment:\n  tests: {{procedural_test: bags/procedural_test}}\n  folds: {folds}\n")
    with pytest.raises(ValueError, match=message):
        ExperimentConfig.load(cfg)
