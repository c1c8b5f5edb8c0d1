"""Shared fixtures: a real `sitl-stub` process on free loopback ports."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before anything imports mavutil (PEERS.md)

ROOT = Path(__file__).resolve().parent.parent


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default; macOS's range starts higher still


def communicate_or_kill(proc: subprocess.Popen[str], timeout: float = 60.0) -> tuple[str, str]:
    """``proc.communicate(timeout)``, and the process killed if that fails: not left running past a
    failed test."""
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def free_udp_port(count: int = 1) -> int:
    """A base port with `count` consecutive free UDP ports on loopback.

    Drawn below the kernel's ephemeral range: a port the kernel handed out and we closed could be
    handed again to the next socket bound to port 0 (the stub's own sending socket) before our
    peer binds it, and a CI run failed once with "Address already in use" that way."""
    low = _ephemeral_low()
    for _ in range(200):
        base = random.randrange(10_000, low - count)
        socks = []
        try:
            for i in range(count):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", base + i))
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
        return base
    raise RuntimeError("no free UDP ports")


@dataclass
class StubProcess:
    proc: subprocess.Popen
    port: int
    args: list[str]
    summary_path: Path

    def stop(self, timeout: float = 10.0) -> dict:
        """SIGINT (the stub prints and writes its summary), then the summary as a dict."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.summary_path.exists():
            return json.loads(self.summary_path.read_text())
        return {}

    def output(self) -> str:
        return self.proc.stdout.read() if self.proc.stdout else ""


@pytest.fixture
def stub(tmp_path: Path) -> Iterator[Callable[..., StubProcess]]:
    """Start `python -m sitl_stub` with the given arguments; `--gcs` or `--base-port` is added.

    Usage: ``s = stub("--vehicles", "2", mode="gcs")``; ``s.port`` is where to listen
    (mode "gcs") or the first vehicle's port (mode "base").
    """
    started: list[StubProcess] = []

    def start(*args: str, mode: str = "gcs", vehicles: int = 1, wait: bool = True) -> StubProcess:
        port = free_udp_port(max(vehicles, 1))
        summary = tmp_path / f"summary-{len(started)}.json"
        net = ["--gcs", f"udp:127.0.0.1:{port}"] if mode == "gcs" else ["--base-port", str(port)]
        cmd = [sys.executable, "-m", "sitl_stub", "--quiet", "--vehicles", str(vehicles), *net,
               "--summary-json", str(summary), *args]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sp = StubProcess(proc, port, cmd, summary)
        started.append(sp)
        if wait:
            line = proc.stdout.readline() if proc.stdout else ""
            if "sitl-stub: world" not in line:
                rest = proc.stdout.read() if proc.stdout else ""
                raise RuntimeError(f"stub did not start: {line}{rest}")
        return sp

    yield start
    for sp in started:
        sp.stop()
