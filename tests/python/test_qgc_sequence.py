"""What QGroundControl sends, in its order and with its timeouts (issue 9's "Facts about
QGroundControl", from its source: no QGC build runs here), and what it needs back: no popup,
setup complete, the parameters and the plan sync, the streams it never asks for, then its
takeoff-then-arm, go-to, change altitude, pause, Return and Land by SET_MODE."""

import math
import time

import pytest
from pymavlink import mavutil

from kestrel_tools.geodesy import ne_between, offset
from kestrel_tools.harness import (ACCEPTED, ARMED, IN_AIR, PREARM_CHECK, UNSUPPORTED, WALL_FACTOR, Sitl, custom_mode,
                                   int32, mode_name, protocol_version)
from kestrel_tools.harness.flight import ARM, FRAME_GLOBAL, NAN, REPOSITION, REQUEST_MESSAGE, TAKEOFF

QGC_SYSTEM, QGC_COMPONENT = 255, 190  # QGC's own ids (MAV_COMP_ID_MISSIONPLANNER)
GPS_HEALTH = 0x20
PX4_1_4_1 = 1 << 24 | 4 << 16 | 1 << 8
OFFICIAL = 255


def qgc_request_message(c, msg_id, kind, tries=3, ack_wall_s=3.0, msg_wall_s=1.0):
    """QGC's requestMessage: COMMAND_LONG REQUEST_MESSAGE to compid 1, up to `tries` sends with
    an ACK expected within `ack_wall_s`, the message within `msg_wall_s` of an ACCEPTED.
    Returns (result, message, wall seconds it took)."""
    start = time.monotonic()
    for n in range(tries):
        c.m.mav.command_long_send(c.target_system, 1, REQUEST_MESSAGE, n, msg_id, 0, 0, 0, 0, 0, 0)
        ack = c.wait("", lambda m: m.get_type() == "COMMAND_ACK" and m.command == REQUEST_MESSAGE,
                     wall_s=ack_wall_s * WALL_FACTOR, fail=False)
        if ack is None:
            continue
        if ack.result != ACCEPTED:
            return ack.result, None, time.monotonic() - start
        msg = c.wait("", lambda m: m.get_type() in (kind, f"UNKNOWN_{msg_id}"), wall_s=msg_wall_s * WALL_FACTOR,
                     fail=False)
        return ack.result, msg, time.monotonic() - start
    return None, None, time.monotonic() - start


def qgc_parameters(c):
    """QGC's ParameterManager: PARAM_REQUEST_LIST to compid 0, up to 4 sends 5 s apart while
    nothing arrives; then the missing indices re-read by index, 10 at a time. Returns
    ({name: PARAM_VALUE}, param_count, how many re-reads it needed)."""
    values, by_index, count = {}, {}, None
    rereads = 0

    def take(m):
        nonlocal count
        if m.get_type() == "PARAM_VALUE":
            values[m.param_id] = m
            by_index[m.param_index] = m
            count = m.param_count
        return False

    for n in range(4):
        c.m.mav.param_request_list_send(c.target_system, 0)
        # a list is done when every index came; a gap of 1 s of wall time ends the listening
        while count is None or len(by_index) < count:
            before = len(by_index)
            c.wait("", lambda m: take(m) or (count is not None and len(by_index) >= count),
                   wall_s=(5.0 if not by_index else 1.0) * WALL_FACTOR, fail=False)
            if len(by_index) == before:
                break
        if by_index:
            break
    assert count, "no PARAM_VALUE to 4 PARAM_REQUEST_LIST sends, 5 s apart (QGC gives up: 'parameters missing')"
    for _ in range(4):
        missing = [i for i in range(count) if i not in by_index]
        if not missing:
            break
        for k in range(0, len(missing), 10):
            rereads += 1
            for i in missing[k:k + 10]:
                c.m.mav.param_request_read_send(c.target_system, 1, b"", i)
            c.wait("", lambda m: take(m) or all(i in by_index for i in missing[k:k + 10]), wall_s=2.0 * WALL_FACTOR,
                   fail=False)
    missing = [i for i in range(count) if i not in by_index]
    assert not missing, f"parameters missing after QGC's retries: indices {missing[:20]} of {count}"
    return values, count, rereads


def qgc_plan_sync(c, mission_type):
    """MISSION_REQUEST_LIST; MISSION_COUNT must come within 1.5 s (QGC's ack timeout); count 0
    ends it with a MISSION_ACK from QGC."""
    start = time.monotonic()
    c.m.mav.mission_request_list_send(c.target_system, 1, mission_type)
    count = c.wait("", lambda m: m.get_type() == "MISSION_COUNT" and m.mission_type == mission_type,
                   wall_s=1.5 * WALL_FACTOR, fail=False)
    took = time.monotonic() - start
    if count is not None and count.count == 0:
        c.m.mav.mission_ack_send(c.target_system, 1, 0, mission_type)
    return count, took


@pytest.mark.timeout(240)
def test_qgc_connects_without_popups_and_flies(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="10")  # QGC keeps wall time; 10x keeps half of every stream
    sitl.heartbeat_wall_s = 1.0  # QGC beats at 1 Hz from the start
    hb = sitl.wait_heartbeat()
    assert hb.get_srcComponent() == 1, "QGC ignores HEARTBEATs from compids other than 1"
    problems = []

    # 1. AUTOPILOT_VERSION: else "unsupported firmware version", or "not the latest" for OFFICIAL
    result, version, took = qgc_request_message(sitl, 148, "AUTOPILOT_VERSION")
    assert result == ACCEPTED and version is not None, f"REQUEST_MESSAGE(AUTOPILOT_VERSION): {result}, {version}"
    assert version.flight_sw_version >= PX4_1_4_1, \
        f"flight_sw_version {version.flight_sw_version:#010x} below PX4 1.4.1: QGC's unsupported-firmware popup"
    assert version.flight_sw_version & 0xFF != OFFICIAL, "version type OFFICIAL: QGC's 'newer version available' popup"
    # 2. PROTOCOL_VERSION: else QGC turns geofence and rally off
    result, protocol, took = qgc_request_message(sitl, 300, "PROTOCOL_VERSION")
    if result != ACCEPTED or protocol is None or protocol_version(protocol)[2] < 200:
        problems.append(f"PROTOCOL_VERSION: result {result}, message {protocol}: QGC disables fence and rally")
    # 3. COMPONENT_METADATA: UNSUPPORTED at once is the fast path (no ACK: 9 s lost)
    result, _, took = qgc_request_message(sitl, 397, "COMPONENT_METADATA")
    if result is None:
        problems.append(f"REQUEST_MESSAGE(COMPONENT_METADATA) unanswered: {took:.1f} s of QGC's connect lost")
    elif result not in (UNSUPPORTED, ACCEPTED) or took > 1.0:
        problems.append(f"REQUEST_MESSAGE(COMPONENT_METADATA): result {result} after {took:.2f} s")
    # 4. parameters: the whole list, QGC's way
    start = time.monotonic()
    params, count, rereads = qgc_parameters(sitl)
    took = time.monotonic() - start
    print(f"parameters: {count} in {took:.2f} s of wall time, {rereads} re-read batches")
    assert took < 5.0 * WALL_FACTOR, f"the parameter download took {took:.1f} s of wall time (QGC retries after 5 s)"
    # setup complete: else "components require setup" and the Setup view
    need = {"SYS_AUTOSTART": "airframe", "CAL_GYRO0_ID": "gyroscope", "CAL_ACC0_ID": "accelerometer",
            "CAL_MAG0_ID": "compass", "COM_RC_IN_MODE": "radio"}
    missing = [name for name in need if name not in params]
    assert not missing, f"QGC's setup check reads {missing}: missing from the parameter list"
    ints = {name: int32(params[name].param_value) for name in need}
    assert params["SYS_AUTOSTART"].param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32
    for name in ("SYS_AUTOSTART", "CAL_GYRO0_ID", "CAL_ACC0_ID"):
        assert ints[name] != 0, f"{name} 0: '{need[name]} requires setup'"
    has_mag = int32(params["SYS_HAS_MAG"].param_value) if "SYS_HAS_MAG" in params else 1
    assert ints["CAL_MAG0_ID"] != 0 or has_mag == 0, "CAL_MAG0_ID 0 with SYS_HAS_MAG 1: 'compass requires setup'"
    assert ints["COM_RC_IN_MODE"] == 1, f"COM_RC_IN_MODE {ints['COM_RC_IN_MODE']}: QGC wants 1 (no RC) or RC_MAP_*"
    # 5. SYSTEM_TIME from QGC; 6. plan sync: mission, fence, rally
    sitl.m.mav.system_time_send(int(time.time() * 1e6), 0)
    for kind, name in [(0, "mission"), (1, "fence"), (2, "rally")]:
        count_msg, took = qgc_plan_sync(sitl, kind)
        if count_msg is None:
            problems.append(f"no MISSION_COUNT for the {name} within 1.5 s of MISSION_REQUEST_LIST")
        else:
            print(f"{name}: MISSION_COUNT {count_msg.count} after {took * 1000:.0f} ms")
    assert not problems, "\n".join(problems)

    # the streams QGC never asks for (it sends no SET_MESSAGE_INTERVAL to PX4)
    wanted = ["SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "BATTERY_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE",
              "VFR_HUD", "GPS_RAW_INT"]
    seen = {}
    sitl.wait(f"each of {wanted} unasked", lambda m: seen.setdefault(m.get_type(), m) is None or all(w in seen for w in wanted),
              sim_s=10.0)
    status = sitl.wait("SYS_STATUS ready to fly (PREARM_CHECK present, enabled and healthy)",
                       lambda m: m.get_type() == "SYS_STATUS" and all(
                           getattr(m, f) & PREARM_CHECK for f in ("onboard_control_sensors_present",
                                                                  "onboard_control_sensors_enabled",
                                                                  "onboard_control_sensors_health")), sim_s=10.0)
    assert status.onboard_control_sensors_health & GPS_HEALTH
    assert seen["BATTERY_STATUS"].battery_remaining > 0
    assert not sitl.recv(["HEARTBEAT"]).base_mode & ARMED  # HOME_POSITION came before arming

    # takeoff as QGC: NAV_TAKEOFF p1 -1, p7 = current AMSL + 10, before arming; arm on ACCEPTED
    # (the return climbs to 20 m, not PX4's default 60 m: a shorter flight)
    sitl.set_params(COM_DISARM_PRFLT=0.0, RTL_RETURN_ALT=20.0)
    g = sitl.recv(["GLOBAL_POSITION_INT"])
    amsl = g.alt * 1e-3
    h = sitl.recv(["HOME_POSITION"])
    home_lat, home_lon, home_alt = h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3
    assert sitl.command(TAKEOFF, -1, 0, 0, NAN, NAN, NAN, amsl + 10.0) == ACCEPTED, "QGC's takeoff (before arming) refused"
    assert sitl.command(ARM, 1) == ACCEPTED, "QGC's arming after the accepted takeoff refused"
    sitl.wait_mode("AUTO.TAKEOFF", sim_s=3.0)
    sitl.wait_landed_state(IN_AIR, sim_s=20.0)  # "flying" comes only from EXTENDED_SYS_STATE
    sitl.wait_global("at 9.7 m above home", lambda m: m.relative_alt >= 9700, sim_s=20.0)

    # go-to: COMMAND_INT frame GLOBAL, p1 -1, p2 CHANGE_MODE, z = current AMSL
    g = sitl.recv(["GLOBAL_POSITION_INT"])
    goal = offset(home_lat, home_lon, 20.0, 15.0)
    assert sitl.command_int(REPOSITION, FRAME_GLOBAL, -1, 1, 0, NAN, round(goal[0] * 1e7), round(goal[1] * 1e7),
                            g.alt * 1e-3) == ACCEPTED
    sitl.wait_global("within 1 m of QGC's go-to point", lambda m: math.hypot(
        *ne_between(goal[0], goal[1], m.lat * 1e-7, m.lon * 1e-7)) < 1.0, sim_s=30.0)
    # change altitude: NaN lat/lon, p7 = home AMSL + 15
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, NAN, NAN, home_alt + 15.0) == ACCEPTED
    sitl.wait_global("at 15 m above home (QGC's change altitude)", lambda m: abs(m.relative_alt - 15000) < 300, sim_s=20.0)
    # pause while flying back: all NaN
    assert sitl.command_int(REPOSITION, FRAME_GLOBAL, -1, 1, 0, NAN, round(home_lat * 1e7), round(home_lon * 1e7),
                            home_alt + 15.0) == ACCEPTED
    sitl.wait_position("on its way back (over 2 m/s)", lambda m: math.hypot(m.vx, m.vy) > 2.0, sim_s=10.0)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    stopped = sitl.wait_global("stopped by QGC's pause", lambda m: math.hypot(m.vx, m.vy) < 20, sim_s=8.0)  # cm/s
    away = math.hypot(*ne_between(home_lat, home_lon, stopped.lat * 1e-7, stopped.lon * 1e-7))
    assert away > 3.0, f"the pause came too late: {away:.1f} m from home"
    assert mode_name(sitl.recv(["HEARTBEAT"]).custom_mode) == "AUTO.LOITER"
    # Return by SET_MODE (no ACK: QGC watches the HEARTBEAT)
    assert sitl.set_mode("AUTO.RTL") is not None, "SET_MODE AUTO.RTL: no HEARTBEAT in AUTO.RTL"
    sitl.wait_global("back over home (RTL)", lambda m: math.hypot(
        *ne_between(home_lat, home_lon, m.lat * 1e-7, m.lon * 1e-7)) < 2.0, sim_s=60.0)
    # Land by SET_MODE
    assert sitl.set_mode("AUTO.LAND") is not None, "SET_MODE AUTO.LAND: no HEARTBEAT in AUTO.LAND"
    sitl.wait_disarmed(90.0)
    assert custom_mode("AUTO.LAND")
