"""Child processes that always get stopped: their own process group, SIGKILL when the parent dies
(PR_SET_PDEATHSIG), Ctrl-C then SIGKILL at the end, stdout and stderr in one log file. Spawner is
the tests' `spawn` fixture outside pytest (the mission runner, the evaluation, the benches)."""

import contextlib
import ctypes
import os
import signal
import subprocess
from pathlib import Path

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


class Spawner:
    """What the tests' `spawn` fixture (tests/python/conftest.py) is, outside pytest: processes
    started in their own group with PR_SET_PDEATHSIG, stopped (SIGINT, then SIGKILL) by close()."""

    def __init__(self, directory):
        self.directory = Path(directory)
        self.started, self.finalizers = [], []

    def __call__(self, args, name="proc", **kwargs):
        """As the fixture: keywords (cwd, ...) go to the Process."""
        p = Process(args, self.directory / f"{name}.log", **kwargs)
        self.started.append(p)
        return p

    def on_teardown(self, f):
        self.finalizers.append(f)

    def close(self):
        for f in reversed(self.finalizers):
            with contextlib.suppress(Exception):
                f()
        for p in self.started:
            p.stop()
