"""What the benchmarks read off the host (Linux /proc): a process's or a thread's CPU time, its
memory, its children, and free loopback ports for a child process to bind.

CPU time comes from schedstat (nanoseconds, as the scheduler counted them) summed over the
process's threads, not from /proc/PID/stat's clock ticks: at real time a Kestrel process uses
about 1 % of a core, 0.2 s over a 20 s window, which ticks of 10 ms would read to ±5 %.
"""

import os
import random
import socket
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _stat_fields(path):
    text = Path(path).read_text()
    return text[text.index("(") + 1:text.rindex(")")], text.rsplit(")", 1)[1].split()


def _task_seconds(pid, tid):
    """One thread's time on a CPU, s: schedstat's first field (ns), else stat's ticks."""
    try:
        return int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        fields = _stat_fields(f"/proc/{pid}/task/{tid}/stat")[1]
        return (int(fields[11]) + int(fields[12])) / CLK_TCK


def threads_cpu(pid):
    """{"name/tid": seconds on a CPU} for each live thread of `pid`."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = _stat_fields(f"/proc/{pid}/task/{tid}/stat")[0]
            out[f"{name}/{tid}"] = _task_seconds(pid, tid)
        except (OSError, ValueError, IndexError):
            continue  # the thread ended meanwhile
    return out


def cpu_seconds(pid):
    """The process's time on a CPU, s, over its live threads (Kestrel's threads live as long as
    the process); a thread that ended is missing, so compare two readings of long-lived threads."""
    total = 0.0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            total += _task_seconds(pid, tid)
        except (OSError, ValueError, IndexError):
            continue  # the thread ended meanwhile
    return total


def threads_percent(before, after, wall_s):
    """{"name/tid": % of one core} between two `threads_cpu` readings `wall_s` apart; a thread
    that started between them counts from 0 (as the process's total does)."""
    return {k: 100 * (v - before.get(k, 0.0)) / wall_s for k, v in after.items()}


def status_kib(pid, key):
    """A /proc/PID/status figure in KiB (VmRSS, VmHWM), or None."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return None


def status_mib(pid, key="VmRSS"):
    """A /proc/PID/status figure in MiB (VmRSS; VmHWM, the peak), or NaN."""
    kib = status_kib(pid, key)
    return kib / 1024.0 if kib is not None else float("nan")


def child_pids(pid):
    """The direct children of `pid` (kestrel's: the plant)."""
    try:
        return [int(x) for tid in os.listdir(f"/proc/{pid}/task")
                for x in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
    except OSError:
        pass
    out = []
    for d in os.listdir("/proc"):  # a kernel without the children file: scan for the parent
        if d.isdigit():
            try:
                if int(_stat_fields(f"/proc/{d}/stat")[1][1]) == pid:
                    out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


_handed_out = set()


def free_port(tcp=False):
    """A free loopback port (UDP, and TCP too if asked) for a child process to bind.

    Picked at random below the kernel's ephemeral range, so that no socket bound to port 0 can
    take it between now and the child binding it (a port the OS handed out for port 0 and
    released can be handed to the next such socket at once). Sockets the caller owns bind
    port 0 themselves."""
    low = 20000
    try:
        low = min(low, int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0]) - 5000)
    except (OSError, ValueError, IndexError):
        pass
    rng = random.SystemRandom()
    kinds = [socket.SOCK_DGRAM, socket.SOCK_STREAM] if tcp else [socket.SOCK_DGRAM]
    for _ in range(1000):
        port = rng.randrange(max(1024, low - 10000), low)
        if port in _handed_out:
            continue
        try:
            for kind in kinds:
                with socket.socket(socket.AF_INET, kind) as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        _handed_out.add(port)
        return port
    raise RuntimeError("no free loopback port found in 1000 tries")
