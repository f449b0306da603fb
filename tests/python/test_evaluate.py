"""kestrel-evaluate (kestrel_tools.evaluation): its pure parts (settling time, bands, overshoot, scenario and vehicle
generation) on synthetic data, then a short evaluation (S1 on ground truth, both controllers)
and the S6 square mission (both controllers, ground truth), and a 4-flight Monte-Carlo campaign on a
local Dask cluster, so the tool cannot rot."""

import json
import math
import random
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kestrel_tools.evaluation import cli as evaluate
from kestrel_tools.evaluation import metrics, report, scenarios, thesis
from kestrel_tools.mission import planfile

ROOT = Path(__file__).resolve().parents[2]


# --- pure parts -----------------------------------------------------------------------------------

def test_settling_time_is_the_last_exit_from_the_band():
    t = np.arange(0, 10, 0.01)
    err = np.exp(-t)  # enters 2 % of 1 at ln 50 = 3.91 s
    assert metrics.settling_time(t, err, 0.02, 0.0) == pytest.approx(math.log(50), abs=0.011)
    # never outside after t0: 0; still outside within the tail: inf
    assert metrics.settling_time(t, 0.001 * err, 0.02, 0.0) == 0.0
    assert metrics.settling_time(t, np.ones_like(t), 0.02, 0.0) == math.inf
    # a late excursion counts
    late = err.copy()
    late[(t > 6) & (t < 6.05)] = 0.5
    assert metrics.settling_time(t, late, 0.02, 0.0) == pytest.approx(6.05, abs=0.011)


def test_step_and_disturbance_references_bands_and_overshoot():
    t = np.arange(-5, 20, 0.004)
    # a step: hover at 1 before t0 = 0, then an initial error of +2 decaying with 20 % overshoot
    y = np.where(t < 0, 1.0, 1.0 + 2.0 * np.exp(-2 * t.clip(0)) * np.cos(3 * t.clip(0)))
    r = metrics.axis_response(t, y, 0.0, 20.0, "step", "x")
    assert r["target"] == pytest.approx(1.0)
    assert r["reference"] == pytest.approx(2.0, abs=0.05)
    assert r["band_strict"] == pytest.approx(0.04, abs=0.001)
    assert 0 < r["settling_strict_s"] < 3
    expected = 100 * 2 * np.max(-np.exp(-2 * t[t > 0]) * np.cos(3 * t[t > 0])) / 2
    assert r["overshoot_pct"] == pytest.approx(expected, rel=0.05)
    # a disturbance: the band is 2 % of the peak deviation
    d = np.where(t < 0, 0.0, 0.5 * t.clip(0) * np.exp(-3 * t.clip(0)) * 3 * math.e)
    r = metrics.axis_response(t, d, 0.0, 20.0, "disturbance", "z")
    assert r["reference"] == pytest.approx(0.5, rel=0.01)
    assert r["band_strict"] == pytest.approx(0.01, rel=0.01)
    # angles wrap: a yaw hover at π seen as −π is no error
    yaw = np.where(t < 0, math.pi - 1e-3, -math.pi + 1e-3)
    r = metrics.axis_response(t, yaw, 0.0, 20.0, "step", "yaw")
    assert r["max"] < 3e-3


def test_noise_aware_band_follows_the_hover_spread():
    rng = np.random.default_rng(1)
    t = np.arange(-5, 30, 0.004)
    noise = 0.05 * rng.standard_normal(t.size)
    y = np.where(t < 0, 0, 2 * np.exp(-t.clip(0))) + noise
    r = metrics.axis_response(t, y, 0.0, 30.0, "step", "x")
    assert r["band"] >= 3 * 0.045 and r["band"] > r["band_strict"]
    # the strict 2 % band (4 cm) is inside the noise (σ 5 cm): never settled
    assert r["settling_strict_s"] == math.inf
    assert math.isfinite(r["settling_s"])


def test_wrench_of_a_hover_is_the_weight_and_no_torque():
    n = 10
    w = math.sqrt(0.5 * 9.81 / (4 * 3.13e-5))
    truth = {f"rotor{i}_radps": np.full(n, w) for i in range(1, 5)}
    truth.update(qw=np.ones(n), qx=np.zeros(n), qy=np.zeros(n), qz=np.zeros(n))
    u = metrics.wrench(truth, 0.5, 3.13e-5)
    for a in metrics.AXES:
        assert np.allclose(u[a], 0.0, atol=1e-9), a
    truth["rotor1_radps"] = np.full(n, w * 1.1)  # the front rotor faster: nose up (+pitch)
    assert (metrics.wrench(truth, 0.5, 3.13e-5)["pitch"] > 0).all()


def test_scenarios_and_vehicles_are_valid_toml():
    for sc in scenarios.all_scenarios():
        doc = tomllib.loads(sc.toml)
        assert doc["name"].startswith(sc.key[:2])
        for e in doc.get("event", []):
            assert e["time"] == scenarios.EVENT_TIME
    s1 = tomllib.loads(scenarios.s1_initial_condition().toml)["event"][0]
    assert s1 == {"time": 45.0, "kind": "set_state", "position": [2.0, 3.0, -10.0], "attitude": [0.2, 0.4, 0.8]}
    s4 = tomllib.loads(scenarios.s4_wind().toml)
    assert s4["wind"] == [5.0, 0.0, 0.0] and s4["turbulence_model"] == "dryden" and s4["turbulence"] == 0.5
    corners = scenarios.corners()
    assert len(corners) == 8 == len(set(corners))
    assert {c.mass for c in corners} == {0.8, 1.2} and {c.thrust_coefficient for c in corners} == {0.9, 1.1}
    v = tomllib.loads(scenarios.vehicle_toml(scenarios.Mismatch(1.2, 0.8, 1.1)))
    assert v["mass"] == pytest.approx(0.6) and v["inertia"][2] == pytest.approx(0.01376)
    assert v["thrust_coefficient"] == pytest.approx(3.443e-5)
    rng = random.Random(3)
    for _ in range(100):
        m = scenarios.random_mismatch(rng)
        assert 0.8 <= m.mass <= 1.2 and 0.8 <= m.inertia <= 1.2 and 0.9 <= m.thrust_coefficient <= 1.1
    jobs = scenarios.campaign_jobs(["S1"], 3, seed=7)
    assert len(jobs) == 3 * 2 * 2 and len({j.name for j in jobs}) == len(jobs)
    assert jobs == scenarios.campaign_jobs(["S1"], 3, seed=7), "campaigns are reproducible"


def test_mission_metrics_of_a_square_flown_off_by_a_known_amount():
    plan, _ = planfile.shifted(planfile.load(ROOT / scenarios.SQUARE_PLAN), planfile.PLANT_HOME)
    # the plan's own corners on the WGS-84 tangent plane (its file's 20 m are 19.997 m by 20.059 m there)
    corners = [ne for ne in planfile.legs_ne(plan, planfile.PLANT_HOME) if ne is not None][:5]
    assert corners[0] == (0.0, 0.0) and corners[2] == pytest.approx((20.0, 20.0), abs=0.1)
    # 5 m/s along each side, the north leg 0.3 m to the east of its segment, 10 m up
    t, x, y, vn, ve, reached, now = [], [], [], [], [], [(0, 0.0)], 0.0
    for k, ((n0, e0), (n1, e1)) in enumerate(zip(corners, corners[1:])):
        for s in np.linspace(0, 1, 200, endpoint=False):
            t.append(now + 4 * s)
            x.append(n0 + s * (n1 - n0))
            y.append(e0 + s * (e1 - e0) + (0.3 if k == 0 else 0.0))
            vn.append((n1 - n0) / 4)
            ve.append((e1 - e0) / 4)
        now += 4.0
        reached.append((k + 1, now))
    t = np.array(t)
    truth = {"time_s": t, "x_m": np.array(x), "y_m": np.array(y), "z_m": np.where(t > 0.0, -10.0, 0.0),
             "vn_mps": np.array(vn), "ve_mps": np.array(ve)}
    m = metrics.mission(truth, {"plan": plan, "reached": reached, "t0": 0.0, "t_end": 17.0, "mAh": 200.0,
                                "volts": 16.0, "corners": [1, 2, 3, 4]})
    assert m["completed"] and m["corners_reached"] == 4 and m["duration_s"] == 17.0
    assert m["legs"]["0->1"]["max_m"] == pytest.approx(0.3, abs=0.01)
    assert m["legs"]["0->1"]["rms_m"] == pytest.approx(0.3, abs=0.01)
    assert m["legs"]["1->2"]["max_m"] < 0.31 and m["legs"]["2->3"]["max_m"] < 0.01
    assert m["worst_leg_max_m"] == m["legs"]["0->1"]["max_m"]
    assert m["peak_speed_mps"] == pytest.approx(5.0, rel=0.02) and m["Wh"] == pytest.approx(3.2)
    m = metrics.mission(truth, {"plan": plan, "reached": reached[:3], "t0": 0.0, "t_end": 9.0, "mAh": 100.0,
                                "volts": 16.0, "corners": [1, 2, 3, 4]})
    assert not m["completed"] and m["corners_reached"] == 2


def test_s4_split_puts_a_drifting_estimate_on_the_estimate_not_the_controller():
    from kestrel_tools.evaluation import gps_drift
    t = np.arange(0.0, 105.0, 0.004)
    landed = (t < 3.0).astype(float)
    drift = 0.01 * np.clip(t - 3.0, 0, None)  # the estimate's frame walks north at 1 cm/s
    # the controller holds the estimate exactly on the liftoff point: the truth walks south
    truth = {"time_s": t, "x_m": -drift, "y_m": np.zeros_like(t), "z_m": np.where(landed > 0, 0.0, -8.0),
             "landed": landed, "wind_n_mps": np.zeros_like(t), "wind_e_mps": np.zeros_like(t),
             "wind_d_mps": np.zeros_like(t)}
    te = np.arange(0.0, 105.0, 0.2)
    estimate = [(tt, 0.0, 0.0) for tt in te]
    r = gps_drift.split(truth, estimate, 45.0, 105.0)
    expected = float(np.sqrt(np.mean((0.01 * (te[(te >= 45) & (te <= 105)] - 3.0)) ** 2)))
    assert r["truth_rms_from_takeoff"] == pytest.approx(expected, abs=0.002)
    assert r["est_drift_rms"] == pytest.approx(expected, abs=0.002)
    assert r["est_vs_setpoint_rms"] == 0.0 and r["liftoff_s"] == pytest.approx(3.0, abs=0.01)


def test_thesis_references():
    ref, source = thesis.reference("S1", "lqr")
    assert ref == {"x": 4, "y": 4, "z": 9, "roll": 5, "pitch": 5, "yaw": 5} and "LQ" in source
    assert thesis.reference("S2", "lqr")[0]["z"] == 12 and thesis.reference("S2", "pid")[0]["z"] == 11
    assert report.ratio_text(1.0, 4) == "0.25× (-75 %) ✓" and report.ratio_text(math.inf, 4) == "∞ ✗"


# --- the tool on the SITL ------------------------------------------------------------------------

@pytest.mark.timeout(170)
def test_short_evaluation_and_campaign_on_a_local_dask_cluster(tmp_path):
    out = tmp_path / "eval"
    code = evaluate.main(["--out", str(out), "--scenarios", "S1,S6", "--sources", "truth", "--no-s7", "--workers",
                          "2", "--quiet"])
    results = json.loads((out / "results.json").read_text())
    assert code == 0, [r.get("error") for r in results]
    assert len(results) == 4 and {(r["scenario"], r["controller"]) for r in results} == {
        ("S1", "pid"), ("S1", "lqr"), ("S6", "pid"), ("S6", "lqr")}
    for r in results:
        if r["scenario"] == "S6":
            m = r["mission"]
            # every corner reached, landed and disarmed; on ground truth each leg within 0.25 m
            # of the planned segment (measured 0.19-0.23 m: the corners are flown through at PX4's corner speed) at up to 5 m/s (MPC_XY_CRUISE)
            assert m["completed"] and m["corners_reached"] == m["corners"] == 4, m
            assert sorted(m["legs"]) == ["0->1", "1->2", "2->3", "3->4"], m["legs"]
            assert m["worst_leg_max_m"] < 0.25, m["legs"]
            assert 4.5 < m["peak_speed_mps"] < 5.8 and 20.0 < m["duration_s"] < 60.0, m
            assert 50 < m["mAh"] < 1000, m
            continue
        ref, _ = thesis.reference("S1", r["controller"])
        for axis, m in r["axes"].items():
            # under half the thesis's time in the strict 2 % band on every axis (on the plant's
            # float ODOMETRY: the quantised HIL_STATE_QUATERNION dithered roll and pitch)
            # (but the LQ-servo's roll: its 2 m descent held to MPC_Z_VEL_MAX_DN since issue 18,
            # as the PID's is, leaves roll a tail to 0.57 of the thesis's 5 s)
            bar = 0.6 if (r["controller"], axis) == ("lqr", "roll") else 0.5
            assert m["settling_strict_s"] < bar * ref[axis], (r["controller"], axis, m)
        assert not r["run"]["crashed"]
        assert abs(r["axes"]["x"]["reference"] - 2.0) < 0.05 and abs(r["axes"]["yaw"]["reference"] - 0.8) < 0.01
    md = (out / "evaluation.md").read_text()
    assert "| S1 ground truth, t_s noise-aware |" in md and "LQ-servo" in md and "| S6 ground truth |" in md
    assert (out / "plots" / "S6.png").read_bytes().startswith(b"\x89PNG")
    png = (out / "plots" / "S1_truth.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 20_000
    s1 = next(r for r in results if r["scenario"] == "S1")
    assert metrics.load_truth(out / "runs" / s1["name"] / "truth.csv")["time_s"][-1] == pytest.approx(75.0)
    # flown under the simulation hold, a job is the same flight on every run: the same truth bytes
    again = tmp_path / "again"
    assert evaluate.main(["--out", str(again), "--scenarios", "S1,S6", "--sources", "truth", "--controllers", "pid",
                          "--no-s7", "--workers", "2", "--quiet", "--no-plots"]) == 0
    for r in results:
        if r["controller"] == "pid":
            first, second = (d / "runs" / r["name"] / "truth.csv" for d in (out, again))
            assert first.read_bytes() == second.read_bytes(), f"{r['name']}: two truth logs"

    out = tmp_path / "campaign"
    code = evaluate.main(["--out", str(out), "--scenarios", "S1", "--sources", "truth", "--campaign", "2",
                          "--workers", "2", "--quiet"])
    runs = json.loads((out / "campaign.json").read_text())
    assert code == 0, [r.get("error") for r in runs]
    assert len(runs) == 4 and all(r["ok"] for r in runs)
    assert len({tuple(r["mismatch"]) for r in runs}) == 2, "two draws, each flown by both controllers"
    for r in runs:
        assert report.stable(r), r["name"]
        assert all(0.8 <= f <= 1.2 for f in r["mismatch"])
    assert not (out / "runs" / runs[0]["name"] / "truth.csv").exists(), "campaigns keep no truth logs by default"
    table = (out / "campaign.md").read_text()
    assert "| S1 | PID cascade | truth | 2/2 ok, 2 stable |" in table, table


def test_the_committed_scenario_files_are_the_generated_ones():
    d = ROOT / "tools" / "scenarios"
    for sc in scenarios.all_scenarios():
        text = (d / f"{sc.key}.toml").read_text()
        assert text.endswith(sc.toml), f"{sc.key}.toml differs from scenarios.py: regenerate it"
    for m in scenarios.corners():
        name = f"S7_m{m.mass:.1f}_J{m.inertia:.1f}_b{m.thrust_coefficient:.1f}.toml"
        assert (d / name).read_text().endswith(scenarios.vehicle_toml(m)), name
