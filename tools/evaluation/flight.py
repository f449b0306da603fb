"""One flight of the evaluation: `kestrel sitl --speed max` in lockstep, flown by a pymavlink
ground station with the harness of tests/python/sitl.py (every wait bounded in simulated and in
wall time; commands resent as ground stations resend them; the process group killed at the end
whatever happens), then measured from the plant's truth log."""

import contextlib
import io
import math
import os
import struct
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "python"))
sys.path.insert(0, str(ROOT / "tools"))  # run_mission: the mission runner's plan reading, upload and legs
os.environ.setdefault("MAVLINK20", "1")

from conftest import Process  # noqa: E402
from sitl import Sitl  # noqa: E402

from . import metrics  # noqa: E402
from .scenarios import NOMINAL, vehicle_toml  # noqa: E402

NAN = float("nan")
ARM, TAKEOFF, LAND = 400, 22, 21
BATTERY_STATUS = 147
SETTLE_BEFORE_EVENT_S = 15.0  # the takeoff must have this long to settle before the event
PLOT_RATE_HZ = 50.0  # the time series kept in the result, for plots


class Spawner:
    """What tests/python/conftest.py's `spawn` fixture is, outside pytest: processes started in
    their own group with PR_SET_PDEATHSIG, stopped (SIGINT, then SIGKILL) by close()."""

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


def fly(job, run_dir, instance=0, keep_log=True, attempts=2):
    """Flies `job` (scenarios.Job) in run_dir; returns a dict of its figures (never raises: a
    failed flight has ok False and the error)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    result = {"name": job.name, "scenario": job.scenario.key, "kind": job.scenario.kind, "controller": job.controller,
              "source": job.source, "seed": job.seed, "study": job.study, "gps": job.gps, "params": dict(job.params),
              "mismatch": [job.mismatch.mass, job.mismatch.inertia, job.mismatch.thrust_coefficient],
              "mismatch_label": job.mismatch.label, "ok": False}
    wall0 = time.monotonic()
    for attempt in range(1, attempts + 1):
        try:
            result.update(_fly_once(job, run_dir, instance))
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


def _fly_once(job, run_dir, instance):
    sc = job.scenario
    (run_dir / "scenario.toml").write_text(sc.toml)
    args = ["--controller", job.controller, "--seed", str(job.seed), "--scenario", str(run_dir / "scenario.toml"),
            "--duration", f"{sc.duration:g}", "--instance", str(instance)]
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
            sitl.wait_ready(sim_limit_s=40)
            assert sitl.set_param("MIS_TAKEOFF_ALT", sc.takeoff_alt).param_value == sc.takeoff_alt
            assert sitl.set_param("COM_DISARM_PRFLT", 0.0).param_value == 0.0
            for name, value in job.params:
                # PARAM_VALUE carries a float32: compare with the value rounded to one
                echo = sitl.set_param(name, float(value)).param_value
                assert echo == struct.unpack("<f", struct.pack("<f", float(value)))[0], f"{name} refused: {echo}"
            if sc.kind == "mission":
                mission = _fly_mission(sitl, sc)
            else:
                t_ack, t_land = _fly_takeoff_and_event(sitl, sc)
            texts = list(sitl.texts)
    finally:
        with contextlib.redirect_stdout(console):
            spawner.close()
        (run_dir / "console.txt").write_text(console.getvalue())
    truth = metrics.load_truth(run_dir / "truth.csv")
    if sc.kind == "mission":
        import run_mission

        # the autopilot's log has each item's simulated time exactly; the client's clock lags
        # the simulation at --speed max
        log = run_dir / "sitl.log"
        exact = run_mission.logged_reached(log.read_text(errors="replace")) if log.exists() else []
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


def _fly_takeoff_and_event(sitl, sc):
    """Arm, take off and fly the scenario to its end (S5: land and disarm; the others: until the
    plant's --duration ends the SITL). Returns the takeoff ACK's and the LAND ACK's simulated
    times (NaN: no landing)."""
    assert sitl.command(ARM, 1) == 0, "arming refused"
    assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0, "takeoff refused"
    t_ack = sitl.sim_ms / 1000.0
    t_land = math.nan
    if sc.kind == "flight":
        sitl.wait_until(t_ack + 36.0)
        assert sitl.command(LAND) == 0, "land refused"
        t_land = sitl.sim_ms / 1000.0
        sitl.wait_disarmed(40.0)
    else:
        if t_ack + SETTLE_BEFORE_EVENT_S > sc.event_time:
            raise EventTooEarly(f"takeoff ACK at {t_ack:.2f} s: too late for the event at {sc.event_time:g} s")
        # the plant's --duration ends both processes: wait for that, bounded in wall
        # time (the truth log then says whether the whole record was flown)
        deadline = time.monotonic() + sitl.wall_bound(sc.duration - sitl.sim_ms / 1000.0 + 5.0)
        while sitl.proc.proc.poll() is None:
            if time.monotonic() > deadline:
                sitl.fail("the end of the record", 0, deadline, f"not at {sc.duration:g} s of simulated time")
            sitl.m.select(0.05)
            while (msg := sitl.m.recv_msg()) is not None:
                sitl._note(msg)
    return t_ack, t_land


def _fly_mission(sitl, sc):
    """S6: upload the plan (the mission runner's upload), AUTO.MISSION, arm, wait until the last
    positional item is reached and the vehicle disarmed (bounded by the runner's budget for the
    plan). Returns the plan, the (seq, simulated s) of each MISSION_ITEM_REACHED, the arming and
    end times and the battery's charge drawn."""
    import run_mission as rm

    plan, _ = rm.shifted(rm.load(ROOT / sc.plan), rm.PLANT_HOME)
    for kind, name in ((rm.MISSION, "items"), (rm.FENCE, "fence"), (rm.RALLY, "rally")):
        if plan[name] or kind == rm.MISSION:
            result = rm.upload(sitl, plan[name], kind)
            assert result == 0, f"upload of the {name} refused: MAV_MISSION_RESULT {result}"
    reached, state = [], {"armed": False, "disarmed": False}

    def watch(m):
        t = m.get_type()
        if t == "MISSION_ITEM_REACHED":
            reached.append((int(m.seq), sitl.sim_ms / 1000.0))
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != 6:
            armed = bool(m.base_mode & 128)
            state["disarmed"] = state["disarmed"] or (state["armed"] and not armed)
            state["armed"] = state["armed"] or armed

    sitl.watchers.append(watch)
    b0 = sitl.fresh(BATTERY_STATUS, "BATTERY_STATUS")
    assert sitl.set_mode("AUTO.MISSION") is not None, "AUTO.MISSION refused: " + "; ".join(sitl.texts[-3:])
    assert sitl.command(ARM, 1) == 0, "arming refused: " + "; ".join(sitl.texts[-3:])
    t0 = sitl.sim_ms / 1000.0
    items = plan["items"]
    last_nav = max(k for k, it in enumerate(items) if it["command"] in rm.POSITIONAL | {rm.RETURN})
    budget = rm.sim_budget(plan, rm.legs_ne(plan, rm.PLANT_HOME))
    sitl.wait("the end of the mission (the last item reached, disarmed)",
              lambda _m: state["disarmed"] and any(s == last_nav for s, _ in reached), sim_s=budget)
    t_end = sitl.sim_ms / 1000.0
    b1 = sitl.fresh(BATTERY_STATUS, "BATTERY_STATUS")
    volts = [v / 1000.0 for b in (b0, b1) for v in b.voltages[:1] if 0 < v < 65535]
    mah = b1.current_consumed - max(b0.current_consumed, 0) if b1.current_consumed >= 0 else math.nan
    return {"plan": plan, "reached": reached, "t0": t0, "t_end": t_end, "mAh": float(mah),
            "volts": sum(volts) / len(volts) if volts else math.nan,
            "corners": [k for k, it in enumerate(items) if it["command"] == rm.WAYPOINT]}
