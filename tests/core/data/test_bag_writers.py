"""Every bag writer is staged: a good bag is never destroyed, nothing empty or half-written appears.

The probes of issue 13 (items 1-4), each run as a user would, through the real entry point in a real
process: afterwards every pre-existing file is byte-identical, no staging directory is left behind, and
the command printed one error line (no traceback) with the documented exit status.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navscore_ros.core.data.bags import BagError, BagWriter, EmptyBagError, read_scenes, write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes

REPO = Path(__file__).resolve().parents[3]
NAVSCORE = [sys.executable, "-m", "navscore_ros"]


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (relative path -> digest): equal snapshots = byte-identical."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def shipped(tmp_path) -> Path:
    """A copy of bags/sample_tiny with a README beside the bag files, as the shipped bags have."""
    bag = tmp_path / "work" / "shipped"
    shutil.copytree(REPO / "bags" / "sample_tiny", bag)
    (bag / "README.md").write_text("provenance and licence notice\n")
    return bag


def run(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*argv], cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO)})


def assert_one_error_line(proc: subprocess.CompletedProcess, code: int, *needles: str) -> None:
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


# ------------------------------------------------------------------------------------------- the writer itself


def test_replace_swaps_bag_files_and_keeps_the_rest(shipped):
    scenes, pools = sample_scenes()
    readme = (shipped / "README.md").read_bytes()
    write_scenes(shipped, scenes[:2], replace=True)
    assert [s.token for s in read_scenes(shipped)] == [s.token for s in scenes[:2]]
    assert (shipped / "README.md").read_bytes() == readme
    assert sorted(p.name for p in shipped.parent.iterdir()) == ["shipped"]  # no staging directory left


def test_failed_or_interrupted_replace_leaves_the_old_bag(shipped):
    scenes, _ = sample_scenes()
    before = snapshot(shipped)
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with BagWriter(shipped, replace=True) as w:
                w.write_scene(scenes[0])
                raise exc
        assert snapshot(shipped) == before
        assert sorted(p.name for p in shipped.parent.iterdir()) == ["shipped"]


def test_empty_result_is_an_error_and_writes_nothing(shipped, tmp_path):
    before = snapshot(shipped)
    with pytest.raises(EmptyBagError, match="no messages to write.*left as it was"):
        write_scenes(shipped, [], replace=True)
    assert snapshot(shipped) == before
    with pytest.raises(EmptyBagError, match="no messages to write"):
        write_scenes(tmp_path / "new", [])
    assert not (tmp_path / "new").exists() and not BagWriter(tmp_path / "new").staging.parent.exists()


def test_a_bag_is_invisible_until_complete(tmp_path):
    scenes, _ = sample_scenes()
    w = BagWriter(tmp_path / "bag")
    with w:
        w.write_scene(scenes[0])
        assert not (tmp_path / "bag").exists() and (w.staging / "bag.mcap").is_file()
    assert [s.token for s in read_scenes(tmp_path / "bag")] == [scenes[0].token]


def test_refuses_a_non_directory_target(tmp_path):
    target = tmp_path / "file"
    target.write_text("mine")
    with pytest.raises(BagError, match="not a directory"):
        BagWriter(target, replace=True).open()
    assert target.read_text() == "mine"


# ------------------------------------------------------------------------------------ the entry points (probes)


def test_scenarionet_module_on_a_mistyped_dir_keeps_the_shipped_bag(shipped, tmp_path):
    """Item 1: `python -m navscore_ros.core.data.scenarionet <mistyped dir> --out BAG` (the README's regenerate
    command) exited 1 after replacing BAG with an empty one."""
    before = snapshot(shipped)
    proc = run(sys.executable, "-m", "navscore_ros.core.data.scenarionet", str(tmp_path / "no_such_dir"),
               "--out", str(shipped), "--replace")
    assert_one_error_line(proc, 1, "no scene to write", "no_such_dir", "left as it was")
    assert snapshot(shipped) == before
    assert sorted(p.name for p in shipped.parent.iterdir()) == ["shipped"]


def test_import_scenarionet_bad_or_empty_dir_writes_nothing(tmp_path):
    """Item 2: one non-pickle file left an empty bag (and the retry failed with "exists already"); an empty
    directory exited 0 with an empty bag."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "scene.pkl").write_bytes(b"not a pickle at all")
    out = tmp_path / "out"
    for _ in range(2):  # the retry gives the same answer, not "exists already"
        proc = run(*NAVSCORE, "scenes", "import-scenarionet", str(bad), "--out", str(out))
        assert_one_error_line(proc, 1, "no scene to write", "scene.pkl")
        assert not out.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = run(*NAVSCORE, "scenes", "import-scenarionet", str(empty), "--out", str(out))
    assert_one_error_line(proc, 1, "no ScenarioNet .pkl file found")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "empty"]


def test_import_scenarionet_refuses_an_existing_bag_without_replace(shipped, tmp_path):
    before = snapshot(shipped)
    proc = run(*NAVSCORE, "scenes", "import-scenarionet", str(tmp_path), "--out", str(shipped))
    assert_one_error_line(proc, 1, "exists", "--replace")
    assert snapshot(shipped) == before


def test_recover_random_bytes_is_an_error(tmp_path):
    """Item 3: `bags recover` on random bytes exited 0, "recovered 0 messages", with an empty bag."""
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    proc = run(*NAVSCORE, "bags", "recover", str(junk), str(tmp_path / "out"))
    assert_one_error_line(proc, 1, "not an MCAP file")
    header_only = tmp_path / "header.mcap"  # MCAP magic and header, no chunk: nothing to recover either
    header_only.write_bytes((REPO / "bags" / "sample_tiny" / "sample_tiny.mcap").read_bytes()[:40])
    proc = run(*NAVSCORE, "bags", "recover", str(header_only), str(tmp_path / "out"))
    assert_one_error_line(proc, 1, "nothing recovered")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["header.mcap", "junk.mcap"]


def test_generate_logs_0_replace_keeps_the_bag(shipped):
    """Item 4b: `scenes generate --logs 0 --replace` replaced a 192-scene bag with an empty one, exit 0."""
    before = snapshot(shipped)
    proc = run(*NAVSCORE, "scenes", "generate", "--split", "test", "--logs", "0", "--replace", "--out", str(shipped))
    assert_one_error_line(proc, 1, "--logs must be at least 1")
    assert snapshot(shipped) == before


def test_generate_replace_interrupted_keeps_the_bag(shipped):
    """Item 4a: Ctrl-C during `scenes generate --replace` printed a traceback and left its temporary directory."""
    before = snapshot(shipped)
    staging = BagWriter(shipped).staging
    proc = subprocess.Popen([*NAVSCORE, "scenes", "generate", "--split", "train", "--logs", "200", "--replace",
                             "--no-progress", "--out", str(shipped)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    deadline = time.monotonic() + 60
    while not (staging / f"{shipped.name}.mcap").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    time.sleep(1.0)  # well inside the generation of 200 logs
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert_one_error_line(subprocess.CompletedProcess(proc.args, proc.returncode, out, err), 130, "interrupted")
    assert snapshot(shipped) == before
    assert sorted(p.name for p in shipped.parent.iterdir()) == ["shipped"]


# ------------------------------------------------------------- issue 22, item 6: every writer refuses an existing bag
SCENARIONET_FILE = REPO.parent / "shared" / "data" / "scenarionet_nuscenes_mini" / "sd_nuscenes_v1.0-mini_scene-0757.pkl"
SAMPLE_TINY = REPO / "bags" / "sample_tiny"

# entry point -> (argv with OUT for the existing bag and TMP for the test's directory, offers --replace)
WRITERS = {
    "python -m ...scenarionet": ([sys.executable, "-m", "navscore_ros.core.data.scenarionet", str(SCENARIONET_FILE),
                                  "--out", "OUT"], True),
    "python -m ...make_sample_tiny": ([sys.executable, "-m", "navscore_ros.core.data.make_sample_tiny", "OUT"], True),
    "scenes generate": ([*NAVSCORE, "scenes", "generate", "--split", "test", "--logs", "1", "--out", "OUT"], True),
    "scenes import-scenarionet": ([*NAVSCORE, "scenes", "import-scenarionet", str(SCENARIONET_FILE), "--out", "OUT"],
                                  True),
    "bags upgrade": ([*NAVSCORE, "bags", "upgrade", str(SAMPLE_TINY), "OUT"], True),
    "bags recover": ([*NAVSCORE, "bags", "recover", "TMP/damaged.mcap", "OUT"], False),
    "planners propose": ([*NAVSCORE, "planners", "propose", "--planner", "dd20", "--scenes", str(SAMPLE_TINY),
                          "--max-scenes", "2", "--out", "OUT"], False),
    "planners import-pools": ([*NAVSCORE, "planners", "import-pools", "--npz", "TMP/dump.npz", "--scenes",
                               str(SAMPLE_TINY), "--out", "OUT"], False),
}


@pytest.mark.parametrize("name", list(WRITERS))
def test_every_bag_writer_refuses_an_existing_bag_without_replace(name, shipped, tmp_path):
    """Item 6: `python -m navscore_ros.core.data.scenarionet DIR --out <an existing bag>` exited 0 after replacing
    the bag with other scenes. Every entry point that writes a bag refuses an existing one (naming --replace
    where it offers it) and leaves every byte of it."""
    from navscore_ros.core.data.bags import read_pools
    from navscore_ros.core.planners.logged import write_npz_pools

    (tmp_path / "damaged.mcap").write_bytes((SAMPLE_TINY / "sample_tiny.mcap").read_bytes()[:20000])
    write_npz_pools(tmp_path / "dump.npz", list(read_pools(SAMPLE_TINY)))
    argv, offers_replace = WRITERS[name]
    argv = [a.replace("OUT", str(shipped)).replace("TMP", str(tmp_path)) for a in argv]
    before = snapshot(shipped)
    proc = run(*argv)
    assert_one_error_line(proc, 1, str(shipped), "exists already", *(["--replace"] if offers_replace else []))
    assert snapshot(shipped) == before
    assert sorted(p.name for p in shipped.parent.iterdir()) == ["shipped"]


def test_scenarionet_module_replaces_only_with_replace(shipped):
    """With --replace the module swaps the bag files (the scenes of the given file) and keeps README.md."""
    readme = (shipped / "README.md").read_bytes()
    proc = run(sys.executable, "-m", "navscore_ros.core.data.scenarionet", str(SCENARIONET_FILE), "--out",
               str(shipped), "--replace", "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    logs = {s.log_name for s in read_scenes(shipped)}
    assert len(logs) == 1 and "0757" in logs.pop()
    assert (shipped / "README.md").read_bytes() == readme
