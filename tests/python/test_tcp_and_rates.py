"""PX4's way to reach a simulator — the autopilot as a TCP client of the plant's server —, a loop
rate other than 250 Hz, and a free-running plant on the wall clock: all take off."""

import pytest

from kestrel_tools.harness import Sitl

NAN = float("nan")


@pytest.mark.parametrize(
    "extra,speed",
    [(["--tcp"], "max"), (["--", "--sensor-rate", "500", "--physics-rate", "2000"], "max"), (["--", "--no-lockstep"], "10")],
    ids=["tcp", "500Hz", "free-running"],
)
def test_takes_off(spawn, tmp_path, extra, speed):
    sitl = Sitl(spawn, tmp_path, *extra, speed=speed, truth_log=True)
    sitl.wait_ready()
    # at --speed max the 10 s of COM_DISARM_PRFLT pass in a tenth of a second of wall time: a
    # loaded machine may delay the takeoff that long after the arming, and the vehicle would
    # disarm before it (and stay on the ground with the takeoff pending); so no auto-disarm
    assert sitl.set_param("COM_DISARM_PRFLT", 0.0).param_value == 0.0
    assert sitl.command(400, 1) == 0
    assert sitl.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
    t_ack = sitl.sim_ms / 1000.0
    sitl.wait_until(t_ack + 6.0)
    log = sitl.proc.stop()
    rows = sitl.truth()
    assert len(rows) > 1000, (len(rows), log[-2000:])
    assert rows[1]["time_s"] - rows[0]["time_s"] == pytest.approx(0.002 if "500" in extra else 0.004, abs=1e-6)
    top = max(-r["z_m"] for r in rows)
    # MIS_TAKEOFF_ALT defaults to 2.5 m, as PX4's
    assert 2.3 < top < 2.8, top
