"""The float contract across machines (issue 22, items 1 and 12).

Bags made from the same inputs on another CPU are the same bag under the float contract of
``navscore bags diff`` (``diff.FLOAT_CONTRACT``): tokens, ids, counts, types, enums, shapes and every
integer exact, floats within ``1e-5 + 1e-5 * max(|a|, |b|)``; bytes (and the ``.mcap``'s length) are not part
of it. CI runs on one machine, so these tests make "another machine" here: a subprocess
(tests/kernel_outputs.py) regenerates sample_tiny, imports two shared ScenarioNet files and runs the dd20
planner under other float kernels (:data:`LEVERS`: torch ATen without SIMD on the planner's torch engine,
OpenBLAS's oldest x86 kernels), and a second one does the same under this machine's default kernels (the
planner on its runtime engine, ONNX Runtime). Both must meet the contract against
the shipped bags and against each other, and the kernels must really differ: the planner's pools (and,
where OpenBLAS switched kernels, the imported scenes) are not bit-identical across the two.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from navscore_ros.core.data.bags import (
    EXACT,
    FLOAT_CONTRACT,
    diff_bags,
    read_scenes,
    write_scenes,
)
from navscore_ros.wire.names import SCENE_TOPIC
from tests.cliutil import NAVSCORE, last_json

REPO = Path(__file__).resolve().parents[3]
SCENARIONET = REPO.parent / "shared" / "data" / "scenarionet_nuscenes_mini"
LOGS = ("scene-0061", "scene-0757")  # two of the ten; both move in the last bits when OpenBLAS switches kernels
FILES = [SCENARIONET / f"sd_nuscenes_v1.0-mini_{log}.pkl" for log in LOGS]

# Other float kernels than this CPU's defaults (also `make test-kernels`): torch without its AVX2/AVX512
# kernels, and OpenBLAS (numpy's and scipy's) with the oldest kernels of the architecture.
OPENBLAS_OLDEST = {"x86_64": "Prescott", "aarch64": "ARMV8"}
# NAVSCORE_ENGINE=torch: the planner's runtime engine is ONNX Runtime, which has no switch for its kernels;
# its torch path (what training and CUDA run) is the one these levers reach. ONNX Runtime against torch is
# tests/core/test_inference_engine.py's contract.
LEVERS = {"ATEN_CPU_CAPABILITY": "default", "NAVSCORE_ENGINE": "torch",
          **({"OPENBLAS_CORETYPE": OPENBLAS_OLDEST[platform.machine()]} if platform.machine() in OPENBLAS_OLDEST
             else {})}
LEVER_VARIABLES = ("ATEN_CPU_CAPABILITY", "OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NAVSCORE_ENGINE")


def _start_outputs(out: Path, levers: dict[str, str]) -> subprocess.Popen:
    """tests/kernel_outputs.py into ``out`` under ``levers`` (none: this machine's default kernels, even
    when the suite itself runs under `make test-kernels`)."""
    env = {k: v for k, v in os.environ.items() if k not in LEVER_VARIABLES} | levers
    return subprocess.Popen([sys.executable, str(REPO / "tests" / "kernel_outputs.py"), str(out), *map(str, FILES)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """{"default": (dir, kernels it reported), "levers": (dir, kernels)}; the two run side by side."""
    root = tmp_path_factory.mktemp("kernels")
    procs = {name: _start_outputs(root / name, levers) for name, levers in (("default", {}), ("levers", LEVERS))}
    result = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, f"{name}: {out[-2000:]}{err[-2000:]}"
        result[name] = (root / name, last_json(out))
    return result


@pytest.fixture(scope="module")
def shipped_logs(tmp_path_factory) -> Path:
    """The scenes of :data:`LOGS` from the shipped bags/nuscenes_mini, in their order, as a bag."""
    out = tmp_path_factory.mktemp("shipped") / "nuscenes"
    write_scenes(out, [s for s in read_scenes(REPO / "bags" / "nuscenes_mini") if s.log_name in LOGS])
    return out


def _bags_diff(a: Path, b: Path, *flags: str) -> tuple[int, dict, str]:
    proc = subprocess.run([str(NAVSCORE), "bags", "diff", str(a), str(b), "--quiet", *flags], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    return proc.returncode, last_json(proc.stdout), proc.stdout


def test_the_levers_switch_kernels(runs):
    """The subprocess under LEVERS runs other kernels than the default one (else nothing here is proven)."""
    default, levers = runs["default"][1], runs["levers"][1]
    assert levers["torch_cpu_capability"] == "DEFAULT", levers
    if "OPENBLAS_CORETYPE" in LEVERS:
        assert levers["openblas"] != default["openblas"], (default, levers)


def test_sample_tiny_regenerated_under_other_kernels_meets_the_contract(runs):
    """Item 1 on "another machine": `make sample-tiny` under LEVERS vs the shipped bag, `bags diff` default."""
    for name in ("default", "levers"):
        rc, summary, out = _bags_diff(REPO / "bags" / "sample_tiny", runs[name][0] / "sample_tiny")
        assert rc == 0, f"{name}: {out}"
        assert summary["contract"] is True and (summary["atol"], summary["rtol"]) == (1e-5, 1e-5)
        assert summary["messages"] == {"/navscore/scene": [6, 6], "/navscore/candidates": [6, 6]}


def test_fresh_scenarionet_import_meets_the_contract_against_the_shipped_bag(runs, shipped_logs):
    """Item 12: a fresh `import-scenarionet` of two shared files (default kernels and LEVERS) is the shipped
    bags/nuscenes_mini (those logs) under the contract; the .mcap's bytes and length are not compared."""
    for name in ("default", "levers"):
        rc, summary, out = _bags_diff(shipped_logs, runs[name][0] / "nuscenes")
        assert rc == 0, f"{name}: {out}"
        assert summary["messages"][SCENE_TOPIC][0] == summary["messages"][SCENE_TOPIC][1] > 50
    exact = diff_bags(runs["default"][0] / "nuscenes", runs["levers"][0] / "nuscenes", EXACT)
    if runs["default"][1]["openblas"] != runs["levers"][1]["openblas"]:  # OpenBLAS switched kernels
        assert exact.count > 0 and exact.max_abs_diff > 0, "OPENBLAS_CORETYPE changed nothing in the import"
    assert diff_bags(runs["default"][0] / "nuscenes", runs["levers"][0] / "nuscenes").equal


def test_planner_pools_under_other_kernels_meet_the_contract(runs):
    """The dd20 planner's pools (float32 torch outputs) under LEVERS vs default kernels: not bit-identical
    (ATen's kernels really differ), equal under the contract; tokens, planner names, shapes exact."""
    a, b = runs["default"][0] / "pools", runs["levers"][0] / "pools"
    exact = diff_bags(a, b, EXACT)
    if runs["default"][1]["torch_cpu_capability"] != "DEFAULT":
        assert exact.count > 0 and exact.max_abs_diff > 0, "ATEN_CPU_CAPABILITY=default changed no pool"
    assert all(d.path.startswith(("trajectories", "planner_scores", "context")) for d in exact.differences), \
        [d.line() for d in exact.differences]
    contract = diff_bags(a, b, FLOAT_CONTRACT)
    assert contract.equal, [d.line() for d in contract.differences]
    assert contract.messages == {"/navscore/scene": (6, 6), "/navscore/candidates": (6, 6)}
