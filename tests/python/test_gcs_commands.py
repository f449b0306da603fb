"""Issue 9 with pymavlink: identity, home, every mode change by DO_SET_MODE and by SET_MODE,
arming, each command with its result (bad ones leave the state as it was), a retried command
executed once, go-to, change altitude and speed, RTL, offboard, the virtual joystick, each
failsafe, the battery, and the mission protocol's empty answers. Lockstep, the plant's default
seed; waits in simulated time."""

import math
import time

import pytest

from kestrel_tools.geodesy import ne_between, offset
from kestrel_tools.harness import (ACCEPTED, ARMED, DENIED, LANDING, MODES, ON_GROUND, PREARM_CHECK,
                                   TEMPORARILY_REJECTED, UNSUPPORTED, Sitl, mode_name, protocol_version)
from kestrel_tools.harness.flight import (ARM, CAPABILITIES, CHANGE_SPEED, FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT,
                                          GET_HOME, LAND, MISSION_START, NAN, POSITION_ONLY, PREARM_CHECKS, REPOSITION,
                                          REQUEST_MESSAGE, RTL, SET_HOME, SET_INTERVAL, SET_MODE, STORAGE, TAKEOFF,
                                          VELOCITY_ONLY, Joystick, Offboard, home, position, statustexts_since,
                                          take_off)
from kestrel_tools.harness.hold import KES_CMD_SIM_HOLD, sim_hold

# AUTOPILOT_VERSION capabilities (MAV_PROTOCOL_CAPABILITY)
CAP_MISSION_INT, CAP_COMMAND_INT, CAP_SET_ATT_TARGET, CAP_SET_POS_TARGET_LOCAL = 4, 8, 64, 128
CAP_PARAM_ENCODE_BYTEWISE, CAP_MAVLINK2 = 16, 8192
# flights at 20x real time: the streams keep a quarter of their rate at least (at --speed max
# they are decimated to one message in seconds of simulated time); 60 s of flight in 3 s
FLIGHT_SPEED = "20"
# the tests that stream setpoints or sticks in simulated time run at 4x with a loss timeout of
# 2 s: the client's stream must not pause for the timeout (half a second of wall time here),
# however loaded the machine
STREAM_SPEED, STREAM_LOSS_S = "4", 2.0
PX4_1_16_DEV = 1 << 24 | 16 << 16 | 0 << 8 | 0  # major.minor.patch, FIRMWARE_VERSION_TYPE_DEV (0)


def do_set_mode(c, name):
    main, sub = MODES[name]
    return c.command(SET_MODE, 1, main, sub)


def ready(spawn, tmp_path, *args, speed="max", **kwargs):
    sitl = Sitl(spawn, tmp_path, *args, speed=speed, **kwargs)
    sitl.wait_ready()
    return sitl


def hb(c):
    return c.wait("the autopilot's HEARTBEAT", c._autopilot_heartbeat, wall_s=5.0)


# --- identity ------------------------------------------------------------------------------------

def test_identity_heartbeat_version_protocol_and_ready_within_5_s(spawn, tmp_path):
    # 4x: no stream is decimated, so the first ready SYS_STATUS shows when it came
    sitl = Sitl(spawn, tmp_path, speed="4")
    beat = sitl.wait_heartbeat()
    assert (beat.type, beat.autopilot, sitl.target_component) == (2, 12, 1), beat
    assert beat.base_mode & 1 and mode_name(beat.custom_mode) == "AUTO.LOITER", beat
    sitl.wait("ready to arm (SYS_STATUS PREARM_CHECK healthy)",
              lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & PREARM_CHECK, sim_s=10.0)
    assert sitl.sim_ms <= 5000, f"ready to arm at {sitl.sim_ms / 1000:.3f} s of simulated time, not within 5 s"

    result, version = sitl.request_message(148, "AUTOPILOT_VERSION")
    assert result == ACCEPTED and version is not None, (result, version)
    caps = version.capabilities
    for bit, name in [(CAP_MISSION_INT, "MISSION_INT"), (CAP_COMMAND_INT, "COMMAND_INT"), (CAP_MAVLINK2, "MAVLINK2"),
                      (CAP_PARAM_ENCODE_BYTEWISE, "PARAM_ENCODE_BYTEWISE"),
                      (CAP_SET_POS_TARGET_LOCAL, "SET_POSITION_TARGET_LOCAL_NED"),
                      (CAP_SET_ATT_TARGET, "SET_ATTITUDE_TARGET")]:
        assert caps & bit, f"AUTOPILOT_VERSION capabilities {caps:#x} lack {name} ({bit})"
    assert version.flight_sw_version == PX4_1_16_DEV, \
        f"flight_sw_version {version.flight_sw_version:#010x}, not PX4 1.16.0 DEV ({PX4_1_16_DEV:#010x})"
    assert version.flight_sw_version & 0xFF != 255, "version type OFFICIAL: QGC's 'not the latest' popup"
    assert version.middleware_sw_version != 0, "Kestrel's own version belongs in middleware_sw_version"
    assert version.uid != 0
    # REQUEST_AUTOPILOT_CAPABILITIES answers the same message, MAVSDK asks it at connect
    assert sitl.command(CAPABILITIES, 1) == ACCEPTED
    again = sitl.recv(["AUTOPILOT_VERSION"], sim_s=2.0)
    assert again.uid == version.uid and again.capabilities == caps
    # PROTOCOL_VERSION (300), as QGC asks it: max 200, else QGC turns geofence and rally off
    result, protocol = sitl.request_message(300, "PROTOCOL_VERSION")
    assert result == ACCEPTED and protocol is not None, f"REQUEST_MESSAGE(PROTOCOL_VERSION): result {result}, message {protocol}"
    version_, min_version, max_version = protocol_version(protocol)
    assert max_version == 200 and min_version <= 200 and version_ == 200, (version_, min_version, max_version)
    # Kestrel's own version in a STATUSTEXT at start (the client listened from before the start)
    assert any("kestrel" in t.lower() for t in sitl.texts), f"no STATUSTEXT naming Kestrel's version: {sitl.texts}"


def test_ping_is_answered_to_the_sender(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path)
    sitl.wait_heartbeat()
    sitl.m.mav.ping_send(123456789, 42, 0, 0)  # MAVSDK's ping: to everyone
    pong = sitl.wait("PING answer (seq 42, time_usec 123456789, target 255/190)",
                     lambda m: m.get_type() == "PING" and m.seq == 42, sim_s=2.0, grace_wall_s=1.0)
    assert (pong.time_usec, pong.target_system, pong.target_component) == (123456789, 255, 190), pong
    assert pong.get_srcSystem() == sitl.target_system and pong.get_srcComponent() == 1


# --- home ------------------------------------------------------------------------------------------

def test_home_before_arming_get_home_and_set_home(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    assert not hb(sitl).base_mode & ARMED
    lat0, lon0, alt0 = home(sitl)  # streamed before arming
    result, msg = sitl.request_message(242, "HOME_POSITION")
    assert result == ACCEPTED and msg is not None, (result, msg)
    assert sitl.command(GET_HOME) == ACCEPTED, "MAV_CMD_GET_HOME_POSITION (MAVProxy's) not accepted"
    sitl.wait("HOME_POSITION after MAV_CMD_GET_HOME_POSITION", lambda m: m.get_type() == "HOME_POSITION", wall_s=1.0)

    # DO_SET_HOME at a point (param1 0): sent at once, where asked
    lat1, lon1 = offset(lat0, lon0, 30.0, -20.0)
    assert sitl.command(SET_HOME, 0, 0, 0, NAN, lat1, lon1, alt0 + 2.0) == ACCEPTED
    moved = sitl.wait("HOME_POSITION at the point DO_SET_HOME gave",
                      lambda m: m.get_type() == "HOME_POSITION" and abs(m.latitude * 1e-7 - lat1) < 5e-6, wall_s=2.0)
    n, e = ne_between(lat0, lon0, moved.latitude * 1e-7, moved.longitude * 1e-7)
    # COMMAND_LONG carries degrees as float32: 0.21 m of rounding at 47 deg
    assert abs(n - 30.0) < 0.5 and abs(e + 20.0) < 0.5 and abs(moved.altitude * 1e-3 - alt0 - 2.0) < 0.05, (n, e, moved)
    # bad ones: DENIED, home unchanged
    for bad in [(0, 0, 0, NAN, 91.0, lon0, alt0), (0, 0, 0, NAN, lat0, 181.0, alt0), (0, 0, 0, NAN, NAN, NAN, NAN),
                (0, 0, 0, NAN, lat0, lon0, math.inf)]:
        assert sitl.command(SET_HOME, *bad) == DENIED, f"DO_SET_HOME {bad} not DENIED"
    assert abs(home(sitl)[0] - lat1) < 5e-6, "a refused DO_SET_HOME moved home"
    # param1 1: here
    assert sitl.command(SET_HOME, 1, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    here = sitl.wait("HOME_POSITION back at the vehicle",
                     lambda m: m.get_type() == "HOME_POSITION" and abs(m.latitude * 1e-7 - lat0) < 1e-5, wall_s=2.0)
    assert abs(here.altitude * 1e-3 - alt0) < 1.0
    # set again at arming
    assert sitl.command(SET_HOME, 0, 0, 0, NAN, lat1, lon1, alt0) == ACCEPTED
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    assert sitl.command(ARM, 1) == ACCEPTED
    at_arming = sitl.wait("HOME_POSITION re-set at arming",
                          lambda m: m.get_type() == "HOME_POSITION" and abs(m.latitude * 1e-7 - lat0) < 1e-5, wall_s=2.0)
    assert abs(at_arming.longitude * 1e-7 - lon0) < 1e-5


# --- arming ----------------------------------------------------------------------------------------

def test_arming_refused_when_not_ready_and_accepted_when_ready(spawn, tmp_path):
    # paced, so that the arming reaches the autopilot before it is ready (at most 5 s)
    sitl = Sitl(spawn, tmp_path, speed="1")
    sitl.wait_heartbeat()
    status = sitl.recv(["SYS_STATUS"])
    if status.onboard_control_sensors_health & PREARM_CHECK:
        pytest.fail(f"ready to arm already at {sitl.sim_ms / 1000:.3f} s: too early to test a refusal")
    since = len(sitl.texts)
    assert sitl.command(ARM, 1) == DENIED
    sitl.wait_text("'Arming denied: ...'", lambda t: "Arming denied" in t, since=since)
    assert not hb(sitl).base_mode & ARMED
    sitl.wait_ready(sim_limit_s=6.0)
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    assert sitl.command(ARM, 1) == ACCEPTED
    sitl.wait_armed()
    assert sitl.command(ARM, 0) == ACCEPTED
    sitl.wait_disarmed(3.0)


def test_a_retry_within_a_second_is_acked_again_and_executed_once(spawn, tmp_path):
    sitl = ready(spawn, tmp_path, speed="4")
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    since = len(sitl.texts)
    ack_of = lambda cmd, what: sitl.wait(what, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, wall_s=2.0)
    # the retry of a ground station whose ACK was lost: sent after the ACK came, confirmation 1
    sitl.m.mav.command_long_send(sitl.target_system, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack_of(ARM, "the arming's COMMAND_ACK").result == ACCEPTED
    sitl.m.mav.command_long_send(sitl.target_system, 1, TAKEOFF, 0, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert ack_of(TAKEOFF, "the takeoff's COMMAND_ACK").result == ACCEPTED
    sitl.m.mav.command_long_send(sitl.target_system, 1, TAKEOFF, 1, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert ack_of(TAKEOFF, "the COMMAND_ACK of the takeoff's retry (its first ACK lost)").result == ACCEPTED
    sitl.wait_for(1.5)
    takeoffs = [t for t in sitl.texts[since:] if t.startswith("Takeoff to")]
    assert len(takeoffs) == 1, f"NAV_TAKEOFF executed {len(takeoffs)} times: {statustexts_since(sitl, since)}"
    # a retry sent at once, before the first is answered: answered, executed once
    since = len(sitl.texts)
    land = (0, 0, 0, NAN, NAN, NAN, NAN)
    sitl.m.mav.command_long_send(sitl.target_system, 1, LAND, 0, *land)
    sitl.m.mav.command_long_send(sitl.target_system, 1, LAND, 1, *land)
    assert ack_of(LAND, "the landing's COMMAND_ACK").result == ACCEPTED
    second = sitl.wait("", lambda m: m.get_type() == "COMMAND_ACK" and m.command == LAND, wall_s=1.5, fail=False)
    print(f"a retry sent before the first answer got {'its own ACK' if second else 'the one ACK only'}")
    sitl.wait_for(1.5)
    landings = [t for t in sitl.texts[since:] if t.startswith("Landing")]
    assert len(landings) == 1, f"NAV_LAND executed {len(landings)} times: {statustexts_since(sitl, since)}"
    # the same command again, new (confirmation 0) after another one: executed again
    assert do_set_mode(sitl, "AUTO.LOITER") == ACCEPTED
    sitl.wait_mode("AUTO.LOITER", sim_s=3.0)
    assert sitl.command(LAND, *land) == ACCEPTED
    sitl.wait_mode("AUTO.LAND", sim_s=3.0)


# --- modes -----------------------------------------------------------------------------------------

@pytest.mark.timeout(180)
@pytest.mark.parametrize("mechanism", ["DO_SET_MODE", "SET_MODE", "pymavlink"])
def test_every_mode_change(spawn, tmp_path, mechanism):
    """In flight: Hold, Position and Altitude (with the joystick's stream), Return, Land; refused:
    Offboard without setpoints, Mission without a mission (both with a reason)."""
    sitl = Sitl(spawn, tmp_path, speed=STREAM_SPEED)
    take_off(sitl, 5.0)
    sitl.set_params(COM_RC_LOSS_T=STREAM_LOSS_S)
    stick = Joystick(sitl)
    stick.start()
    sitl.wait_for(0.5)
    pymav_names = {"AUTO.LOITER": "LOITER", "POSCTL": "POSCTL", "ALTCTL": "ALTCTL", "AUTO.RTL": "RTL",
                   "AUTO.LAND": "LAND", "OFFBOARD": "OFFBOARD", "AUTO.MISSION": "MISSION"}

    def change(name, refused=False):
        if mechanism == "DO_SET_MODE":
            return do_set_mode(sitl, name)
        if mechanism == "SET_MODE":  # no ACK: the HEARTBEAT shows it (a refusal once is enough)
            return ACCEPTED if sitl.set_mode(name, attempts=1 if refused else 3) is not None else None
        sitl.m.target_system, sitl.m.target_component = sitl.target_system, 1
        sitl.m.set_mode(pymav_names[name])
        ack = sitl.wait(f"COMMAND_ACK of pymavlink's set_mode('{pymav_names[name]}')",
                        lambda m: m.get_type() == "COMMAND_ACK" and m.command == SET_MODE, sim_s=3.0, grace_wall_s=2.0)
        return ack.result

    for name in ["POSCTL", "ALTCTL", "AUTO.LOITER", "POSCTL", "AUTO.LOITER"]:
        assert change(name) == ACCEPTED, f"{mechanism} to {name} refused"
        sitl.wait_mode(name)
    for name, why in [("OFFBOARD", "offboard"), ("AUTO.MISSION", "mission")]:
        since = len(sitl.texts)
        result = change(name, refused=True)
        if mechanism != "SET_MODE":
            assert result in (DENIED, TEMPORARILY_REJECTED), f"{mechanism} to {name}: result {result}, not refused"
        sitl.wait_text(f"why {name} is refused (naming {why})", lambda t: why in t.lower(), since=since, sim_s=3.0)
        assert mode_name(hb(sitl).custom_mode) == "AUTO.LOITER", f"a refused {name} changed the mode"
    assert change("AUTO.RTL") == ACCEPTED
    sitl.wait_mode("AUTO.RTL")
    assert change("AUTO.LAND") == ACCEPTED
    sitl.wait_mode("AUTO.LAND")
    sitl.wait_landed_state(LANDING, sim_s=3.0)
    stick.stop()
    sitl.wait_disarmed(40.0)


# --- commands: results, and bad ones change nothing -----------------------------------------------

def test_bad_and_unknown_commands_are_refused_and_change_nothing(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    before = hb(sitl)
    lat, lon, alt = home(sitl)
    cases = [
        ("ARM_DISARM p1 NaN", (ARM, NAN), DENIED),
        ("ARM_DISARM p1 2", (ARM, 2), DENIED),
        ("NAV_TAKEOFF p7 inf", (TAKEOFF, 0, 0, 0, NAN, NAN, NAN, math.inf), DENIED),
        ("NAV_TAKEOFF p7 20000 m", (TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 20000.0), DENIED),
        ("DO_SET_MODE p2 NaN", (SET_MODE, 1, NAN, 0), DENIED),
        ("DO_REPOSITION latitude 95", (REPOSITION, -1, 1, 0, NAN, 95.0, lon, alt + 10), DENIED),
        ("DO_REPOSITION longitude -190", (REPOSITION, -1, 1, 0, NAN, lat, -190.0, alt + 10), DENIED),
        ("DO_REPOSITION altitude inf", (REPOSITION, -1, 1, 0, NAN, lat, lon, math.inf), DENIED),
        ("DO_CHANGE_SPEED NaN", (CHANGE_SPEED, 1, NAN, -1), DENIED),
        ("DO_CHANGE_SPEED -5 m/s", (CHANGE_SPEED, 1, -5.0, -1), DENIED),
        ("DO_CHANGE_SPEED 500 m/s", (CHANGE_SPEED, 1, 500.0, -1), DENIED),
        ("DO_SET_HOME latitude 91", (SET_HOME, 0, 0, 0, NAN, 91.0, lon, alt), DENIED),
        ("REQUEST_MESSAGE NaN", (REQUEST_MESSAGE, NAN), DENIED),
        ("SET_MESSAGE_INTERVAL NaN", (SET_INTERVAL, 30, NAN), DENIED),
        ("PREFLIGHT_STORAGE p1 7", (STORAGE, 7), DENIED),
        ("MISSION_START without a mission", (MISSION_START, 0, 0), DENIED),
        ("unknown MAV_CMD_USER_2", (31011,), UNSUPPORTED),
        ("KES_CMD_SIM_HOLD p2 7", (31010, 1.0, 7), DENIED),
        ("unknown MAV_CMD_DO_SET_SERVO", (183, 1, 1500), UNSUPPORTED),
    ]
    wrong = []
    for what, (cmd, *params), expected in cases:
        got = sitl.command(cmd, *params)
        if got != expected:
            wrong.append(f"{what}: result {got}, expected {expected}")
    assert not wrong, "\n".join(wrong)
    after = hb(sitl)
    assert not after.base_mode & ARMED and after.custom_mode == before.custom_mode, after
    assert abs(home(sitl)[0] - lat) < 1e-7, "a refused command moved home"
    sitl.wait_landed_state(ON_GROUND, sim_s=40.0)  # at --speed max a 1 Hz stream is decimated to one in ~17 s
    # another system's command: no answer, no effect (one send: a resend would be answered by nobody too)
    sitl.m.mav.command_long_send(sitl.target_system + 1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    sitl.m.mav.command_long_send(sitl.target_system + 1, 1, TAKEOFF, 0, 0, 0, 0, NAN, NAN, NAN, NAN)
    sitl.expect_none("COMMAND_ACK to a command for another system",
                     lambda m: m.get_type() == "COMMAND_ACK" and m.command in (ARM, TAKEOFF), sim_s=2.0)
    assert not hb(sitl).base_mode & ARMED
    # COMMAND_INT: an unknown frame's takeoff is refused, a relative one is read as such (below)
    assert sitl.command_int(TAKEOFF, 99, 0, 0, 0, NAN, 0, 0, 10.0) in (DENIED, UNSUPPORTED)


def test_a_field_that_breaks_its_rule_is_denied_with_a_statustext_naming_it(spawn, tmp_path):
    """Issue 18, item 4: every field of every command has its rule (docs/PORTS-AND-MESSAGES.md
    "Field rules"). NAV_TAKEOFF's param4 (yaw) at +inf used to be accepted and ignored: now the
    takeoff is DENIED before anything acts on it, one STATUSTEXT names the field, and nothing
    changes; so for a COMMAND_INT latitude beyond 90 degrees. The same takeoff with a NaN yaw
    (MAVSDK's) is accepted."""
    sitl = ready(spawn, tmp_path)
    before = hb(sitl)
    since = len(sitl.texts)
    assert sitl.command(TAKEOFF, 0, 0, 0, math.inf, NAN, NAN, NAN) == DENIED
    text = sitl.wait_text("naming NAV_TAKEOFF's param4", lambda t: "param4" in t, since=since)
    assert text.startswith("Takeoff denied: param4 Yaw inf"), text
    assert len(text.encode()) <= 50, f"{text!r}: more than one STATUSTEXT chunk"
    since = len(sitl.texts)
    time.sleep(1.1)  # these texts share one rate limit: one a second of wall time
    assert sitl.command_int(TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, NAN, 950_000_000, 0, 10.0) == DENIED
    text = sitl.wait_text("naming COMMAND_INT's x", lambda t: t.startswith("Takeoff denied: x Latitude"), since=since)
    assert "950000000" in text, text
    after = hb(sitl)
    assert not after.base_mode & ARMED and after.custom_mode == before.custom_mode, after
    assert not [t for t in sitl.texts[since:] if t.startswith("Takeoff to")], statustexts_since(sitl, since)
    assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED


@pytest.mark.parametrize("how", ["long-relative", "long-amsl", "int-relative", "int-global"])
def test_takeoff_altitude_meanings(spawn, tmp_path, how):
    """COMMAND_LONG param7 below home's AMSL altitude means metres above home (MAVProxy's
    `takeoff 10`), said in a STATUSTEXT; above it, AMSL (PX4's); COMMAND_INT honours its frame."""
    sitl = Sitl(spawn, tmp_path, speed=FLIGHT_SPEED)
    sitl.wait_ready()
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    _, _, alt = home(sitl)
    since = len(sitl.texts)
    height = 6.0
    if how == "long-relative":
        assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, height) == ACCEPTED
        sitl.wait_text("naming the meaning used (above home)", lambda t: "above home" in t.lower(), since=since)
    elif how == "long-amsl":
        assert sitl.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt + height) == ACCEPTED
    elif how == "int-relative":
        assert sitl.command_int(TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, NAN, 0, 0, height) == ACCEPTED
    else:
        assert sitl.command_int(TAKEOFF, FRAME_GLOBAL, 0, 0, 0, NAN, 0, 0, alt + height) == ACCEPTED
    assert sitl.command(ARM, 1) == ACCEPTED
    sitl.wait_global(f"at {height - 0.2:.1f} m above home", lambda g: g.relative_alt >= (height - 0.2) * 1000, sim_s=20.0)
    sitl.wait_for(4.0)
    rel = position(sitl)[3]
    assert abs(rel - height) < 0.3, f"{how}: took off to {rel:.2f} m above home, not {height:g}"
    # disarming in flight: only forced
    since = len(sitl.texts)
    assert sitl.command(ARM, 0) == DENIED
    sitl.wait_text("why the disarm is refused", lambda t: "disarm" in t.lower(), since=since)
    assert hb(sitl).base_mode & ARMED


# --- go-to, change altitude, speed, pause -----------------------------------------------------------

@pytest.mark.timeout(180)
@pytest.mark.parametrize("source", ["estimator", "truth"])
def test_reposition_goto_change_altitude_change_speed_and_pause(spawn, tmp_path, source):
    # flown on the estimator (as by default) and on ground truth (--truth: the reference and the
    # controllers alone, without the estimate's lag)
    # --allow-sim-hold: the test holds the simulation (KES_CMD_SIM_HOLD) for its pause below
    truth = ["--truth"] if source == "truth" else []
    sitl = Sitl(spawn, tmp_path, "--allow-sim-hold", *truth, speed=FLIGHT_SPEED, truth_log=True)
    take_off(sitl, 5.0)
    lat0, lon0, home_alt = home(sitl)
    lat, lon, amsl, _ = position(sitl)
    # go-to as QGC sends it: COMMAND_INT frame GLOBAL, z = current AMSL, p1 -1, p2 CHANGE_MODE
    goal = offset(lat0, lon0, 25.0, 0.0)
    assert sitl.command_int(REPOSITION, FRAME_GLOBAL, -1, 1, 0, NAN, round(goal[0] * 1e7), round(goal[1] * 1e7),
                            amsl) == ACCEPTED
    sitl.wait_mode("AUTO.LOITER")
    at = sitl.wait_global("within 1 m of the go-to point 25 m north",
                          lambda g: math.hypot(*ne_between(goal[0], goal[1], g.lat * 1e-7, g.lon * 1e-7)) < 1.0, sim_s=30.0)
    assert abs(at.alt * 1e-3 - amsl) < 1.0, f"the go-to changed the altitude: {at.alt * 1e-3:.2f} m vs {amsl:.2f} m"
    # change altitude as QGC: COMMAND_LONG, NaN lat/lon (keep), p7 home AMSL + 12
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, NAN, NAN, home_alt + 12.0) == ACCEPTED
    up = sitl.wait_global("at 12 m above home (change altitude)", lambda g: abs(g.relative_alt - 12000) < 300, sim_s=20.0)
    assert math.hypot(*ne_between(goal[0], goal[1], up.lat * 1e-7, up.lon * 1e-7)) < 1.5, "NaN lat/lon moved the vehicle"
    # DO_CHANGE_SPEED 2 m/s ground speed, then a go-to 20 m east, its top speed checked on the
    # plant's truth at the end
    assert sitl.command(CHANGE_SPEED, 1, 2.0, -1) == ACCEPTED
    east = offset(goal[0], goal[1], 0.0, 20.0)
    t_east = sitl.sim_ms / 1000.0
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, east[0], east[1], home_alt + 12.0) == ACCEPTED
    sitl.wait("within 1 m of the point 20 m east", lambda m: m.get_type() == "LOCAL_POSITION_NED"
              and math.hypot(*ne_between(east[0], east[1], *position_of(sitl))) < 1.0, sim_s=40.0)
    t_there = sitl.sim_ms / 1000.0
    # pause (all NaN, QGC's): stops where it is, mid-way. The go-to back and the pause are sent
    # while the simulation is held (KES_CMD_SIM_HOLD), 2 s of simulated time apart: at 20x a
    # loaded machine could otherwise deliver the pause when the vehicle is nearly there
    back = offset(goal[0], goal[1], 0.0, 0.0)
    held = sim_hold(sitl, 0.0)
    assert sitl.command(CHANGE_SPEED, 1, -2, -1) == ACCEPTED  # -2: back to the default (MPC_XY_CRUISE)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, back[0], back[1], home_alt + 12.0) == ACCEPTED
    sim_hold(sitl, held + 2.0)
    moving = sitl.last["LOCAL_POSITION_NED"]
    assert math.hypot(moving.vx, moving.vy) > 3.0, f"2 s into the go-to back: {math.hypot(moving.vx, moving.vy):.2f} m/s"
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    assert sitl.command(KES_CMD_SIM_HOLD, -1) == ACCEPTED
    t0 = sitl.sim_ms
    sitl.wait_position("stopped after the pause (below 0.2 m/s)", lambda p: math.hypot(p.vx, p.vy) < 0.2, sim_s=6.0)
    where = position(sitl)
    left = math.hypot(*ne_between(back[0], back[1], where[0], where[1]))
    assert left > 3.0, f"the pause did not stop the go-to: {left:.1f} m from its goal after {(sitl.sim_ms - t0) / 1000:.1f} s"
    sitl.wait_for(3.0)
    later = position(sitl)
    assert math.hypot(*ne_between(where[0], where[1], later[0], later[1])) < 0.5, "not holding after the pause"
    # what the vehicle really flew on the go-to east (the plant's truth at every step): the
    # jerk-limited reference (MPC_JERK_AUTO 4 m/s³) peaks at 2.02-2.04 m/s on ground truth and
    # at 2.20-2.38 m/s on the estimator (the estimate's error on top), 30 runs each at a load
    # average of 5-7 on 2 cores; the bounds leave that margin. (The reference stepping its
    # acceleration 0 -> 3 m/s² had overshot to 2.23-2.33 and 2.42-2.55 m/s.)
    sitl.proc.stop()
    top = max(math.hypot(r["vn_mps"], r["ve_mps"]) for r in sitl.truth() if t_east <= r["time_s"] <= t_there)
    bound = {"estimator": 2.45, "truth": 2.10}[source]
    assert 1.8 < top < bound, f"true top speed {top:.2f} m/s after DO_CHANGE_SPEED 2 on the {source} (bound {bound})"


def position_of(c):
    g = c.last.get("GLOBAL_POSITION_INT")
    return (g.lat * 1e-7, g.lon * 1e-7) if g else (0.0, 0.0)


# --- return to launch ------------------------------------------------------------------------------

@pytest.mark.timeout(180)
def test_return_to_launch_climbs_returns_lands_and_disarms(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=FLIGHT_SPEED)
    take_off(sitl, 5.0)
    sitl.set_params(RTL_RETURN_ALT=15.0, RTL_DESCEND_ALT=8.0, RTL_LAND_DELAY=0.0)
    lat0, lon0, home_alt = home(sitl)
    away = offset(lat0, lon0, 30.0, 10.0)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, away[0], away[1], home_alt + 5.0) == ACCEPTED
    sitl.wait_global("within 1 m of the point 30 m N 10 m E", lambda g: math.hypot(
        *ne_between(away[0], away[1], g.lat * 1e-7, g.lon * 1e-7)) < 1.0, sim_s=30.0)
    assert sitl.command(RTL) == ACCEPTED
    sitl.wait_mode("AUTO.RTL")
    track = []

    def record(m):
        if m.get_type() == "GLOBAL_POSITION_INT":
            track.append((math.hypot(*ne_between(lat0, lon0, m.lat * 1e-7, m.lon * 1e-7)), m.relative_alt * 1e-3))
        return False

    sitl.wait("the return: over home", lambda m: record(m) or (track and track[-1][0] < 1.5), sim_s=60.0)
    start_distance = track[0][0]
    # climbed to RTL_RETURN_ALT before coming back (no more than 2 m closer below 14.5 m)
    early = [alt for d, alt in track if d > start_distance - 2.0]
    assert max(alt for _, alt in track) >= 14.5, f"did not climb to RTL_RETURN_ALT 15: top {max(a for _, a in track):.2f} m"
    assert all(alt >= 14.0 for d, alt in track if d < start_distance - 2.0 and d > 5.0), \
        f"came back below RTL_RETURN_ALT: {[(round(d, 1), round(a, 1)) for d, a in track if a < 14.0][:10]}"
    assert early
    sitl.wait_disarmed(90.0)
    lat, lon, _, rel = position(sitl)
    assert math.hypot(*ne_between(lat0, lon0, lat, lon)) < 1.5 and abs(rel) < 0.5, "landed away from home"


# --- offboard --------------------------------------------------------------------------------------

@pytest.mark.timeout(180)
def test_offboard_position_and_velocity_steps_then_loss_holds(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=STREAM_SPEED)
    take_off(sitl, 5.0)
    sitl.set_params(COM_OF_LOSS_T=STREAM_LOSS_S)
    p = sitl.recv(["LOCAL_POSITION_NED"])
    x0, y0, z0 = p.x, p.y, p.z
    yaw = sitl.recv(["ATTITUDE"]).yaw
    stream = Offboard(sitl)
    stream.set(POSITION_ONLY, (x0, y0, z0), yaw=yaw)
    stream.start()
    sitl.wait_for(1.0)  # a live stream (20 Hz) before asking for OFFBOARD, as PX4 needs
    assert do_set_mode(sitl, "OFFBOARD") == ACCEPTED
    sitl.wait_mode("OFFBOARD")
    # position step: 5 m north
    stream.set(POSITION_ONLY, (x0 + 5.0, y0, z0), yaw=yaw)
    t0 = sitl.sim_ms
    sitl.wait_position("within 0.3 m of the 5 m north step", lambda m: abs(m.x - x0 - 5.0) < 0.3 and abs(m.y - y0) < 0.3,
                       sim_s=10.0)
    print(f"position step: 4.7 m at {(sitl.sim_ms - t0) / 1000:.2f} s")
    sitl.wait_for(3.0)
    q = sitl.recv(["LOCAL_POSITION_NED"])
    assert abs(q.x - x0 - 5.0) < 0.3 and abs(q.z - z0) < 0.3, f"not holding the step: {q}"
    # velocity step: 1.5 m/s east, level
    stream.set(VELOCITY_ONLY, vel=(0.0, 1.5, 0.0))
    sitl.wait_for(3.0)
    vs = [sitl.recv(["LOCAL_POSITION_NED"]) for _ in range(10)]
    vy = sum(v.vy for v in vs) / len(vs)
    vx = sum(v.vx for v in vs) / len(vs)
    assert abs(vy - 1.5) < 0.2 and abs(vx) < 0.2, f"velocity step 1.5 m/s east: flew vx {vx:.2f} vy {vy:.2f}"
    # the stream stops: Hold after COM_OF_LOSS_T
    since = len(sitl.texts)
    stream.stop()
    t_stop = sitl.sim_ms
    sitl.wait_mode("AUTO.LOITER", sim_s=STREAM_LOSS_S + 3.0)
    assert sitl.sim_ms - t_stop >= STREAM_LOSS_S * 1000 - 300, "Hold before COM_OF_LOSS_T"
    print(f"Hold {(sitl.sim_ms - t_stop) / 1000:.2f} s after the last setpoint")
    sitl.wait_text("saying offboard was lost", lambda t: "offboard" in t.lower(), since=since, sim_s=2.0)
    sitl.wait_position("stopped in Hold", lambda m: math.hypot(m.vx, m.vy) < 0.3, sim_s=6.0)


# --- virtual joystick ------------------------------------------------------------------------------

@pytest.mark.timeout(180)
def test_virtual_joystick_flies_posctl_and_its_loss_holds(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=STREAM_SPEED)
    take_off(sitl, 5.0)
    sitl.set_params(COM_RC_LOSS_T=STREAM_LOSS_S)
    stick = Joystick(sitl)
    stick.start()
    sitl.wait_for(0.5)
    assert do_set_mode(sitl, "POSCTL") == ACCEPTED
    sitl.wait_mode("POSCTL")
    # centred sticks hold position and altitude
    a = sitl.recv(["LOCAL_POSITION_NED"])
    sitl.wait_for(3.0)
    b = sitl.recv(["LOCAL_POSITION_NED"])
    assert math.hypot(b.x - a.x, b.y - a.y) < 0.5 and abs(b.z - a.z) < 0.3, f"centred sticks drift: {a} -> {b}"
    heading = sitl.recv(["ATTITUDE"]).yaw
    # half stick forward: forward along the heading, at about half of MPC_VEL_MANUAL at most
    stick.x = 500
    sitl.wait_for(4.0)
    v = sitl.recv(["LOCAL_POSITION_NED"])
    forward = v.vx * math.cos(heading) + v.vy * math.sin(heading)
    side = -v.vx * math.sin(heading) + v.vy * math.cos(heading)
    assert 1.0 < forward <= 5.5 and abs(side) < 0.3 * forward, f"pitch stick 500: forward {forward:.2f} side {side:.2f} m/s"
    # centred: stops
    stick.x = 0
    sitl.wait_position("stopped after centring the stick", lambda m: math.hypot(m.vx, m.vy) < 0.3, sim_s=6.0)
    # throttle up: climbs; yaw stick: turns
    stick.z, stick.r = 1000, 500
    sitl.wait_position("climbing at over 0.5 m/s with throttle 1000", lambda m: m.vz < -0.5, sim_s=4.0)
    turn = sitl.wait("yaw rate over 0.3 rad/s with yaw stick 500", lambda m: m.get_type() == "ATTITUDE" and m.yawspeed > 0.3,
                     sim_s=4.0)
    assert turn
    stick.z, stick.r = 500, 0
    # roll right: moves right of the heading
    sitl.wait_for(2.0)
    heading = sitl.recv(["ATTITUDE"]).yaw
    stick.y = 500
    sitl.wait_for(4.0)
    v = sitl.recv(["LOCAL_POSITION_NED"])
    side = -v.vx * math.sin(heading) + v.vy * math.cos(heading)
    assert side > 1.0, f"roll stick 500: {side:.2f} m/s to the right"
    # the stick stops: Hold after COM_RC_LOSS_T
    since = len(sitl.texts)
    stick.stop()
    t_stop = sitl.sim_ms
    sitl.wait_mode("AUTO.LOITER", sim_s=STREAM_LOSS_S + 3.0)
    assert sitl.sim_ms - t_stop >= STREAM_LOSS_S * 1000 - 300, "Hold before COM_RC_LOSS_T"
    sitl.wait_text("saying the manual input was lost", lambda t: "manual" in t.lower() or "rc" in t.lower(), since=since,
                   sim_s=2.0)


# --- failsafes -------------------------------------------------------------------------------------

@pytest.mark.timeout(180)
@pytest.mark.parametrize("action,mode", [(2, "AUTO.RTL"), (3, "AUTO.LAND"), (1, "AUTO.LOITER")])
def test_gcs_heartbeat_loss_does_nav_dll_act(spawn, tmp_path, action, mode):
    sitl = Sitl(spawn, tmp_path, speed="10")
    sitl.heartbeat_wall_s = 1.0  # QGC's 1 Hz
    take_off(sitl, 5.0)
    # (COM_RC_LOSS_T 5 s: a client's hiccup of 50 ms of wall time is 0.5 s of simulated time here)
    sitl.set_params(COM_DL_LOSS_T=5.0, NAV_DLL_ACT=action, RTL_RETURN_ALT=8.0, COM_RC_LOSS_T=5.0)
    # 30 m from home, so that a return is still under way when the link comes back
    lat0, lon0, home_alt = home(sitl)
    away = offset(lat0, lon0, 30.0, 0.0)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, away[0], away[1], home_alt + 5.0) == ACCEPTED
    sitl.wait_global("30 m north", lambda g: math.hypot(*ne_between(away[0], away[1], g.lat * 1e-7, g.lon * 1e-7)) < 1.0,
                     sim_s=30.0)
    if action == 1:  # Hold is seen as a change only from another mode: fly POSCTL with the stick
        stick = Joystick(sitl)
        stick.start()
        assert do_set_mode(sitl, "POSCTL") == ACCEPTED
        sitl.wait_mode("POSCTL")
    # heartbeats go on for 8 s: no failsafe
    since = len(sitl.texts)
    sitl.wait_for(8.0)
    assert not any("lost" in t.lower() for t in sitl.texts[since:]), statustexts_since(sitl, since)
    sitl.heartbeat_wall_s = None
    t_last = sitl.sim_ms
    # lost after COM_DL_LOSS_T of silence in both clocks: 5 s of wall time is 50 s of simulated
    # time here (the joystick of the Hold case keeps beating: its own loss would hold too)
    sitl.wait_text("saying the data link was lost", lambda t: "link" in t.lower() and "lost" in t.lower(), since=since,
                   sim_s=150.0)
    lost_after = (sitl.sim_ms - t_last) / 1000
    assert lost_after >= 4.5, f"data link lost {lost_after:.1f} s after the last heartbeat, before COM_DL_LOSS_T 5 s"
    sitl.wait_mode(mode, sim_s=5.0)
    # the link comes back: the failsafe's mode stays (PX4 clears it on a mode change or disarm)
    sitl.heartbeat_wall_s = 1.0
    sitl.wait_for(2.0)
    beat = hb(sitl)
    if mode in ("AUTO.LAND", "AUTO.RTL") and not beat.base_mode & ARMED:
        # the failsafe ran to its end (landed, disarmed) before the link came back: on a busy
        # machine the 5 s of wall time the loss needs can be a minute of simulated time here
        assert any("Landed" in t for t in sitl.texts[since:]), statustexts_since(sitl, since)
        return
    assert mode_name(beat.custom_mode) == mode, "the failsafe's mode left when the link came back"


@pytest.mark.timeout(120)
def test_no_failsafe_without_a_ground_station_heartbeat_ever(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="10")
    take_off(sitl, 3.0)
    sitl.set_params(COM_DL_LOSS_T=5.0, NAV_DLL_ACT=3)
    since = len(sitl.texts)
    sitl.wait_for(80.0)  # 8 s of wall time: past COM_DL_LOSS_T in both clocks
    assert mode_name(hb(sitl).custom_mode) == "AUTO.LOITER", "a data-link failsafe without any GCS heartbeat heard"
    assert not any("lost" in t.lower() for t in sitl.texts[since:]), statustexts_since(sitl, since)


@pytest.mark.timeout(180)
def test_low_battery_warns_returns_and_lands(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=FLIGHT_SPEED)
    sitl.wait_ready()
    # 100 mAh at about 20 A of hover: low (50 %) after about 9 s, critical (30 %) 13 s, emergency (10 %) 16 s
    sitl.set_params(BAT1_CAPACITY=100.0, SIM_BAT_MIN_PCT=0.0, BAT_LOW_THR=0.5, BAT_CRIT_THR=0.3, BAT_EMERGEN_THR=0.1,
                    COM_LOW_BAT_ACT=3, RTL_RETURN_ALT=6.0, RTL_DESCEND_ALT=4.0)
    since = len(sitl.texts)
    take_off(sitl, 5.0)
    lat0, lon0, home_alt = home(sitl)
    away = offset(lat0, lon0, 15.0, 0.0)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, away[0], away[1], home_alt + 5.0) == ACCEPTED
    low = sitl.wait_text("the low-battery warning", lambda t: "battery" in t.lower() and "low" in t.lower(), since=since,
                         sim_s=40.0)
    battery_at = lambda: sitl.fresh(147, "BATTERY_STATUS").battery_remaining
    remaining = battery_at()
    assert 25 <= remaining <= 52, f"warned '{low}' at {remaining} % (BAT_LOW_THR 50 %)"
    sitl.wait_mode("AUTO.RTL", sim_s=20.0)
    remaining = battery_at()
    assert 5 <= remaining <= 32, f"returned at {remaining} % (BAT_CRIT_THR 30 %)"
    sitl.wait_mode("AUTO.LAND", sim_s=20.0)
    remaining = battery_at()
    assert remaining <= 12, f"landed at {remaining} % (BAT_EMERGEN_THR 10 %)"
    texts = sitl.texts[since:]
    assert sum("battery" in t.lower() for t in texts) >= 3, f"each threshold announced: {' | '.join(texts)}"
    sitl.wait_disarmed(60.0)


def test_battery_status_drains_in_flight_sags_under_load_and_stops_at_its_floor(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=FLIGHT_SPEED)
    sitl.wait_ready()
    rest = sitl.fresh(147, "BATTERY_STATUS")
    status = sitl.fresh(1, "SYS_STATUS")
    assert rest.battery_remaining == 100 and status.battery_remaining == 100, (rest, status)
    v_rest = rest.voltages[0]
    assert 15500 <= v_rest <= 16300, f"4 cells at 4.05 V at rest: {v_rest} mV"  # BAT1_N_CELLS 4, V_CHARGED 4.05
    assert status.voltage_battery == v_rest or abs(status.voltage_battery - v_rest) < 50
    sitl.set_params(BAT1_CAPACITY=200.0)  # SIM_BAT_MIN_PCT stays 50 %
    take_off(sitl, 4.0)
    sitl.wait_for(5.0)
    hover = sitl.fresh(147, "BATTERY_STATUS")
    assert hover.current_battery > 500, f"hover current {hover.current_battery / 100:.1f} A"  # cA
    assert hover.voltages[0] < v_rest - 50, f"no sag under load: {hover.voltages[0]} mV vs {v_rest} mV at rest"
    assert hover.battery_remaining < 100 and hover.current_consumed > 0, hover
    sitl.wait_for(40.0)  # 200 mAh at 20 A: 36 s to empty, floored at 50 %
    floor = sitl.fresh(147, "BATTERY_STATUS")
    assert floor.battery_remaining == 50, f"SIM_BAT_MIN_PCT 50: {floor.battery_remaining} %"
    s = sitl.fresh(1, "SYS_STATUS")
    assert s.battery_remaining == floor.battery_remaining and s.current_battery > 0, s


# --- storage, prearm checks, mission protocol ------------------------------------------------------

def test_preflight_storage_and_prearm_checks(spawn, tmp_path):
    params = tmp_path / "params.toml"
    sitl = ready(spawn, tmp_path, "--params", params)
    assert sitl.set_param("MPC_XY_P", 1.5).param_value == 1.5
    assert sitl.command(STORAGE, 1) == ACCEPTED  # write
    assert "MPC_XY_P" in params.read_text()
    assert sitl.command(STORAGE, 2) == ACCEPTED  # reset to the defaults
    assert sitl.get_param("MPC_XY_P").param_value == pytest.approx(1.8)
    assert sitl.command(STORAGE, 0) == ACCEPTED  # read back what was written? (PX4: load)
    assert sitl.command(PREARM_CHECKS) == ACCEPTED
    sitl.wait("SYS_STATUS with PREARM_CHECK after RUN_PREARM_CHECKS",
              lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & PREARM_CHECK, sim_s=2.0)
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    assert sitl.command(ARM, 1) == ACCEPTED
    assert sitl.command(STORAGE, 2) in (DENIED, TEMPORARILY_REJECTED), "parameters reset while armed"


def test_mission_protocol_answers_empty(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    for kind in (0, 1, 2):  # mission, fence, rally
        sitl.m.mav.mission_request_list_send(sitl.target_system, 1, kind)
        count = sitl.wait(f"MISSION_COUNT for mission_type {kind} (QGC waits 1.5 s)",
                          lambda m, k=kind: m.get_type() == "MISSION_COUNT" and m.mission_type == k, wall_s=1.5)
        assert count.count == 0
    sitl.m.mav.mission_clear_all_send(sitl.target_system, 1, 0)
    ack = sitl.wait("MISSION_ACK to MISSION_CLEAR_ALL", lambda m: m.get_type() == "MISSION_ACK", wall_s=1.5)
    assert ack.type == 0, ack
    current = sitl.fresh(42, "MISSION_CURRENT")
    assert (current.seq, current.total, current.mission_state) == (0, 0, 1), current  # NO_MISSION
    assert sitl.command(MISSION_START, 0, 0) == DENIED
    assert do_set_mode(sitl, "AUTO.MISSION") == DENIED


def test_request_message_serves_every_message_and_intervals_apply(spawn, tmp_path):
    sitl = ready(spawn, tmp_path, speed="4")  # no decimation: the stream's own rate shows
    for msg_id, kind in [(0, "HEARTBEAT"), (1, "SYS_STATUS"), (24, "GPS_RAW_INT"), (30, "ATTITUDE"),
                         (33, "GLOBAL_POSITION_INT"), (74, "VFR_HUD"), (147, "BATTERY_STATUS"), (148, "AUTOPILOT_VERSION"),
                         (242, "HOME_POSITION"), (245, "EXTENDED_SYS_STATE"), (42, "MISSION_CURRENT"),
                         (300, "PROTOCOL_VERSION")]:
        result, msg = sitl.request_message(msg_id, kind)
        assert result == ACCEPTED and msg is not None, f"REQUEST_MESSAGE({msg_id}) {kind}: result {result}, message {msg}"
    assert sitl.command(REQUEST_MESSAGE, 9999) == UNSUPPORTED
    # SET_MESSAGE_INTERVAL: BATTERY_STATUS at 10 Hz of simulated time; above 10 s stays slow
    assert sitl.command(SET_INTERVAL, 147, 100_000) == ACCEPTED
    t0 = sitl.sim_ms
    n = 0
    while sitl.sim_ms - t0 < 5000:
        sitl.recv(["BATTERY_STATUS"], sim_s=2.0)
        n += 1
    assert 40 <= n <= 60, f"{n} BATTERY_STATUS in 5 s at 10 Hz"
    # above 10 s (it ran at 50 Hz instead)
    assert sitl.command(SET_INTERVAL, 147, 12_000_000) == ACCEPTED
    sitl.recv(["BATTERY_STATUS"], sim_s=13.0)
    t1 = sitl.sim_ms
    seen = sitl.wait("", lambda m: m.get_type() == "BATTERY_STATUS", sim_s=10.0, fail=False)
    assert seen is None, f"BATTERY_STATUS {(sitl.sim_ms - t1) / 1000:.1f} s after the last, interval 12 s"
