"""Benchmarks of the whole two-process SITL (a benchmark, not a test: figures for the README).

1. Lockstep real-time factor while hovering at 250 Hz, unpaced (--speed max): median, spread
   and slowest over --runs runs.
2. Start-up: from the command to the plant's first answer, and the whole wall time of a 30 s
   --speed max run at rest (command to exit), over --runs runs.
3. Each process's CPU (percent of one core) and memory (RSS) hovering at real time, and the
   plant's answer period (its p50/p99/max: the jitter of the sample clock).
4. Aggregate simulated seconds per wall second with 1, 2 and 4 instances side by side (at
   rest, --speed max, distinct ports).

Usage: kestrel-bench sitl [--runs 10] [--hover S] [--realtime S] [--pin CPU]
       [--spin-us US] [--hil-transport udp|shm|udp,shm] [--only lockstep,startup,realtime,instances] [--kestrel PATH]
Needs `cargo build --release --workspace` (the kestrel found as kestrel_tools.binaries says, or
--kestrel PATH).
The machine is described on the first lines (CPUs, load): other work on it moves every figure.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from .. import binaries
from ..host import child_pids, cpu_seconds, free_port, status_mib, threads_cpu, threads_percent

KESTREL = None  # the kestrel measured: --kestrel, else binaries.sitl() (set by main)
LOGS = tempfile.mkdtemp(prefix="bench-sitl-")


def sitl_command(speed, extra=(), gcs=None):
    """`kestrel sitl` on free ports, no TCP link, logs in a scratch folder; the truth stream to a
    port nobody listens on, as the main job's mostly is (the plant then only probes it)."""
    return [str(KESTREL), "sitl", "--speed", speed, "--hil", f"127.0.0.1:{free_port()}",
            "--gcs", f"127.0.0.1:{gcs or free_port()}", "--gcs-bind", "127.0.0.1:0",
            "--api", f"127.0.0.1:{free_port()}", "--api-bind", "127.0.0.1:0", "--tcp-gcs", "none",
            "--truth-addr", f"127.0.0.1:{free_port()}", "--log-dir", LOGS, *extra]


def start(speed, extra):
    gcs = free_port()
    proc = subprocess.Popen(sitl_command(speed, extra, gcs), stderr=subprocess.PIPE, text=True)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs}", source_system=255)
    m.wait_heartbeat(timeout=10)
    return proc, m


def sim_ms(m, types=("LOCAL_POSITION_NED",)):
    msg = m.recv_match(type=list(types), blocking=True, timeout=10)
    if msg is None:
        raise RuntimeError("no telemetry for 10 s")
    return msg.time_boot_ms


def take_off(m):
    while True:
        s = m.recv_match(type="SYS_STATUS", blocking=True, timeout=30)
        if s is None:
            raise RuntimeError("no SYS_STATUS")
        if s.onboard_control_sensors_health & 0x10000000:
            break
    m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 10.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    m.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    start = sim_ms(m)
    while sim_ms(m) < start + 8000:
        pass


def slow_streams(m):
    # a watching script needs few messages: slow the streams so that Python's parsing does not
    # take the CPU the two SITL processes are measured on
    for msg_id, interval_us in [(30, 1e6), (31, 1e6), (32, 200_000), (33, 1e6), (24, 1e6), (74, 1e6), (2, 1e6),
                                (1, 1e6), (147, 1e6), (245, 1e6), (141, 1e6), (230, 1e6), (36, 1e6)]:
        m.mav.command_long_send(1, 1, 511, 0, msg_id, interval_us, 0, 0, 0, 0, 0)


def plant_pid(pid):
    """The plant: kestrel's child process."""
    children = child_pids(pid)
    if not children:
        raise RuntimeError("kestrel has no child process")
    return children[0]


def stop(proc):
    proc.send_signal(2)
    return proc.communicate(timeout=10)[1]


def spread(values, unit="", digits=0):
    v = sorted(values)
    f = f"{{:.{digits}f}}"
    return (f"median {f.format(statistics.median(v))}{unit}, min {f.format(v[0])}{unit}, "
            f"max {f.format(v[-1])}{unit} (n {len(v)})")


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_lockstep(args, extra):
    rates = []
    for i in range(args.runs):
        proc, m = start("max", extra)
        try:
            take_off(m)
            slow_streams(m)
            t0, w0 = sim_ms(m), time.monotonic()
            while sim_ms(m) < t0 + args.hover * 1000:
                pass
            t1, w1 = sim_ms(m), time.monotonic()
        finally:
            stop(proc)
        rates.append((t1 - t0) / 1000 / (w1 - w0))
        print(f"  run {i + 1}: {rates[-1]:.0f}x (load {load()})", flush=True)
    print(f"lockstep hover at 250 Hz, unpaced, {args.hover:.0f} s simulated: {spread(rates, 'x')}")


def bench_startup(args, extra):
    first, whole = [], []
    for _ in range(args.runs):
        w0 = time.monotonic()
        proc = subprocess.Popen(sitl_command("max", extra), stderr=subprocess.PIPE, text=True)
        for line in proc.stderr:
            if "first answer at" in line:
                first.append(1000 * (time.monotonic() - w0))
                break
        proc.kill()
        proc.wait()
        w0 = time.monotonic()
        subprocess.run(sitl_command("max", [*extra, "--duration", "30"]), stderr=subprocess.DEVNULL, check=True)
        whole.append(time.monotonic() - w0)
    print(f"start-up, command to the plant's first answer: {spread(first, ' ms', 1)}")
    print(f"a 30 s run at --speed max at rest, command to exit: {spread(whole, ' s', 3)}")


def bench_realtime(args, extra):
    proc, m = start("1", extra)
    try:
        take_off(m)
        plant = plant_pid(proc.pid)
        t0, p0, w0 = threads_cpu(proc.pid), cpu_seconds(plant), time.monotonic()
        while time.monotonic() < w0 + args.realtime:
            m.recv_match(blocking=True, timeout=1)
        t1, p1, w1 = threads_cpu(proc.pid), cpu_seconds(plant), time.monotonic()
        c0, c1 = sum(t0.values()), sum(t1.values())
        rss, plant_rss = status_mib(proc.pid), status_mib(plant)
    finally:
        err = stop(proc)
    period = re.search(r"answer period\s+(.*)\(wall", err)
    wall = w1 - w0
    print(f"autopilot at real time: {100 * (c1 - c0) / wall:.2f} % of one core, {rss:.1f} MiB RSS "
          f"(over {wall:.0f} s of hover)")
    threads = sorted(((c, k) for k, c in threads_percent(t0, t1, wall).items()), reverse=True)
    print("  per thread: " + ", ".join(f"{k.split('/')[0]} {c:.2f} %" for c, k in threads))
    print(f"plant at real time: {100 * (p1 - p0) / wall:.2f} % of one core, {plant_rss:.1f} MiB RSS; "
          f"answer period {period.group(1).strip() if period else '-'} (whole run)")


def bench_instances(args, extra):
    for n in args.instances:
        w0 = time.monotonic()
        procs = [subprocess.Popen(sitl_command("max", [*extra, "--instance", str(i), "--duration", str(args.rest)]),
                                  stderr=subprocess.PIPE, text=True) for i in range(n)]
        sims = []
        for p in procs:
            err = p.communicate(timeout=600)[1]
            s = re.search(r"simulated time\s+([0-9.]+) s in", err)
            sims.append(float(s.group(1)) if s else 0.0)
        wall = time.monotonic() - w0
        print(f"{n} instance(s) side by side, at rest: {sum(sims) / wall:.0f} simulated s per wall s "
              f"({sum(sims):.0f} s in {wall:.2f} s, load {load()})")


def main(argv=None):
    global KESTREL
    ap = argparse.ArgumentParser(prog="kestrel-bench sitl", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10, help="runs of the lockstep and start-up figures")
    ap.add_argument("--hover", type=float, default=60.0, help="simulated seconds of hover measured at --speed max")
    ap.add_argument("--realtime", type=float, default=30.0, help="wall seconds of hover at --speed 1")
    ap.add_argument("--rest", type=float, default=60.0, help="simulated seconds per instance side by side")
    ap.add_argument("--instances", type=lambda s: [int(x) for x in s.split(",")], default=[1, 2, 4])
    ap.add_argument("--pin", help="kestrel sitl --pin CPU|auto|none (both processes on one CPU; "
                    "kestrel's default: auto, at --speed max the CPU after the one its caller last ran on)")
    ap.add_argument("--spin-us", type=int, help="kestrel --spin-us (busy-poll before blocking, unpaced)")
    ap.add_argument("--hil-transport", type=lambda v: v.split(","), default=[None],
                    help="kestrel sitl --hil-transport: udp (kestrel's default), shm (shared memory), or "
                         "udp,shm to measure both, one after the other")
    ap.add_argument("--only", default="lockstep,startup,realtime,instances")
    ap.add_argument("--kestrel", type=Path, help="the kestrel to measure (another build: before/after; default: "
                    "the one kestrel_tools.binaries finds)")
    args = ap.parse_args(argv)
    try:
        KESTREL = args.kestrel or binaries.sitl()
    except binaries.BinaryNotFound as e:
        sys.exit(f"kestrel-bench sitl: {e}")
    extra = []
    if args.pin is not None:
        extra += ["--pin", str(args.pin)]
    if args.spin_us is not None:
        extra += ["--spin-us", str(args.spin_us)]
    only = args.only.split(",")
    for transport in args.hil_transport:
        if transport not in (None, "udp", "shm"):
            ap.error(f"--hil-transport {transport}: udp or shm")
        flags = extra + (["--hil-transport", transport] if transport else [])
        print(f"machine: {os.cpu_count()} CPUs, load {load()} at the start; flags {' '.join(flags) or '(defaults)'}")
        for name, bench in [("lockstep", bench_lockstep), ("startup", bench_startup), ("realtime", bench_realtime),
                            ("instances", bench_instances)]:
            if name in only:
                bench(args, flags)
    print(f"load at the end {load()}")
