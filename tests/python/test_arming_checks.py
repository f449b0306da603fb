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
