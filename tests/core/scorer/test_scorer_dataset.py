"""The scorer dataset (navscore_ros/core/scorer/dataset/): shard contents against the core functions,
EC pairs, the matched random baseline, resume (valid / damaged / stale / killed), bad scenes, loading,
parallel and Ray executors, and the CLI. Small inputs: two 6-scene windows of bags/procedural_test
(one log with both designs' rungs), the mf8 planner."""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
from pathlib import Path

import numpy as np
import pytest

from navscore_ros.cli import main
from navscore_ros.core import labeling
from navscore_ros.core.context import SceneContext
from navscore_ros.core.data.bags import BagWriter, read_scenes
from navscore_ros.core.metric import SUBSCORES, epdms_score, extended_comfort, extended_comfort_pairs
from navscore_ros.core.planners import PlannerInputError, load_planner
from navscore_ros.core.rungs import generate_rungs, load_config
from navscore_ros.core.scorer import dataset as ds
from navscore_ros.foundation.compute import cpu_threads
from tests.cliutil import last_json
from tests.raycluster import require_ray

REPO = Path(__file__).resolve().parents[3]
EC = SUBSCORES.index("EC")
# windows of bags/procedural_test with lateral and longitudinal rungs (mf8 pools): log -> scene slice
WINDOWS = {"proc-test-s0-00001": slice(16, 22), "proc-test-s0-00005": slice(47, 53)}
DTYPES = {"token": "U", "log_name": "U", "previous_token": "U", "timestamp_us": np.int64, "previous": np.int32,
          "context": np.float16, "pool_traj": np.float32, "pool_planner_scores": np.float32,
          "pool_labels": np.float32, "pool_epdms": np.float32, "pool_ec_pairs": np.float32,
          "pool_exact": np.float32, "human_traj": np.float32, "extra_scene": np.int32, "extra_source": np.int8, "extra_index": np.int8,
          "extra_traj": np.float32, "extra_labels": np.float32, "extra_target": np.float32,
          "extra_achieved": np.float32, "extra_delta": np.float32}


@pytest.fixture(scope="module")
def scenes():
    by_log: dict[str, list] = {}
    for s in read_scenes(REPO / "bags" / "procedural_test"):
        by_log.setdefault(s.log_name, []).append(s)
    return {log: by_log[log][window] for log, window in WINDOWS.items()}


@pytest.fixture(scope="module")
def bag(scenes, tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "two_logs"
    with BagWriter(path) as w:
        for log_scenes in scenes.values():
            for s in log_scenes:
                w.write_scene(s)
    return path


@pytest.fixture(scope="module")
def planner():
    return load_planner(None, "mf8", "cpu")


@pytest.fixture(scope="module")
def built(bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "both"
    report = ds.build_dataset([bag], "mf8", out, design="both", progress=False)
    return out, report


def _shard(out: Path, log: str) -> dict:
    return ds.read_shard(out / "shards" / f"{log}.npz")


def _arrays_equal(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_extended_comfort_pairs_equals_explicit_pairs(scenes, planner):
    s0, s1 = scenes["proc-test-s0-00001"][:2]
    p0, p1 = planner.propose_batch([s0, s1])
    prev = labeling.label(s0, p0.trajectories).states
    cur = labeling.label(s1, p1.trajectories[:5]).states
    pairs = extended_comfort_pairs(cur, prev)
    assert pairs.shape == (5, len(prev))
    explicit = np.array([[extended_comfort(cur[i:i + 1], prev[j:j + 1])[0] for j in range(len(prev))]
                         for i in range(len(cur))])
    assert np.array_equal(pairs, explicit)
    assert 0 < pairs.mean() < 1  # both outcomes occur: the comparison is not vacuous
    assert np.array_equal(pairs[:, 2], extended_comfort(cur, prev[2][None]))


def test_build_shards_match_core_functions(built, scenes, planner):
    out, report = built
    assert report.shards_built == 2 and report.scenes == 12 and not report.errors
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == ds.FORMAT and manifest["planner"] == "mf8" and manifest["design"] == "both"
    assert manifest["sources"] == ["lateral", "longitudinal"] and manifest["complete"]
    assert manifest["num_proposals"] == 8 and manifest["context_dim"] == 128
    assert manifest["planner_checkpoint"] == "checkpoints/planners/mf8.pt"
    assert [e["log"] for e in manifest["shards"]] == list(WINDOWS)
    rung_cfg = load_config()
    total_extra = {"lateral": 0, "longitudinal": 0}
    for log, log_scenes in scenes.items():
        a = _shard(out, log)
        S, N, T = len(log_scenes), 8, manifest["context_tokens"]
        shapes = {"token": (S,), "previous": (S,), "context": (S, T, 128), "pool_traj": (S, N, 8, 3),
                  "pool_planner_scores": (S, N), "pool_labels": (S, N, 9), "pool_epdms": (S, N),
                  "pool_ec_pairs": (S, N, N), "pool_exact": (S, N, 9), "human_traj": (S, 8, 3)}
        for k, shape in shapes.items():
            assert a[k].shape == shape, k
        for k, dt in DTYPES.items():
            assert a[k].dtype.kind == "U" if dt == "U" else a[k].dtype == dt, k
        # the exact t0 components (DAC DDC EP LK HC) of every pool candidate, NaN where the runtime predicts
        t0 = [SUBSCORES.index(c) for c in ("DAC", "DDC", "EP", "LK", "HC")]
        assert np.isfinite(a["pool_exact"][..., t0]).all()
        assert np.isnan(np.delete(a["pool_exact"], t0, axis=-1)).all()
        R = len(a["extra_scene"])
        assert all(a[k].shape[0] == R for k in ds.EXTRA_ARRAYS) and a["extra_labels"].shape == (R, 9)
        assert list(a["token"]) == [s.token for s in log_scenes]
        assert list(a["previous"]) == [-1] + list(range(S - 1))  # window: first scene's previous not in the bag
        sidecar = json.loads((out / "shards" / f"{log}.json").read_text())
        assert sidecar["sha256"] == ds.file_sha256(out / "shards" / f"{log}.npz") and sidecar["scenes"] == S
        with cpu_threads(1):  # as every executor runs the planner: bit-identical pools
            pools = planner.propose_batch(log_scenes)
        states, own = [], []
        for i, (scene, pool) in enumerate(zip(log_scenes, pools, strict=True)):
            assert np.array_equal(a["pool_traj"][i], pool.trajectories.astype(np.float32))
            assert np.array_equal(a["human_traj"][i], scene.human_trajectory.astype(np.float32))
            ctx = SceneContext.build(scene)
            lab = labeling.label(ctx, a["pool_traj"][i].astype(np.float64))
            sub = lab.subscores()
            keep = [j for j in range(9) if j != EC]
            assert np.array_equal(a["pool_labels"][i][:, keep], sub[:, keep].astype(np.float32))
            states.append(lab.states)
            own.append(int(np.argmax(pool.planner_scores)))
            rungs = generate_rungs(ctx, a["pool_traj"][i].astype(np.float64), rung_cfg,
                                   designs=("lateral", "longitudinal"), label=True)
            rows = np.flatnonzero(a["extra_scene"] == i)
            assert len(rows) == len(rungs.emitted)
            for r, rung in zip(rows, rungs.emitted, strict=True):
                assert ds.SOURCES[a["extra_source"][r]] == rung.design and a["extra_index"][r] == rung.index
                assert np.array_equal(a["extra_traj"][r], rung.trajectory.astype(np.float32))
                assert a["extra_target"][r] == np.float32(rung.target_margin)
                assert a["extra_achieved"][r] == np.float32(rung.achieved_margin)
                assert a["extra_delta"][r] == np.float32(rung.delta)
                total_extra[rung.design] += 1
            if len(rows):
                assert np.array_equal(a["extra_labels"][rows][:, keep], rungs.labels.subscores()[:, keep].astype(np.float32))
            # EC: pairs on the simulated states, label against the previous scene's own pick
            if i == 0:
                assert np.isnan(a["pool_ec_pairs"][0]).all() and np.isnan(a["pool_labels"][0][:, EC]).all()
                assert np.isnan(a["extra_labels"][rows][:, EC]).all()
            else:
                prev = states[i - 1]
                explicit = np.array([[extended_comfort(lab.states[c:c + 1], prev[j:j + 1])[0] for j in range(N)]
                                     for c in range(N)])
                assert np.array_equal(a["pool_ec_pairs"][i], explicit.astype(np.float32))
                assert own[i - 1] == int(np.argmax(a["pool_planner_scores"][i - 1]))
                assert np.array_equal(a["pool_labels"][i][:, EC], a["pool_ec_pairs"][i][:, own[i - 1]])
                if len(rows):
                    ec = extended_comfort(rungs.labels.states, prev[own[i - 1]][None])
                    assert np.array_equal(a["extra_labels"][rows][:, EC], ec.astype(np.float32))
        cols = {k: a["pool_labels"][..., j].astype(np.float64) for j, k in enumerate(SUBSCORES)}
        np.testing.assert_allclose(a["pool_epdms"], epdms_score(cols), atol=1e-6)
    assert total_extra["lateral"] > 0 and total_extra["longitudinal"] > 0  # both designs exercised
    assert report.extra_rows == total_extra == manifest["extra_rows"]
    assert manifest["pool_rows"] == 12 * 8 == report.pool_rows


def test_random_design_is_matched_in_count(built, bag, tmp_path):
    out_both, _ = built
    report = ds.build_dataset([bag], "mf8", tmp_path / "random", design="random", progress=False)
    assert set(report.extra_rows) == {"random_lateral", "random_longitudinal"}
    for log in WINDOWS:
        both, rnd = _shard(out_both, log), _shard(tmp_path / "random", log)
        _arrays_equal({k: both[k] for k in ds.SCENE_ARRAYS}, {k: rnd[k] for k in ds.SCENE_ARRAYS})
        S = len(both["token"])
        for design in ("lateral", "longitudinal"):
            designed = np.bincount(both["extra_scene"][both["extra_source"] == ds.SOURCES.index(design)], minlength=S)
            random = np.bincount(rnd["extra_scene"][rnd["extra_source"] == ds.SOURCES.index("random_" + design)],
                                 minlength=S)
            assert np.array_equal(designed, random)
        assert np.isnan(rnd["extra_target"]).all() and np.isfinite(rnd["extra_achieved"]).all()


def test_resume_valid_damaged_stale_killed(built, bag, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(built[0], out)
    lines = []
    r = ds.build_dataset([bag], "mf8", out, design="both", progress=False, echo=lines.append)
    assert (r.shards_valid, r.shards_built, r.shards_rebuilt_damaged, r.shards_rebuilt_stale) == (2, 0, 0, 0)
    assert lines == ["shards: 2 valid, 0 built, 0 rebuilt (damaged), 0 rebuilt (stale)"]
    before = json.loads((out / "manifest.json").read_text())

    log0, log1 = WINDOWS
    npz = out / "shards" / f"{log0}.npz"
    raw = bytearray(npz.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    npz.write_bytes(bytes(raw))
    with pytest.raises(ds.DatasetError, match=f"{log0}.npz"):
        ds.load_dataset(out)
    info = ds.inspect_dataset(out)
    assert [d["file"] for d in info["damaged"]] == [f"shards/{log0}.npz"]
    r = ds.build_dataset([bag], "mf8", out, design="both", progress=False)
    assert (r.shards_valid, r.shards_rebuilt_damaged) == (1, 1)
    assert any("damaged, rebuilt" in line for line in r.lines)
    _arrays_equal(_shard(out, log0), _shard(built[0], log0))  # deterministic rebuild

    cfg = tmp_path / "rungs.yaml"
    cfg.write_text((REPO / "config" / "rungs.yaml").read_text().replace("n_bisect: 6", "n_bisect: 5"))
    r = ds.build_dataset([bag], "mf8", out, design="both", rung_config=cfg, progress=False)
    assert (r.shards_valid, r.shards_rebuilt_stale) == (0, 2)
    assert sum("stale, rebuilt" in line for line in r.lines) == 2
    assert json.loads((out / "manifest.json").read_text())["rung_config_sha256"] != before["rung_config_sha256"]
    assert ds.inspect_dataset(out)["stale"] == []  # against the config it was built with

    (out / "manifest.json").unlink()  # a killed build: no manifest, one shard never written
    (out / "shards" / f"{log1}.npz").unlink()
    r = ds.build_dataset([bag], "mf8", out, design="both", rung_config=cfg, progress=False)
    assert (r.shards_valid, r.shards_built, r.shards_rebuilt_stale) == (1, 1, 0)
    assert len(ds.load_dataset(out).logs()) == 2

    with pytest.raises(ds.DatasetError, match="holds a mf8/both dataset; use another --out or --force"):
        ds.build_dataset([bag], "mf8", out, design="none", progress=False)
    (out / "shards" / "other-log.npz").write_bytes(b"x")
    r = ds.build_dataset([bag], "mf8", out, design="both", rung_config=cfg, progress=False)
    assert r.foreign_shards == ["other-log.npz"] and r.shards_valid == 2
    assert "other-log" not in (out / "manifest.json").read_text()


class _FailingPlanner:
    """The real planner, but one scene token makes every batch holding it fail."""

    def __init__(self, planner, bad_token):
        self.planner, self.bad_token = planner, bad_token
        self.name, self.num_proposals, self.context_dim = planner.name, planner.num_proposals, planner.context_dim

    def propose_batch(self, scenes):
        if any(s.token == self.bad_token for s in scenes):
            raise PlannerInputError(f"mf8: cannot plan scene {self.bad_token!r}")
        return self.planner.propose_batch(scenes)


def test_bad_scenes_are_skipped_with_one_error_each(scenes, planner):
    log_scenes = list(scenes["proc-test-s0-00001"][:5])
    broken = dataclasses.replace(log_scenes[1])  # validated copy, then broken after validation
    human = broken.human_trajectory.copy()
    human[3, 0] = np.nan
    object.__setattr__(broken, "human_trajectory", human)
    log_scenes[1] = broken
    arrays, errors = ds.build_log(log_scenes, _FailingPlanner(planner, log_scenes[3].token), "both")
    assert len(errors) == 2
    assert errors[0].startswith(f"scene {log_scenes[1].token} (log proc-test-s0-00001): ")
    assert errors[1].startswith(f"scene {log_scenes[3].token} (log proc-test-s0-00001): ")
    assert list(arrays["token"]) == [log_scenes[i].token for i in (0, 2, 4)]
    assert list(arrays["previous"]) == [-1, -1, -1]  # every previous scene was skipped (or outside the window)
    assert np.isnan(arrays["pool_labels"][..., EC]).all()


def test_build_counts_bad_scene_errors(bag, tmp_path, planner, monkeypatch):
    bad = next(iter(read_scenes(bag))).token
    monkeypatch.setattr(ds.worker, "cached_planner", lambda spec: _FailingPlanner(planner, bad))
    r = ds.build_dataset([bag], "mf8", tmp_path / "ds", design="none", progress=False, max_scenes=8)
    assert len(r.errors) == 1 and r.errors[0].startswith(f"scene {bad} (log ") and r.scenes == 7
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["errors"] == r.errors and manifest["scenes"] == 7
    assert sum(len(e["errors"]) for e in manifest["shards"]) == 1


def test_load_dataset_sources_and_subsets(built):
    out, _ = built
    data = ds.load_dataset(out)
    assert data.num_scenes == 12 and data.planner == "mf8" and data.design == "both"
    assert data.logs() == list(WINDOWS) and data.sources == ("lateral", "longitudinal")
    assert list(data.previous) == [-1, 0, 1, 2, 3, 4, -1, 6, 7, 8, 9, 10]
    second = _shard(out, list(WINDOWS)[1])
    assert np.array_equal(data.extra_scene[data.extra_scene >= 6] - 6, second["extra_scene"])
    lat = ds.load_dataset(out, sources=["lateral"])
    assert lat.sources == ("lateral",) and set(lat.extra_source.tolist()) == {0}
    assert lat.num_extra == int((data.extra_source == 0).sum())
    with pytest.raises(ds.DatasetError, match="lateral, longitudinal"):
        ds.load_dataset(out, sources=["random_lateral"])

    sub = data.select_logs([list(WINDOWS)[1]])
    assert sub.num_scenes == 6 and list(sub.previous) == [-1, 0, 1, 2, 3, 4]
    assert np.array_equal(sub.extra_scene, second["extra_scene"])
    assert np.array_equal(sub.extra_traj, second["extra_traj"])
    picked = data.subset([2, 3, 5, 7])
    assert list(picked.previous) == [-1, 0, -1, -1] and list(picked.token) == list(data.token[[2, 3, 5, 7]])
    rows = np.isin(data.extra_scene, [2, 3, 5, 7])
    assert picked.num_extra == int(rows.sum())
    assert np.array_equal(np.sort(picked.extra_delta), np.sort(data.extra_delta[rows]))
    with pytest.raises(ds.DatasetError, match="not in the dataset"):
        data.select_logs(["nope"])

    # the in-memory path gives the same data
    arrays = [_shard(out, log) for log in WINDOWS]
    mem = ds.arrays_to_data(arrays, "mf8", "both")
    _arrays_equal(mem.arrays(), data.arrays())


def test_workers_2_bitwise_equal_to_workers_1(built, bag, tmp_path):
    r = ds.build_dataset([bag], "mf8", tmp_path / "w2", design="both", workers=2, progress=False)
    assert r.shards_built == 2
    for log in WINDOWS:
        _arrays_equal(_shard(tmp_path / "w2", log), _shard(built[0], log))
    keys = [e["key"] for e in json.loads((tmp_path / "w2" / "manifest.json").read_text())["shards"]]
    assert keys == [e["key"] for e in json.loads((built[0] / "manifest.json").read_text())["shards"]]


def test_ray_executor(built, bag, tmp_path, monkeypatch):
    require_ray()  # a failure, not a skip, under `make test` (NAVSCORE_REQUIRE_RAY=1)
    token = tmp_path / "auth_token"  # the local instance's token here, not in ~/.ray (ray.init would make one)
    token.write_text(secrets.token_hex(32))
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    # one log, one local Ray CPU: what matters is that a Ray worker gives the in-process arrays bit for bit
    path = os.environ.get("PYTHONPATH")
    r = ds.build_dataset([bag], "mf8", tmp_path / "ray", design="both", executor="ray", workers=1,
                         max_scenes=6, progress=False)
    assert r.shards_built == 1
    assert os.environ.get("PYTHONPATH") == path  # the workers found the checkout; this process's env is unchanged
    log = list(WINDOWS)[0]
    _arrays_equal(_shard(tmp_path / "ray", log), _shard(built[0], log))


def test_ray_missing_is_a_clear_error(monkeypatch):
    import builtins

    from navscore_ros.core.scorer import executors

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(executors.ExecutorError, match=r"pip install 'ray=="):
        executors.make_executor("ray", 1)


def test_cli_build_and_info(bag, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["dataset", "build", "--planner", "mf8", "--scenes", str(bag), "--design", "lateral",
                 "--out", str(out), "--max-scenes", "4", "--quiet"]) == 0
    summary = last_json(capsys.readouterr().out)
    assert summary["scenes"] == 4 and summary["shards_built"] == 1 and summary["errors"] == 0
    assert set(summary) == {"out", "scenes", "pool_rows", "extra_rows", "errors", "shards_valid", "shards_built",
                            "shards_rebuilt_damaged", "shards_rebuilt_stale", "seconds"}
    assert summary["extra_rows"]["lateral"] > 0
    assert main(["dataset", "info", str(out)]) == 0
    text = capsys.readouterr().out
    info = last_json(text)
    assert info["planner"] == "mf8" and info["design"] == "lateral" and info["scenes"] == 4
    assert info["stale"] == [] and info["damaged"] == [] and info["scenes_checked"]
    assert set(info["label_rates"]) == {"pool", "lateral"} and "rung lateral" in text
    assert main(["dataset", "info", str(tmp_path / "nothing")]) == 1
    assert "not a scorer dataset" in capsys.readouterr().err


def test_damage_is_reported_refused_by_train_scorer_and_rebuilt(built, bag, tmp_path, capsys):
    """Issue 22, item 13: 16 flipped bytes in one shard, another cut to a third and `{not json` in a
    sidecar: `dataset info` reports all three, says complete: false and exits 1; train-scorer refuses the
    dataset naming the files; a rebuild (what `experiment` runs first) rebuilds exactly those shards."""
    import yaml

    out = tmp_path / "ds"
    shutil.copytree(built[0], out)
    log0, log1 = WINDOWS
    npz0, npz1 = out / "shards" / f"{log0}.npz", out / "shards" / f"{log1}.npz"
    raw = bytearray(npz0.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 16] = bytes(b ^ 0x5A for b in raw[mid:mid + 16])
    npz0.write_bytes(bytes(raw))
    npz1.write_bytes(npz1.read_bytes()[: npz1.stat().st_size // 3])
    npz1.with_suffix(".json").write_text("{not json")

    assert main(["dataset", "info", str(out)]) == 1
    text = capsys.readouterr().out
    info = last_json(text)
    assert info["complete"] is False and info["build_finished"] is True
    assert info["damaged"] == [f"shards/{log0}.npz", f"shards/{log1}.npz"]
    problems = {d["file"]: d["problem"] for d in info["damaged_problems"]}
    assert "sha256 mismatch" in problems[f"shards/{log0}.npz"]
    assert "sha256 mismatch" in problems[f"shards/{log1}.npz"]
    assert f"sidecar {log1}.json is not valid JSON" in problems[f"shards/{log1}.npz"]
    assert "DAMAGED: 2 shard(s)" in text.splitlines()[0]

    with pytest.raises(ds.DatasetError, match=rf"damaged, refused.*{log0}.npz.*{log1}.npz.*not valid JSON"):
        ds.load_dataset(out)
    cfg = tmp_path / "train.yaml"
    cfg.write_text(yaml.safe_dump({"scorer": {"planner": "mf8", "train": str(out), "val": str(out),
                                              "model": {"width": 16, "heads": 2, "ffn": 32, "layers": 1},
                                              "epochs": 1, "threads": 1}}))
    assert main(["train-scorer", "--config", str(cfg), "--out", str(tmp_path / "s.pt"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "damaged, refused" in err and f"{log0}.npz" in err and f"{log1}.npz" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s.pt").exists()

    lines = []
    r = ds.build_dataset([bag], "mf8", out, design="both", progress=False, echo=lines.append)
    assert (r.shards_valid, r.shards_rebuilt_damaged) == (0, 2)
    assert sorted(line.split(":")[0] for line in lines if "damaged, rebuilt" in line) == \
        sorted([f"shards/{log0}.npz", f"shards/{log1}.npz"])
    for log in WINDOWS:
        _arrays_equal(_shard(out, log), _shard(built[0], log))
    assert main(["dataset", "info", str(out)]) == 0
    assert last_json(capsys.readouterr().out)["complete"] is True


def test_a_broken_sidecar_alone_is_damage(built, tmp_path, capsys):
    """The npz intact, its sidecar `{not json` (or gone): damaged, complete: false, exit 1 (it was exit 0,
    complete: true, the sidecar not reported)."""
    out = tmp_path / "ds"
    shutil.copytree(built[0], out)
    log0, log1 = WINDOWS
    (out / "shards" / f"{log0}.json").write_text("{not json")
    (out / "shards" / f"{log1}.json").unlink()
    assert main(["dataset", "info", str(out)]) == 1
    info = last_json(capsys.readouterr().out)
    assert info["complete"] is False and info["damaged"] == [f"shards/{log0}.npz", f"shards/{log1}.npz"]
    problems = [d["problem"] for d in info["damaged_problems"]]
    assert problems == [f"sidecar {log0}.json is not valid JSON (JSONDecodeError: Expecting property name enclosed "
                        "in double quotes: line 1 column 2 (char 1))", f"sidecar {log1}.json missing"]
    with pytest.raises(ds.DatasetError, match="damaged, refused"):
        ds.load_dataset(out)


def test_typed_manifest_reads_and_writes_the_same_json(built, tmp_path):
    """`Manifest` round-trips the written manifest.json (keys, values and their order), the file is the
    strict JSON of its `to_json()`, and a manifest of an older build (no reference_version, complete,
    errors) still loads, with the defaults the readers always assumed; a manifest lacking a key every
    reader needs is a clear DatasetError."""
    from navscore_ros.foundation.files import json_text

    text = (built[0] / "manifest.json").read_text()
    raw = json.loads(text)
    out, m = ds.load_manifest(built[0])
    assert out == built[0] and m.to_json() == raw and list(m.to_json()) == list(raw)
    assert json_text(m.to_json(), indent=1) + "\n" == text
    assert [e.log for e in m.shards] == list(WINDOWS) and m.sources == ("lateral", "longitudinal")
    assert m.shards[0] == ds.ShardEntry.from_json(raw["shards"][0])
    old = tmp_path / "old"
    shutil.copytree(built[0], old)
    legacy = {k: v for k, v in raw.items() if k not in ("reference_version", "complete", "errors")}
    (old / "manifest.json").write_text(json.dumps(legacy))
    lm = ds.load_manifest(old)[1]
    assert lm.complete and lm.errors == () and lm.reference_version == raw["reference_version"]
    assert ds.load_dataset(old).num_scenes == ds.load_dataset(built[0]).num_scenes == 12
    assert ds.inspect_dataset(old)["complete"] is True
    (old / "manifest.json").write_text(json.dumps({k: v for k, v in raw.items() if k != "planner_checkpoint"}))
    with pytest.raises(ds.DatasetError, match="lacks \\['planner_checkpoint'\\]"):
        ds.load_manifest(old)
