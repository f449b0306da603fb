#!/usr/bin/env python3
"""Benchmarks of the whole two-process SITL (a benchmark, not a test: figures for the README).

1. Lockstep real-time factor while hovering at 250 Hz, unpaced (--speed max).
2. The autopilot's CPU (percent of one core) and memory (RSS) hovering at real time.

Usage: .venv/bin/python tools/bench_sitl.py [--hover SECONDS] [--realtime SECONDS]
Needs `cargo build --release --workspace` and pymavlink (tests/python/requirements.txt).
"""

import argparse
import os
import socket
import subprocess
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KESTREL = ROOT / "target" / "release" / "kestrel"


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(speed):
    gcs = free_port()
    proc = subprocess.Popen(
        [KESTREL, "sitl", "--speed", speed, "--hil", f"127.0.0.1:{free_port()}", "--gcs", f"127.0.0.1:{gcs}",
         "--gcs-bind", "127.0.0.1:0", "--api", f"127.0.0.1:{free_port()}", "--api-bind", "127.0.0.1:0", "--truth-addr", "none"],
        stderr=subprocess.PIPE, text=True)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs}", source_system=255)
    m.wait_heartbeat(timeout=10)
    return proc, m


def sim_ms(m, types=("LOCAL_POSITION_NED",)):
    msg = m.recv_match(type=list(types), blocking=True, timeout=10)
    return msg.time_boot_ms


def take_off(m):
    while True:
        s = m.recv_match(type="SYS_STATUS", blocking=True, timeout=30)
        if s.onboard_control_sensors_health & 0x10000000:
            break
    m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 10.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    m.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    start = sim_ms(m)
    while sim_ms(m) < start + 8000:
        pass


def cpu_seconds(pid):
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mib(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def stop(proc):
    proc.send_signal(2)
    out = proc.communicate(timeout=10)[1]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hover", type=float, default=120.0, help="simulated seconds of hover at --speed max")
    ap.add_argument("--realtime", type=float, default=30.0, help="wall seconds of hover at --speed 1")
    args = ap.parse_args()

    proc, m = start("max")
    take_off(m)
    # a watching script needs few messages: slow the streams so Python's parsing does not
    # take the CPU the two SITL processes are measured on
    for msg_id, interval_us in [(30, 1e6), (31, 1e6), (32, 200_000), (33, 1e6), (24, 1e6), (74, 1e6), (2, 1e6)]:
        m.mav.command_long_send(1, 1, 511, 0, msg_id, interval_us, 0, 0, 0, 0, 0)
    t0, w0 = sim_ms(m), time.monotonic()
    while sim_ms(m) < t0 + args.hover * 1000:
        pass
    t1, w1 = sim_ms(m), time.monotonic()
    stop(proc)
    print(f"lockstep hover at 250 Hz, unpaced: {(t1 - t0) / 1000 / (w1 - w0):.0f}x real time "
          f"({(t1 - t0) / 1000:.0f} s simulated in {w1 - w0:.2f} s)")

    proc, m = start("1")
    take_off(m)
    c0, w0 = cpu_seconds(proc.pid), time.monotonic()
    while time.monotonic() < w0 + args.realtime:
        m.recv_match(blocking=True, timeout=1)
    c1, w1 = cpu_seconds(proc.pid), time.monotonic()
    rss = rss_mib(proc.pid)
    stop(proc)
    print(f"autopilot at real time: {100 * (c1 - c0) / (w1 - w0):.1f} % of one core, {rss:.1f} MiB RSS "
          f"(over {w1 - w0:.0f} s of hover)")


if __name__ == "__main__":
    main()
