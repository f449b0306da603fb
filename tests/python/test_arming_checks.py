"""A simulator that sends only some sensor groups: the vehicle refuses to arm and says why."""

from kestrel_tools.harness import PREARM_CHECK, Sitl

GPS_HEALTH = 0x20
ARM, DENIED = 400, 2


def test_without_gps_arming_is_denied_naming_the_gps(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, "--", "--no-gps")
    sitl.wait_heartbeat()
    sitl.wait_until(5.0)
    status = sitl.recv(["SYS_STATUS"])
    assert not status.onboard_control_sensors_health & GPS_HEALTH
    assert not status.onboard_control_sensors_health & PREARM_CHECK
    since = len(sitl.texts)
    assert sitl.command(ARM, 1) == DENIED
    sitl.wait_text("'Arming denied' naming the GPS", lambda t: "Arming denied" in t and "GPS" in t, since=since)
    # forced arming (21196) skips the checks, as PX4's does
    assert sitl.command(ARM, 1, 21196) == 0


def test_imu_and_gps_only_keeps_attitude_and_names_the_missing_sensors(spawn, tmp_path):
    # paced: the arming must reach the autopilot before the estimator converges (about 17 s of
    # simulated time); at --speed max a loaded machine's client lags by more than that
    sitl = Sitl(spawn, tmp_path, "--", "--no-mag", "--no-baro", speed="10")
    sitl.wait_heartbeat()
    sitl.wait_until(8.0)
    attitude = sitl.recv(["ATTITUDE"])
    # the estimator uses what arrives: level attitude from the accelerometer alone
    assert abs(attitude.roll) < 0.02 and abs(attitude.pitch) < 0.02
    since = len(sitl.texts)
    assert sitl.command(ARM, 1) == DENIED
    assert sitl.sim_ms < 15000, "armed too late to see the estimator unconverged"
    # the whole list, past one STATUSTEXT's 50 bytes, arrives in chunks joined by their id
    denial = sitl.wait_text("'Arming denied' through to '... not converged'",
                            lambda t: "Arming denied" in t and "converged" in t, since=since)
    assert "magnetometer" in denial and "barometer" in denial, denial
    assert "attitude not converged" in denial or "position not converged" in denial, denial
