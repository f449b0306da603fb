"""Shared fixtures: the built binaries, free loopback ports, processes that always get stopped."""

import ctypes
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 1 unless told otherwise

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import host  # noqa: E402
BIN_DIR = Path(os.environ.get("KESTREL_BIN_DIR", ROOT / "target" / "release"))


def binary(name: str) -> Path:
    path = BIN_DIR / name
    if not path.exists():
        pytest.fail(f"{path} is missing: build with `cargo build --release --workspace`")
    return path


def free_port(tcp: bool = True) -> int:
    """A free loopback port (UDP, and TCP too unless told otherwise) for a process to bind
    (tools/host.py: picked below the ephemeral range, never handed out twice). Use it only for
    addresses a child process must bind itself: sockets the harness owns bind port 0."""
    return host.free_port(tcp=tcp)


free_udp_port = free_port


def bound_udp_socket(rcvbuf: int = 0) -> socket.socket:
    """A UDP socket on a loopback port the kernel picks (no SO_REUSEADDR: no one can share it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if rcvbuf:
        set_rcvbuf(s, rcvbuf)
    s.bind(("127.0.0.1", 0))
    return s


def set_rcvbuf(s: socket.socket, size: int) -> int:
    """Asks for a receive buffer of `size` bytes (beyond net.core.rmem_max when root); returns
    what the kernel granted."""
    try:
        s.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), size)
    except OSError:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def udp_drops(s: socket.socket) -> int:
    """Datagrams the kernel dropped on this socket (a full receive buffer): /proc/net/udp."""
    inode = os.fstat(s.fileno()).st_ino
    try:
        for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
            fields = line.split()
            if int(fields[9]) == inode:
                return int(fields[-1])
    except (OSError, ValueError, IndexError):
        pass
    return -1


_libc = ctypes.CDLL(None, use_errno=True)


def _die_with_us():
    """In the child before exec: SIGKILL when the test process dies, however it dies (the
    autopilot passes the same to its plant), and a process group of its own."""
    _libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    os.setpgid(0, 0)


class Process:
    """A child process (and its process group) stopped at teardown; its stdout and stderr go to
    one log file, kept for messages and assertions."""

    def __init__(self, args, log_path: Path, cwd=None, stdin=False, env=None):
        """`stdin`: a pipe the test writes to (`write_line`), else /dev/null; `cwd`: where the
        process runs (a default output folder such as the tlog's `logs/` lands there)."""
        self.args = [str(a) for a in args]
        self.log_path = log_path
        self.log = open(log_path, "wb")
        self.proc = subprocess.Popen(self.args, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                     cwd=cwd, env=env, preexec_fn=_die_with_us)

    def write_line(self, line: str):
        """One line on the process's stdin (Process(..., stdin=True))."""
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()

    def text(self) -> str:
        """The whole log so far."""
        return self.log_path.read_text(errors="replace")

    def _signal_group(self, sig):
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout=10.0) -> str:
        """Ctrl-C (SIGINT to the process group, as a terminal sends it), then SIGKILL after
        `timeout` s of wall time; returns the whole log."""
        if self.proc.poll() is None:
            self._signal_group(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGKILL)
                self.proc.wait()
        self._signal_group(signal.SIGKILL)  # a straggler of the group (the plant)
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        if not self.log.closed:
            self.log.close()
        return self.log_path.read_text(errors="replace")

    def tail(self, lines=40) -> str:
        """The last `lines` lines of the log, for failure messages."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(0, os.SEEK_END)
                f.seek(max(0, f.tell() - 16384))
                text = f.read().decode(errors="replace")
        except OSError as e:
            return f"(cannot read {self.log_path}: {e})"
        state = "running" if self.proc.poll() is None else f"exited with code {self.proc.returncode}"
        body = "\n".join(text.splitlines()[-lines:])
        return f"--- last {lines} lines of {self.log_path} ({Path(self.args[0]).name}, {state}) ---\n{body}\n---"


@pytest.fixture
def spawn(tmp_path):
    """spawn(args, name, cwd=..., stdin=..., env=...) starts a process logging to
    tmp_path/name.log; all are stopped at teardown, after the callables added with
    spawn.on_teardown."""
    started = []
    finalizers = []

    def _spawn(args, name="proc", **kwargs):
        p = Process(args, tmp_path / f"{name}.log", **kwargs)
        started.append(p)
        return p

    _spawn.on_teardown = finalizers.append
    yield _spawn
    for f in reversed(finalizers):
        f()
    for p in started:
        p.stop()


def pytest_terminal_summary(terminalreporter):
    """How often the harness had to resend a command or a parameter (answers lost or late), and
    what the clients' sockets dropped."""
    import sitl

    if sitl.RESENDS:
        terminalreporter.write_line("harness resends: " + ", ".join(f"{k} x{v}" for k, v in sorted(sitl.RESENDS.items())))
    if sitl.CLIENT_DROPS:
        terminalreporter.write_line(f"datagrams dropped by full client sockets: {sitl.CLIENT_DROPS}")
