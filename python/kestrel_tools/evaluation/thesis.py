"""The thesis's settling times (chapter 4; docs/EVALUATION.md, "The thesis's figures"), per scenario,
controller and axis, with where each comes from. None: the thesis gives no figure."""

LQ_S1 = {"x": 4, "y": 4, "z": 9, "roll": 5, "pitch": 5, "yaw": 5}
LQ_DIST = {"x": 8, "y": 8, "z": 12, "roll": 9, "pitch": 9, "yaw": 5}
LQ_JERK_X = {"x": 5, "y": 2, "z": 11, "roll": 5, "pitch": 4, "yaw": None}

# (scenario, controller) -> ({axis: s}, source); PID's X/Y are the LQ-servo's (the thesis's PID
# controls Z and the angles only, SISO), marked as such in the tables.
REFERENCE = {
    ("S1", "lqr"): (LQ_S1, "LQ-servo §4.2.2: X/Y ~4 s, Z ~9 s, attitude ~5 s"),
    ("S1", "pid"): ({"x": 4, "y": 4, "z": 10, "roll": 5, "pitch": 5, "yaw": 5},
                    "PID §4.1: altitude ~10 s, angles < 5 s (X/Y: the LQ-servo's 4 s)"),
    ("S2", "lqr"): (LQ_DIST, "LQ-servo, disturbance I: X/Y 8 s, Z 12 s, roll/pitch 9 s, yaw 5 s"),
    ("S2", "pid"): ({"x": 8, "y": 8, "z": 11, "roll": 7, "pitch": 7, "yaw": 7},
                    "PID, disturbance I: attitude 7 s, altitude 11 s (X/Y: the LQ-servo's 8 s)"),
    ("S3x", "lqr"): (LQ_JERK_X, "LQ-servo, x-jerk: lateral 5 s, pitch 4 s, altitude 11 s, y 2 s, roll 5 s"),
    ("S3x", "pid"): (LQ_JERK_X, "none for PID: the LQ-servo's x-jerk figures"),
    ("S3z", "pid"): ({"x": None, "y": None, "z": 10, "roll": None, "pitch": None, "yaw": None},
                     "PID, z-jerk: 8 m → ~4 m, settles ~10 s"),
    ("S3z", "lqr"): ({"x": None, "y": None, "z": 10, "roll": None, "pitch": None, "yaw": None},
                     "none for the LQ-servo: PID's z-jerk 10 s"),
}


def reference(scenario_key, controller):
    """({axis: seconds or None}, source) for a scenario; S7 (S1 on other plants) uses S1's."""
    key = "S1" if scenario_key == "S7" else scenario_key
    return REFERENCE.get((key, controller), ({}, "no thesis figure"))
