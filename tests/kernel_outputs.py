"""Helper of tests/core/data/test_float_contract.py, run as a script in a subprocess (under the environment's float kernels):
``python tests/kernel_outputs.py OUT SCENARIONET_FILE...`` writes, through the real entry points,

- ``OUT/sample_tiny``: ``make_sample_tiny`` (the synthetic scenes and pools of ``make sample-tiny``);
- ``OUT/nuscenes``: ``navscore scenes import-scenarionet`` of the given ScenarioNet files;
- ``OUT/pools``: ``navscore planners propose --planner dd20`` on the scenes of ``bags/sample_tiny``;

and prints, as its last line, JSON naming the kernels that ran: torch's ATen CPU capability and the
architecture of each OpenBLAS loaded (numpy's and scipy's), as threadpoolctl reports them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run as a script: the checkout's package first

import threadpoolctl  # noqa: E402
import torch  # noqa: E402

from navscore_ros.cli import main as navscore  # noqa: E402
from navscore_ros.core.data import make_sample_tiny  # noqa: E402


def kernels() -> dict:
    """The float kernels this process runs: torch's CPU capability, each OpenBLAS's architecture."""
    blas = sorted({str(lib.get("architecture")) for lib in threadpoolctl.threadpool_info()
                   if lib.get("internal_api") == "openblas"})
    return {"torch_cpu_capability": torch.backends.cpu.get_cpu_capability(), "openblas": blas}


def main(argv: list[str]) -> int:
    out, files = Path(argv[0]), argv[1:]
    steps = [
        lambda: make_sample_tiny.main([str(out / "sample_tiny")]),
        lambda: navscore(["scenes", "import-scenarionet", *files, "--out", str(out / "nuscenes"), "--quiet"]),
        lambda: navscore(["planners", "propose", "--planner", "dd20", "--scenes", str(REPO / "bags" / "sample_tiny"),
                          "--out", str(out / "pools"), "--quiet"]),
    ]
    for step in steps:
        rc = step()
        if rc:
            return rc
    print(json.dumps(kernels()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
