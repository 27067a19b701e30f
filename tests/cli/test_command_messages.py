"""Entry points say what is true (issue 22, items 10 and 11).

- ``navscore bags recover <a directory>`` says it is a directory and names the .mcap in it (it said the
  directory "does not exist");
- ``make run`` without NODE prints its usage line and the node executables (not the ``navscore`` console
  script), each on its own line of stderr, before make's own error line;
- every test a config file names exists;
- the README's CLI block runs in order: each ``dataset build`` reads bags that exist or that an earlier line
  wrote, and ``train-scorer`` trains on datasets an earlier ``dataset build`` of that planner wrote.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from navscore_ros.cli import main
from navscore_ros.cli.scorer import load_train_config

REPO = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------------ bags recover
def test_bags_recover_on_a_directory_says_so_and_names_its_mcap(tmp_path, capsys):
    bag = REPO / "bags" / "sample_tiny"
    assert main(["bags", "recover", str(bag), str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert "does not exist" not in err, err
    assert f"is a directory, not the .mcap file of a damaged bag (pass the .mcap file in it: {bag}/sample_tiny.mcap)" \
        in err, err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------ make run
def _node_executables() -> list[str]:
    """What setup.py installs: every ros/nodes/<name>_node.py that defines main()."""
    names = []
    for path in sorted((REPO / "navscore_ros" / "ros" / "nodes").glob("*_node.py")):
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body):
            names.append(path.stem)
    return names


def _user_make(*args: str) -> subprocess.CompletedProcess:
    """``make ARGS`` as a user types it: not a sub-make of the ``make test`` that runs this suite (its
    MAKELEVEL would make the error line ``make[1]: ***``)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS", "MFLAGS")}
    return subprocess.run(["make", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_make_run_without_node_prints_usage_and_the_node_executables():
    proc = _user_make("-s", "run")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0] == "usage: make run NODE=<executable> ARGS='--ros-args -p name:=value'", proc.stderr
    assert lines[1] == "executables:", proc.stderr
    listed = [line.strip() for line in lines[2:-1]]
    assert listed == _node_executables() and "navscore" not in listed, proc.stderr
    assert lines[-1].startswith("make: *** ") and "Error 2" in lines[-1], proc.stderr
    assert not any(name in proc.stdout for name in listed), proc.stdout  # nothing of it on stdout


def test_make_run_refuses_what_is_not_a_node():
    proc = _user_make("-s", "run", "NODE=navscore")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.splitlines()[0].startswith("no executable 'navscore' in install/navscore_ros/lib/navscore_ros/ "
                                                  "(have: labeler_node "), proc.stderr


# ------------------------------------------------------------------------------------ config comments
TEST_REF = re.compile(r"tests/(test_\w+\.py)(?:::(\w+))?")


@pytest.mark.parametrize("config", sorted(str(p.relative_to(REPO)) for p in (REPO / "config").rglob("*.yaml")))
def test_every_test_a_config_names_exists(config):
    for file, name in TEST_REF.findall((REPO / config).read_text()):
        path = REPO / "tests" / file
        assert path.is_file(), f"{config} names tests/{file}, which does not exist"
        if name:
            assert re.search(rf"^def {name}\(", path.read_text(), re.M), f"{config} names {file}::{name}: not there"


# ------------------------------------------------------------------------------------ README in order
def _readme_cli_commands() -> list[list[str]]:
    """The commands of the README's `navscore` CLI block, continuation lines joined, comments dropped."""
    text = (REPO / "README.md").read_text()
    section = text[text.index("## The `navscore` CLI"):]
    block = section[section.index("```bash\n") + 8:]
    block = block[: block.index("```")]
    return [shlex.split(line, comments=True) for line in block.replace("\\\n", " ").splitlines()
            if shlex.split(line, comments=True)]


def _option(argv: list[str], flag: str) -> list[str]:
    """The values of ``flag`` (all of them for a repeated flag, and every word up to the next option for
    ``--scenes``)."""
    values = []
    for i, a in enumerate(argv):
        if a == flag:
            j = i + 1
            while j < len(argv) and not argv[j].startswith("--"):
                values.append(argv[j])
                j += 1
                if flag != "--scenes":
                    break
    return values


def test_readme_cli_block_runs_in_order():
    """Item 11: `train-scorer --config config/scorer/cpu.yaml --set planner=mf8` right after the README's
    `dataset build` failed: the config's default dataset paths were not the ones the README had just written."""
    written: set[str] = {"runs"}
    datasets: dict[str, str] = {}  # dataset directory -> planner
    trained = 0
    commands = _readme_cli_commands()
    assert sum(argv[:1] == ["navscore"] for argv in commands) > 20, commands[:3]  # the whole block was parsed
    for argv in commands:
        if argv[:3] == ["navscore", "dataset", "build"]:
            for bag in _option(argv, "--scenes"):
                assert bag in written or (REPO / bag).exists(), f"`{shlex.join(argv)}` reads {bag}: not there yet"
            datasets[_option(argv, "--out")[0]] = _option(argv, "--planner")[0]
        elif argv[:2] == ["navscore", "train-scorer"]:
            cfg = load_train_config(REPO / _option(argv, "--config")[0], _option(argv, "--set"))
            for what, path in (("train", cfg.train), ("val", cfg.val)):
                assert str(path) in datasets, (f"`{shlex.join(argv)}` trains on {what} {path}, which no earlier "
                                               f"`dataset build` wrote (built: {sorted(datasets)})")
                assert datasets[str(path)] == cfg.planner, (what, path, datasets[str(path)], cfg.planner)
            trained += 1
        written.update(_option(argv, "--out"))
        if argv[:3] in (["navscore", "bags", "recover"], ["navscore", "bags", "upgrade"]):
            written.add(argv[4])
        if argv[:2] == ["python", "-m"] and len(argv) > 3 and not argv[3].startswith("--"):
            written.add(argv[3])
    assert trained == 1 and len(datasets) >= 2

