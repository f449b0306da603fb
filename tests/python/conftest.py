"""Shared fixtures: the built binaries, free loopback ports, processes that always get stopped."""

import os
import random
import socket
import subprocess
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 1 unless told otherwise

ROOT = Path(__file__).resolve().parents[2]
BIN_DIR = Path(os.environ.get("KESTREL_BIN_DIR", ROOT / "target" / "release"))


def binary(name: str) -> Path:
    path = BIN_DIR / name
    if not path.exists():
        pytest.fail(f"{path} is missing: build with `cargo build --release --workspace`")
    return path


_handed_out = set()


def free_udp_port() -> int:
    """A free loopback UDP port below the kernel's ephemeral range, so that no socket bound to
    port 0 (pymavlink's, the autopilot's) can take it between now and the process binding it."""
    low = 20000
    try:
        low = min(low, int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0]) - 5000)
    except (OSError, ValueError, IndexError):
        pass
    rng = random.Random()
    for _ in range(1000):
        port = rng.randrange(max(1024, low - 10000), low)
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    raise RuntimeError("no free UDP port")


class Process:
    """A child process stopped at teardown; its stderr kept for messages and assertions."""

    def __init__(self, args, log_path: Path):
        self.log_path = log_path
        self.log = open(log_path, "wb")
        self.proc = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT)

    def stop(self, timeout=10.0) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(2)  # SIGINT, as Ctrl-C: prints the summary
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.log_path.read_text(errors="replace")


@pytest.fixture
def spawn(tmp_path):
    started = []

    def _spawn(args, name="proc"):
        p = Process([str(a) for a in args], tmp_path / f"{name}.log")
        started.append(p)
        return p

    yield _spawn
    for p in started:
        p.stop()
