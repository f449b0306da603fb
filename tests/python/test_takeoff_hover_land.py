"""Arm, take off to 10 m, hover 30 s, land, disarm — with pymavlink, for both controllers, the
estimator in the loop and sensor noise. Judged from the plant's truth log.

Two GPS error models: white noise (the error the control-quality bars were set on), and the
plant's default, a receiver's slowly wandering bias (Gauss-Markov, 60 s). With the bias no
GPS-only estimator can hold the true takeoff point: the vehicle holds where its estimate is,
and that moves with the bias's change since arming (about 0.24 m per axis over the flight). So
on the default model the hover is judged by its spread about its own mean point, and the
distance from the takeoff point gets the bias's bound instead."""

import math
from pathlib import Path

import pytest

from kestrel_tools.harness import Sitl, rms

NAN = float("nan")
ARM, TAKEOFF, LAND = 400, 22, 21


ROOT = Path(__file__).resolve().parents[2]

CASES = [(c, g, None) for c in ("pid", "lqr") for g in ("white", "receiver")] + [
    # issue 8's other vehicles, both processes reading the same file: a 1 kg quad_x and a quad
    # numbered FL-CW, FR-CCW, BR-CW, BL-CCW
    (c, "white", v) for c in ("pid", "lqr") for v in ("quad_x_1kg.toml", "quad_fl_cw.toml")
]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("controller,gps,vehicle", CASES)
def test_arm_takeoff_hover_land(spawn, tmp_path, controller, gps, vehicle):
    extra = ["--vehicle", ROOT / "vehicles" / vehicle] if vehicle else []
    plant = ["--", "--gps-error", "white"] if gps == "white" else []
    sitl = Sitl(spawn, tmp_path, "--controller", controller, *extra, *plant, truth_log=True)
    sitl.wait_ready()
    assert sitl.set_param("MIS_TAKEOFF_ALT", 10.0).param_value == 10.0
    # no auto-disarm between the arming and the takeoff, whatever the load (see test_tcp_and_rates)
    assert sitl.set_param("COM_DISARM_PRFLT", 0.0).param_value == 0.0
    assert sitl.command(ARM, 1) == 0
    assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
    t_ack = sitl.sim_ms / 1000.0
    sitl.wait_until(t_ack + 36.0)
    assert sitl.command(LAND) == 0
    t_land = sitl.sim_ms / 1000.0
    sitl.wait_disarmed(40.0)
    sitl.wait_text("'Landed: disarmed'", lambda t: "Landed: disarmed" in t)
    log = sitl.proc.stop()

    rows = sitl.truth()
    at = lambda t: min(rows, key=lambda r: abs(r["time_s"] - t))
    start = at(t_ack)
    x0, y0, z0 = start["x_m"], start["y_m"], start["z_m"]
    height = lambda r: z0 - r["z_m"]
    flight = [r for r in rows if t_ack <= r["time_s"] <= t_land]
    # 9.5 m within 6 s of the takeoff ACK, overshoot at most 0.2 m
    reached = next((r["time_s"] for r in flight if height(r) >= 9.5), math.inf)
    overshoot = max(height(r) for r in flight) - 10.0
    # hover: RMS error from the setpoint over 20 s, well after the climb
    hover = [r for r in flight if t_ack + 12.0 <= r["time_s"] <= t_ack + 32.0]
    horizontal = rms([math.hypot(r["x_m"] - x0, r["y_m"] - y0) for r in hover])
    vertical = rms([height(r) - 10.0 for r in hover])
    mx = sum(r["x_m"] for r in hover) / len(hover)
    my = sum(r["y_m"] for r in hover) / len(hover)
    spread = rms([math.hypot(r["x_m"] - mx, r["y_m"] - my) for r in hover])
    # touchdown: the fastest descent in the second before the first ground contact after the
    # land command, and where it came to rest
    contact = next((r["time_s"] for r in rows if r["time_s"] > t_land and r["landed"] == 1.0), None)
    assert contact is not None, "no ground contact in the truth log after the land command"
    speed = max(r["vd_mps"] for r in rows if contact - 1.0 <= r["time_s"] < contact)
    final = rows[-1]
    distance = math.hypot(final["x_m"] - x0, final["y_m"] - y0)
    print(f"{controller}, {gps} GPS, {vehicle or 'DraganFlyer'}: 9.5 m at +{reached - t_ack:.2f} s, overshoot {overshoot:.3f} m, "
          f"hover RMS {horizontal:.3f} m horizontal (spread about its mean {spread:.3f} m) / "
          f"{vertical:.3f} m vertical, touchdown {speed:.2f} m/s {distance:.2f} m from the takeoff point")
    assert reached - t_ack <= 6.0, "9.5 m too late (inf: never)"
    assert overshoot <= 0.2
    assert vertical <= 0.08
    assert speed <= 0.7
    if gps == "white":
        assert horizontal <= 0.15
        assert distance <= 0.3
    else:
        # the bias's change since arming moves the hold point (99.9th percentile about 0.9 m)
        assert spread <= 0.25
        assert horizontal <= 0.9
        assert distance <= 1.2
    assert "hard landings 0" in log
