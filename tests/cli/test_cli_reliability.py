"""CLI reliability (issue 13, items 10-12): bag regeneration checked by ``navscore bags diff``, the README's
demo numbers, progress bars only on a terminal (and never with ``--quiet``), strict JSON (null, never NaN).

Commands run in-process through ``navscore_ros.cli.main`` (no interpreter start per case); the terminal is
a real pseudo-terminal (``pty``) put in place of ``sys.stderr``, plus one end-to-end run of the installed
``navscore`` with its stderr on a pty.
"""

from __future__ import annotations

import ast
import dataclasses
import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import numpy as np
import pytest

from navscore_ros.cli import main
from navscore_ros.core.data.bags import write_scenes
from navscore_ros.core.data.make_sample_tiny import sample_scenes, synthetic_scene
from tests.cliutil import NAVSCORE, last_json, strict_json

REPO = Path(__file__).resolve().parents[2]
SAMPLE_TINY = REPO / "bags" / "sample_tiny"
PROCEDURAL_TEST = REPO / "bags" / "procedural_test"
SCENARIONET_FILE = REPO.parent / "shared" / "data" / "scenarionet_nuscenes_mini" / "sd_nuscenes_v1.0-mini_scene-0757.pkl"


def _pty() -> tuple[int, int]:
    """A pseudo-terminal (master, slave) of 24 x 120 characters, like a real terminal (a new pty has 0
    columns: tqdm would draw a bar of width 0)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    return master, slave


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """bags/sample_tiny regenerated from code (6 scenes + 6 pools), with this checkout's msg_defs."""
    out = tmp_path_factory.mktemp("tiny") / "sample_tiny"
    scenes, pools = sample_scenes()
    write_scenes(out, scenes, pools=pools)
    return out


# ------------------------------------------------------------------------------ item 10: bags diff
def test_regenerated_sample_tiny_equals_the_shipped_bag(tmp_path):
    """``make sample-tiny`` into a fresh directory gives the shipped bag under the float contract (issue 22,
    item 1): ``navscore bags diff`` with its default tolerance (tokens, counts, types, shapes, integers exact;
    floats within 1e-5 + 1e-5 * max(|a|, |b|)) finds no difference. Bytes are not compared: on another CPU the
    floats (numpy's SIMD arctan2 of the pool headings, here) differ in the last bits, and the .mcap with them
    (tests/core/data/test_float_contract.py runs this under other kernels)."""
    out = tmp_path / "sample_tiny"
    gen = subprocess.run([sys.executable, "-m", "navscore_ros.core.data.make_sample_tiny", str(out)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    diff = subprocess.run([str(NAVSCORE), "bags", "diff", str(SAMPLE_TINY), str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert diff.returncode == 0, diff.stdout + diff.stderr
    summary = last_json(diff.stdout, strict=True)
    assert summary["equal"] is True and summary["differences"] == 0
    assert summary["contract"] is True and (summary["atol"], summary["rtol"]) == (1e-5, 1e-5)
    assert summary["max_abs_diff"] < 1e-9  # far inside the contract (1.4e-17 on an AMD EPYC: one heading's last bit)
    assert summary["messages"] == {"/navscore/scene": [6, 6], "/navscore/candidates": [6, 6]}


def test_the_same_contents_written_twice_are_byte_identical(tmp_path):
    """The same-machine check: ``make sample-tiny`` and an in-process write of the same scenes, each into a
    directory named sample_tiny (the .mcap records its own file name), give byte-identical files, and
    ``bags diff --exact`` (atol 0, rtol 0) finds no difference."""
    a, b = tmp_path / "a" / "sample_tiny", tmp_path / "b" / "sample_tiny"
    gen = subprocess.run([sys.executable, "-m", "navscore_ros.core.data.make_sample_tiny", str(a)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    scenes, pools = sample_scenes()
    write_scenes(b, scenes, pools=pools)
    diff = subprocess.run([str(NAVSCORE), "bags", "diff", str(a), str(b), "--exact"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert diff.returncode == 0, diff.stdout + diff.stderr
    summary = last_json(diff.stdout, strict=True)
    assert summary["equal"] is True and summary["max_abs_diff"] == 0.0
    assert (summary["atol"], summary["rtol"], summary["contract"]) == (0.0, 0.0, False)
    for name in ("metadata.yaml", "sample_tiny.mcap"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} is not byte-identical"


def _bag(path: Path, scenes) -> Path:
    write_scenes(path, scenes)
    return path


def test_bags_diff_names_message_token_and_field_and_honours_the_tolerance(tmp_path, capsys):
    rng = np.random.default_rng(3)
    scenes = [synthetic_scene(rng, f"tok-{i}", "log-a", timestamp_us=i * 500_000) for i in range(4)]
    assert any(np.isnan(p.speed_limit) for s in scenes for p in s.map.polygons)  # NaN == NaN is exercised
    scenes[1] = dataclasses.replace(scenes[1], ego_pose_global=np.array([800.0, 200.0, 0.5]))
    nudged = dataclasses.replace(scenes[2].ego, velocity=scenes[2].ego.velocity + np.array([0.0, 2e-6]))
    moved = dataclasses.replace(scenes[2].ego, velocity=scenes[2].ego.velocity + np.array([0.0, 1e-3]))
    far = scenes[1].ego_pose_global + np.array([2e-3, 0.0, 0.0])  # 2 mm on x = 800 m: 2.5e-6 relative
    renamed = dataclasses.replace(scenes[3].agents, ids=("other-id", *scenes[3].agents.ids[1:]))
    a = _bag(tmp_path / "a", scenes)
    b = _bag(tmp_path / "b", [*scenes[:2], dataclasses.replace(scenes[2], ego=nudged), scenes[3]])
    c = _bag(tmp_path / "c", [*scenes[:2], dataclasses.replace(scenes[2], ego=moved), scenes[3]])
    d = _bag(tmp_path / "d", [scenes[0], dataclasses.replace(scenes[1], ego_pose_global=far), *scenes[2:]])
    e = _bag(tmp_path / "e", [*scenes[:3], dataclasses.replace(scenes[3], agents=renamed)])
    short = _bag(tmp_path / "short", scenes[:3])

    assert main(["bags", "diff", str(a), str(a), "--exact"]) == 0
    assert last_json(capsys.readouterr().out, strict=True)["equal"] is True

    # 2e-6 m/s: inside the float contract (the default), a difference when exact or with a tighter atol
    assert main(["bags", "diff", str(a), str(b)]) == 0
    summary = last_json(capsys.readouterr().out, strict=True)
    assert summary["equal"] is True and summary["contract"] is True
    assert summary["max_abs_diff"] == pytest.approx(2e-6, rel=1e-6)
    for flags in (["--exact"], ["--atol", "0"], ["--atol", "1e-6"], ["--atol", "1e-6", "--rtol", "1e-7"]):
        assert main(["bags", "diff", str(a), str(b), *flags]) == 1
        out = capsys.readouterr().out
        assert out.splitlines()[0].startswith("/navscore/scene[2] (tok-2) ego.velocity:"), out
        assert last_json(out, strict=True)["differences"] == 1 and last_json(out, strict=True)["equal"] is False

    # 1 mm/s is a difference under the contract too
    assert main(["bags", "diff", str(a), str(c)]) == 1
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("/navscore/scene[2] (tok-2) ego.velocity:"), out

    # the relative part: 2 mm on an 800 m global x is within rtol 1e-5, not within rtol 0
    assert main(["bags", "diff", str(a), str(d)]) == 0
    capsys.readouterr()
    for flags in (["--atol", "1e-3"], ["--atol", "1e-5", "--rtol", "0"]):  # --atol alone: absolute only
        assert main(["bags", "diff", str(a), str(d), *flags]) == 1
        out = capsys.readouterr().out
        assert "/navscore/scene[1] (tok-1) ego_pose_global:" in out
        assert last_json(out, strict=True)["rtol"] == 0.0 and last_json(out, strict=True)["contract"] is False
    assert main(["bags", "diff", str(a), str(d), "--atol", "1e-5", "--rtol", "1e-5"]) == 0  # = the contract
    assert last_json(capsys.readouterr().out, strict=True)["contract"] is True

    # ids are exact under any tolerance
    assert main(["bags", "diff", str(a), str(e), "--atol", "1", "--rtol", "1"]) == 1
    assert "/navscore/scene[3] (tok-3) agents.ids[0]: 'tok-3_trk0' != 'other-id'" in capsys.readouterr().out

    assert main(["bags", "diff", str(a), str(short)]) == 1
    out = capsys.readouterr().out
    assert "/navscore/scene[3] <count>: 4 messages in a, 3 in b" in out
    assert last_json(out, strict=True)["messages"] == {"/navscore/scene": [4, 3]}


@pytest.mark.parametrize("flags, says", [
    (["--atol", "-1"], "atol must be a finite number >= 0, got -1.0"),
    (["--rtol", "nan"], "rtol must be a finite number >= 0, got nan"),
    (["--exact", "--atol", "0"], "--exact means atol 0 and rtol 0"),
])
def test_bags_diff_bad_tolerance_exits_2_with_one_line(tiny, capsys, flags, says):
    assert main(["bags", "diff", str(tiny), str(tiny), *flags]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and says in captured.err, captured.err
    assert captured.out == ""


def test_bags_diff_bad_bag_exits_2_with_one_line(tmp_path, capsys, tiny):
    assert main(["bags", "diff", str(tiny), str(tmp_path / "missing")]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "does not exist" in captured.err
    assert captured.out == ""


# ------------------------------------------------------------------------------ item 10: README numbers
def _readme_demo_block() -> list[str]:
    """The table rows and the gap-closed line of the README's `make demo` output block."""
    blocks: list[list[str]] = []
    inside = False
    for line in (REPO / "README.md").read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
            if inside:
                blocks.append([])
        elif inside:
            blocks[-1].append(line)
    demo = [b for b in blocks if any(line.startswith("| planner own pick") for line in b)]
    assert len(demo) == 1, "README: expected one block quoting the `make demo` table"
    return [line for line in demo[0] if line.startswith("|") or line.startswith("gap closed")]


def test_readme_demo_numbers_are_what_navscore_eval_prints(capsys):
    """The demo's `navscore eval-bag` table equals `navscore eval` on the same 48 scenes (test_ros_scoring);
    this checks the README quotes that table, cheaply, without the ROS pipeline."""
    rc = main(["eval", "--planner", "dd20", "--scenes", str(PROCEDURAL_TEST.relative_to(REPO)), "--max-scenes", "48",
               "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out.splitlines()
    rows = [line for line in printed if line.startswith("|")]
    gap = [re.sub(r"; [0-9.]+ s$", "", line) for line in printed if line.startswith("gap closed")]
    assert _readme_demo_block() == rows + gap


# ------------------------------------------------------------------------------ item 11: progress bars
@pytest.fixture
def terminal(monkeypatch):
    """``attach()`` puts a pseudo-terminal in place of ``sys.stderr`` (call it in the test body: pytest's
    capture re-installs its own stderr between setup and call) and returns ``read()``: what was written to
    the terminal since the last read."""
    master, slave = _pty()
    stream = os.fdopen(slave, "w", buffering=1)

    def read() -> str:
        stream.flush()
        chunks = []
        while select.select([master], [], [], 0.05)[0]:
            chunks.append(os.read(master, 65536))
        return b"".join(chunks).decode(errors="replace")

    def attach():
        monkeypatch.setattr(sys, "stderr", stream)
        return read

    yield attach
    monkeypatch.undo()
    stream.close()
    os.close(master)


BAR_COMMANDS = {  # command -> (argv with {bag} for the regenerated sample_tiny, the bar's description)
    "bags info": (["bags", "info", "{bag}"], "reading"),
    "bags diff": (["bags", "diff", "{bag}", "{bag}"], "comparing"),
    "planners stats": (["planners", "stats", "--planner", "logged", "--scenes", "{bag}", "--max-scenes", "2"],
                       "pool stats"),
    "scenes stats": (["scenes", "stats", "{bag}"], "scenes"),
    "rungs stats": (["rungs", "stats", "{bag}", "--no-labels", "--max-scenes", "2"], "rungs"),
    "rungs figure": (["rungs", "figure", "builtin", "--max-scenes", "1", "--designs", "lateral",
                      "--out", "{tmp}"], "searching scenes"),
    "dataset build": (["dataset", "build", "--planner", "dd20", "--scenes", "{bag}", "--out", "{tmp}/ds",
                       "--max-scenes", "2"], "shards"),
    "planners propose": (["planners", "propose", "--planner", "logged", "--scenes", "{bag}", "--out", "{tmp}/pools"],
                         "proposing"),
    "train-planner": (["train-planner", "--profile", "mf8", "--scenes", str(PROCEDURAL_TEST), "--max-scenes", "32", "--epochs", "1",
                       "--out", "{tmp}/mf8.pt"], "train mf8"),
    "scenes import-scenarionet": (["scenes", "import-scenarionet", str(SCENARIONET_FILE), "--out", "{tmp}/imported"],
                                  "files"),
}


def _argv(name: str, bag: Path, tmp: Path) -> list[str]:
    return [a.format(bag=bag, tmp=tmp) for a in BAR_COMMANDS[name][0]]


@pytest.mark.parametrize("name", list(BAR_COMMANDS))
def test_progress_bar_on_a_terminal_not_with_quiet(name, tiny, tmp_path, terminal):
    read = terminal()
    assert main(_argv(name, tiny, tmp_path / "a")) == 0
    shown = read()
    assert f"{BAR_COMMANDS[name][1]}:" in shown and re.search(r"\d+/\d+|\d+(?:it|scene|msg|shard)", shown), shown

    assert main([*_argv(name, tiny, tmp_path / "b"), "--quiet"]) == 0
    assert read() == "", "--quiet must silence the bar"


@pytest.mark.parametrize("name", list(BAR_COMMANDS))
def test_no_progress_bar_when_stderr_is_not_a_terminal(name, tiny, tmp_path, capsys):
    assert main(_argv(name, tiny, tmp_path)) == 0
    err = capsys.readouterr().err
    assert f"{BAR_COMMANDS[name][1]}:" not in err and "\r" not in err, err


def test_installed_navscore_draws_its_bar_on_a_pty_stderr_only(tiny):
    """End to end: the real process, stderr on a pseudo-terminal (bar), then on a pipe (no bar)."""
    master, slave = _pty()
    proc = subprocess.run([str(NAVSCORE), "bags", "info", str(tiny)], stdout=subprocess.PIPE, stderr=slave,
                          timeout=120)
    os.close(slave)
    shown = b""
    while select.select([master], [], [], 0.2)[0]:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    assert proc.returncode == 0
    assert b"reading:" in shown and b"12/12" in shown, shown
    assert b"reading" not in proc.stdout
    piped = subprocess.run([str(NAVSCORE), "bags", "info", str(tiny)], capture_output=True, timeout=120)
    assert piped.returncode == 0 and piped.stderr == b""


# ------------------------------------------------------------------------------ item 12: strict JSON
def test_planners_stats_prints_null_not_nan_without_ec_frames(tiny, capsys, tmp_path):
    """One scene has no previous frame: the EC rates are undefined and must be null (strict JSON)."""
    side = tmp_path / "stats.json"
    assert main(["planners", "stats", "--planner", "logged", "--scenes", str(tiny), "--max-scenes", "1",
                 "--json", str(side), "--quiet"]) == 0
    summary = last_json(capsys.readouterr().out, strict=True)
    assert summary["ec_frames"] == 0
    assert summary["own_pick_ec_rate"] is None and summary["best_of_n_ec_rate"] is None
    assert summary["proposal_ec_rate"] is None
    assert strict_json(side.read_text()) == summary


def test_bench_labeling_without_oracle_prints_strict_json(capsys):
    assert main(["bench", "labeling", "--scenes", "1", "--repeats", "1", "--passes", "1", "--oracle-scenes", "0",
                 "--agents", "5", "--pool", "4"]) == 0
    summary = last_json(capsys.readouterr().out, strict=True)
    assert summary["oracle_cps"] is None and summary["ratio"] is None


# json.dumps calls that print or write JSON and belong to code owned elsewhere at the time of issue 13
# (ROS nodes, the pipeline command, the bag-writing commands): (file, enclosing function). Remove an entry
# when its call moves to navscore_ros.core.scorer.files.json_text.
NOT_YET_STRICT: set[tuple[str, str]] = set()  # (file, function) still printing json.dumps: none left


def _is_strict_dumps(call: ast.Call) -> bool:
    """json.dumps(jsonable(x), ...) or json.dumps(..., allow_nan=False)."""
    if any(k.arg == "allow_nan" and isinstance(k.value, ast.Constant) and k.value.value is False
           for k in call.keywords):
        return True
    first = call.args[0] if call.args else None
    return isinstance(first, ast.Call) and getattr(first.func, "id", getattr(first.func, "attr", "")) == "jsonable"


def _unsafe_dumps(path: Path) -> list[tuple[str, str, int]]:
    tree = ast.parse(path.read_text(), str(path))
    found = []

    def visit(node, function: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = child.name if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef) else function
            if (isinstance(child, ast.Call) and isinstance(child.func, ast.Attribute) and child.func.attr == "dumps"
                    and getattr(child.func.value, "id", "") == "json" and not _is_strict_dumps(child)):
                found.append((str(path.relative_to(REPO)), function, child.lineno))
            visit(child, name)

    visit(tree, "<module>")
    return found


def test_commands_write_json_only_through_the_strict_helper():
    files = sorted((REPO / "navscore_ros" / "cli").glob("*.py")) + sorted((REPO / "navscore_ros" / "ros").rglob("*.py"))
    unsafe = [f for p in files for f in _unsafe_dumps(p)]
    new = [f"{file}:{line} in {fn}" for file, fn, line in unsafe if (file, fn) not in NOT_YET_STRICT]
    assert not new, ("json.dumps without jsonable / allow_nan=False can print NaN (invalid JSON); use "
                     "navscore_ros.core.scorer.files.json_text: " + ", ".join(new))
