"""Flying a checked plan on the runner's own SITL, deterministically: the uploads, then arming in
AUTO.MISSION at a hold of the simulation and a hold on the mission's end (KES_CMD_SIM_HOLD), and
each item's simulated time from the autopilot's log."""

import contextlib
import io
import math
import sys
from pathlib import Path

from ..harness import Sitl, Spawner
from ..harness.hold import ACCEPTED, HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE, HOLD_STEP_S, READY_LIMIT_S, sim_hold
from .planfile import (ARM, DO_JUMP, DO_SET_MODE, FENCE, FRAME_MISSION, GLOBAL_FRAMES, LAND, LOITER_TIME,
                       MISSION, PLANT_HOME, POSITIONAL, RALLY, RETURN, WAYPOINT, legs_ne)


def item_xyz(i):
    """MISSION_ITEM_INT's x, y (degE7 in a global frame, NaN as 0; 0 in any other) and z (0 for
    NaN or in frame MISSION). check_plan keeps them within int32 and float32."""
    glob = i["frame"] in GLOBAL_FRAMES
    deg = lambda v: round(v * 1e7) if glob and not math.isnan(v) else 0
    z = 0.0 if i["frame"] == FRAME_MISSION or math.isnan(i["z"]) else i["z"]
    return deg(i["lat"]), deg(i["lon"]), z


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
        c.m.mav.mission_item_int_send(c.target_system, 1, msg.seq, i["frame"], i["command"], 0,
                                      int(i["autocontinue"]), *i["p"], *item_xyz(i), kind)


def arm_in_mission(c, step, last=None):
    """AUTO.MISSION, then ARM, tried until both are accepted; `step(k)` moves on to the k-th
    next chance (a hold of our own SITL, or a wait on one we attached to). Returns what the last
    step returned (`last` if none was needed)."""
    k, mission_mode = 0, False
    while not (mission_mode := mission_mode or c.command(DO_SET_MODE, 1, 4, 4) == ACCEPTED) \
            or c.command(ARM, 1) != ACCEPTED:
        k += 1
        if k * HOLD_STEP_S > READY_LIMIT_S:
            raise RuntimeError(f"not ready to arm within {READY_LIMIT_S:g} s: " + "; ".join(c.texts[-3:]))
        last = step(k)
    return last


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


def fly_held(sitl, plan, held, on_reached=lambda seq: None):
    """A plan flown on our own SITL, held at `held` s: the uploads, then AUTO.MISSION and ARM at
    the first hold (every HOLD_STEP_S) at which the autopilot takes both (it answers from its
    state at that sample), then a hold on the end: disarmed, or, for a mission that ends in the
    air, the last item done; bounded by the plan's budget of simulated time. Returns the arming
    and end times, every hold, each MISSION_ITEM_REACHED as (seq, client's simulated s), and the
    BATTERY_STATUS before and after."""
    for kind, name in ((MISSION, "items"), (FENCE, "fence"), (RALLY, "rally")):
        if plan[name] or kind == MISSION:
            result = upload(sitl, plan[name], kind)
            if result != 0:
                raise RuntimeError(f"upload of the {name} refused: MAV_MISSION_RESULT {result}")
    reached = []

    def watch(m):
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.append((m.seq, sitl.sim_ms / 1000.0))
            on_reached(m.seq)

    sitl.watchers.append(watch)
    holds = [held]
    b0 = sitl.fresh(147, "BATTERY_STATUS")
    t0 = arm_in_mission(sitl, lambda k: sim_hold(sitl, k * HOLD_STEP_S, sim_s=HOLD_STEP_S), held)
    holds.append(t0)
    items = plan["items"]
    last_nav = max((k for k, it in enumerate(items) if it["command"] in POSITIONAL | {RETURN}), default=len(items) - 1)
    ends_landed = bool(items) and items[last_nav]["command"] in (LAND, RETURN)
    events = HOLD_ON_DISARMED if ends_landed else HOLD_ON_DISARMED | HOLD_ON_MISSION_COMPLETE
    budget = sim_budget(plan, legs_ne(plan, PLANT_HOME))
    t_end = sim_hold(sitl, t0 + budget, events, sim_s=budget)
    holds.append(t_end)
    if t_end >= t0 + budget - 1e-3:
        raise RuntimeError(f"the mission did not end within {budget:.0f} s of simulated time")
    b1 = sitl.fresh(147, "BATTERY_STATUS")
    return {"t0": t0, "t_end": t_end, "holds": holds, "reached": reached, "battery": [b0, b1]}


def fly(plan, args, work):
    spawner = Spawner(work)
    console = io.StringIO()
    rep = dict(reached=[], result="failed")
    try:
        with contextlib.redirect_stdout(console):
            extra = ["--controller", args.controller, "--seed", str(args.seed), "--hil-transport", args.hil_transport]
            kw = {} if args.instance is None else {"instance": args.instance}
            sitl = Sitl(spawner, work, *extra, "--start-held", speed=args.speed, truth_log=True, **kw)
            sitl.heartbeat_wall_s = 1.0  # as a ground station beats (on the wall clock): it must not change the flight
            sitl.wait_heartbeat()
            held = sim_hold(sitl, 0.0)  # --start-held: held at the second sample already
            sitl.set_params(COM_DISARM_PRFLT=0.0)
        from tqdm import tqdm
        bar = tqdm(total=len(plan["items"]), desc="items reached", unit="item", file=sys.stderr)
        seen = set()

        def on_reached(seq):
            if seq not in seen:
                seen.add(seq)
                bar.update(1)

        with contextlib.redirect_stdout(console):
            flown = fly_held(sitl, plan, held, on_reached)
        bar.close()
        t0, t_end = flown["t0"], flown["t_end"]
        rep.update(t0=t0, t_end=t_end, duration_s=round(t_end - t0, 3), reached=flown["reached"], holds=flown["holds"],
                   texts=list(sitl.texts[-30:]), battery=flown["battery"])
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
