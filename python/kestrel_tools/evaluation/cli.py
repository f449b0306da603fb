"""Kestrel's evaluation: the thesis's chapter 4 flown on the two-process SITL.

Each scenario (S1 initial condition, S2 velocity and rate steps, S3 side jerks along −X and the
vertical, S4 5 m/s wind with turbulence, S5 takeoff-hover-land, S6 the 20 m square mission at
5 m/s, S7 S1 and S2 at the 8 corners of model mismatch) is flown with `kestrel sitl --speed max` in lockstep and
a fixed seed, for the PID cascade and the LQ-servo, on ground truth (`--truth`) and on the
estimator. Tables (Markdown, beside the thesis's settling times) and plots (PNG) land in --out.

  kestrel-evaluate                       # everything, results/
  kestrel-evaluate --scenarios S1 --sources truth --no-s7
  kestrel-evaluate --campaign 20         # 20 seeds × random mismatch
  kestrel-evaluate --campaign 200 --dask tcp://scheduler:8786

Flights are independent process pairs on distinct --instance numbers and free ports, run as
dask.distributed tasks: on a LocalCluster of --workers processes (default: the cores), or on
an existing cluster with --dask ADDRESS (its workers need this checkout, built, at the same
path). Needs `cargo build --release --workspace` (the binaries found as kestrel_tools.binaries
says) and this package's dependencies. docs/EVALUATION.md says what each figure means.
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

from .. import binaries
from . import report, scenarios
from .flight import fly

PROG = "kestrel-evaluate"
ALL = ("S1", "S2", "S3x", "S3z", "S4", "S5", "S6")


def default_out():
    """results/ of the checkout (an editable install), else of the current folder."""
    root = binaries.checkout()
    return (root / "results") if root is not None else Path("results")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(default_out()), help="results folder (default: results/ of the Kestrel "
                   "checkout this package is installed from, else of the current folder)")
    p.add_argument("--scenarios", default=",".join(ALL), help=f"comma-separated, of {', '.join(ALL)}, S7")
    p.add_argument("--controllers", default="pid,lqr")
    p.add_argument("--sources", default="truth,estimator", help="truth (--truth) and/or estimator")
    p.add_argument("--seed", type=int, default=1, help="the plant's seed (campaigns: the seed of the draws)")
    p.add_argument("--no-s7", action="store_true", help="leave out S7 (S1 at the 8 mismatch corners)")
    p.add_argument("--campaign", type=int, metavar="N", help="Monte-Carlo: N seeds × random mismatch per scenario")
    p.add_argument("--dask", metavar="ADDRESS", help="an existing dask.distributed scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="LocalCluster workers (default: the cores)")
    p.add_argument("--keep-logs", action="store_true", help="campaigns: keep every truth log (evaluations always do)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-failure-detector", action="store_true",
                   help="diagnostic: FD_FAIL_R = FD_FAIL_P = 0 in every flight (would it recover?)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def make_client(args):
    from dask.distributed import Client, LocalCluster

    if args.dask:
        return Client(args.dask), None
    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def run_jobs(jobs, out, client, keep_logs=True, quiet=False):
    """Every job as a dask task (one flight each, on its own instance number and ports); a list of
    result dicts in the jobs' order. With more than one worker the flights' process pairs are
    left to the kernel's scheduler (`--pin none`): kestrel's `auto` pins a pair beside its
    caller's CPU, and two workers last run on one CPU put their flights on the other (on 2
    cores, 2026-12-22: 87-107 flights a minute on 2 workers with `auto`, 98-135 unpinned, 73-88
    on 1 worker with `auto`); the flights are the same either way (lockstep)."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    pin = "none" if len(client.scheduler_info().get("workers", {})) > 1 else "auto"
    futures = {}
    for i, job in enumerate(jobs):
        f = client.submit(fly, job, str(Path(out) / "runs" / job.name), instance=1 + i % 250, keep_log=keep_logs,
                          pin=pin, key=f"flight-{i}-{job.name}", pure=False)
        futures[f] = i
    results = [None] * len(jobs)
    bar = tqdm(total=len(jobs), unit="flight", disable=quiet, dynamic_ncols=True)
    failed = 0
    for f in as_completed(futures):
        try:
            r = f.result()
        except Exception as e:  # a worker lost: the flight is a failure, the campaign goes on
            j = jobs[futures[f]]
            r = {"name": j.name, "scenario": j.scenario.key, "controller": j.controller, "source": j.source,
                 "study": j.study, "ok": False, "error": f"task failed: {e}"}
        results[futures[f]] = r
        failed += not r.get("ok")
        bar.set_postfix(failed=failed)
        bar.update()
    bar.close()
    return results


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return f"{os.cpu_count()} cores ({cpu}), load average {load[0]:.2f} at the start"


def write_json(path, results):
    path.write_text(json.dumps(results, indent=1, default=str))


def evaluation_markdown(results, keys, sources, header):
    md = [f"# Kestrel evaluation: the thesis's chapter 4 on the two-process SITL\n", header, ""]
    md.append("## Summary\n")
    md.append("| scenario | bar | PID cascade | LQ-servo |\n|---|---|---|---|")
    for k in keys:
        sc = scenarios.by_key(k)
        if sc.kind in ("step", "disturbance"):
            for key, what in (("settling_strict_s", "2 %"), ("settling_s", "noise-aware")):
                cells = []
                for c in ("pid", "lqr"):
                    worst = None
                    r = report.one(results, scenario=k, controller=c, source="truth", study="")
                    ref, _ = report.thesis.reference(k, c)
                    if r is None:
                        cells.append("flight failed")
                        continue
                    for a in report.AXES:
                        if ref.get(a) is None:
                            continue
                        v = r["axes"][a][key] / ref[a]
                        if worst is None or v > worst[0]:
                            worst = (v, a)
                    if worst is None:
                        cells.append("–")
                    elif math.isinf(worst[0]):
                        cells.append(f"worst {worst[1]}: never inside the band ✗")
                    else:
                        cells.append(f"worst {worst[1]} {worst[0]:.2f}× the thesis's {'✓' if worst[0] < 0.5 else '✗'}")
                md.append(f"| {k} ground truth, t_s {what} | every axis < 0.5× the thesis's | {cells[0]} | {cells[1]} |")
        elif sc.kind == "hold":
            cells = []
            for c in ("pid", "lqr"):
                r = report.one(results, scenario=k, controller=c, source="estimator", study="")
                cells.append(f"{r['hold']['horizontal_rms']:.3f} m RMS {'✓' if r['hold']['horizontal_rms'] <= 0.5 else '✗'}"
                             if r else "flight failed")
            md.append(f"| S4 estimator | ≤ 0.5 m RMS | {cells[0]} | {cells[1]} |")
        elif sc.kind == "flight":
            cells = []
            for c in ("pid", "lqr"):
                r = report.one(results, scenario=k, controller=c, source="estimator", study="")
                cells.append(f"9.5 m at {r['flight']['t95_s']:.2f} s, touchdown {r['flight']['touchdown_mps']:.2f} m/s"
                             if r else "flight failed")
            md.append(f"| S5 estimator | (PX4 v1.16: 9.5 m at 11–13 s) | {cells[0]} | {cells[1]} |")
        elif sc.kind == "mission":
            for src in sources:
                cells = []
                for c in ("pid", "lqr"):
                    r = report.one(results, scenario=k, controller=c, source=src, study="")
                    m = r["mission"] if r else None
                    cells.append(f"{m['corners_reached']}/{m['corners']} corners, worst leg {m['worst_leg_max_m']:.2f} m "
                                 f"max / {m['worst_leg_rms_m']:.2f} m RMS, {m['duration_s']:.1f} s, {m['mAh']:.0f} mAh"
                                 if m else "flight failed")
                md.append(f"| S6 {'ground truth' if src == 'truth' else 'estimator'} | (every corner; cross-track from "
                          f"truth) | {cells[0]} | {cells[1]} |")
    s7 = [r for r in results if r.get("study") == "S7"]
    if s7:
        cells = []
        for c in ("pid", "lqr"):
            rs = [r for r in s7 if r["controller"] == c]
            cells.append(f"{sum(report.stable(r) for r in rs)}/{len(rs)} stable")
        md.append(f"| S7 8 corners × (S1 truth, S2 truth, S2 estimator) | stable at every corner | {cells[0]} | {cells[1]} |")
    md.append("")
    for k in keys:
        sc = scenarios.by_key(k)
        md.append(f"## {k}: {sc.title}\n")
        if sc.kind in ("step", "disturbance"):
            for c in ("pid", "lqr"):
                _, src = report.thesis.reference(k, c)
                md.append(f"Thesis, {report.CONTROLLER[c]}: {src}.  ")
            md.append("")
            for src in sources:
                md.append(f"### {'Ground truth' if src == 'truth' else 'Estimator'}\n")
                md.append(report.response_table(results, k, src))
                md.append(f"![{k} {src}](plots/{k}_{src}.png)\n")
        elif sc.kind == "hold":
            md.append(report.hold_table(results))
            md.append(f"![S4](plots/S4.png)\n")
        elif sc.kind == "flight":
            md.append(report.flight_table(results))
            md.append(f"![S5](plots/S5.png)\n")
        elif sc.kind == "mission":
            md.append(f"`{sc.plan}` flown in AUTO.MISSION from the ground (takeoff, four corners, land); cross-track "
                      "per leg from the plant's truth, between the MISSION_ITEM_REACHED of its two ends.\n")
            md.append(report.mission_table(results, k))
            md.append(f"![{k}](plots/{k}.png)\n")
    if s7:
        md.append("## S7: the plant's mass ±20 %, inertia ±20 %, thrust coefficient ±10 % (the autopilot keeps the "
                  "DraganFlyer's model)\n")
        md.append("At each corner S1 on ground truth and S2 on each source. Each cell: stable (never on the ground nor "
                  "terminated, and over the last 10 s every axis within 0.5 m / 0.2 rad of the hover point) or not, the "
                  "worst axis's noise-aware settling time (its change from the nominal plant's), the peak tilt.\n")
        md.append(report.mismatch_table(results))
        for sc, src in (("S1", "truth"), ("S2", "truth"), ("S2", "estimator")):
            if src in sources:
                md.append(f"![S7 {sc} {src}](plots/S7_{sc}_{src}.png)\n")
    failed = [r for r in results if not r.get("ok")]
    if failed:
        md.append("## Failed flights\n")
        for r in failed:
            md.append(f"- {r['name']}: {r.get('error', '?')[:500]}")
    return "\n".join(md) + "\n"


def plots(results, keys, sources, out):
    d = Path(out) / "plots"
    d.mkdir(parents=True, exist_ok=True)
    for k in keys:
        sc = scenarios.by_key(k)
        if sc.kind in ("step", "disturbance"):
            for src in sources:
                report.response_plot(results, k, src, sc.markers, d / f"{k}_{src}.png")
        elif sc.kind == "hold":
            report.hold_plot(results, d / "S4.png")
        elif sc.kind == "flight":
            report.flight_plot(results, d / "S5.png")
        elif sc.kind == "mission":
            report.mission_plot(results, d / f"{k}.png", k)
    if any(r.get("study") == "S7" for r in results):
        for sc, src in (("S1", "truth"), ("S2", "truth"), ("S2", "estimator")):
            if src in sources:
                report.mismatch_plot(results, src, d / f"S7_{sc}_{src}.png", scenario=sc)


def main(argv=None):
    args = parse_args(argv)
    keys = [k.strip() for k in args.scenarios.split(",") if k.strip()]
    s7 = "S7" in keys or (not args.no_s7 and args.scenarios == ",".join(ALL))
    keys = [k for k in keys if k != "S7"]
    for k in keys:
        try:
            scenarios.by_key(k)
        except KeyError:
            sys.exit(f"unknown scenario {k}: of {', '.join(ALL)}, S7")
    controllers = tuple(args.controllers.split(","))
    sources = tuple(args.sources.split(","))
    out = Path(args.out).resolve()  # the flights run in folders of their own: a relative --out would name another place
    out.mkdir(parents=True, exist_ok=True)
    try:
        binaries.sitl()
    except binaries.BinaryNotFound as e:
        sys.exit(f"{PROG}: {e}")
    header = (f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {machine()}; "
              f"`kestrel sitl --speed max` in lockstep, seed {args.seed}.")
    client, cluster = make_client(args)
    try:
        started = time.monotonic()
        if args.campaign:
            jobs = scenarios.campaign_jobs(keys, args.campaign,
                                           controllers, sources, args.seed)
            if args.no_failure_detector:
                for j in jobs:
                    j.params = (("FD_FAIL_R", 0.0), ("FD_FAIL_P", 0.0))
            results = run_jobs(jobs, out, client, keep_logs=args.keep_logs, quiet=args.quiet)
            wall = time.monotonic() - started
            for r in results:
                r.pop("series", None)
            write_json(out / "campaign.json", results)
            per_min = len(jobs) / wall * 60
            md = (f"# Kestrel Monte-Carlo campaign\n\n{header} {args.campaign} draws of seed × mismatch (mass ±20 %, "
                  f"inertia ±20 %, b ±10 %, uniform) per scenario, controller and source; the same draws for each. "
                  f"{len(jobs)} flights in {wall:.0f} s: {per_min:.1f} flights per minute on "
                  f"{'the cluster at ' + args.dask if args.dask else f'{args.workers} local workers'}.\n\n"
                  "Each cell: median [10th, 90th percentile] of the noise-aware settling time, s (S4: the horizontal RMS "
                  "from the takeoff point; S6: the worst leg's cross-track maximum, and \"stable\" counts the missions "
                  "completed).\n\n" + report.campaign_table(results))
            (out / "campaign.md").write_text(md)
            print(md)
        else:
            jobs = scenarios.evaluation_jobs(keys, controllers, sources, args.seed, s7=s7)
            if args.no_failure_detector:
                for j in jobs:
                    j.params = (("FD_FAIL_R", 0.0), ("FD_FAIL_P", 0.0))
            results = run_jobs(jobs, out, client, quiet=args.quiet)
            wall = time.monotonic() - started
            header += f" {len(jobs)} flights in {wall:.0f} s of wall time."
            if not args.no_plots:
                plots(results, keys, sources, out)
            md = evaluation_markdown(results, keys, sources, header)
            for r in results:
                r.pop("series", None)
            write_json(out / "results.json", results)
            (out / "evaluation.md").write_text(md)
            print(md.split("\n## S1")[0] if "\n## S1" in md else md)
            print(f"tables: {out / 'evaluation.md'}; plots: {out / 'plots'}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return 0 if all(r.get("ok") for r in results) else 1
