"""MAVLink as the harness speaks it to Kestrel: PX4's custom modes, MAV_RESULT, MAV_LANDED_STATE,
the messages that carry the autopilot's clock, and the decoding pymavlink 2.4.50 lacks."""

from pymavlink import mavutil

PREARM_CHECK = 0x10000000
ARMED = 128
MAV_RESULT_IN_PROGRESS = 5

CLOCKED = {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "ATTITUDE_QUATERNION"}

# PX4's custom modes: name -> (main, sub); custom_mode = main << 16 | sub << 24
MODES = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4
LANDED_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
MAV_TYPE_GCS = 6


def custom_mode(name):
    main, sub = MODES[name]
    return main << 16 | sub << 24


def mode_name(custom):
    main, sub = custom >> 16 & 0xFF, custom >> 24 & 0xFF
    for name, (m, s) in MODES.items():
        if (m, s) == (main, sub) or (m, s) == (main, 0) and main != 4 and sub == 0:
            return name
    return f"{main}.{sub}"




def protocol_version(msg):
    """PROTOCOL_VERSION (300), which pymavlink 2.4.50's dialects lack (it arrives as
    UNKNOWN_300): (version, min_version, max_version)."""
    import struct
    if hasattr(msg, "max_version"):
        return msg.version, msg.min_version, msg.max_version
    frame = bytes(msg.data)  # the whole MAVLink 2 frame: 10 bytes of header, the payload (zeros trimmed)
    payload = frame[10:10 + frame[1]]
    return struct.unpack("<HHH", (payload + bytes(22))[:6])



def int32(value: float) -> int:
    """An INT32 parameter's value from PARAM_VALUE's float (bytewise, as PX4 sends it)."""
    import struct
    return struct.unpack("<i", struct.pack("<f", value))[0]


def cmd_name(cmd):
    entry = mavutil.mavlink.enums["MAV_CMD"].get(cmd)
    return f"{entry.name} ({cmd})" if entry else f"command {cmd}"

