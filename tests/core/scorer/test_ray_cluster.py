"""The dataset build on a real two-node Ray cluster (tests/raycluster.py): a head and a worker node, each
its own `ray start` process group with 1 CPU on 127.0.0.1, shared by the tests of this module (the kill
test runs last: it takes the worker node down). Every build is the CLI in its own process, a Ray driver
connected with ``--executor ray --address``; the reference is the in-process local build of the same bag.

Input: 8 consecutive scenes of each of the 6 logs of bags/procedural_test, design both (6 shards with
rungs, about 1-2 s of work each), the mf8 planner.
"""

from __future__ import annotations

import json
import re
import subprocess
import threading
from pathlib import Path

import pytest

from navscore_ros.core.data.bags import BagWriter, read_scenes
from navscore_ros.core.scorer import dataset as ds
from navscore_ros.core.scorer.executors import RAY_VERSION
from tests.cliutil import last_json
from tests.raycluster import PYTHON, REPO, RayCluster, require_ray

pytestmark = pytest.mark.slow
SCENES_PER_LOG = 8
DRIVER_TIMEOUT_S = 300  # a build that has not finished by then is killed (its written shards stay)
NODE = re.compile(r"^shards/(?P<file>\S+\.npz): built .*, ray node (?P<node>[0-9a-f]{12})\)$")


@pytest.fixture(scope="module")
def cluster():
    require_ray()
    c = RayCluster.start(workers=1)
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    by_log: dict[str, list] = {}
    for s in read_scenes(REPO / "bags" / "procedural_test"):
        by_log.setdefault(s.log_name, []).append(s)
    path = tmp_path_factory.mktemp("raybag") / "six_logs"
    with BagWriter(path) as w:
        for scenes in by_log.values():
            for s in scenes[:SCENES_PER_LOG]:
                w.write_scene(s)
    return path


@pytest.fixture(scope="module")
def local(bag, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("raylocal") / "local"
    report = ds.build_dataset([bag], "mf8", out, design="both", progress=False)
    assert report.shards_built == 6 and not report.errors
    return out


def _build_cmd(bag: Path, out: Path, cluster: RayCluster) -> list[str]:
    return [str(PYTHON), "-m", "navscore_ros", "dataset", "build", "--planner", "mf8", "--scenes", str(bag),
            "--design", "both", "--out", str(out), "--executor", "ray", "--address", cluster.address, "--quiet"]


def _assert_same_shards(out: Path, local: Path) -> None:
    """Every shard of the local build is in ``out`` byte for byte, intact by the dataset's own check."""
    files = sorted(p.name for p in (local / "shards").glob("*.npz"))
    assert sorted(p.name for p in (out / "shards").glob("*.npz")) == files and len(files) == 6
    for name in files:
        assert (out / "shards" / name).read_bytes() == (local / "shards" / name).read_bytes(), name
    info = ds.inspect_dataset(out)
    assert info["complete"] and info["damaged"] == [] and info["stale"] == [] and info["scenes"] == 6 * SCENES_PER_LOG
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["sha256"] for e in manifest["shards"]] == [
        e["sha256"] for e in json.loads((local / "manifest.json").read_text())["shards"]]


def test_build_on_two_nodes_is_bit_identical_to_local(cluster, bag, local, tmp_path):
    ids = cluster.node_ids()
    assert set(ids) == {"head", "worker1"}
    out = tmp_path / "ray"
    proc = subprocess.run(_build_cmd(bag, out, cluster), cwd=REPO, env=cluster.env, capture_output=True, text=True,
                          timeout=DRIVER_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    ran_on = {m["file"]: m["node"] for line in proc.stdout.splitlines() if (m := NODE.match(line))}
    assert len(ran_on) == 6, proc.stdout
    assert set(ran_on.values()) == {ids["head"][:12], ids["worker1"][:12]}  # both nodes computed shards
    assert last_json(proc.stdout)["shards_built"] == 6
    _assert_same_shards(out, local)


def test_experiment_builds_its_datasets_on_the_cluster(cluster, tmp_path):
    short = tmp_path / "short_logs.yaml"  # 8 s procedural logs: 6 scenes each for train and val
    short.write_text("log:\n  duration_s: [8.0, 8.0]\n")
    cfg = tmp_path / "ray_smoke.yaml"
    cfg.write_text("experiment:\n  name: ray_smoke\n  planners: [mf8]\n  variants: [plain]\n  seeds: [0]\n"
                   f"  train_logs: 1\n  val_logs: 1\n  procedural_config: {short}\n"
                   "  tests: {procedural_test: bags/procedural_test}\n"
                   "  max_test_scenes: 8\n  workers: 1\n"
                   "  train: {model: {width: 16, heads: 2, ffn: 32, layers: 1}, epochs: 1, batch_scenes: 16, threads: 1}\n")
    out = tmp_path / "run"
    proc = subprocess.run([str(PYTHON), "-m", "navscore_ros", "experiment", "--config", str(cfg), "--out", str(out),
                           "--executor", "ray", "--address", cluster.address, "--quiet"],
                          cwd=REPO, env=cluster.env, capture_output=True, text=True, timeout=DRIVER_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    assert "Connected to Ray cluster" in proc.stderr  # ray.init of the driver: the builds went to the cluster
    local = tmp_path / "local_test"
    ds.build_dataset([REPO / "bags" / "procedural_test"], "mf8", local, design="none", max_scenes=8, progress=False)
    built = out / "datasets" / "mf8_procedural_test" / "shards"
    names = sorted(p.name for p in (local / "shards").glob("*.npz"))
    assert sorted(p.name for p in built.glob("*.npz")) == names
    for name in names:
        assert (built / name).read_bytes() == (local / "shards" / name).read_bytes(), name
    for name in ("mf8_train", "mf8_val", "mf8_procedural_test"):
        info = ds.inspect_dataset(out / "datasets" / name)
        assert info["complete"] and info["damaged"] == [], name
    assert (out / "results.json").is_file()


def test_a_worker_node_killed_mid_build_loses_no_shard(cluster, bag, local, tmp_path):
    """Runs last: the worker node is SIGKILLed (process group) as soon as it has delivered its first shard,
    with shards still to build; the tasks it held are retried on the head node and the build completes."""
    ids = cluster.node_ids()
    worker = ids["worker1"][:12]
    out = tmp_path / "killed"
    driver = subprocess.Popen(_build_cmd(bag, out, cluster), cwd=REPO, env=dict(cluster.env, PYTHONUNBUFFERED="1"),
                              stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(DRIVER_TIMEOUT_S, driver.kill)
    watchdog.start()
    stderr: list[str] = []
    reader = threading.Thread(target=lambda: stderr.extend(driver.stderr), daemon=True)
    reader.start()
    before, after, killed = {}, {}, False
    try:
        for line in driver.stdout:
            m = NODE.match(line.rstrip("\n"))
            if m:
                (after if killed else before)[m["file"]] = m["node"]
            if m and not killed and m["node"] == worker:
                cluster.kill("worker1")
                killed = True
        rc = driver.wait()
    finally:
        watchdog.cancel()
        reader.join(timeout=10)
    assert killed, f"the worker node delivered no shard: {before}"
    assert len(before) < 6 and after, f"nothing was left to build when the node died: {before}"
    assert set(after.values()) == {ids["head"][:12]}  # what the dead node held was rebuilt on the head
    assert rc == 0, "".join(stderr)
    assert set(before) | set(after) == {p.name for p in (local / "shards").glob("*.npz")}
    _assert_same_shards(out, local)
    assert cluster.wait_nodes(1) == {"head": ids["head"]}


def test_make_test_installs_the_pinned_ray_extra():
    """CI (.ci/run = make test) installs requirements-ray.txt (every package pinned, ray at RAY_VERSION)
    and runs pytest with NAVSCORE_REQUIRE_RAY=1, so the Ray tests fail rather than skip without ray."""
    pins = [line.split("#")[0].strip() for line in (REPO / "requirements-ray.txt").read_text().splitlines()]
    pins = [p for p in pins if p]
    assert f"ray=={RAY_VERSION}" in pins and all(re.fullmatch(r"[A-Za-z0-9._-]+==[^=\s]+", p) for p in pins), pins
    assert "make test" in (REPO / ".ci" / "run").read_text()
    dry = subprocess.run(["make", "-n", "test"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert dry.returncode == 0, dry.stderr
    assert "-r requirements-ray.txt -c requirements.txt" in dry.stdout
    assert "NAVSCORE_REQUIRE_RAY=1" in dry.stdout and "pytest" in dry.stdout


def test_experiment_address_without_ray_is_refused_before_anything_is_written(tmp_path, capsys):
    from navscore_ros.cli import main

    out = tmp_path / "run"
    assert main(["experiment", "--config", str(REPO / "config" / "experiments" / "smoke.yaml"), "--out", str(out),
                 "--address", "127.0.0.1:6379", "--quiet"]) == 1
    assert capsys.readouterr().err.strip() == "navscore: error: --address is for --executor ray only"
    assert not out.exists()
