"""Scorer training (core/scorer/train.py), `navscore train-scorer` / `eval` and a smoke run of the
experiment runner: deterministic by seed, the checkpoint is the epoch with the best realised val EPDMS,
extra rows supervise only their heads, the sidecar/CSV record the run, and the CLI commands work on real
(small) datasets built with the mf8 planner."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from navscore_ros.cli import main
from navscore_ros.core.data.bags import BagWriter, read_scenes
from navscore_ros.core.metric import SUBSCORES
from navscore_ros.core.planners import load_planner
from navscore_ros.core.scorer import dataset as ds
from navscore_ros.core.scorer.model import load_scorer
from navscore_ros.core.scorer.train import SceneBatches, TrainConfig, train_scorer, validate
from tests.cliutil import last_json

REPO = Path(__file__).resolve().parents[3]
TINY = {"width": 16, "heads": 2, "ffn": 32, "layers": 1}


@pytest.fixture(scope="module")
def logs():
    """Two 10-scene windows of bags/procedural_test (one for training, one for validation)."""
    by_log: dict[str, list] = {}
    for s in read_scenes(REPO / "bags" / "procedural_test"):
        by_log.setdefault(s.log_name, []).append(s)
    return by_log["proc-test-s0-00001"][14:24], by_log["proc-test-s0-00005"][45:55]


@pytest.fixture(scope="module")
def data(logs):
    planner = load_planner(None, "mf8", "cpu")
    train_arrays, err1 = ds.build_log(logs[0], planner, "both")
    val_arrays, err2 = ds.build_log(logs[1], planner, "none")
    assert not err1 and not err2
    return (ds.arrays_to_data([train_arrays], "mf8", "both"), ds.arrays_to_data([val_arrays], "mf8", "none"))


def _cfg(**kw) -> TrainConfig:
    base = dict(planner="mf8", train="train", val="val", sources=("lateral", "longitudinal"), model=TINY, epochs=3,
                batch_scenes=4, lr=3e-3, threads=1, seed=0)
    base.update(kw)
    return TrainConfig.from_dict(base)


def test_training_is_deterministic_and_keeps_the_best_val_epoch(data, tmp_path):
    train, val = data
    out = tmp_path / "s.pt"
    a = train_scorer(train, val, _cfg(), out, progress=False)
    b = train_scorer(train, val, _cfg(), None, progress=False)
    for (k, va), vb in zip(a.model.state_dict().items(), b.model.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    val_scores = [h["val_epdms"] for h in a.history]
    assert a.best_epoch == int(np.argmax(val_scores)) + 1  # earliest best on ties
    assert a.best_val_epdms == max(val_scores)
    # the returned model is the selected epoch's: it reproduces that epoch's realised val EPDMS
    assert validate(a.model, val, "epdms", "cpu")["scorer"]["EPDMS"] == pytest.approx(a.best_val_epdms, abs=1e-12)
    assert a.history[-1]["loss"] < a.history[0]["loss"]  # it learns something on its training scenes
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["planner"] == "mf8" and side["best_epoch"] == a.best_epoch and side["seed"] == 0
    assert side["sources"] == ["lateral", "longitudinal"] and side["metric_version"]
    assert side["train_dataset"]["rows"] == train.num_scenes * 8 + train.num_extra
    rows = list(csv.DictReader(out.with_suffix(".epochs.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert {f"loss_{k}" for k in SUBSCORES} <= set(rows[0])
    model, cfg, meta = load_scorer(out)
    assert cfg.width == 16 and meta["best_epoch"] == a.best_epoch
    c = train_scorer(train, val, _cfg(seed=1, epochs=1), None, progress=False)
    assert not torch.equal(c.model.head.fc2.weight, a.model.head.fc2.weight)


def test_extra_rows_supervise_only_their_heads(data):
    train, _ = data
    assert train.num_extra > 0
    batches = SceneBatches(train, ("DAC",))
    scene = int(train.extra_scene[0])
    b = batches.batch(np.array([scene]))
    n = train.pool_traj.shape[1]
    k = int(np.sum(train.extra_scene == scene))
    assert b["mask"][0].sum() == n + k
    extra = b["labels"][0, n:n + k].numpy()
    dac = SUBSCORES.index("DAC")
    assert np.isfinite(extra[:, dac]).all()
    assert np.isnan(np.delete(extra, dac, axis=1)).all()
    np.testing.assert_array_equal(b["labels"][0, :n].numpy(), train.pool_labels[scene])  # pool rows untouched
    full = SceneBatches(train, SUBSCORES).batch(np.array([scene]))
    np.testing.assert_array_equal(full["labels"][0, n:n + k, dac], extra[:, dac])


def test_wrong_planner_and_bad_config_are_clear_errors(data):
    train, val = data
    with pytest.raises(ValueError, match="planner 'dd20'.*'mf8'"):
        train_scorer(train, val, _cfg(planner="dd20"), None, progress=False)
    with pytest.raises(ValueError, match="unknown key"):
        TrainConfig.from_dict({"planner": "mf8", "train": "a", "val": "b", "epoch": 3})
    with pytest.raises(ValueError, match="extra_heads"):
        TrainConfig.from_dict({"planner": "mf8", "train": "a", "val": "b", "extra_heads": ["XYZ"]})


def test_cli_dataset_train_and_eval(logs, tmp_path, capsys):
    bag = tmp_path / "scenes"
    with BagWriter(bag) as w:
        for s in logs[0] + logs[1]:
            w.write_scene(s)
    assert main(["dataset", "build", "--planner", "mf8", "--scenes", str(bag), "--design", "both",
                 "--out", str(tmp_path / "train"), "--quiet"]) == 0
    assert main(["dataset", "build", "--planner", "mf8", "--scenes", str(bag), "--design", "none",
                 "--out", str(tmp_path / "val"), "--quiet"]) == 0
    cfg = tmp_path / "scorer.yaml"
    cfg.write_text(yaml.safe_dump({"scorer": {"planner": "mf8", "train": str(tmp_path / "train"),
                                              "val": str(tmp_path / "val"), "model": TINY, "epochs": 1,
                                              "threads": 1}}))
    ckpt = tmp_path / "mf8_test.pt"
    assert main(["train-scorer", "--config", str(cfg), "--set", "sources=[lateral]", "--out", str(ckpt),
                 "--quiet"]) == 0
    assert last_json(capsys.readouterr().out)["best_epoch"] == 1
    assert json.loads(ckpt.with_suffix(".json").read_text())["sources"] == ["lateral"]
    scenes_csv = tmp_path / "eval.csv"
    assert main(["eval", "--planner", "mf8", "--scorer", str(ckpt), "--against", str(ckpt), "--scenes", str(bag),
                 "--dataset", str(tmp_path / "val"), "--csv", str(scenes_csv)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    last = json.loads(out[-1])
    assert {"own_pick_epdms", "scorer_epdms", "best_of_n_epdms", "gap_closed", "scenes"} <= set(last)
    assert last["scenes"] == 20 and last["best_of_n_epdms"] >= last["own_pick_epdms"]
    assert last["against_epdms"] == pytest.approx(last["scorer_epdms"], abs=1e-5)
    assert len(list(csv.DictReader(scenes_csv.open()))) == 20
    # a scorer trained on mf8 pools refuses dd20 pools (context width and planner differ)
    assert main(["eval", "--planner", "dd20", "--scorer", str(ckpt), "--scenes", str(bag), "--max-scenes", "2"]) == 1
    assert "mf8" in capsys.readouterr().err


def test_experiment_smoke(tmp_path, capsys):
    out = tmp_path / "smoke"
    assert main(["experiment", "--config", str(REPO / "config/experiments/smoke.yaml"), "--out", str(out),
                 "--quiet", "--export", str(tmp_path / "exported")]) == 0
    last = last_json(capsys.readouterr().out)
    variants = ("plain", "design", "design+exact", "plain-agents")
    res = json.loads((out / "results.json").read_text())
    chosen = ("default",) if res["planners"]["mf8"]["default"]["variant"] else ()
    assert set(last["epdms"]) == {f"mf8/{t}/{v}" for t in ("val", "procedural_test")
                                  for v in ("own_pick", "best_of_n", *variants, *chosen)}
    res = json.loads((out / "results.json").read_text())
    runs = res["planners"]["mf8"]["runs"]
    assert set(runs) == {f"{v}/s0" for v in variants}
    # design+exact deploys the design scorer with exact components; plain-agents is its own, learning 4 heads
    assert runs["design+exact/s0"]["checkpoint"] == runs["design/s0"]["checkpoint"]
    assert runs["design+exact/s0"]["exact"] == ["DAC", "DDC", "EP", "LK", "HC", "EC"]
    agents = json.loads(Path(runs["plain-agents/s0"]["checkpoint"]).with_suffix(".json").read_text())
    assert agents["learn"] == ["NC", "TLC", "EP", "TTC"] and agents["exact"] == ["DAC", "DDC", "LK", "HC", "EC"]
    assert agents["epochs"][0]["loss_DAC"] == 0.0 and agents["epochs"][0]["loss_NC"] > 0  # unlearned: no loss
    # the default is chosen on the val logs only, among the variants that beat the own pick there
    # (variant, switch margin) pairs, the margin-0 ones being the variants' own val evaluations
    choice = res["planners"]["mf8"]["default"]
    rows = choice["val"]
    assert len(rows) == len(variants) * 8
    for v in variants:
        assert rows[f"{v}@0"]["EPDMS"] == runs[f"{v}/s0"]["eval"]["val"]["summary"]["scorer"]["EPDMS"]
    ok = {k: r["EPDMS"] for k, r in rows.items() if r["EPDMS"] > choice["val_own_pick_epdms"]
          and r["worse_than_own"] <= 0.25 and r["EC"] >= choice["val_own_pick_ec"] - 0.01}
    assert {k for k, r in rows.items() if not r["not_eligible"]} == set(ok)
    if ok:
        chosen = rows[f"{choice['variant']}@{choice['switch_margin']:g}"]
        assert chosen["EPDMS"] == max(ok.values()), choice
        assert set(choice["eval"]["s0"]) == {"val", "procedural_test"}  # the default measured on every set
        assert "default" in res["aggregate"]["mf8"]["procedural_test"]
    else:
        assert choice["variant"] is None
    assert res["planners"]["mf8"]["base"]["procedural_test"]["scenes"] == 20
    tables = (out / "tables.md").read_text()
    for heading in ("realised components (Tables 2/3)", "component headroom (Table 4)", "random samples (Table 5)"):
        assert heading in tables
    assert (out / "eval" / "mf8_design_s0_procedural_test.csv").is_file()
    exported = sorted(p.name for p in (tmp_path / "exported").glob("*.pt"))
    assert exported == sorted(["mf8_design.pt", "mf8_plain.pt"] + (["mf8_default.pt"] if choice["variant"] else []))
    if choice["variant"]:
        meta = load_scorer(tmp_path / "exported" / "mf8_default.pt")[2]
        assert meta["variant"] == choice["variant"] and meta["switch_margin"] == choice["switch_margin"]
        assert meta["chosen_on_val"]["val"] == choice["val"] and "eval" not in meta["chosen_on_val"]
    # a rerun reuses datasets and scorers, after rebuilding what was damaged meanwhile (issue 22, item 13:
    # a changed shard, a broken sidecar), saying which
    val_npz = sorted((out / "datasets" / "mf8_val" / "shards").glob("*.npz"))[0]
    raw = bytearray(val_npz.read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 16] = bytes(16)
    val_npz.write_bytes(bytes(raw))
    test_side = sorted((out / "datasets" / "mf8_procedural_test" / "shards").glob("*.json"))[0]
    test_side.write_text("{not json")
    assert main(["experiment", "--config", str(REPO / "config/experiments/smoke.yaml"), "--out", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert f"datasets/mf8_val/shards/{val_npz.name}: damaged, rebuilt" in text
    assert f"datasets/mf8_procedural_test/shards/{test_side.with_suffix('.npz').name}: damaged, rebuilt" in text
    assert "reused" in text
    assert json.loads((out / "results.json").read_text())["aggregate"] == res["aggregate"]


@pytest.mark.parametrize("planner,width", [("dd20", 256), ("mf8", 128)])
def test_shipped_scorers_fit_their_planners(planner, width):
    """checkpoints/scorers: small, for the right planner and metric version, and they score real pools."""
    from navscore_ros.core.metric import EPDMSConfig
    from navscore_ros.core.scorer.evaluate import scorer_predictions

    pools = load_planner(None, planner, "cpu")
    scenes = [s for _, s in zip(range(3), read_scenes(REPO / "bags" / "nuscenes_mini"), strict=False)]
    arrays, errors = ds.build_log(scenes, pools, "none")
    data = ds.arrays_to_data([arrays], planner)
    from navscore_ros.core.scorer.experiment import VARIANTS

    for variant in ("plain", "design", "default"):
        path = REPO / "checkpoints" / "scorers" / f"{planner}_{variant}.pt"
        assert path.stat().st_size < 10e6
        model, cfg, meta = load_scorer(path)
        sources = list(VARIANTS[meta.get("variant", variant)].sources)  # the default: its chosen variant's rows
        assert cfg.context_dim == width and meta["planner"] == planner and meta["sources"] == sources
        assert meta["metric_version"] == EPDMSConfig().metric_version  # retrain when the metric changes
        assert "navscore experiment" in meta["command"]
        assert json.loads(path.with_suffix(".json").read_text())["best_epoch"] == meta["best_epoch"]
        pred = scorer_predictions(model, data)
        assert pred.shape == (3, pools.num_proposals, len(SUBSCORES))
        assert np.all((pred >= 0) & (pred <= 1))
