"""Issue 18's findings against the real SITL with pymavlink: a reposition in the AMSL frame whose
altitude lies below the ground is DENIED with its reason and the vehicle holds its height; a
mission item below the ground is refused at upload, naming the item; an offboard position
setpoint at ground level (how MAVSDK's offboard_position_ned example ends) lands the vehicle,
which reports ON_GROUND and disarms. Lockstep; every wait in simulated time."""

import re

from kestrel_tools.harness import ACCEPTED, DENIED, MODES, ON_GROUND, Sitl
from kestrel_tools.harness.flight import FRAME_GLOBAL, NAN, POSITION_ONLY, REPOSITION, Offboard, home, take_off
from test_missions import GLOBAL, REL, WAYPOINT, item, upload

# MAV_MISSION_RESULT
M_INVALID_PARAM7 = 12
# flights at 20x real time (streams at a quarter of their rate at least); offboard at 4x, so
# that the client's 20 Hz stream never pauses for the loss timeout however loaded the machine
FLIGHT_SPEED, STREAM_SPEED = "20", "4"


def test_a_reposition_below_the_ground_is_denied_and_the_vehicle_holds_its_height(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=FLIGHT_SPEED)
    take_off(sitl, 10.0)
    lat0, lon0, home_alt = home(sitl)
    since = len(sitl.texts)
    # the finding: COMMAND_INT frame 0 (GLOBAL: z AMSL) with z = 10, a vehicle hovering at 10 m
    result = sitl.command_int(REPOSITION, FRAME_GLOBAL, -1, 1, 0, NAN, round(lat0 * 1e7), round(lon0 * 1e7), 10.0)
    assert result == DENIED
    text = sitl.wait_text("Reposition denied: ... m below home",
                          lambda t: t.startswith("Reposition denied:") and "below home" in t, since=since)
    below = float(re.search(r"([\d.]+) m below home", text).group(1))
    assert abs(below - (home_alt - 10.0)) < 1.0, text
    # it holds its height for the next 10 s of simulated time
    t_end = sitl.sim_ms + 10_000
    while sitl.sim_ms < t_end:
        g = sitl.recv(["GLOBAL_POSITION_INT"])
        assert abs(g.relative_alt * 1e-3 - 10.0) < 0.5, f"left its height: {g.relative_alt * 1e-3:.2f} m above home"
    # a mission with a waypoint at 10 m AMSL: refused at upload, naming the item
    since = len(sitl.texts)
    ack = upload(sitl, [item(WAYPOINT, REL, north=5.0, z=10.0), item(WAYPOINT, GLOBAL, north=10.0, z=10.0)])
    assert ack.type == M_INVALID_PARAM7, f"MISSION_ACK {ack.type}"
    sitl.wait_text("Mission item 1 refused", lambda t: t.startswith("Mission item 1 refused:") and "below home" in t,
                   since=since)


def test_an_offboard_setpoint_at_ground_level_lands_reports_on_ground_and_disarms(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed=STREAM_SPEED)
    take_off(sitl, 5.0)
    sitl.set_params(COM_OF_LOSS_T=2.0, COM_DISARM_LAND=1.0)
    p = sitl.recv(["LOCAL_POSITION_NED"])
    stream = Offboard(sitl)
    stream.set(POSITION_ONLY, (p.x, p.y, p.z))
    stream.start()
    sitl.wait_for(1.0)
    main, sub = MODES["OFFBOARD"]
    assert sitl.command(176, 1, main, sub) == ACCEPTED
    sitl.wait_mode("OFFBOARD")
    # MAVSDK's example ends with PositionNedYaw(0, 10, 0, 90): the ground, 10 m east
    stream.set(POSITION_ONLY, (0.0, 10.0, 0.0), yaw=1.5708)
    sitl.wait_landed_state(ON_GROUND, sim_s=30.0)
    t_ground = sitl.sim_ms
    sitl.wait_disarmed(sim_limit_s=5.0)
    print(f"disarmed {(sitl.sim_ms - t_ground) / 1000:.2f} s after ON_GROUND")
    stream.stop()
    sitl.wait_text("Landed: disarmed", lambda t: t == "Landed: disarmed")
