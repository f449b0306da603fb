"""MAVProxy 1.8.75, headless (commands on its stdin, without --non-interactive), on Kestrel's GCS
link: it connects, recognises a PX4 quadrotor, reads every parameter, shows and sets them, arms
with `arm throttle`, disarms, takes off with `takeoff 10` (metres above home), changes mode with
`long MAV_CMD_DO_SET_MODE`, returns and lands. The vehicle's state is checked from a pymavlink
client on the API link.

MAVProxy's `mode NAME` (and so `rtl`, `loiter`..., which are mode names) crashes inside pymavlink
for every PX4-type vehicle (`set_mode_px4` packs the mode tuple as a float: "required argument is
not a float"), a MAVProxy bug: the return goes by `long MAV_CMD_NAV_RETURN_TO_LAUNCH`. MAVProxy's
`land` sends MAV_CMD_DO_LAND_START to component 0."""

import math
import os
import re
import sys
from pathlib import Path

import pytest

from kestrel_tools.geodesy import ne_between, offset
from kestrel_tools.harness import ACCEPTED, WALL_FACTOR, Sitl, free_port, int32
from kestrel_tools.harness.flight import NAN, REPOSITION, home

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


class MavProxy:
    """MAVProxy listening on udpin:127.0.0.1:port; what it prints goes to mavproxy.log."""

    def __init__(self, spawn, tmp_path, port, sitl):
        if not MAVPROXY.exists():
            pytest.fail(f"{MAVPROXY} is missing: tools/test-all.sh installs MAVProxy from requirements-nodeps.txt")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = spawn([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}"], "mavproxy", cwd=tmp_path,
                          stdin=True, env=env)
        self.sitl = sitl
        self.seen = 0

    def send(self, line):
        self.seen = len(self.proc.text())
        self.proc.write_line(line)

    def expect(self, what, pattern, wall_s=15.0, since=None):
        """The first match of `pattern` in MAVProxy's output since the last command (or `since`),
        within `wall_s` of wall time (MAVProxy's own timeouts are wall time); the harness client
        keeps receiving meanwhile."""
        start = self.seen if since is None else since
        found = []

        def look(_msg):
            m = re.search(pattern, self.proc.text()[start:], re.M)
            if m:
                found.append(m)
            return bool(m)

        if not look(None):
            try:
                self.sitl.wait(f"MAVProxy printing {what} (/{pattern}/)", look, wall_s=wall_s * WALL_FACTOR)
            except AssertionError as e:
                raise AssertionError(f"{e}\n{self.proc.tail(30)}") from None
        return found[0]

    def ack(self, what, command):
        """MAVProxy's "Got COMMAND_ACK: COMMAND: RESULT" line for `command`: ACCEPTED."""
        got = self.expect(what, rf"COMMAND_ACK: {command}: (\w+)")
        assert got.group(1) == "ACCEPTED", f"{what}: {command} {got.group(1)}\n{self.proc.tail(15)}"


@pytest.mark.timeout(300)
def test_mavproxy_headless_flies_kestrel(spawn, tmp_path):
    port = free_port(tcp=False)
    # 4x: MAVProxy prints and answers in wall time; a mode shows in the 1 Hz HEARTBEAT (4 s here)
    sitl = Sitl(spawn, tmp_path, speed="4", gcs_to=port)
    mp = MavProxy(spawn, tmp_path, port, sitl)
    sitl.wait_ready()
    # connects and recognises a PX4 quadrotor (the prompt is PX4's mode name)
    mp.expect("the vehicle detected", r"Detected vehicle \d+:1 on link", since=0)
    mp.expect("PX4's mode decoded", r"^(LOITER|AUTO)> |Mode LOITER", since=0)
    mp.send("status HEARTBEAT")
    mp.expect("a quadrotor (type 2) with a PX4 autopilot (12)", r"HEARTBEAT \{type : 2, autopilot : 12,")
    # the parameters, as MAVProxy fetches them (MAVFTP first; then the list)
    count = sitl.get_param("SYS_AUTOSTART").param_count
    got = mp.expect("every parameter received", r"Received (\d+) parameters", wall_s=60.0, since=0)
    assert int(got.group(1)) == count, f"MAVProxy received {got.group(1)} of {count} parameters"
    mp.send("param show SYS_AUTOSTART")
    shown = mp.expect("SYS_AUTOSTART's value", r"SYS_AUTOSTART\s+(-?\d+)")
    assert int(shown.group(1)) != 0
    assert int(shown.group(1)) == int32(sitl.get_param("SYS_AUTOSTART").param_value)
    # RTL_LAND_DELAY -1: the return waits over home at RTL_DESCEND_ALT, so that MAVProxy's `land` (not
    # the return's own landing, which could come first) is what lands it
    for name, value in [("MPC_XY_CRUISE", 4.0), ("COM_DISARM_PRFLT", 0.0), ("RTL_RETURN_ALT", 14.0),
                        ("RTL_DESCEND_ALT", 8.0), ("RTL_LAND_DELAY", -1.0)]:
        mp.send(f"param set {name} {value:g}")
        sitl.wait(f"PARAM_VALUE {name} {value:g} after MAVProxy's `param set`",
                  lambda m, n=name, v=value: m.get_type() == "PARAM_VALUE" and m.param_id == n and m.param_value == v,
                  sim_s=5.0, grace_wall_s=3.0)
    # arm throttle, disarm, arm throttle
    mp.send("arm throttle")
    mp.ack("the arming ACK", "COMPONENT_ARM_DISARM")
    sitl.wait_armed()
    mp.send("disarm")
    mp.ack("the disarming ACK", "COMPONENT_ARM_DISARM")
    sitl.wait_disarmed(3.0)
    mp.send("arm throttle")
    sitl.wait_armed()
    # takeoff 10: param7 = 10, metres above home
    mp.send("takeoff 10")
    mp.ack("the takeoff ACK", "NAV_TAKEOFF")
    sitl.wait_global("at 9.7 m above home after `takeoff 10`", lambda g: g.relative_alt >= 9700, sim_s=20.0)
    sitl.wait_for(3.0)
    rel = sitl.recv(["GLOBAL_POSITION_INT"]).relative_alt * 1e-3
    assert abs(rel - 10.0) < 0.3, f"`takeoff 10` flew to {rel:.2f} m above home"
    # away from home (the pymavlink client), so that the return shows
    lat0, lon0, alt0 = home(sitl)
    away = offset(lat0, lon0, 20.0, 0.0)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, away[0], away[1], alt0 + 10.0) == ACCEPTED
    sitl.wait_global("20 m north", lambda g: math.hypot(*ne_between(away[0], away[1], g.lat * 1e-7, g.lon * 1e-7)) < 1.0,
                     sim_s=30.0)
    # return by DO_SET_MODE AUTO.RTL (4/5), hold at once with AUTO.LOITER (4/3), away from home
    mp.send("long MAV_CMD_DO_SET_MODE 1 4 5")
    mp.ack("DO_SET_MODE's ACK (AUTO.RTL)", "DO_SET_MODE")
    mp.send("long MAV_CMD_DO_SET_MODE 1 4 3")
    mp.ack("DO_SET_MODE's ACK (AUTO.LOITER)", "DO_SET_MODE")
    sitl.wait_mode("AUTO.LOITER")
    g = sitl.recv(["GLOBAL_POSITION_INT"])
    assert math.hypot(*ne_between(lat0, lon0, g.lat * 1e-7, g.lon * 1e-7)) > 10.0, "not holding away from home"
    # the return: climbs to RTL_RETURN_ALT (set from MAVProxy), over home, landing
    top = [0.0]
    sitl.watchers.append(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and top.__setitem__(0, max(top[0], m.relative_alt * 1e-3)))
    mp.send("long MAV_CMD_NAV_RETURN_TO_LAUNCH")
    mp.ack("the return's ACK", "NAV_RETURN_TO_LAUNCH")
    sitl.wait_global("back over home", lambda g: math.hypot(*ne_between(lat0, lon0, g.lat * 1e-7, g.lon * 1e-7)) < 1.5,
                     sim_s=40.0)
    assert top[0] >= 13.7, f"the return climbed to {top[0]:.2f} m, not RTL_RETURN_ALT 14 m"
    sitl.wait_global("waiting over home at RTL_DESCEND_ALT 8 m", lambda g: abs(g.relative_alt - 8000) < 500, sim_s=30.0)
    # land: MAVProxy sends MAV_CMD_DO_LAND_START
    mp.send("land")
    mp.ack("the landing's ACK", "DO_LAND_START")
    sitl.wait_mode("AUTO.LAND")
    sitl.wait_disarmed(60.0)
    mp.expect("MAVProxy seeing the disarm", r"DISARMED", since=0)
    log = mp.proc.text()
    assert "Traceback" not in log, log[-3000:]
