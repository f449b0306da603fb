"""A simulator that sends only some sensor groups: the vehicle refuses to arm and says why."""

from sitl import PREARM_CHECK, Sitl

GPS_HEALTH = 0x20


def test_without_gps_arming_is_denied_naming_the_gps(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, "--", "--no-gps")
    sitl.m.wait_heartbeat(timeout=10)
    while sitl.sim_ms < 5000:
        status = sitl.recv(["SYS_STATUS"])
    assert not status.onboard_control_sensors_health & GPS_HEALTH
    assert not status.onboard_control_sensors_health & PREARM_CHECK
    assert sitl.command(400, 1) == 2  # MAV_RESULT_DENIED
    sitl.recv(["STATUSTEXT"], timeout=5)
    assert any("Arming denied" in t and "GPS" in t for t in sitl.texts), sitl.texts
    # forced arming (21196) skips the checks, as PX4's does
    assert sitl.command(400, 1, 21196) == 0


def test_imu_and_gps_only_keeps_attitude_and_names_the_missing_sensors(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, "--", "--no-mag", "--no-baro")
    sitl.m.wait_heartbeat(timeout=10)
    while sitl.sim_ms < 10000:
        attitude = sitl.recv(["ATTITUDE"])
    # the estimator uses what arrives: level attitude from the accelerometer alone
    assert abs(attitude.roll) < 0.02 and abs(attitude.pitch) < 0.02
    assert sitl.command(400, 1) == 2
    for _ in range(5):
        denials = [t for t in sitl.texts if "Arming denied" in t]
        if denials and "converged" in denials[-1]:
            break
        sitl.recv(["STATUSTEXT"], timeout=5)
    denial = [t for t in sitl.texts if "Arming denied" in t][-1]
    assert "magnetometer" in denial and "barometer" in denial, denial
    # the whole list, past one STATUSTEXT's 50 bytes, arrives in chunks
    assert "attitude not converged" in denial or "position not converged" in denial, denial
