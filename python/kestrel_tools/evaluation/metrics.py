"""Metrics from the plant's truth log (firmware-sim --truth-log): pure functions on arrays.

Settling time (the thesis's 2 % criterion), per axis, from the event time t0: the time after t0
of the last sample outside the band, 0 if none, inf if the response is still outside the band
within TAIL_S of the end of the record. Two bands are reported:

- strict (the thesis's): max(2 % of the reference error, FLOOR[axis]);
- noise-aware: max(2 % of the reference error, NOISE_MARGIN × the hover's own peak deviation,
  FLOOR[axis]), the peak deviation the larger of the largest |error| over the HOVER_S before t0
  and the largest excursion about its mean over the last FINAL_S of the record (a slow tail of
  the response moves that mean, not the excursions about it).

The reference error is the initial error for a step (S1: the state just after the initial
condition is posed, minus the hover point) and the peak deviation for a disturbance (S2, S3:
the largest |error| after t0). The hover point (the target) is the mean true state over the
HOVER_S before t0: the point the autopilot held (on ground truth its setpoint; with the
estimator its setpoint moved by the estimate's error). The noise-aware band keeps the criterion
above what the loop's own noise moves the vehicle by in hover: the estimator's, and on ground
truth the limit cycle of HIL_STATE_QUATERNION's quantised position (lat/lon in 1e-7 degrees:
1.1 cm north, 0.75 cm east here), which after a disturbance leaves the vehicle off the grid
point it hovered on before and makes roll and pitch dither by about ±10 mrad. FLOOR is the
truth log's resolution with margin.
"""

import math

import numpy as np

from ..mission import measure as mission_measure
from ..mission.planfile import WAYPOINT

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
ANGLES = ("roll", "pitch", "yaw")
FLOOR = {"x": 0.005, "y": 0.005, "z": 0.005, "roll": 5e-4, "pitch": 5e-4, "yaw": 5e-4}
HOVER_S = 5.0
FINAL_S = 10.0
NOISE_MARGIN = 1.2
TAIL_S = 1.0
SATURATION_FRACTION = 0.98  # a rotor at or above this fraction of its top speed is saturated
IDLE_FRACTION = 0.02  # ... or below this fraction (the command clipped at zero)
GRAVITY = 9.81
ARM_LENGTH = 0.225
DRAG_COEFFICIENT = 9e-7
MAX_ROTOR_SPEED = 350.0


def load_truth(path):
    """The truth log as {column: float array}."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[0] == 0:
        raise ValueError(f"{path}: no rows")
    return {name: data[:, i] for i, name in enumerate(header)}


def wrap(a):
    """Angles into (−π, π]."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def axis_signals(truth):
    """{axis: array}: position x, y, z (NED, m) and roll, pitch, yaw (rad)."""
    return {"x": truth["x_m"], "y": truth["y_m"], "z": truth["z_m"], "roll": truth["roll_rad"],
            "pitch": truth["pitch_rad"], "yaw": truth["yaw_rad"]}


def errors(t, y, target, angle=False):
    e = np.asarray(y, dtype=float) - target
    return wrap(e) if angle else e


def hover_reference(t, y, t0, window=HOVER_S, angle=False):
    """(mean, σ) of y over [t0 − window, t0): the held hover point and its spread."""
    sel = (t >= t0 - window) & (t < t0)
    if not sel.any():
        raise ValueError(f"no samples in the {window} s before t0 = {t0}")
    v = y[sel]
    if angle:
        mean = math.atan2(np.sin(v).mean(), np.cos(v).mean())
        return mean, float(np.std(wrap(v - mean)))
    return float(v.mean()), float(v.std())


def settling_time(t, err, band, t0, tail=TAIL_S):
    """Seconds from t0 until |err| stays within band (see the module's docs): 0 if it never
    leaves it after t0, inf if it is outside within `tail` s of the end."""
    sel = t >= t0
    tt, ee = t[sel], np.abs(err[sel])
    if tt.size == 0:
        return math.inf
    outside = np.nonzero(ee > band)[0]
    if outside.size == 0:
        return 0.0
    last = tt[outside[-1]]
    if last > tt[-1] - tail:
        return math.inf
    # the first sample back inside the band
    return float(tt[outside[-1] + 1] - t0)


def overshoot(err, reference):
    """The largest excursion past the target, opposite to the reference error, in % of it."""
    if reference == 0:
        return 0.0
    past = -np.sign(reference) * np.asarray(err)
    return float(max(0.0, past.max()) / abs(reference) * 100.0)


def reference_error(t, err, t0, kind):
    """The initial error (step: the first sample after t0) or the signed peak (disturbance)."""
    sel = t > t0
    e = err[sel]
    if e.size == 0:
        return 0.0
    if kind == "step":
        return float(e[0])
    return float(e[np.argmax(np.abs(e))])


def axis_response(t, y, t0, t_end, kind, axis):
    """The per-axis figures of one response: target, reference error, band, settling time,
    overshoot, RMS and maximum error over [t0, t_end]."""
    angle = axis in ANGLES
    target, sigma = hover_reference(t, y, t0, angle=angle)
    err = errors(t, y, target, angle)
    win = (t >= t0) & (t <= t_end)
    tw, ew = t[win], err[win]
    ref = reference_error(tw, ew, t0, kind)
    final = tw >= tw[-1] - FINAL_S if tw.size else win
    final_sigma = float(np.std(ew[final])) if tw.size else 0.0
    pre = (t >= t0 - HOVER_S) & (t < t0)
    hover_peak = float(np.max(np.abs(err[pre])))
    final_peak = float(np.max(np.abs(ew[final] - ew[final].mean()))) if tw.size else 0.0
    strict = max(0.02 * abs(ref), FLOOR[axis])
    band = max(strict, NOISE_MARGIN * max(hover_peak, final_peak))
    return {
        "target": target, "hover_sigma": sigma, "final_sigma": final_sigma, "reference": ref,
        "band_strict": strict, "band": band,
        "settling_strict_s": settling_time(tw, ew, strict, t0),
        "settling_s": settling_time(tw, ew, band, t0),
        "overshoot_pct": overshoot(ew[tw > t0], ref),
        "final_max": float(np.max(np.abs(ew[final]))) if tw.size else math.nan,
        "rms": float(np.sqrt(np.mean(ew ** 2))) if ew.size else math.nan,
        "max": float(np.max(np.abs(ew))) if ew.size else math.nan,
    }


# A flight is stable when over the last FINAL_S of its record every axis is within these of the
# hover point it held before the event (and it never touched the ground or was terminated); the
# angles allow for the estimator-fed hover, whose roll and pitch wander by up to 0.1 rad (σ 0.03)
# with white GPS noise.
STABLE_LIMIT = {"x": 0.5, "y": 0.5, "z": 0.5, "roll": 0.2, "pitch": 0.2, "yaw": 0.2}


def is_stable(axes, run, statustexts=()):
    """Bounded and back in hover (see STABLE_LIMIT)."""
    if run["crashed"] or any("termination" in t.lower() for t in statustexts):
        return False
    return all(axes[a]["final_max"] <= STABLE_LIMIT[a] for a in AXES)


def rotor_speeds(truth):
    return np.stack([truth[f"rotor{i}_radps"] for i in range(1, 5)], axis=1)


def wrench(truth, mass, thrust_coefficient, arm_length=ARM_LENGTH, drag_coefficient=DRAG_COEFFICIENT):
    """Per axis, the control effort the rotors apply ("+" frame, the thesis's numbering): the
    thrust's world north and east components and its vertical excess over the weight (N), and
    the roll, pitch and yaw torques (N·m)."""
    w2 = rotor_speeds(truth) ** 2
    f = thrust_coefficient * w2
    u1 = f.sum(axis=1)
    qw, qx, qy, qz = truth["qw"], truth["qx"], truth["qy"], truth["qz"]
    # thrust along body −z, in world NED: −u1 · R e3
    r13 = 2 * (qx * qz + qw * qy)
    r23 = 2 * (qy * qz - qw * qx)
    r33 = 1 - 2 * (qx ** 2 + qy ** 2)
    return {
        "x": -u1 * r13,
        "y": -u1 * r23,
        "z": u1 * r33 - mass * GRAVITY,
        "roll": arm_length * (f[:, 3] - f[:, 1]),
        "pitch": arm_length * (f[:, 0] - f[:, 2]),
        "yaw": drag_coefficient * (-w2[:, 0] + w2[:, 1] - w2[:, 2] + w2[:, 3]),
    }


def saturated(truth, max_rotor_speed=MAX_ROTOR_SPEED):
    """Per sample: any rotor at its top speed or stopped (the mixer's command clipped)."""
    w = rotor_speeds(truth)
    return ((w >= SATURATION_FRACTION * max_rotor_speed) | (w <= IDLE_FRACTION * max_rotor_speed)).any(axis=1)


def response(truth, t0, t_end, kind, mass=0.5, thrust_coefficient=3.13e-5, max_rotor_speed=MAX_ROTOR_SPEED):
    """Every axis's figures, with control effort (RMS of the axis's wrench about its hover
    value) and the time in motor saturation over [t0, t_end]."""
    t = truth["time_s"]
    sig = axis_signals(truth)
    u = wrench(truth, mass, thrust_coefficient)
    win = (t >= t0) & (t <= t_end)
    pre = (t >= t0 - HOVER_S) & (t < t0)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    sat = saturated(truth, max_rotor_speed)
    out = {}
    for axis in AXES:
        r = axis_response(t, sig[axis], t0, t_end, kind, axis)
        r["effort_rms"] = float(np.sqrt(np.mean((u[axis][win] - u[axis][pre].mean()) ** 2)))
        out[axis] = r
    run = {"saturation_s": float(sat[win].sum() * dt),
           "max_tilt_deg": float(np.degrees(np.max(np.arccos(np.clip(
               np.cos(sig["roll"][win]) * np.cos(sig["pitch"][win]), -1, 1))))),
           "crashed": bool((truth["landed"][win] > 0).any())}
    return out, run


def hold(truth, t0, t_end):
    """Position hold over [t0, t_end] (S4): RMS horizontal and vertical distance from the takeoff
    point (where the vehicle left the ground, at the height it then held before t0), and the
    horizontal spread about the hold's own mean point."""
    t = truth["time_s"]
    on_ground = np.nonzero(truth["landed"] > 0)[0]
    liftoff = on_ground[on_ground < np.searchsorted(t, t0)]
    i0 = liftoff[-1] if liftoff.size else 0
    x0, y0 = truth["x_m"][i0], truth["y_m"][i0]
    z_hold, _ = hover_reference(t, truth["z_m"], t0, window=5.0)
    win = (t >= t0) & (t <= t_end)
    x, y, z = truth["x_m"][win], truth["y_m"][win], truth["z_m"][win]
    horizontal = np.hypot(x - x0, y - y0)
    mx, my = x.mean(), y.mean()
    return {
        "horizontal_rms": float(np.sqrt(np.mean(horizontal ** 2))),
        "horizontal_max": float(horizontal.max()),
        "vertical_rms": float(np.sqrt(np.mean((z - z_hold) ** 2))),
        "spread_rms": float(np.sqrt(np.mean((x - mx) ** 2 + (y - my) ** 2))),
        "mean_offset": (float(mx - x0), float(my - y0)),
        "wind_rms": float(np.sqrt(np.mean(truth["wind_n_mps"][win] ** 2 + truth["wind_e_mps"][win] ** 2
                                          + truth["wind_d_mps"][win] ** 2))),
        "crashed": bool((truth["landed"][win] > 0).any()),
    }


def flight(truth, t_ack, t_land, altitude=10.0):
    """Takeoff, hover, land (S5): time to 95 % of the altitude after the takeoff ACK, overshoot,
    hover RMS over 20 s from 12 s after the ACK, touchdown speed and distance from the takeoff
    point."""
    t = truth["time_s"]
    i_ack = int(np.searchsorted(t, t_ack))
    x0, y0, z0 = truth["x_m"][i_ack], truth["y_m"][i_ack], truth["z_m"][i_ack]
    height = z0 - truth["z_m"]
    fl = (t >= t_ack) & (t <= t_land)
    up = np.nonzero(fl & (height >= 0.95 * altitude))[0]
    hov = (t >= t_ack + 12) & (t <= t_ack + 32)
    after = np.nonzero((t > t_land) & (truth["landed"] > 0))[0]
    out = {
        "t95_s": float(t[up[0]] - t_ack) if up.size else math.inf,
        "overshoot_m": float(height[fl].max() - altitude),
        "hover_horizontal_rms": float(np.sqrt(np.mean((truth["x_m"][hov] - x0) ** 2 + (truth["y_m"][hov] - y0) ** 2))),
        "hover_vertical_rms": float(np.sqrt(np.mean((height[hov] - altitude) ** 2))),
        "touchdown_mps": math.nan, "landing_distance_m": math.nan,
    }
    if after.size:
        contact = t[after[0]]
        near = (t >= contact - 1.0) & (t < contact)
        out["touchdown_mps"] = float(truth["vd_mps"][near].max())
        out["landing_distance_m"] = float(math.hypot(truth["x_m"][-1] - x0, truth["y_m"][-1] - y0))
    return out


def mission(truth, flown):
    """A mission flown (S6; `flown` from flight._fly_mission: the plan, each item's
    MISSION_ITEM_REACHED (seq, simulated s), the arming and end times, the charge drawn): per leg
    the cross-track maximum and RMS of the truth from the planned segment (the mission runner's
    measure, kestrel_tools.mission.measure), the corners reached, the duration from arming to the disarm,
    the peak horizontal speed and the height error over the legs, the energy."""
    plan, reached = flown["plan"], flown["reached"]
    legs = mission_measure.measure(plan, {"reached": reached}, truth)
    t = truth["time_s"]
    seen = {s for s, _ in reached}
    corners = flown["corners"]
    times = [ts for s, ts in reached if s in corners]
    # the legs: from the takeoff item reached (the last item before the first corner) to the last corner
    first_leg = max((ts for s, ts in reached if corners and s < corners[0]), default=flown["t0"])
    legs_window = (t >= first_leg) & (t <= max(times, default=first_leg))
    i0 = min(int(np.searchsorted(t, flown["t0"])), t.size - 1)
    height = truth["z_m"][i0] - truth["z_m"]
    alt = [it["z"] for it in plan["items"] if it["command"] == WAYPOINT]
    speed = np.hypot(truth["vn_mps"], truth["ve_mps"])
    mah = flown["mAh"]
    return {
        "legs": legs,
        "worst_leg_max_m": max((leg["max_m"] for leg in legs.values()), default=math.nan),
        "worst_leg_rms_m": max((leg["rms_m"] for leg in legs.values()), default=math.nan),
        "corners_reached": sum(1 for k in corners if k in seen), "corners": len(corners),
        "completed": flown["t_end"] > flown["t0"] and bool(corners) and all(k in seen for k in corners),
        "duration_s": float(flown["t_end"] - flown["t0"]),
        "peak_speed_mps": float(speed[legs_window].max()) if legs_window.any() else math.nan,
        "height_rms_m": (float(np.sqrt(np.mean((height[legs_window] - alt[0]) ** 2)))
                         if legs_window.any() and alt else math.nan),
        "mAh": mah,
        # BATTERY_STATUS sends no energy_consumed: the charge at the mean of the pack's voltages
        "Wh": mah / 1000.0 * flown["volts"] if math.isfinite(mah) else math.nan,
    }
