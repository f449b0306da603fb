"""Benchmarks behind docs/EVALUATION.md (figures, never asserted by a test):

1. the plant alone: RK4 steps per second (`cargo bench -p firmware-sim --bench physics`);
2. the whole SITL in lockstep, hovering, unpaced: real-time factor at 250 Hz and at 1 kHz
   (sensor and control rate; RK4 at 1 kHz in both), the median of --repeat runs;
3. at real time (--speed 1), hovering: the autopilot's loop period as the plant sees it (between
   answers: p50, p99, max), the sensor-to-actuator latency (a sample sent to its answer), CPU %
   of one core and peak RSS of each process;
4. campaigns: flights per minute (S1 on ground truth, 75 s simulated each, process start to
   truth-log metrics) on a LocalCluster of 1 worker and of every core.

  kestrel-bench evaluation [--repeat 3] [--hover 40] [--flights 8] [--skip-physics]
      [--hil-transport udp|shm] [--skip-campaign]

Prints the machine and its load average with the figures: on a shared machine they vary with
what else runs (the README says what the two processes' placement does to the lockstep).
"""

import argparse
import contextlib
import io
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .. import binaries
from ..evaluation import cli as evaluate
from ..evaluation import scenarios
from ..harness import Sitl, Spawner
from ..host import child_pids, cpu_seconds, status_mib

NAN = float("nan")


def physics():
    root = binaries.checkout()
    if root is None:
        sys.exit("kestrel-bench evaluation: the plant's benchmark (cargo bench) needs the Kestrel checkout, and this "
                 "package is not installed from one: pass --skip-physics")
    out = subprocess.run(["cargo", "bench", "-q", "-p", "firmware-sim", "--bench", "physics"], cwd=root,
                         capture_output=True, text=True, timeout=600)
    return (out.stdout + out.stderr).strip().splitlines()[-3:]


def hover_rtf(rate_hz, hover_s, extra=()):
    """Real-time factor of `hover_s` simulated seconds of hover at `rate_hz` (estimator in the
    loop, the default receiver GPS), measured on the autopilot's telemetry clock."""
    with tempfile.TemporaryDirectory() as d:
        spawner = Spawner(d)
        args = ["--rate", f"{rate_hz:g}", *extra, "--", "--sensor-rate", f"{rate_hz:g}", "--physics-rate", "1000"]
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                s = Sitl(spawner, Path(d), *args)
                s.wait_ready(sim_limit_s=40)
                s.set_param("MIS_TAKEOFF_ALT", 10.0)
                s.set_param("COM_DISARM_PRFLT", 0.0)
                assert s.command(400, 1) == 0 and s.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
                s.wait_for(8.0)
                # few messages: Python's parsing must not take the CPU the SITL is measured on
                for msg_id, us in [(30, 1e6), (31, 1e6), (32, 200_000), (33, 1e6), (24, 1e6), (74, 1e6), (2, 1e6),
                                   (1, 1e6), (245, 1e6), (242, 1e6), (2, 1e6)]:
                    s.m.mav.command_long_send(s.target_system, s.target_component, 511, 0, msg_id, us, 0, 0, 0, 0, 0)
                s.wait_for(1.0)
                t0, w0 = s.sim_ms, time.monotonic()
                s.wait_for(hover_s)
                t1, w1 = s.sim_ms, time.monotonic()
        finally:
            with contextlib.redirect_stdout(io.StringIO()):
                spawner.close()
    return (t1 - t0) / 1000.0 / (w1 - w0)


def realtime(wall_s, extra=()):
    """Hovering at real time for `wall_s`: the plant's answer period and latency (from its exit
    summary), CPU % of one core and peak RSS of the autopilot and of the plant."""
    with tempfile.TemporaryDirectory() as d:
        spawner = Spawner(d)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                s = Sitl(spawner, Path(d), *extra, speed="1")
                s.wait_ready(sim_limit_s=40)
                s.set_param("MIS_TAKEOFF_ALT", 10.0)
                s.set_param("COM_DISARM_PRFLT", 0.0)
                assert s.command(400, 1) == 0 and s.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
                s.wait_for(8.0)
                ap = s.proc.proc.pid
                plant = child_pids(ap)[0]
                c0 = {k: cpu_seconds(p) for k, p in (("kestrel", ap), ("firmware-sim", plant))}
                w0 = time.monotonic()
                s.wait_for(wall_s)
                w1 = time.monotonic()
                cpu = {k: 100 * (cpu_seconds(p) - c0[k]) / (w1 - w0) for k, p in (("kestrel", ap), ("firmware-sim", plant))}
                rss = {k: status_mib(p, "VmHWM") for k, p in (("kestrel", ap), ("firmware-sim", plant))}
        finally:
            with contextlib.redirect_stdout(io.StringIO()):
                spawner.close()
        log = (Path(d) / "sitl.log").read_text(errors="replace")
    lines = [l.strip() for l in log.splitlines() if l.strip().startswith(("answer latency", "answer period"))]
    return cpu, rss, lines


def campaign_rate(workers, flights):
    """Flights per minute of `flights` S1 flights on a LocalCluster of `workers`."""
    from dask.distributed import Client, LocalCluster

    jobs = [scenarios.Job(scenarios.s1_initial_condition(), "lqr" if i % 2 else "pid", "truth", seed=1 + i)
            for i in range(flights)]
    with tempfile.TemporaryDirectory() as d:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        try:
            client.submit(lambda: 0).result()  # workers up before the clock starts
            w0 = time.monotonic()
            results = evaluate.run_jobs(jobs, d, client, keep_logs=False, quiet=True)
            wall = time.monotonic() - w0
        finally:
            client.close()
            cluster.close()
    bad = [r["name"] for r in results if not r.get("ok")]
    return flights / wall * 60.0, bad


def main(argv=None):
    p = argparse.ArgumentParser(prog="kestrel-bench evaluation", description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--hover", type=float, default=40.0, help="simulated seconds of hover per run")
    p.add_argument("--flights", type=int, default=8, help="flights per campaign measurement")
    p.add_argument("--skip-physics", action="store_true")
    p.add_argument("--realtime", type=float, default=30.0, help="wall seconds of hover at real time (0: skip)")
    p.add_argument("--hil-transport", choices=["udp", "shm"], default="udp",
                   help="kestrel sitl --hil-transport: loopback UDP (the default) or shared memory")
    p.add_argument("--skip-campaign", action="store_true")
    a = p.parse_args(argv)
    try:
        binaries.sitl()
    except binaries.BinaryNotFound as e:
        sys.exit(f"kestrel-bench evaluation: {e}")
    extra = ["--hil-transport", a.hil_transport]
    print(evaluate.machine(), f"HIL link: {a.hil_transport}")
    if not a.skip_physics:
        print("plant alone:", *physics(), sep="\n  ")
    for rate in (250, 1000):
        rtfs = [hover_rtf(rate, a.hover, extra) for _ in range(a.repeat)]
        print(f"lockstep hover at {rate} Hz, --speed max: median {statistics.median(rtfs):.0f}x real time "
              f"(runs: {', '.join(f'{r:.0f}' for r in rtfs)})")
    if a.realtime > 0:
        cpu, rss, lines = realtime(a.realtime, extra)
        print(f"at real time, hovering {a.realtime:g} s (whole run, boot included, in the plant's figures):")
        for k in cpu:
            print(f"  {k}: {cpu[k]:.1f} % of one core, peak RSS {rss[k]:.1f} MiB")
        for line in lines:
            print(f"  plant: {line}")
    cores = os.cpu_count() or 1
    for w in sorted({1, cores}) if not a.skip_campaign else []:
        rate, bad = campaign_rate(w, a.flights)
        print(f"campaign on {w} worker(s): {rate:.1f} flights per minute ({a.flights} flights"
              f"{', failed: ' + ', '.join(bad) if bad else ''})")
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.2f}")
