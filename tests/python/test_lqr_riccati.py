"""Kestrel's LQ-servo design against SciPy: the zero-order-hold discretisation and the
discrete Riccati solution on the same matrices, to 1e-6 relative."""

import json
import subprocess

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from kestrel_tools.binaries import find as binary


def design(*args):
    out = subprocess.run([binary("kestrel"), "lqr", *args], check=True, capture_output=True, text=True, timeout=60).stdout
    return {k: np.array(v) if isinstance(v, list) else v for k, v in json.loads(out).items()}


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def check(d):
    n, m = d["b"].shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = d["a"] * d["dt"]
    big[:n, n:] = d["b"] * d["dt"]
    e = expm(big)
    assert rel(d["ad"], e[:n, :n]) < 1e-9
    assert rel(d["bd"], e[:n, n:]) < 1e-9
    p = solve_discrete_are(d["ad"], d["bd"], d["q"], d["r"])
    assert rel(d["p"], p) < 1e-6, rel(d["p"], p)
    bd, ad, r = d["bd"], d["ad"], d["r"]
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
    assert rel(d["k"], k) < 1e-6, rel(d["k"], k)
    # and the closed loop is stable
    assert max(abs(np.linalg.eigvals(ad - bd @ d["k"]))) < 1.0


def test_default_design_matches_scipy():
    d = design()
    assert d["a"].shape == (16, 16) and d["b"].shape == (16, 4)
    check(d)


def test_another_vehicle_and_weights_match_scipy(tmp_path):
    vehicle = tmp_path / "heavy.toml"
    vehicle.write_text('mass = 1.2\ninertia = [0.02, 0.025, 0.04]\nmax_rotor_speed = 500.0\nframe = "x"\n')
    params = tmp_path / "params.toml"
    params.write_text("KES_LQR_Q_POS = 10.0\nKES_LQR_Q_INT = 2.0\nKES_LQR_R_TRQ = 5.0\n")
    check(design("--vehicle", str(vehicle), "--params", str(params)))
