#!/usr/bin/env python3
"""S4 split in two: how much of the position-hold error is the estimate's (the GPS receiver's drift
since takeoff) and how much the controller's.

    kestrel-gps-drift --controller pid --seeds 1,2,3
    kestrel-gps-drift --campaign-draws 8 [--mismatch]

Each seed flies S4 (5 m/s wind, Dryden turbulence, the plant's default receiver GPS error) on the
estimator at `--speed 20`, where the telemetry is not decimated much, with LOCAL_POSITION_NED (the
autopilot's estimate) asked at 20 Hz. Over the hold window it prints, per flight, as JSON:

- truth_rms_from_takeoff: S4's figure (kestrel_tools.evaluation.metrics.hold), the truth's horizontal RMS
  distance from where it lifted off;
- est_drift_rms: the RMS change of the estimate's error (estimate − truth) since liftoff: where the
  estimate's frame has moved to under the vehicle;
- est_vs_setpoint_rms: the estimate's RMS distance from the hold point in its own frame (the
  liftoff point as the estimate saw it): what the controller leaves;
- spread_rms: the truth's spread about its own mean point over the window.

When truth_rms_from_takeoff ≈ est_drift_rms and est_vs_setpoint_rms is small, the hold error is the
estimate's. `--campaign-draws N` flies the seeds of `kestrel-evaluate --campaign N`'s draws (nominal
plant; with `--mismatch`, each draw's plant mismatch too).
"""

import argparse
import contextlib
import io
import json
import random
import sys
from pathlib import Path

import numpy as np

from ..harness import Sitl, Spawner
from . import metrics, scenarios
from .flight import ARM, NAN, TAKEOFF

SET_MESSAGE_INTERVAL, LOCAL_POSITION_NED = 511, 32


def split(truth, estimate, t0, t_end):
    """The figures above from the truth log and the estimate's (t, x, y) rows: pure."""
    t = truth["time_s"]
    e = np.asarray(estimate, dtype=float)
    hold = metrics.hold(truth, t0, t_end)
    ex = e[:, 1] - np.interp(e[:, 0], t, truth["x_m"])
    ey = e[:, 2] - np.interp(e[:, 0], t, truth["y_m"])
    on_ground = np.nonzero(truth["landed"] > 0)[0]
    before = on_ground[on_ground < np.searchsorted(t, t0)]
    liftoff = float(t[before[-1]] if before.size else t[0])
    k = min(int(np.searchsorted(e[:, 0], liftoff)), len(e) - 1)
    win = (e[:, 0] >= t0) & (e[:, 0] <= t_end)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if np.size(v) else float("nan")
    return {
        "truth_rms_from_takeoff": round(hold["horizontal_rms"], 3),
        "est_drift_rms": round(rms(np.hypot(ex[win] - ex[k], ey[win] - ey[k])), 3),
        "est_vs_setpoint_rms": round(rms(np.hypot(e[win, 1] - e[k, 1], e[win, 2] - e[k, 2])), 3),
        "spread_rms": round(hold["spread_rms"], 3),
        "liftoff_s": round(liftoff, 2), "estimates": int(win.sum()),
    }


def fly(controller, seed, out, instance, mismatch=None, speed="20"):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = scenarios.s4_wind()
    (out / "scenario.toml").write_text(sc.toml)
    args = ["--controller", controller, "--seed", str(seed), "--scenario", str(out / "scenario.toml"),
            "--duration", f"{sc.duration:g}", "--instance", str(instance)]
    if mismatch is not None and not mismatch.is_nominal():
        (out / "vehicle.toml").write_text(scenarios.vehicle_toml(mismatch))
        args += ["--", "--vehicle", str(out / "vehicle.toml")]
    spawner, console, estimate = Spawner(out), io.StringIO(), []
    try:
        with contextlib.redirect_stdout(console):
            sitl = Sitl(spawner, out, *args, speed=speed, truth_log=True)
            sitl.wait_ready(sim_limit_s=40)
            sitl.set_params(MIS_TAKEOFF_ALT=sc.takeoff_alt, COM_DISARM_PRFLT=0.0)
            assert sitl.command(SET_MESSAGE_INTERVAL, LOCAL_POSITION_NED, 50_000) == 0
            sitl.watchers.append(lambda m: estimate.append((m.time_boot_ms / 1000.0, m.x, m.y))
                                 if m.get_type() == "LOCAL_POSITION_NED" else None)
            assert sitl.command(ARM, 1) == 0, "arming refused"
            assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0, "takeoff refused"
            sitl.wait_until(sc.duration - 0.5)
    finally:
        with contextlib.redirect_stdout(console):
            spawner.close()
        (out / "console.txt").write_text(console.getvalue())
    return split(metrics.load_truth(out / "truth.csv"), estimate, sc.event_time, sc.duration)


def main(argv=None):
    p = argparse.ArgumentParser(prog="kestrel-gps-drift", description=__doc__.split("\n\n")[0])
    p.add_argument("--controller", default="pid", choices=("pid", "lqr"))
    p.add_argument("--seeds", default="1", help="comma-separated plant seeds")
    p.add_argument("--campaign-draws", type=int, metavar="N", help="the seeds of kestrel-evaluate --campaign N (seed 1)")
    p.add_argument("--mismatch", action="store_true", help="with --campaign-draws: each draw's plant mismatch too")
    p.add_argument("--out", default="results/gps_drift")
    args = p.parse_args(argv)
    if args.campaign_draws:
        rng = random.Random(1)  # as scenarios.campaign_jobs draws them
        draws = [(rng.randrange(1, 2**31), scenarios.random_mismatch(rng)) for _ in range(args.campaign_draws)]
    else:
        draws = [(int(s), None) for s in args.seeds.split(",")]
    for i, (seed, m) in enumerate(draws):
        r = fly(args.controller, seed, Path(args.out) / f"{args.controller}_{seed}", 240 + i % 10,
                m if args.mismatch else None)
        r.update(controller=args.controller, seed=seed, mismatch=m.label if (m and args.mismatch) else "none")
        print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
