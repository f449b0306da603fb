"""Fly a QGroundControl `.plan` (or a `QGC WPL 110` waypoint file) on the Kestrel SITL and report
how well it went: duration (simulated), each item reached and when, maximum and RMS cross-track
error of each leg from the plant's truth log, energy drawn, result; a JSON report and a PNG (the
flown track over the plan, top view, and the altitude profile).

    kestrel-mission FILE [--own-sitl | --connect ADDR] [--instance N] [--truth-addr ADDR|none]
                         [--speed max|N] [--seed N] [--controller pid|lqr] [--out DIR]

The report goes to --out DIR, else to runs/STEM-HASH/ in the current folder (STEM the plan file's
name without its suffix, HASH 8 hex digits of the SHA-256 of its full path): one folder per plan
file, so a/square.plan and b/square.plan never overwrite each other's report.

A plan the runner cannot read or cannot send is refused before any SITL starts, in one line on
stderr naming the file and the problem, exit status 2: a file that is no UTF-8 text, empty, not
JSON, or not a QGC plan (not an object, fileType not "Plan", no mission.items list, an item that is
no SimpleItem), or an item (named by its index in the plan and its command) with a command or
frame MISSION_ITEM_INT cannot carry, a parameter that is no number, +-Infinity or beyond float32,
a coordinate that is NaN (Python's json reads NaN and Infinity; QGroundControl writes null for
"not set", and NaN in params 1-4 is taken as that), a latitude or longitude out of range, a
positional item without an altitude or without a position (TAKEOFF and LAND may have none: where
the vehicle is); also a plan with no items, or one whose points leave that range when shifted to
the vehicle's home. An item Kestrel does not fly is the autopilot's to refuse, at the upload
(exit 1).

Why a Python tool and not `kestrel mission`: the report needs matplotlib for its picture and
reuses the test harness (kestrel_tools.harness: `kestrel sitl` on free ports, every wait bounded
in simulated time and in wall time, commands resent as ground stations resend them, the process
group killed whatever happens) -- the same code the tests fly with, so the runner and the tests
cannot drift apart; a Rust subcommand would have to reimplement both.

Which SITL: with --own-sitl it starts its own; with --connect ADDR it attaches to the one there;
with neither it looks for about PROBE_WALL_S (1.5 s) of wall time for a Kestrel on 127.0.0.1:14580+i
(i = --instance, default 0) and attaches to it if one answers, else starts its own. 14580+i is
the autopilot's own API-link port (docs/PORTS-AND-MESSAGES.md): the runner talks to it from a
port of its own and the link answers it as one more peer, so QGroundControl on 14550 and MAVSDK
on its port (14540+i for i < 10, else 15540+i: the port plan, kestrel_tools.harness.ports) keep
their streams (binding either port would take it from them). ADDR is that kind
of address, `[udpout:]HOST:PORT` (18570+i, the GCS link's own port, works too), or
`udpin:HOST:PORT` to listen where a link streams (MAVSDK's port when no MAVSDK holds it).

Its own SITL: `kestrel sitl` (found as kestrel_tools.binaries says: KESTREL_BIN_DIR, the checkout's
target/release, PATH) in a temporary
folder with its own --log-dir and --truth-log. The plant has no command-line flag for its home
(only the sensor TOML), so when the plan's plannedHomePosition differs from the plant's home the
plan's items, fence and rally points are shifted by that offset (plan home -> vehicle home,
north/east metres kept); the report says so.

Deterministic (its own SITL): the runner schedules everything in simulated time. It starts the SITL with
--start-held and drives the control loop's hold, KES_CMD_SIM_HOLD (MAV_CMD_USER_1, see
docs/PORTS-AND-MESSAGES.md): it sets the parameters and uploads the lists while the simulation
stands at its second sample, then advances it in steps of HOLD_STEP_S, trying to arm at each hold
(the control loop answers from its state at exactly that sample), arms and starts the mission at
a hold, releases it with a hold on the end of the mission (disarmed, or the mission complete) or
the time budget, and stops the SITL while it is held there. So a plan flown twice with the same
seed gives the same truth log, byte for byte (the report's truth_sha256), at any --speed.

Attached (the report's "attached": true): the SITL is someone else's, so the runner neither
restarts nor holds it (--speed, --seed, --controller are that SITL's; no determinism is claimed,
no truth_sha256). It refuses an armed vehicle; shifts the plan to where the vehicle truly stands
(the truth; else its HOME_POSITION); uploads, arms in AUTO.MISSION as soon as the vehicle is
ready, flies to the end and reports as above. The cross-track comes from the ground truth the
running plant streams (HIL_STATE_QUATERNION to --truth-addr, default 127.0.0.1:19410+i, which
`kestrel sitl --instance i` gives its plant; the runner listens there); when none arrives it
measures the autopilot's LOCAL_POSITION_NED instead and the report says the track is the
estimate, not truth ("track", "track_note"). Each item's time (no log to read it from) is the
truth's clock when its MISSION_ITEM_REACHED arrived (the kernel's arrival times of both streams,
so a stall of the runner does not move it), kept between the autopilot's clock in the telemetry
before and after that message. Whatever happens it leaves the vehicle
landed and disarmed (a landing where it is, if it flies) and the SITL running (the report's
"left"). It beats as a companion computer (HEARTBEAT type ONBOARD_CONTROLLER, to stay a peer of
the link), not as a ground station, so its leaving never trips the data-link-loss failsafe.

Exit status 0 only if the mission completed; 2 for a plan refused (or a bad argument, or no
Kestrel answering at --connect), 1 for any other end.
"""

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

from .. import binaries
from ..harness import port_plan
from .attached import PROBE_WALL_S, attached_client, choose, fly_attached, parse_addr, probe
from .flying import fly
from .measure import REACH_SLACK_S, load_truth, measure, nearest_approach, plot
from .planfile import PLANT_HOME, POSITIONAL, PlanError, check_plan, load, shifted

PROG = "kestrel-mission"


def default_out(src):
    """The report's folder for the plan file `src` without --out: runs/STEM-HASH (see --out)."""
    import hashlib
    src = Path(src)
    digest = hashlib.sha256(str(src.resolve()).encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return Path("runs") / f"{src.stem}-{digest}"


def main(argv=None):
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--speed", default=None, help="own SITL: simulated s per wall s, or max (default max)")
    ap.add_argument("--seed", type=int, default=None, help="own SITL: the plant's seed (default 1)")
    ap.add_argument("--controller", choices=["pid", "lqr"], default=None, help="own SITL: pid (default) or lqr")
    ap.add_argument("--hil-transport", choices=["udp", "shm"], default=None,
                    help="own SITL: the link between plant and autopilot, udp (default) or shm (shared memory, faster)")
    ap.add_argument("--out", type=Path, metavar="DIR",
                    help="the folder for report.json, report.png (and console.txt when the mission did not "
                    "complete); default runs/STEM-HASH/ in the current folder: STEM the plan file's name "
                    "without its suffix, HASH 8 hex digits of the SHA-256 of the file's full path (symlinks "
                    "resolved), so two plans of the same name in different folders never overwrite each "
                    "other's report, and a plan flown again replaces its own")
    ap.add_argument("--instance", type=int, help="instance i (0-839): attach to 127.0.0.1:14580+i, truth on 19410+i; "
                    "or start the own SITL as instance i")
    ap.add_argument("--own-sitl", action="store_true", help="always start an own SITL (deterministic), never attach")
    ap.add_argument("--connect", metavar="ADDR", help="attach to the autopilot at [udpout:]HOST:PORT (its own "
                    "port: 14580+i the API link, 18570+i the GCS link), or listen on udpin:HOST:PORT where it streams")
    ap.add_argument("--truth-addr", metavar="ADDR|none", help="attached: where to listen for the plant's truth "
                    "(default 127.0.0.1:19410+i); none: measure the estimate")
    args = ap.parse_args(argv)
    if args.own_sitl and args.connect:
        ap.error("--own-sitl and --connect exclude each other")
    try:
        how, where = choose(args)
        i = args.instance or 0
        truth_addr = parse_addr(args.truth_addr) if args.truth_addr else ("127.0.0.1", port_plan(i).truth)
    except ValueError as e:
        ap.error(str(e))
    src = Path(args.file)
    # a plan the runner cannot fly is refused in one line (exit 2) before any SITL or socket
    try:
        plan0 = load(src)
    except PlanError as e:
        print(f"{PROG}: {src}: {e}", file=sys.stderr)
        return 2
    wall0 = time.monotonic()
    c = None
    if how != "own":
        c = attached_client(*where, truth_addr)
        if probe(c) is None:
            with contextlib.redirect_stdout(io.StringIO()):
                c.close()
            if c.truth_sock is not None:
                c.truth_sock.close()
            c = None
            if how == "attach":
                print(f"no Kestrel answered on {args.connect} within {PROBE_WALL_S:g} s", file=sys.stderr)
                return 2
    attached = c is not None
    if not attached:
        # its own SITL: the plan goes to the plant's home, known before the SITL starts (attached,
        # fly_attached checks it where the vehicle stands)
        plan, off = shifted(plan0, PLANT_HOME)
        try:
            check_plan(plan, "shifted to the plant's home")
        except PlanError as e:
            print(f"{PROG}: {src}: {e}", file=sys.stderr)
            return 2
        try:
            binaries.sitl()  # before any folder or process: one line saying what to set or build
        except binaries.BinaryNotFound as e:
            print(f"{PROG}: {e}", file=sys.stderr)
            return 2
    out = args.out or default_out(src)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"{PROG}: {out}: cannot make the report's folder: {e.strerror or e}", file=sys.stderr)
        if attached:
            with contextlib.redirect_stdout(io.StringIO()):
                c.close()
            if c.truth_sock is not None:
                c.truth_sock.close()
        return 2
    if attached:
        print(f"attached to the SITL at {where[1]}:{where[2]} ({'listening' if where[0] == 'in' else 'talking to it'}); "
              "the flight is not deterministic", file=sys.stderr)
        ignored = [f for f in ("speed", "seed", "controller", "hil_transport") if getattr(args, f) is not None]
        if ignored:
            print("attached, ignored (the running SITL's): " + ", ".join("--" + f.replace("_", "-") for f in ignored),
                  file=sys.stderr)
    args.speed = args.speed or "max"
    args.seed = 1 if args.seed is None else args.seed
    args.controller = args.controller or "pid"
    args.hil_transport = args.hil_transport or "udp"
    with tempfile.TemporaryDirectory(prefix="run_mission_") as work:
        if attached:
            rep = fly_attached(plan0, c, args)
            plan, off, home = rep["plan"], rep["off"], rep["home"] or list(PLANT_HOME)
            truth, truth_path = rep["truth"], None
            (Path(work) / "console.txt").write_text(rep["console"])
            if rep["track"] == "truth":  # (only with a flight: "t0" in rep)
                rep["reached"], rep["reached_shift_s"] = nearest_approach(plan, rep["reached"], truth, home)
        else:
            home = list(PLANT_HOME)
            rep = fly(plan, args, Path(work))
            truth_path = Path(work) / "truth.csv"
            truth = load_truth(truth_path) if truth_path.exists() and truth_path.stat().st_size > 0 else None
        report = dict(plan=str(src), attached=attached, result=rep["result"], error=rep.get("error"),
                      **({"home_from": rep.get("home_from")} if attached else {}),
                      wall_s=round(time.monotonic() - wall0, 2), home=list(home), plan_home=plan0["home"],
                      shifted_m=None if off is None else [round(off[0], 3), round(off[1], 3)],
                      items=len(plan["items"]), fence_items=len(plan["fence"]), rally_points=len(plan["rally"]))
        if attached:
            report.update(connect=f"{'udpin' if where[0] == 'in' else 'udpout'}:{where[1]}:{where[2]}",
                          track=rep["track"], truth_addr=None if truth_addr is None else f"{truth_addr[0]}:{truth_addr[1]}",
                          truth_samples=rep["truth_samples"], estimate_samples=rep["estimate_samples"],
                          estimate_error_m=rep.get("estimate_error_m"), armed_at_s=rep.get("t0"),
                          reached_from=("the truth's nearest approach to each waypoint within "
                                        f"{REACH_SLACK_S:g} s of its MISSION_ITEM_REACHED (moved up to "
                                        f"{rep['reached_shift_s']:.2f} s)" if "reached_shift_s" in rep
                                        else "each MISSION_ITEM_REACHED's arrival"),
                          left=rep["left"],
                          determinism="none: attached to a running SITL, the runner neither starts nor holds it")
            if rep["track"] == "estimate":
                why = (rep["truth_error"] or ("not listened for (--truth-addr none)" if truth_addr is None
                                              else f"nothing arrived on {report['truth_addr']}"))
                report["track_note"] = (f"no ground truth ({why}): the track and the legs' cross-track are the "
                                        "autopilot's estimate (LOCAL_POSITION_NED), not truth")
        else:
            report.update(speed=args.speed, seed=args.seed, controller=args.controller)
        if off is not None:
            report["note"] = (f"the plan's home differs from the vehicle's: items shifted {off[0]:.1f} m north, "
                              f"{off[1]:.1f} m east" + ("" if attached else " (no home flag on firmware-sim)"))
        if "t0" in rep:
            report["duration_s"] = rep["duration_s"]
            if not attached:
                # the simulated times the runner held at: its start, the arming, the end
                report["holds_s"] = dict(zip(("start", "armed", "end"), rep["holds"]))
            report["reached"] = [dict(seq=s, t_s=round(ts - rep["t0"], 3)) for s, ts in rep["reached"]]
            report["not_reached"] = [k for k, it in enumerate(plan["items"]) if it["command"] in POSITIONAL
                                     and k not in {s for s, _ in rep["reached"]}]
            b0, b1 = rep["battery"]
            report["energy"] = dict(
                mAh=None if b1.current_consumed < 0 else b1.current_consumed - max(b0.current_consumed, 0),
                hJ=None if b1.energy_consumed < 0 else b1.energy_consumed - max(b0.energy_consumed, 0),
                Wh=None if b1.energy_consumed < 0 else round((b1.energy_consumed - max(b0.energy_consumed, 0)) * 100 / 3600, 3),
                remaining_pct=[b0.battery_remaining, b1.battery_remaining])
            # energy_consumed is -1 (not sent): an estimate from the charge at the mean cell-pack voltage
            volts = [v / 1000.0 for b in (b0, b1) for v in b.voltages[:1] if 0 < v < 65535]
            if report["energy"]["Wh"] is None and report["energy"]["mAh"] is not None and volts:
                report["energy"]["Wh_estimate"] = round(report["energy"]["mAh"] / 1000.0 * sum(volts) / len(volts), 3)
            report["statustexts"] = rep["texts"]
            if report["not_reached"]:
                report["result"] = "incomplete"
        if truth_path is not None and truth is not None:
            import hashlib
            # the same plan, seed and speed max give the same truth log (issue 10 item 5): compare this
            report["truth_sha256"] = hashlib.sha256(truth_path.read_bytes()).hexdigest()
        if truth is not None and len(truth):
            report["legs"] = measure(plan, rep, truth, home) if "t0" in rep else {}
            label = "flown (estimate)" if attached and rep["track"] == "estimate" else "flown (truth)"
            plot(plan, rep, truth, out / "report.png", home, label)
            report["png"] = str(out / "report.png")
        (out / "report.json").write_text(json.dumps(report, indent=1, default=str))
        if rep["result"] != "completed":
            (out / "console.txt").write_text((Path(work) / "console.txt").read_text())
    print(json.dumps({k: v for k, v in report.items() if k != "statustexts"}, indent=1, default=str))
    print(f"report: {out / 'report.json'}")
    return 0 if report["result"] == "completed" else 1
