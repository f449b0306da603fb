#!/usr/bin/env python3
"""Fly a QGroundControl `.plan` (or a `QGC WPL 110` waypoint file) on the Kestrel SITL and report
how well it went: duration (simulated), each item reached and when, maximum and RMS cross-track
error of each leg from the plant's truth log, energy drawn, result; a JSON report and a PNG (the
flown track over the plan, top view, and the altitude profile).

    tools/run_mission.py FILE [--speed max|N] [--seed N] [--controller pid|lqr] [--out DIR] [--instance N]

Why a Python tool and not `kestrel mission`: the report needs matplotlib for its picture and
reuses the test harness (tests/python/sitl.py: `kestrel sitl` on free ports, every wait bounded
in simulated time and in wall time, commands resent as ground stations resend them, the process
group killed whatever happens) -- the same code the tests fly with, so the runner and the tests
cannot drift apart; a Rust subcommand would have to reimplement both.

The runner always starts its own `kestrel sitl` (target/release/kestrel, KESTREL_BIN_DIR
overrides) in a temporary folder with its own --log-dir and --truth-log. The plant has no
command-line flag for its home (only the sensor TOML), so when the plan's plannedHomePosition
differs from the plant's home the plan's items, fence and rally points are shifted by that
offset (plan home -> vehicle home, north/east metres kept); the report says so.

Deterministic: the runner schedules everything in simulated time. It starts the SITL with
--start-held and drives the control loop's hold, KES_CMD_SIM_HOLD (MAV_CMD_USER_1, see
docs/PORTS-AND-MESSAGES.md): it sets the parameters and uploads the lists while the simulation
stands at its second sample, then advances it in steps of HOLD_STEP_S, trying to arm at each hold
(the control loop answers from its state at exactly that sample), arms and starts the mission at
a hold, releases it with a hold on the end of the mission (disarmed, or the mission complete) or
the time budget, and stops the SITL while it is held there. So a plan flown twice with the same
seed gives the same truth log, byte for byte (the report's truth_sha256), at any --speed.

Exit status 0 only if the mission completed.
"""

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python"))
sys.path.insert(0, str(ROOT / "tools"))
os.environ.setdefault("MAVLINK20", "1")

NAN = float("nan")
EARTH_R = 6_371_000.0
PLANT_HOME = (47.397742, 8.545594, 488.0)  # the plant's home (README, sensor table): the truth log's origin
MISSION, FENCE, RALLY = 0, 1, 2
# MAV_CMD
WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, RETURN, LAND, TAKEOFF = 16, 17, 18, 19, 20, 21, 22
DO_JUMP = 177
POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT, RALLY_POINT = 5001, 5002, 5003, 5004, 5100
POSITIONAL = {WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, LAND, TAKEOFF}
# MAV_FRAME
GLOBAL, FRAME_MISSION, REL, GLOBAL_INT, REL_INT = 0, 2, 3, 5, 6
GLOBAL_FRAMES = {GLOBAL, REL, GLOBAL_INT, REL_INT, 10, 11}
ARM, DO_SET_MODE = 400, 176
COMPLETE = 5  # MISSION_STATE
KES_CMD_SIM_HOLD = 31010  # MAV_CMD_USER_1: param1 hold at this simulated time (s; < 0 run free), param2 events
HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE = 1, 2
HOLD_STEP_S = 0.5  # the steps in which the runner advances the held simulation until it arms
READY_LIMIT_S = 60.0  # ready to arm within this much simulated time, or fail
ACCEPTED, IN_PROGRESS, CANCELLED = 0, 5, 6  # MAV_RESULT


# --- reading plans (pure functions) ----------------------------------------------------------------

def _f(v):
    return NAN if v is None else float(v)


def make_item(command, frame, params, autocontinue=True, jump_id=0):
    """One mission item: command, frame, p (4 params), lat, lon (degrees; NaN/0 for DO items), z."""
    p = [_f(v) for v in (list(params) + [None] * 7)[:7]]
    return dict(command=int(command), frame=int(frame), p=p[:4], lat=p[4], lon=p[5], z=p[6],
                autocontinue=bool(autocontinue), jump_id=int(jump_id))


def parse_plan_json(data):
    """A QGroundControl .plan (its JSON, parsed): dict(home, items, fence, rally)."""
    mission = data.get("mission", {})
    home = mission.get("plannedHomePosition") or [NAN, NAN, NAN]
    items = []
    for it in mission.get("items", []):
        if it.get("type", "SimpleItem") != "SimpleItem":
            raise ValueError(f"unsupported plan item type {it.get('type')!r} (only SimpleItem)")
        items.append(make_item(it["command"], it.get("frame", REL), it.get("params", []),
                               it.get("autoContinue", True), it.get("doJumpId", 0)))
    # QGC writes a DO_JUMP's target as the target's doJumpId; PX4 numbers items by sequence
    ids = {it["jump_id"]: k for k, it in enumerate(items) if it["jump_id"]}
    for it in items:
        if it["command"] == DO_JUMP and ids and int(it["p"][0]) in ids:
            it["p"][0] = float(ids[int(it["p"][0])])
    fence = []
    gf = data.get("geoFence", {}) or {}
    for poly in gf.get("polygons", []):
        pts = poly.get("polygon", [])
        cmd = POLY_IN if poly.get("inclusion", True) else POLY_OUT
        for lat, lon in pts:
            fence.append(make_item(cmd, GLOBAL, [len(pts), 0, 0, 0, lat, lon, 0]))
    for circ in gf.get("circles", []):
        c = circ.get("circle", circ)
        cmd = CIRCLE_IN if circ.get("inclusion", True) else CIRCLE_OUT
        fence.append(make_item(cmd, GLOBAL, [c["radius"], 0, 0, 0, c["center"][0], c["center"][1], 0]))
    rally = [make_item(RALLY_POINT, REL, [0, 0, 0, 0, p[0], p[1], p[2] if len(p) > 2 else 0])
             for p in (data.get("rallyPoints", {}) or {}).get("points", [])]
    return dict(home=[_f(v) for v in home], items=items, fence=fence, rally=rally)


def parse_wpl(text):
    """A `QGC WPL 110` file: line 0 (after the header) is home, skipped (PX4 numbers no home), so
    each item's number, and a DO_JUMP's target, is one less than in the file."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("QGC WPL"):
        raise ValueError("not a QGC WPL file (no 'QGC WPL 110' header)")
    home, items = [NAN, NAN, NAN], []
    for ln in lines[1:]:
        f = ln.split("\t") if "\t" in ln else ln.split()
        if len(f) < 12:
            raise ValueError(f"short WPL line: {ln!r}")
        seq, current, frame, command = int(f[0]), int(f[1]), int(f[2]), int(f[3])
        vals = [float(v) for v in f[4:11]]
        if seq == 0:
            home = [vals[4], vals[5], vals[6]]
            continue
        it = make_item(command, frame, vals, int(f[11]) != 0)
        if command == DO_JUMP:
            it["p"][0] -= 1  # a WPL jump target counts the home line; PX4's numbering has none
        items.append(it)
    return dict(home=home, items=items, fence=[], rally=[])


def load(path):
    path = Path(path)
    text = path.read_text()
    if text.lstrip().startswith("QGC WPL"):
        return parse_wpl(text)
    return parse_plan_json(json.loads(text))


def ne_between(lat0, lon0, lat1, lon1):
    return (math.radians(lat1 - lat0) * EARTH_R, math.radians(lon1 - lon0) * EARTH_R * math.cos(math.radians(lat0)))


def offset(lat, lon, north, east):
    return (lat + math.degrees(north / EARTH_R), lon + math.degrees(east / (EARTH_R * math.cos(math.radians(lat)))))


def shifted(plan, home):
    """The plan moved so that its home is `home` (lat, lon): each point keeps its north/east
    metres from the plan's home. Returns (plan, the offset in metres or None)."""
    ph = plan["home"]
    if any(math.isnan(v) for v in ph[:2]) or ne_between(ph[0], ph[1], home[0], home[1]) == (0.0, 0.0):
        return plan, None
    off = ne_between(ph[0], ph[1], home[0], home[1])

    def move(it):
        if it["frame"] not in GLOBAL_FRAMES or math.isnan(it["lat"]) or (it["lat"] == 0 and it["lon"] == 0):
            return dict(it)
        n, e = ne_between(ph[0], ph[1], it["lat"], it["lon"])
        lat, lon = offset(home[0], home[1], n, e)
        z = it["z"]
        if it["frame"] in (GLOBAL, GLOBAL_INT) and not math.isnan(ph[2]):
            z = z - ph[2] + home[2]
        return dict(it, lat=lat, lon=lon, z=z)

    out = dict(plan, home=[home[0], home[1], home[2]],
               items=[move(i) for i in plan["items"]], fence=[move(i) for i in plan["fence"]],
               rally=[move(i) for i in plan["rally"]])
    return out, off


def legs_ne(plan, home):
    """Each item's north/east (metres from home) or None for DO items."""
    out = []
    for it in plan["items"]:
        if it["command"] in POSITIONAL and it["frame"] in GLOBAL_FRAMES and not math.isnan(it["lat"]) \
                and not (it["lat"] == 0 and it["lon"] == 0):
            out.append(ne_between(home[0], home[1], it["lat"], it["lon"]))
        elif it["command"] in (TAKEOFF, LAND):
            out.append(None)  # here (NaN lat/lon): filled in from the flight
        else:
            out.append(None)
    return out


# --- flying -------------------------------------------------------------------------------------

def upload(c, items, kind):
    """MISSION_COUNT, then MISSION_ITEM_INT for each MISSION_REQUEST(_INT); the MISSION_ACK type."""
    if not items and kind != MISSION:
        return 0
    c.m.mav.mission_count_send(c.target_system, 1, len(items), kind)
    while True:
        msg = c.wait(f"MISSION_REQUEST or MISSION_ACK (type {kind})",
                     lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                     and m.mission_type == kind, wall_s=15.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        i = items[msg.seq]
        glob = i["frame"] in GLOBAL_FRAMES and not math.isnan(i["lat"])
        x, y = (round(i["lat"] * 1e7), round(i["lon"] * 1e7)) if glob else (0, 0)
        z = 0.0 if i["frame"] == FRAME_MISSION or math.isnan(i["z"]) else i["z"]
        c.m.mav.mission_item_int_send(c.target_system, 1, msg.seq, i["frame"], i["command"], 0,
                                      int(i["autocontinue"]), *i["p"], x, y, z, kind)


def sim_hold(c, at_s, events=0, sim_s=30.0):
    """KES_CMD_SIM_HOLD(at_s, events) and its final COMMAND_ACK (IN_PROGRESS first while the
    simulation runs there): the simulated time the loop holds at, s. Resent as a ground station
    resends (confirmation counting up); the loop never holds twice for one request."""
    match = lambda m: m.get_type() == "COMMAND_ACK" and m.command == KES_CMD_SIM_HOLD
    for confirmation in range(5):
        c.m.mav.command_long_send(c.target_system, c.target_component, KES_CMD_SIM_HOLD, confirmation,
                                  float(at_s), float(events), 0, 0, 0, 0, 0)
        ack = c.wait("", match, wall_s=1.0, fail=False)
        if ack is not None:
            break
    else:
        raise RuntimeError(f"no answer to KES_CMD_SIM_HOLD({at_s}, {events})")
    if ack.result == IN_PROGRESS:
        ack = c.wait(f"the hold at {at_s} s (events {events})", lambda m: match(m) and m.result != IN_PROGRESS,
                     sim_s=sim_s + 5.0)
    if ack.result != ACCEPTED:
        raise RuntimeError(f"KES_CMD_SIM_HOLD({at_s}, {events}) answered {ack.result}")
    return ack.result_param2 / 1000.0


def logged_reached(log_text):
    """(seq, simulated time) of each `Mission item N reached` in the autopilot's log: exact, where
    MISSION_ITEM_REACHED carries no time (the client's clock lags the simulation at --speed max)."""
    import re
    return [(int(m.group(2)), float(m.group(1)))
            for m in re.finditer(r"\[\s*([0-9.]+) s\] Mission item (\d+) reached", log_text)]


def sim_budget(plan, ne):
    pts = [p for p in ne if p is not None]
    length = sum(math.dist(a, b) for a, b in zip([(0.0, 0.0)] + pts, pts + [(0.0, 0.0)]))
    repeats = 1 + sum(max(0, i["p"][1]) for i in plan["items"] if i["command"] == DO_JUMP and not math.isnan(i["p"][1]))
    holds = sum(i["p"][0] for i in plan["items"] if i["command"] in (WAYPOINT, LOITER_TIME) and not math.isnan(i["p"][0]))
    return 120.0 + repeats * (length / 1.5 + holds + 10.0 * len(plan["items"]))


def fly(plan, args, work):
    from evaluation.flight import Spawner
    from sitl import Sitl

    spawner = Spawner(work)
    console = io.StringIO()
    rep = dict(reached=[], result="failed")
    try:
        with contextlib.redirect_stdout(console):
            extra = ["--controller", args.controller, "--seed", str(args.seed)]
            kw = {} if args.instance is None else {"instance": args.instance}
            sitl = Sitl(spawner, work, *extra, "--start-held", speed=args.speed, truth_log=True, **kw)
            sitl.heartbeat_wall_s = 1.0  # as a ground station beats (on the wall clock): it must not change the flight
            sitl.wait_heartbeat()
            held = sim_hold(sitl, 0.0)  # --start-held: held at the second sample already
            sitl.set_params(COM_DISARM_PRFLT=0.0)
        ne = legs_ne(plan, PLANT_HOME)
        for kind, name in ((MISSION, "items"), (FENCE, "fence"), (RALLY, "rally")):
            if plan[name] or kind == MISSION:
                with contextlib.redirect_stdout(console):
                    result = upload(sitl, plan[name], kind)
                if result != 0:
                    raise RuntimeError(f"upload of the {name} refused: MAV_MISSION_RESULT {result}")
        reached, state = [], {"seen_reached": set()}
        from tqdm import tqdm
        total = len(plan["items"])
        bar = tqdm(total=total, desc="items reached", unit="item", file=sys.stderr)

        def watch(m):
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append((m.seq, sitl.sim_ms / 1000.0))
                if m.seq not in state["seen_reached"]:
                    state["seen_reached"].add(m.seq)
                    bar.update(1)

        sitl.watchers.append(watch)
        holds = [held]
        with contextlib.redirect_stdout(console):
            b0 = sitl.fresh(147, "BATTERY_STATUS")
            # on to the first hold at which the autopilot takes AUTO.MISSION and arms (it answers
            # from its state at that sample)
            k, mission_mode = 0, False
            while not (mission_mode := mission_mode or sitl.command(DO_SET_MODE, 1, 4, 4) == ACCEPTED) \
                    or sitl.command(ARM, 1) != ACCEPTED:
                k += 1
                if k * HOLD_STEP_S > READY_LIMIT_S:
                    raise RuntimeError(f"not ready to arm within {READY_LIMIT_S:g} s: " + "; ".join(sitl.texts[-3:]))
                held = sim_hold(sitl, k * HOLD_STEP_S, sim_s=HOLD_STEP_S)
            holds.append(held)
            t0 = held
            last_nav = max((k for k, p in enumerate(plan["items"]) if plan["items"][k]["command"] in POSITIONAL | {RETURN}),
                           default=total - 1)
            ends_landed = plan["items"] and plan["items"][last_nav]["command"] in (LAND, RETURN)
            # run to the end of the mission: landed and disarmed, or (ending in the air) the last item done
            events = HOLD_ON_DISARMED if ends_landed else HOLD_ON_DISARMED | HOLD_ON_MISSION_COMPLETE
            budget = sim_budget(plan, ne)
            t_end = sim_hold(sitl, t0 + budget, events, sim_s=budget)
            holds.append(t_end)
            if t_end >= t0 + budget - 1e-3:
                raise RuntimeError(f"the mission did not end within {budget:.0f} s of simulated time")
            b1 = sitl.fresh(147, "BATTERY_STATUS")
        bar.close()
        rep.update(t0=t0, t_end=t_end, duration_s=round(t_end - t0, 3), reached=reached, holds=holds,
                   texts=list(sitl.texts[-30:]), battery=[b0, b1])
        rep["result"] = "completed"
    except Exception as e:
        rep["error"] = f"{type(e).__name__}: {e}"[-3000:]
    finally:
        # stopped while held at the end: the truth log ends at that sample
        with contextlib.redirect_stdout(console):
            spawner.close()
        (Path(work) / "console.txt").write_text(console.getvalue())
    log = Path(work) / "sitl.log"
    exact = logged_reached(log.read_text(errors="replace")) if log.exists() else []
    if exact and "t0" in rep:
        rep["reached"] = exact
    return rep


# --- measuring ----------------------------------------------------------------------------------

def load_truth(path):
    import numpy as np
    data = np.genfromtxt(path, delimiter=",", names=True)
    return data


def seg_dist(p, a, b):
    import numpy as np
    a, b = np.asarray(a), np.asarray(b)
    d = b - a
    s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


def measure(plan, rep, truth):
    """Cross-track per leg: between reaching item a and reaching the next positional item b, the
    horizontal distance of the truth from the segment a-b (repeated legs of a DO_JUMP pooled)."""
    import numpy as np
    ne = legs_ne(plan, PLANT_HOME)
    t = truth["time_s"]
    xy = np.column_stack([truth["x_m"], truth["y_m"]])
    where = {}
    for seq, ts in rep["reached"]:  # where each item was (TAKEOFF / LAND with NaN: the truth there)
        if ne[seq] is None and plan["items"][seq]["command"] in (TAKEOFF, LAND):
            k = min(np.searchsorted(t, ts), len(t) - 1)
            where[seq] = tuple(xy[k])
    pos = lambda s: ne[s] if ne[s] is not None else where.get(s)
    nav = [(s, ts) for s, ts in rep["reached"] if pos(s) is not None]
    legs = {}
    for (sa, ta), (sb, tb) in zip(nav, nav[1:]):
        a, b = pos(sa), pos(sb)
        if math.dist(a, b) < 1.0:
            continue  # vertical (takeoff, landing) or a hold in place
        m = (t >= ta) & (t <= tb)
        if not m.any():
            continue
        d = seg_dist(xy[m], a, b)
        leg = legs.setdefault(f"{sa}->{sb}", dict(start=[round(v, 3) for v in a], end=[round(v, 3) for v in b], d=[]))
        leg["d"].extend(d.tolist())
    out = {}
    for k, leg in legs.items():
        d = np.asarray(leg.pop("d"))
        out[k] = dict(leg, max_m=round(float(d.max()), 3), rms_m=round(float(np.sqrt((d * d).mean())), 3), samples=len(d))
    return out


def plot(plan, rep, truth, png):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ne = legs_ne(plan, PLANT_HOME)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5))
    ax.plot(truth["y_m"], truth["x_m"], lw=1.0, label="flown (truth)")
    pts = [(k, p) for k, p in enumerate(ne) if p is not None]
    if pts:
        ax.plot([p[1] for _, p in pts], [p[0] for _, p in pts], "o--", color="C3", ms=5, lw=0.8, label="plan")
        for k, p in pts:
            ax.annotate(str(k), (p[1], p[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    poly = [ne_between(PLANT_HOME[0], PLANT_HOME[1], i["lat"], i["lon"]) for i in plan["fence"] if i["command"] == POLY_IN]
    if poly:
        poly.append(poly[0])
        ax.plot([p[1] for p in poly], [p[0] for p in poly], color="C2", lw=1.0, label="fence (inclusion)")
    ax.plot([0], [0], "k^", label="home")
    ax.set_xlabel("east (m)"), ax.set_ylabel("north (m)"), ax.set_aspect("equal", "datalim")
    ax.set_title("top view"), ax.legend(fontsize=8), ax.grid(alpha=0.3)
    bx.plot(truth["time_s"], -truth["z_m"], lw=1.0)
    for seq, ts in rep.get("reached", []):
        bx.axvline(ts, color="0.8", lw=0.6)
    bx.set_xlabel("simulated time (s)"), bx.set_ylabel("altitude above home (m)"), bx.set_title("altitude profile")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--speed", default="max")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--controller", choices=["pid", "lqr"], default="pid")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--instance", type=int)
    args = ap.parse_args(argv)
    src = Path(args.file)
    plan0 = load(src)
    plan, off = shifted(plan0, PLANT_HOME)
    out = args.out or Path("runs") / src.stem
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="run_mission_") as work:
        rep = fly(plan, args, Path(work))
        truth_path = Path(work) / "truth.csv"
        truth = load_truth(truth_path) if truth_path.exists() and truth_path.stat().st_size > 0 else None
        report = dict(plan=str(src), speed=args.speed, seed=args.seed, controller=args.controller,
                      result=rep["result"], error=rep.get("error"), wall_s=round(time.monotonic() - wall0, 2),
                      home=list(PLANT_HOME), plan_home=plan0["home"],
                      shifted_m=None if off is None else [round(off[0], 3), round(off[1], 3)],
                      items=len(plan["items"]), fence_items=len(plan["fence"]), rally_points=len(plan["rally"]))
        if off is not None:
            report["note"] = (f"the plan's home differs from the plant's (no home flag on firmware-sim): items "
                              f"shifted {off[0]:.1f} m north, {off[1]:.1f} m east")
        if "t0" in rep:
            report["duration_s"] = rep["duration_s"]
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
        if truth is not None:
            import hashlib
            # the same plan, seed and speed max give the same truth log (issue 10 item 5): compare this
            report["truth_sha256"] = hashlib.sha256(truth_path.read_bytes()).hexdigest()
        if truth is not None and len(truth):
            report["legs"] = measure(plan, rep, truth) if "t0" in rep else {}
            plot(plan, rep, truth, out / "report.png")
            report["png"] = str(out / "report.png")
        (out / "report.json").write_text(json.dumps(report, indent=1, default=str))
        if rep["result"] != "completed":
            (out / "console.txt").write_text((Path(work) / "console.txt").read_text())
    print(json.dumps({k: v for k, v in report.items() if k != "statustexts"}, indent=1, default=str))
    print(f"report: {out / 'report.json'}")
    return 0 if report["result"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
