"""What several clients share: MAVLink command, frame and type-mask numbers, the vehicle's home and
position now, the offboard and joystick streams, and a takeoff to a height. (Positions in metres
from a geodetic point: kestrel_tools.geodesy.)"""

from pymavlink import mavutil

from .mavlink import ACCEPTED, IN_AIR

NAN = float("nan")
# commands
ARM, TAKEOFF, LAND, RTL, SET_MODE, REPOSITION, CHANGE_SPEED = 400, 22, 21, 20, 176, 192, 178
SET_HOME, GET_HOME, MISSION_START, REQUEST_MESSAGE, SET_INTERVAL, CAPABILITIES = 179, 410, 300, 512, 511, 520
STORAGE, PREARM_CHECKS = 245, 401
FORCE = 21196
# frames
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_LOCAL_NED = 0, 3, 5, 1
# SET_POSITION_TARGET_LOCAL_NED type_mask: what to ignore
IGNORE_POS, IGNORE_VEL, IGNORE_ACC, IGNORE_YAW, IGNORE_YAW_RATE = 0x7, 0x38, 0x1C0, 0x400, 0x800
POSITION_ONLY = IGNORE_VEL | IGNORE_ACC | IGNORE_YAW_RATE  # position and yaw
VELOCITY_ONLY = IGNORE_POS | IGNORE_ACC | IGNORE_YAW  # velocity and yaw rate


def home(c):
    """HOME_POSITION now (REQUEST_MESSAGE): (lat deg, lon deg, alt m AMSL)."""
    h = c.fresh(242, "HOME_POSITION")
    return h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3


def position(c):
    """GLOBAL_POSITION_INT now (REQUEST_MESSAGE): (lat deg, lon deg, alt m AMSL, m above home)."""
    g = c.fresh(33, "GLOBAL_POSITION_INT")
    return g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3, g.relative_alt * 1e-3


def take_off(c, height, sim_s=30.0):
    """Ready, no auto-disarm, MIS_TAKEOFF_ALT = height, arm, NAV_TAKEOFF (NaN: the default), up to
    within 0.3 m of `height` above home and IN_AIR."""
    c.wait_ready()
    c.set_params(COM_DISARM_PRFLT=0.0, MIS_TAKEOFF_ALT=float(height))
    assert c.command(ARM, 1) == ACCEPTED, "arming refused"
    assert c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED, "NAV_TAKEOFF refused"
    c.wait_global(f"at {height - 0.3:.1f} m above home", lambda g: g.relative_alt >= (height - 0.3) * 1000, sim_s=sim_s)
    c.wait_landed_state(IN_AIR, sim_s=sim_s)


def hold_here(c):
    """The next LOCAL_POSITION_NED as (x, y, z)."""
    p = c.recv(["LOCAL_POSITION_NED"])
    return p.x, p.y, p.z


class Offboard:
    """A SET_POSITION_TARGET_LOCAL_NED stream at `rate_hz` of simulated time (20 Hz, as MAVSDK
    sends it); `set(...)` changes what it sends."""

    def __init__(self, c, rate_hz=20.0):
        self.c = c
        self.mask, self.pos, self.vel, self.yaw, self.yaw_rate = POSITION_ONLY, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0
        self.sent = 0
        self.handle = None
        self.rate_hz = rate_hz

    def set(self, mask, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0):
        self.mask, self.pos, self.vel, self.yaw, self.yaw_rate = mask, pos, vel, yaw, yaw_rate

    def _send(self):
        self.sent += 1
        self.c.m.mav.set_position_target_local_ned_send(
            self.c.sim_ms, self.c.target_system, self.c.target_component, FRAME_LOCAL_NED, self.mask,
            *self.pos, *self.vel, 0.0, 0.0, 0.0, self.yaw, self.yaw_rate)

    def start(self):
        self.handle = self.c.every(1.0 / self.rate_hz, self._send)

    def stop(self):
        self.c.stop(self.handle)


class Joystick:
    """MANUAL_CONTROL as QGroundControl's virtual joystick sends it: 25 Hz (here of simulated
    time), x pitch forward +, y roll right +, r yaw ±1000, z throttle 0..1000 (500 = hold)."""

    def __init__(self, c, rate_hz=25.0):
        self.c = c
        self.x = self.y = self.r = 0
        self.z = 500
        self.sent = 0
        self.handle = None
        self.rate_hz = rate_hz

    def _send(self):
        self.sent += 1
        self.c.m.mav.manual_control_send(self.c.target_system, self.x, self.y, self.z, self.r, 0)

    def start(self):
        self.handle = self.c.every(1.0 / self.rate_hz, self._send)

    def stop(self):
        self.c.stop(self.handle)


def statustexts_since(c, since):
    return " | ".join(c.texts[since:]) or "none"


MAV_PARAM_TYPE_INT32 = mavutil.mavlink.MAV_PARAM_TYPE_INT32
