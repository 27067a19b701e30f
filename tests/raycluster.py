"""A real local Ray cluster for tests: every node is its own ``ray start --block`` process group on 127.0.0.1.

::

    require_ray()                            # skip without ray; fail instead under NAVSCORE_REQUIRE_RAY=1 (make test)
    cluster = RayCluster.start(workers=1)    # head + 1 worker node, 1 CPU each, waits (bounded) for 2 alive nodes
    env = cluster.env                        # what a driver needs: the cluster's auth token, no usage stats
    cluster.address                          # "127.0.0.1:<port>" for --address
    cluster.node_ids()                       # {node name ("head", "worker1", ...): Ray node id}, alive nodes only
    cluster.kill("worker1")                  # SIGKILL the node's process group (raylet, agents, log monitor)
    cluster.stop()                           # stops only what it started (see below), removes its temp dir

Each node gets its own free ports (GCS, node manager, object manager, agents, metrics, dashboard), the
dashboard off, usage stats off, and a private ``--temp-dir`` (short, under /tmp: Ray's unix socket paths
must stay under 108 bytes). Token authentication is on in this Ray: the cluster's token is a file in that
temp dir (``RAY_AUTH_TOKEN_PATH``), never ``~/.ray``. ``ray stop`` would kill every Ray process of the
machine and is never called: :meth:`RayCluster.stop` sends SIGTERM to the process groups it started, then
SIGKILL, and then SIGKILLs any process left whose environment carries this cluster's marker
(``NAVSCORE_TEST_RAY_CLUSTER=<temp dir>``: Ray's workers run in process groups of their own), each wait
bounded.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PYTHON = REPO / ".venv" / "bin" / "python"
RAY = REPO / ".venv" / "bin" / "ray"
MARKER = "NAVSCORE_TEST_RAY_CLUSTER"
START_TIMEOUT_S = 120.0  # one node's `ray start` until "Ray runtime started." (a loaded 2-core machine)

_NODES_SCRIPT = """
import json, sys, ray
ray.init(address=sys.argv[1], log_to_driver=False)
print("NODES " + json.dumps([{"id": n["NodeID"], "port": n["NodeManagerPort"], "alive": n["Alive"]}
                              for n in ray.nodes()]))
ray.shutdown()
"""


def require_ray() -> None:
    """Skip when ray is not importable, unless NAVSCORE_REQUIRE_RAY=1 (``make test``, CI): then fail."""
    try:
        import ray  # noqa: F401
    except ImportError:
        if os.environ.get("NAVSCORE_REQUIRE_RAY") == "1":
            pytest.fail("NAVSCORE_REQUIRE_RAY=1 but ray is not importable: run `make ray-extra`")
        pytest.skip("ray is not installed (make ray-extra)")


def _free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass
class _Node:
    name: str
    proc: subprocess.Popen
    log: Path
    node_manager_port: int


@dataclass
class RayCluster:
    tmp: Path
    port: int
    env: dict[str, str]
    nodes: dict[str, _Node] = field(default_factory=dict)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @classmethod
    def start(cls, workers: int = 1) -> RayCluster:
        tmp = Path(tempfile.mkdtemp(prefix="nsray-"))
        token = tmp / "auth_token"
        token.write_text(secrets.token_hex(32) + "\n")
        token.chmod(0o600)
        env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN_PATH=str(token), **{MARKER: str(tmp)})
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        cluster = cls(tmp, _free_ports(1)[0], env)
        try:
            cluster._start_node("head", ["--head", "--port", str(cluster.port)])
            for i in range(workers):
                cluster._start_node(f"worker{i + 1}", ["--address", cluster.address])
            cluster.wait_nodes(1 + workers)
        except BaseException:
            cluster.stop()
            raise
        return cluster

    def _start_node(self, name: str, role: list[str]) -> None:
        nm, om, agent, agent_grpc, rtenv, metrics, dash = _free_ports(7)
        args = [str(RAY), "start", "--block", *role, "--num-cpus", "1", "--node-ip-address", "127.0.0.1",
                "--temp-dir", str(self.tmp), "--disable-usage-stats", "--object-store-memory", str(100 * 2**20),
                "--node-manager-port", str(nm), "--object-manager-port", str(om),
                "--dashboard-agent-listen-port", str(agent), "--dashboard-agent-grpc-port", str(agent_grpc),
                "--runtime-env-agent-port", str(rtenv), "--metrics-export-port", str(metrics)]
        if "--head" in role:
            args += ["--include-dashboard", "false", "--dashboard-port", str(dash)]
        log = self.tmp / f"{name}.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(args, cwd=REPO, env=self.env, stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        self.nodes[name] = _Node(name, proc, log, nm)
        deadline = time.monotonic() + START_TIMEOUT_S
        while "Ray runtime started." not in log.read_text(errors="replace"):
            if proc.poll() is not None:
                raise RuntimeError(f"ray start ({name}) exited {proc.returncode}:\n{log.read_text(errors='replace')}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"ray start ({name}) not up after {START_TIMEOUT_S:.0f} s:\n"
                                   f"{log.read_text(errors='replace')}")
            time.sleep(0.2)

    def _nodes(self) -> list[dict]:
        proc = subprocess.run([str(PYTHON), "-c", _NODES_SCRIPT, self.address], cwd=REPO, env=self.env,
                              capture_output=True, text=True, timeout=90)
        lines = [x for x in proc.stdout.splitlines() if x.startswith("NODES ")]
        if proc.returncode != 0 or not lines:
            raise RuntimeError(f"listing the nodes of {self.address} failed ({proc.returncode}):\n{proc.stderr}")
        return json.loads(lines[-1][len("NODES "):])

    def node_ids(self) -> dict[str, str]:
        """{node name: Ray node id} of the alive nodes this cluster started (matched by node-manager port)."""
        by_port = {n["port"]: n["id"] for n in self._nodes() if n["alive"]}
        return {name: by_port[node.node_manager_port] for name, node in self.nodes.items()
                if node.node_manager_port in by_port}

    def wait_nodes(self, count: int, timeout: float = 60.0) -> dict[str, str]:
        """Poll (bounded) until ``count`` of this cluster's nodes are alive; returns :meth:`node_ids`."""
        deadline = time.monotonic() + timeout
        while True:
            ids = self.node_ids()
            if len(ids) == count:
                return ids
            if time.monotonic() > deadline:
                raise RuntimeError(f"{len(ids)} of {count} Ray nodes alive after {timeout:.0f} s: {sorted(ids)}")
            time.sleep(1.0)

    def kill(self, name: str) -> None:
        """SIGKILL one node's process group (its `ray start`, raylet, agents); its workers die with the raylet."""
        node = self.nodes[name]
        _killpg(node.proc, signal.SIGKILL)
        node.proc.wait(timeout=10)

    def _marked(self) -> list[int]:
        """Pids of live processes whose environment carries this cluster's marker (started by it)."""
        tag = f"{MARKER}={self.tmp}".encode()
        pids = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            try:
                if tag in (entry / "environ").read_bytes().split(b"\0"):
                    stat = (entry / "stat").read_text()
                    if stat.rsplit(")", 1)[1].split()[0] != "Z":
                        pids.append(int(entry.name))
            except OSError:
                continue
        return pids

    def stop(self) -> None:
        """Stop what this cluster started: SIGTERM its process groups (5 s), SIGKILL them, then any process
        still carrying its marker; every wait bounded. Raises if something survives 10 s of SIGKILL."""
        for node in self.nodes.values():
            _killpg(node.proc, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for node in self.nodes.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                node.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        for node in self.nodes.values():
            _killpg(node.proc, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                node.proc.wait(timeout=5)
        deadline = time.monotonic() + 10.0
        while (left := self._marked()) and time.monotonic() < deadline:
            for pid in left:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.2)
        shutil.rmtree(self.tmp, ignore_errors=True)
        if left:
            raise RuntimeError(f"Ray processes of {self.tmp} still alive after SIGKILL: {left}")


def _killpg(proc: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)  # start_new_session: the group id is the `ray start` pid

