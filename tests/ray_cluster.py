"""A real two-node Ray cluster on this machine, for tests: two `ray start --block` processes, stopped by pid.

Each node gets its own loopback address (127.0.0.2, 127.0.0.3): Ray turns 127.0.0.1 and localhost into the
machine's outward address, so these keep all traffic on the loopback and make the nodes look like two hosts.
Each `ray start` runs in a session of its own; SIGTERM makes it kill its node's processes (GCS, raylet,
agents, workers) and exit. Whatever of those sessions is left after that is killed and reported. No
`ray stop`: that would stop every Ray process on the machine.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import psutil

HEAD_IP, NODE_IP = "127.0.0.2", "127.0.0.3"


def _free_port(host: str) -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def _start(
    name: str, root: Path, args: list[str], env: dict[str, str]
) -> tuple[subprocess.Popen[bytes], Path]:
    log = root / f"{name}.log"
    cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", *args, "--temp-dir", str(root / name)]
    with log.open("wb") as out:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    return proc, log


def _check_running(nodes: list[tuple[subprocess.Popen[bytes], Path]]) -> None:
    for proc, log in nodes:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace")[-3000:]
            raise RuntimeError(f"`ray start` exited with {proc.returncode}; {log.name}:\n{tail}")


def _wait_for_cluster(
    address: str, n_nodes: int, nodes: list[tuple[subprocess.Popen[bytes], Path]], timeout: float
) -> None:
    import ray

    deadline = time.monotonic() + timeout
    host, port = address.rsplit(":", 1)
    while True:  # the GCS port first: ray.init would wait on a dead head for minutes
        _check_running(nodes)
        with contextlib.suppress(OSError), socket.create_connection((host, int(port)), timeout=1):
            break
        if time.monotonic() > deadline:
            raise TimeoutError(f"no Ray head at {address} after {timeout:.0f} s")
        time.sleep(0.2)
    ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    try:
        while sum(node["Alive"] for node in ray.nodes()) < n_nodes:
            _check_running(nodes)
            if time.monotonic() > deadline:
                raise TimeoutError(f"fewer than {n_nodes} Ray nodes alive after {timeout:.0f} s")
            time.sleep(0.2)
    finally:
        ray.shutdown()


def _session_processes(sessions: set[int]) -> list[psutil.Process]:
    left = []
    for proc in psutil.process_iter():
        with contextlib.suppress(psutil.Error, OSError):
            if os.getsid(proc.pid) in sessions and proc.status() != psutil.STATUS_ZOMBIE:
                left.append(proc)
    return left


def _stop(nodes: list[tuple[subprocess.Popen[bytes], Path]], timeout: float = 30) -> None:
    sessions = {proc.pid for proc, _ in nodes}  # start_new_session: each `ray start` leads its own session
    for proc, _ in reversed(nodes):  # the second node first, then the head
        proc.send_signal(signal.SIGTERM)
    for proc, _ in nodes:
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 30  # on a loaded machine workers take seconds to exit after their raylet
    while (left := _session_processes(sessions)) and time.monotonic() < deadline:
        time.sleep(0.2)
    for proc in left:
        with contextlib.suppress(psutil.Error):
            proc.kill()
    if left:
        raise RuntimeError(f"Ray processes outlived `ray start` and were killed: {[p.pid for p in left]}")


@contextlib.contextmanager
def two_node_cluster(num_cpus: int = 1, timeout: float = 60) -> Iterator[str]:
    """Start a head and a second node of `num_cpus` CPUs each; yield the head's address; stop both."""
    # short: Ray's unix sockets live under it, and a socket path has at most 107 bytes
    root = Path(tempfile.mkdtemp(prefix="rail-ray-"))
    port = _free_port(HEAD_IP)
    address = f"{HEAD_IP}:{port}"
    # Ray's token authentication is on by default: the nodes and this driver share a token of the test's own
    # (a machine without ~/.ray/auth_token would otherwise refuse `ray start`)
    token = {"RAY_AUTH_TOKEN": secrets.token_hex(32)}
    env = {
        **os.environ,
        **token,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0",
    }
    env.pop("RAY_ADDRESS", None)
    common = ["--block", "--disable-usage-stats", "--num-cpus", str(num_cpus)]
    common += ["--object-store-memory", str(100 * 2**20)]  # 100 MiB of /dev/shm per node, not 30% of the RAM
    # the other ports are random by default; the dashboard's (head) and its agent's (each node) are fixed
    nodes: list[tuple[subprocess.Popen[bytes], Path]] = []
    try:
        head = ["--head", "--node-ip-address", HEAD_IP, "--port", str(port), "--include-dashboard=false"]
        head += ["--dashboard-port", str(_free_port(HEAD_IP))]
        second = ["--address", address, "--node-ip-address", NODE_IP]
        for name, args in (("head", head), ("node2", second)):
            agent = ["--dashboard-agent-listen-port", str(_free_port(HEAD_IP))]
            nodes.append(_start(name, root, [*args, *agent, *common], env))
        with mock.patch.dict(os.environ, token):
            _wait_for_cluster(address, len(nodes), nodes, timeout)
            yield address
    finally:
        try:
            _stop(nodes)
        finally:
            shutil.rmtree(root, ignore_errors=True)
