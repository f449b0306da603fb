"""One flight of the evaluation: `kestrel sitl --speed max` in lockstep, flown by a pymavlink
ground station with the harness (kestrel_tools.harness: every wait bounded in simulated and in
wall time; commands resent as ground stations resend them; the process group killed at the end
whatever happens), then measured from the plant's truth log.

The flight starts held (`--start-held`) and is driven by the simulation hold (KES_CMD_SIM_HOLD,
as the mission runner drives it): parameters, arming, takeoff and landing are sent while the
simulation stands at a sample and apply at exactly that sample, so a job gives the same truth
log bytes on every run, however loaded the machine."""

import contextlib
import io
import math
import struct
import time
import traceback
from pathlib import Path

import numpy as np

from ..harness import Sitl, Spawner, hold
from ..mission import flying, planfile  # the mission runner's plan reading, upload and legs
from . import metrics
from .scenarios import NOMINAL, plan_path, vehicle_toml

NAN = float("nan")
ARM, TAKEOFF, LAND = 400, 22, 21
SETTLE_BEFORE_EVENT_S = 15.0  # the takeoff must have this long to settle before the event
PLOT_RATE_HZ = 50.0  # the time series kept in the result, for plots


class EventTooEarly(RuntimeError):
    """The takeoff came too late for the scenario's event (commands delayed): fly again."""


def _series(truth, t0):
    """The truth decimated to PLOT_RATE_HZ, time from t0: for the plots and campaigns."""
    t = truth["time_s"]
    step = max(1, int(round(1.0 / (PLOT_RATE_HZ * float(np.median(np.diff(t)))))))
    sig = metrics.axis_signals(truth)
    out = {"t": (t[::step] - t0).round(4).tolist()}
    for k, v in sig.items():
        out[k] = v[::step].round(5).tolist()
    out["saturated"] = metrics.saturated(truth)[::step].astype(int).tolist()
    return out


def fly(job, run_dir, instance=0, keep_log=True, attempts=2, pin="auto"):
    """Flies `job` (scenarios.Job) in run_dir, its processes placed by `kestrel sitl --pin pin`;
    returns a dict of its figures (never raises: a failed flight has ok False and the error)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    result = {"name": job.name, "scenario": job.scenario.key, "kind": job.scenario.kind, "controller": job.controller,
              "source": job.source, "seed": job.seed, "study": job.study, "gps": job.gps, "params": dict(job.params),
              "mismatch": [job.mismatch.mass, job.mismatch.inertia, job.mismatch.thrust_coefficient],
              "mismatch_label": job.mismatch.label, "ok": False}
    wall0 = time.monotonic()
    for attempt in range(1, attempts + 1):
        try:
            result.update(_fly_once(job, run_dir, instance, pin))
            result["ok"] = True
            break
        except EventTooEarly as e:
            result["error"] = str(e)
        except Exception as e:  # a failed flight is a result too: the report says why
            result["error"] = f"{type(e).__name__}: {e}"[-3000:]
            result["traceback"] = traceback.format_exc()[-3000:]
            break
    result["attempts"] = attempt
    result["wall_s"] = time.monotonic() - wall0
    if not keep_log:
        with contextlib.suppress(OSError):
            (run_dir / "truth.csv").unlink()
    return result


def _fly_once(job, run_dir, instance, pin):
    sc = job.scenario
    (run_dir / "scenario.toml").write_text(sc.toml)
    args = ["--controller", job.controller, "--seed", str(job.seed), "--scenario", str(run_dir / "scenario.toml"),
            "--duration", f"{sc.duration:g}", "--instance", str(instance), "--start-held", "--pin", pin]
    if job.source == "truth":
        args.append("--truth")
    plant = list(sc.plant_args) + list(job.plant_args)
    if not job.mismatch.is_nominal():
        (run_dir / "vehicle.toml").write_text(vehicle_toml(job.mismatch))
        # only the plant gets it: the autopilot keeps its DraganFlyer model
        plant += ["--vehicle", str(run_dir / "vehicle.toml")]
    if plant:
        args += ["--", *plant]
    spawner = Spawner(run_dir)
    console = io.StringIO()
    try:
        with contextlib.redirect_stdout(console):
            sitl = Sitl(spawner, run_dir, *args, truth_log=True)
            # beats on the wall clock, as a ground station's: they must not (and do not) change the flight
            sitl.heartbeat_wall_s = 1.0
            sitl.wait_heartbeat()
            held = hold.sim_hold(sitl, 0.0)  # --start-held: held at the second sample
            assert sitl.set_param("MIS_TAKEOFF_ALT", sc.takeoff_alt).param_value == sc.takeoff_alt
            assert sitl.set_param("COM_DISARM_PRFLT", 0.0).param_value == 0.0
            for name, value in job.params:
                # PARAM_VALUE carries a float32: compare with the value rounded to one
                echo = sitl.set_param(name, float(value)).param_value
                assert echo == struct.unpack("<f", struct.pack("<f", float(value)))[0], f"{name} refused: {echo}"
            if sc.kind == "mission":
                mission = _fly_mission(sitl, sc, held)
            else:
                t_ack, t_land = _fly_takeoff_and_event(sitl, sc, held)
            texts = list(sitl.texts)
    finally:
        with contextlib.redirect_stdout(console):
            spawner.close()
        (run_dir / "console.txt").write_text(console.getvalue())
    truth = metrics.load_truth(run_dir / "truth.csv")
    if sc.kind == "mission":
        # the autopilot's log has each item's simulated time exactly; the client's clock lags
        # the simulation at --speed max
        log = run_dir / "sitl.log"
        exact = flying.logged_reached(log.read_text(errors="replace")) if log.exists() else []
        if exact:
            mission["reached"] = exact
        out = {"t_ack": mission["t0"], "t_land": mission["t_end"], "statustexts": texts[-20:],
               "sim_s": float(truth["time_s"][-1])}
        out["mission"] = metrics.mission(truth, mission)
        out["series"] = _series(truth, mission["t0"])
        return out
    if sc.kind not in ("flight", "mission") and truth["time_s"][-1] < sc.duration - 0.01:
        raise RuntimeError(f"the truth log ends at {truth['time_s'][-1]:.3f} s, before {sc.duration:g} s: "
                           f"the SITL stopped early\n{sitl.proc.tail(20)}")
    mass = NOMINAL["mass"] * job.mismatch.mass
    b = NOMINAL["thrust_coefficient"] * job.mismatch.thrust_coefficient
    out = {"t_ack": t_ack, "t_land": t_land, "statustexts": texts[-20:],
           "sim_s": float(truth["time_s"][-1])}
    if sc.kind == "flight":
        out["flight"] = metrics.flight(truth, t_ack, t_land, sc.takeoff_alt)
        out["series"] = _series(truth, t_ack)
    elif sc.kind == "hold":
        out["hold"] = metrics.hold(truth, sc.event_time, sc.duration)
        out["series"] = _series(truth, sc.event_time)
    else:
        axes, run = metrics.response(truth, sc.event_time, sc.duration, sc.kind, mass, b)
        out["axes"], out["run"] = axes, run
        out["series"] = _series(truth, sc.event_time)
    return out


def _step(sitl):
    """Moves a held simulation on to the k-th next chance (a hold every HOLD_STEP_S s)."""
    return lambda k: hold.sim_hold(sitl, k * hold.HOLD_STEP_S, sim_s=hold.HOLD_STEP_S)


def _fly_takeoff_and_event(sitl, sc, held):
    """From a hold: arm at the first chance the autopilot accepts, take off at that sample, and
    fly the scenario to its end (S5: hold 36 s on, land there, hold on the disarm; the others:
    run free until the plant's --duration ends the SITL). Returns the takeoff's and the
    landing's simulated times (NaN: no landing), exact: the samples the commands applied at."""
    step, k = _step(sitl), 0
    while sitl.command(ARM, 1) != 0:
        k += 1
        if k * hold.HOLD_STEP_S > hold.READY_LIMIT_S:
            raise RuntimeError(f"not ready to arm within {hold.READY_LIMIT_S:g} s: " + "; ".join(sitl.texts[-3:]))
        held = step(k)
    assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0, "takeoff refused"
    t_ack = held
    t_land = math.nan
    if sc.kind == "flight":
        t_land = hold.sim_hold(sitl, t_ack + 36.0, sim_s=36.0)
        assert sitl.command(LAND) == 0, "land refused"
        end = hold.sim_hold(sitl, t_land + 40.0, hold.HOLD_ON_DISARMED, sim_s=40.0)
        if end >= t_land + 40.0 - 1e-3:
            raise RuntimeError("not disarmed within 40 s of the landing: " + "; ".join(sitl.texts[-3:]))
    else:
        if t_ack + SETTLE_BEFORE_EVENT_S > sc.event_time:
            raise EventTooEarly(f"takeoff at {t_ack:.2f} s: too late for the event at {sc.event_time:g} s")
        hold.sim_hold(sitl, -1.0)  # run free: the plant's --duration ends both processes
        # wait for that, bounded in wall time (the truth log then says whether the whole
        # record was flown)
        deadline = time.monotonic() + sitl.wall_bound(sc.duration - t_ack + 5.0)
        while sitl.proc.proc.poll() is None:
            if time.monotonic() > deadline:
                sitl.fail("the end of the record", 0, deadline, f"not at {sc.duration:g} s of simulated time")
            sitl.m.select(0.05)
            while (msg := sitl.m.recv_msg()) is not None:
                sitl._note(msg)
    return t_ack, t_land


def _fly_mission(sitl, sc, held):
    """S6, from a hold, as the mission runner flies its own SITL (`fly_held`). Returns the plan,
    the (seq, simulated s) of each MISSION_ITEM_REACHED, the arming and end times and the
    battery's charge drawn."""
    plan, _ = planfile.shifted(planfile.load(plan_path(sc)), planfile.PLANT_HOME)
    flown = flying.fly_held(sitl, plan, held)
    b0, b1 = flown["battery"]
    volts = [v / 1000.0 for b in (b0, b1) for v in b.voltages[:1] if 0 < v < 65535]
    mah = b1.current_consumed - max(b0.current_consumed, 0) if b1.current_consumed >= 0 else math.nan
    return {"plan": plan, "reached": flown["reached"], "t0": flown["t0"], "t_end": flown["t_end"], "mAh": float(mah),
            "volts": sum(volts) / len(volts) if volts else math.nan,
            "corners": [k for k, it in enumerate(plan["items"]) if it["command"] == planfile.WAYPOINT]}
