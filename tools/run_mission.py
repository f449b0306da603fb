#!/usr/bin/env python3
"""Fly a QGroundControl `.plan` (or a `QGC WPL 110` waypoint file) on the Kestrel SITL and report
how well it went: duration (simulated), each item reached and when, maximum and RMS cross-track
error of each leg from the plant's truth log, energy drawn, result; a JSON report and a PNG (the
flown track over the plan, top view, and the altitude profile).

    tools/run_mission.py FILE [--own-sitl | --connect ADDR] [--instance N] [--truth-addr ADDR|none]
                         [--speed max|N] [--seed N] [--controller pid|lqr] [--out DIR]

The report goes to --out DIR, else to runs/STEM-HASH/ in the current folder (STEM the plan file's
name without its suffix, HASH 8 hex digits of the SHA-256 of its full path): one folder per plan
file, so a/square.plan and b/square.plan never overwrite each other's report.

A plan the runner cannot read or cannot send is refused before any SITL starts, in one line on
stderr naming the file and the problem, exit status 2: a file that is no UTF-8 text, empty, not
JSON, or not a QGC plan (not an object, fileType not "Plan", no mission.items list, an item that is
no SimpleItem), or an item (named by its index in the plan and its command) with a command or
frame MISSION_ITEM_INT cannot carry, a parameter that is no number, +-Infinity or beyond float32,
a coordinate that is NaN (Python's json reads NaN and Infinity; QGroundControl writes null for
"not set", and NaN in params 1-4 is taken as that), a latitude or longitude out of range, a
positional item without an altitude or without a position (TAKEOFF and LAND may have none: where
the vehicle is); also a plan with no items, or one whose points leave that range when shifted to
the vehicle's home. An item Kestrel does not fly is the autopilot's to refuse, at the upload
(exit 1).

Why a Python tool and not `kestrel mission`: the report needs matplotlib for its picture and
reuses the test harness (tests/python/sitl.py: `kestrel sitl` on free ports, every wait bounded
in simulated time and in wall time, commands resent as ground stations resend them, the process
group killed whatever happens) -- the same code the tests fly with, so the runner and the tests
cannot drift apart; a Rust subcommand would have to reimplement both.

Which SITL: with --own-sitl it starts its own; with --connect ADDR it attaches to the one there;
with neither it looks for about PROBE_WALL_S (1.5 s) of wall time for a Kestrel on 127.0.0.1:14580+i
(i = --instance, default 0) and attaches to it if one answers, else starts its own. 14580+i is
the autopilot's own API-link port (docs/PORTS-AND-MESSAGES.md): the runner talks to it from a
port of its own and the link answers it as one more peer, so QGroundControl on 14550 and MAVSDK
on 14540+i keep their streams (binding either port would take it from them). ADDR is that kind
of address, `[udpout:]HOST:PORT` (18570+i, the GCS link's own port, works too), or
`udpin:HOST:PORT` to listen where a link streams (14540+i when no MAVSDK holds it).

Its own SITL: `kestrel sitl` (target/release/kestrel, KESTREL_BIN_DIR overrides) in a temporary
folder with its own --log-dir and --truth-log. The plant has no command-line flag for its home
(only the sensor TOML), so when the plan's plannedHomePosition differs from the plant's home the
plan's items, fence and rally points are shifted by that offset (plan home -> vehicle home,
north/east metres kept); the report says so.

Deterministic (its own SITL): the runner schedules everything in simulated time. It starts the SITL with
--start-held and drives the control loop's hold, KES_CMD_SIM_HOLD (MAV_CMD_USER_1, see
docs/PORTS-AND-MESSAGES.md): it sets the parameters and uploads the lists while the simulation
stands at its second sample, then advances it in steps of HOLD_STEP_S, trying to arm at each hold
(the control loop answers from its state at exactly that sample), arms and starts the mission at
a hold, releases it with a hold on the end of the mission (disarmed, or the mission complete) or
the time budget, and stops the SITL while it is held there. So a plan flown twice with the same
seed gives the same truth log, byte for byte (the report's truth_sha256), at any --speed.

Attached (the report's "attached": true): the SITL is someone else's, so the runner neither
restarts nor holds it (--speed, --seed, --controller are that SITL's; no determinism is claimed,
no truth_sha256). It refuses an armed vehicle; shifts the plan to where the vehicle truly stands
(the truth; else its HOME_POSITION); uploads, arms in AUTO.MISSION as soon as the vehicle is
ready, flies to the end and reports as above. The cross-track comes from the ground truth the
running plant streams (HIL_STATE_QUATERNION to --truth-addr, default 127.0.0.1:19410+i, which
`kestrel sitl --instance i` gives its plant; the runner listens there); when none arrives it
measures the autopilot's LOCAL_POSITION_NED instead and the report says the track is the
estimate, not truth ("track", "track_note"). Each item's time (no log to read it from) is the
truth's clock when its MISSION_ITEM_REACHED arrived (the kernel's arrival times of both streams,
so a stall of the runner does not move it), kept between the autopilot's clock in the telemetry
before and after that message. Whatever happens it leaves the vehicle
landed and disarmed (a landing where it is, if it flies) and the SITL running (the report's
"left"). It beats as a companion computer (HEARTBEAT type ONBOARD_CONTROLLER, to stay a peer of
the link), not as a ground station, so its leaving never trips the data-link-loss failsafe.

Exit status 0 only if the mission completed; 2 for a plan refused (or a bad argument, or no
Kestrel answering at --connect), 1 for any other end.
"""

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python"))
sys.path.insert(0, str(ROOT / "tools"))
os.environ.setdefault("MAVLINK20", "1")

from flight import ne_between, offset  # noqa: E402  (the WGS-84 tangent plane of the plant and the autopilot)
from pymavlink import mavutil  # noqa: E402

NAN = float("nan")
PLANT_HOME = (47.397742, 8.545594, 488.0)  # the plant's home (README, sensor table): the truth log's origin
MISSION, FENCE, RALLY = 0, 1, 2
# MAV_CMD
WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, RETURN, LAND, TAKEOFF = 16, 17, 18, 19, 20, 21, 22
DO_JUMP = 177
POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT, RALLY_POINT = 5001, 5002, 5003, 5004, 5100
POSITIONAL = {WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, LAND, TAKEOFF}
# MAV_FRAME
GLOBAL, FRAME_MISSION, REL, GLOBAL_INT, REL_INT = 0, 2, 3, 5, 6
GLOBAL_FRAMES = {GLOBAL, REL, GLOBAL_INT, REL_INT, 10, 11}
ARM, DO_SET_MODE = 400, 176
COMPLETE = 5  # MISSION_STATE
KES_CMD_SIM_HOLD = 31010  # MAV_CMD_USER_1: param1 hold at this simulated time (s; < 0 run free), param2 events
HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE = 1, 2
HOLD_STEP_S = 0.5  # the steps in which the runner advances the held simulation until it arms
READY_LIMIT_S = 60.0  # ready to arm within this much simulated time, or fail
ACCEPTED, IN_PROGRESS, CANCELLED = 0, 5, 6  # MAV_RESULT


# --- reading plans (pure functions) ----------------------------------------------------------------
#
# A plan is refused before anything starts (no SITL, no socket) when the runner cannot read it or
# cannot send what it says: PlanError, one line naming the problem (and the item: its index in
# the plan and its command), which main() prints after the file's name and exits 2 on. What the
# runner can send but Kestrel does not fly (an unknown command, a frame it has no use for, a
# parameter out of its range) is the autopilot's to refuse at the upload (MISSION_ACK).

class PlanError(ValueError):
    """A plan the runner refuses: one line, without the file's name."""


LAT_MAX, LON_MAX = 90.0, 180.0
F32_MAX = 3.4028234663852886e38  # MISSION_ITEM_INT's params and z are float32
MAX_ITEMS = 65535  # MISSION_COUNT's count is a uint16
HERE_COMMANDS = (TAKEOFF, LAND)  # a global position of NaN (or 0, 0) here means where the vehicle is


def _show(v, width=40):
    """A JSON value as the plan spells it, cut to `width` characters (one line: JSON escapes newlines)."""
    try:
        s = json.dumps(v, default=str)
    except (ValueError, TypeError, RecursionError):
        s = type(v).__name__
    return s if len(s) <= width else s[:width - 3] + "..."


def _kind(v):
    """What a JSON value is, in JSON's words."""
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null",
            int: "a number", float: "a number"}.get(type(v), type(v).__name__)


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(where, what, v, null_ok=True, nan_ok=False):
    """A JSON value that must be a number the runner can send (float32): a float. JSON's null is
    NaN, "not set", as QGroundControl writes it (e.g. a yaw left to the vehicle); a NaN (which
    Python's json reads and writes) is that too where `nan_ok` (a parameter, MAVLink's "not set"),
    else refused (a coordinate or an altitude: QGroundControl writes null). ±Infinity is refused
    everywhere: no parameter of a plan means it."""
    if v is None and null_ok:
        return NAN
    if not _is_num(v):
        raise PlanError(f"{where}: {what} is {_kind(v)} ({_show(v)}), not a number")
    if isinstance(v, float) and math.isnan(v) and nan_ok:
        return NAN
    if isinstance(v, float) and not math.isfinite(v):
        raise PlanError(f"{where}: {what} is {_show(v)}, not a finite number")
    if abs(v) > F32_MAX:
        raise PlanError(f"{where}: {what} {_show(v)} cannot be sent (beyond float32)")
    return float(v)


def _whole(v, lo, hi):
    """A JSON whole number within [lo, hi] as an int, else None."""
    if not _is_num(v) or (isinstance(v, float) and not (math.isfinite(v) and v.is_integer())):
        return None
    return int(v) if lo <= v <= hi else None


def command_name(command):
    e = mavutil.mavlink.enums["MAV_CMD"].get(command)
    return e.name.removeprefix("MAV_CMD_") if e is not None and not e.name.endswith("ENUM_END") else None


def item_label(k, command, what="item"):
    """How a refusal names an item: its index in the plan (as uploaded: PX4's sequence) and its command."""
    name = command_name(command)
    return f"{what} {k} (command {command}{' ' + name if name else ''})"


def _f(v):
    return NAN if v is None else float(v)


def make_item(command, frame, params, autocontinue=True, jump_id=0):
    """One mission item: command, frame, p (4 params), lat, lon (degrees; NaN/0 for DO items), z."""
    p = [_f(v) for v in (list(params) + [None] * 7)[:7]]
    return dict(command=int(command), frame=int(frame), p=p[:4], lat=p[4], lon=p[5], z=p[6],
                autocontinue=bool(autocontinue), jump_id=int(jump_id))


def _param_name(n, positional):
    return {5: "latitude (param 5)", 6: "longitude (param 6)", 7: "altitude (param 7)"}.get(n, f"param {n}") \
        if positional else f"param {n}"


def _simple_item(k, it):
    """Item k of a .plan's mission.items, checked as it is written: a SimpleItem whose command,
    frame and params MISSION_ITEM_INT can carry."""
    if not isinstance(it, dict):
        raise PlanError(f"item {k}: {_kind(it)}, not an object")
    typ = it.get("type", "SimpleItem")
    if typ != "SimpleItem":
        # a ComplexItem (survey, corridor scan, structure scan) is QGroundControl's to turn into
        # waypoints; the runner does not
        raise PlanError(f"item {k}: type {_show(typ)} (the runner flies only SimpleItem)")
    if "command" not in it:
        raise PlanError(f"item {k}: no command")
    command = _whole(it["command"], 0, 65535)
    if command is None:
        raise PlanError(f"item {k}: command {_show(it['command'])} cannot be sent (a whole number 0-65535)")
    where = item_label(k, command)
    frame = _whole(it.get("frame", REL), 0, 255)
    if frame is None:
        raise PlanError(f"{where}: frame {_show(it.get('frame'))} cannot be sent (a whole number 0-255)")
    params = it.get("params", [])
    if not isinstance(params, list):
        raise PlanError(f"{where}: params is {_kind(params)}, not a list")
    if len(params) > 7:
        raise PlanError(f"{where}: {len(params)} params (7 at most)")
    positional = command in POSITIONAL
    # a positional item's params 5-7 are its coordinates: NaN there is refused, null is "not set"
    vals = [_number(where, _param_name(n, positional), v, nan_ok=not (positional and n >= 5))
            for n, v in enumerate(params, 1)]
    auto = it.get("autoContinue", True)
    if not (isinstance(auto, bool) or auto in (0, 1)):
        raise PlanError(f"{where}: autoContinue is {_show(auto)}, not true or false")
    jump_id = 0 if it.get("doJumpId") is None else _whole(it["doJumpId"], 0, 2 ** 31 - 1)
    if jump_id is None:
        raise PlanError(f"{where}: doJumpId {_show(it.get('doJumpId'))} is not a whole number 0 or more")
    return make_item(command, frame, vals, auto, jump_id)


def _section(data, key):
    """An optional top-level object of the plan (geoFence, rallyPoints): {} when absent or null."""
    v = data.get(key)
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise PlanError(f"{key} is {_kind(v)}, not an object")
    return v


def _list(v, where):
    if v is None:
        return []
    if not isinstance(v, list):
        raise PlanError(f"{where} is {_kind(v)}, not a list")
    return v


def _point(where, p, n_min, n_max):
    """[lat, lon(, alt)] as written in a fence or rally list: finite numbers."""
    if not isinstance(p, list) or not n_min <= len(p) <= n_max:
        want = f"[latitude, longitude{', altitude' if n_max > 2 else ''}]"
        raise PlanError(f"{where}: {_show(p)} is not {want}")
    return [_number(where, name, v, null_ok=False) for name, v in zip(("latitude", "longitude", "altitude"), p)]


def parse_plan_json(data):
    """A QGroundControl .plan (its JSON, parsed): dict(home, items, fence, rally). PlanError if it
    is no QGC plan (not an object, fileType not "Plan", no mission or no list of items, an item
    that is no SimpleItem) or holds what the runner cannot send (a command or frame out of
    MISSION_ITEM_INT's range, a parameter that is no number, ±Infinity or beyond float32, a
    coordinate that is NaN)."""
    if not isinstance(data, dict):
        raise PlanError(f"not a QGC plan: the top level is {_kind(data)}, not an object")
    if not data:
        raise PlanError("not a QGC plan: an empty object (no fileType, no mission)")
    if data.get("fileType") != "Plan":
        got = "no fileType" if "fileType" not in data else f"fileType {_show(data['fileType'])}"
        raise PlanError(f'not a QGC plan: {got}, not "Plan"')
    mission = data.get("mission")
    if not isinstance(mission, dict):
        raise PlanError("not a QGC plan: no mission" if mission is None else
                        f"not a QGC plan: mission is {_kind(mission)}, not an object")
    if "items" not in mission:
        raise PlanError("not a QGC plan: no mission.items")
    if not isinstance(mission["items"], list):
        raise PlanError(f"not a QGC plan: mission.items is {_kind(mission['items'])}, not a list")
    home = mission.get("plannedHomePosition")
    if home is None:
        home = [NAN, NAN, NAN]
    elif not isinstance(home, list) or len(home) != 3:
        raise PlanError(f"plannedHomePosition {_show(home)} is not [latitude, longitude, altitude]")
    else:
        home = [_number("plannedHomePosition", name, v) for name, v in zip(("latitude", "longitude", "altitude"), home)]
    items = [_simple_item(k, it) for k, it in enumerate(mission["items"])]
    # QGC writes a DO_JUMP's target as the target's doJumpId; PX4 numbers items by sequence
    ids = {it["jump_id"]: k for k, it in enumerate(items) if it["jump_id"]}
    for it in items:
        target = it["p"][0]
        if it["command"] == DO_JUMP and math.isfinite(target) and target.is_integer() and int(target) in ids:
            it["p"][0] = float(ids[int(target)])
    fence = []
    gf = _section(data, "geoFence")
    for k, poly in enumerate(_list(gf.get("polygons"), "geoFence.polygons")):
        where = f"geoFence polygon {k}"
        if not isinstance(poly, dict):
            raise PlanError(f"{where}: {_kind(poly)}, not an object")
        pts = [_point(f"{where} vertex {j}", p, 2, 2) for j, p in enumerate(_list(poly.get("polygon"), f"{where}'s polygon"))]
        cmd = POLY_IN if poly.get("inclusion", True) else POLY_OUT
        for lat, lon in pts:
            fence.append(make_item(cmd, GLOBAL, [len(pts), 0, 0, 0, lat, lon, 0]))
    for k, circ in enumerate(_list(gf.get("circles"), "geoFence.circles")):
        where = f"geoFence circle {k}"
        if not isinstance(circ, dict):
            raise PlanError(f"{where}: {_kind(circ)}, not an object")
        c = circ.get("circle", circ)
        if not isinstance(c, dict) or "center" not in c or "radius" not in c:
            raise PlanError(f"{where}: no center and radius")
        lat, lon = _point(f"{where}'s center", c["center"], 2, 2)
        radius = _number(where, "radius", c["radius"], null_ok=False)
        cmd = CIRCLE_IN if circ.get("inclusion", True) else CIRCLE_OUT
        fence.append(make_item(cmd, GLOBAL, [radius, 0, 0, 0, lat, lon, 0]))
    rally = []
    for k, p in enumerate(_list(_section(data, "rallyPoints").get("points"), "rallyPoints.points")):
        lat, lon, *alt = _point(f"rally point {k}", p, 2, 3)
        rally.append(make_item(RALLY_POINT, REL, [0, 0, 0, 0, lat, lon, alt[0] if alt else 0]))
    return dict(home=home, items=items, fence=fence, rally=rally)


def parse_wpl(text):
    """A `QGC WPL 110` file: line 0 (after the header) is home, skipped (PX4 numbers no home), so
    each item's number, and a DO_JUMP's target, is one less than in the file. `nan` is a value
    not set (as QGroundControl writes it); PlanError for a line the runner cannot read."""
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip()]
    if not lines or not lines[0][1].startswith("QGC WPL"):
        raise PlanError("not a QGC WPL file (no 'QGC WPL 110' header)")
    home, items = [NAN, NAN, NAN], []
    for n, ln in lines[1:]:
        f = ln.split("\t") if "\t" in ln else ln.split()
        if len(f) < 12:
            raise PlanError(f"line {n}: {len(f)} fields, not 12: {_show(ln)}")
        def field(k, kind):
            try:
                return kind(f[k])
            except ValueError:
                what = "a whole number" if kind is int else "a number"
                raise PlanError(f"line {n}: field {k + 1} {_show(f[k])} is not {what}") from None

        seq, frame, command, auto = (field(k, int) for k in (0, 2, 3, 11))
        vals = [field(k, float) for k in range(4, 11)]
        for k, v in enumerate(vals, 1):
            if math.isinf(v):
                raise PlanError(f"line {n}: param {k} is {v}, not a finite number")
            if abs(v) > F32_MAX:
                raise PlanError(f"line {n}: param {k} {v:g} cannot be sent (beyond float32)")
        if seq == 0:
            home = [vals[4], vals[5], vals[6]]
            continue
        if not 0 <= command <= 65535 or not 0 <= frame <= 255:
            raise PlanError(f"line {n}: command {command} or frame {frame} cannot be sent (0-65535, 0-255)")
        it = make_item(command, frame, vals, auto != 0)
        if command == DO_JUMP:
            it["p"][0] -= 1  # a WPL jump target counts the home line; PX4's numbering has none
        items.append(it)
    return dict(home=home, items=items, fence=[], rally=[])


def _check_item(where, it, positional):
    """One parsed item against what the runner sends (MISSION_ITEM_INT, upload()): params within
    float32 or NaN; in a global frame a latitude within ±90 and a longitude within ±180 (degE7 in
    an int32); and for a positional item an altitude, and a position (TAKEOFF and LAND may have
    none, NaN or 0, 0: where the vehicle is)."""
    for n, v in enumerate(it["p"] + [it["lat"], it["lon"], it["z"]], 1):
        if not math.isnan(v) and not abs(v) <= F32_MAX:
            raise PlanError(f"{where}: {_param_name(n, positional)} {v:g} cannot be sent (not a finite float32)")
    lat, lon = it["lat"], it["lon"]
    glob = it["frame"] in GLOBAL_FRAMES
    if positional:
        if math.isnan(it["z"]):
            raise PlanError(f"{where}: no altitude (param 7)")
        here = it["command"] in HERE_COMMANDS and (math.isnan(lat) and math.isnan(lon) or lat == 0 and lon == 0)
        if glob and not here:
            if math.isnan(lat) or math.isnan(lon):
                raise PlanError(f"{where}: no {'latitude (param 5)' if math.isnan(lat) else 'longitude (param 6)'}")
            if lat == 0 and lon == 0:
                raise PlanError(f"{where}: latitude and longitude 0, 0 (no position)")
    if glob:
        if not math.isnan(lat) and not abs(lat) <= LAT_MAX:
            raise PlanError(f"{where}: {_param_name(5, positional)} {lat:g} out of range (-90 to 90)")
        if not math.isnan(lon) and not abs(lon) <= LON_MAX:
            raise PlanError(f"{where}: {_param_name(6, positional)} {lon:g} out of range (-180 to 180)")


def check_plan(plan, context=""):
    """PlanError unless the runner can fly `plan` (parsed, of either file form): a mission item
    at least, each list short enough for MISSION_COUNT, the home's position within range, every
    item sendable (_check_item). `context` goes before the problem (e.g. the shift to a home)."""
    pre = f"{context}: " if context else ""
    if not plan["items"]:
        raise PlanError(f"{pre}no mission items")
    for name in ("items", "fence", "rally"):
        if len(plan[name]) > MAX_ITEMS:
            raise PlanError(f"{pre}{len(plan[name])} {name} ({MAX_ITEMS} at most)")
    h = plan["home"]
    if len(h) != 3 or math.isnan(h[0]) != math.isnan(h[1]) or any(math.isinf(v) for v in h) \
            or not (math.isnan(h[0]) or abs(h[0]) <= LAT_MAX and abs(h[1]) <= LON_MAX):
        raise PlanError(f"{pre}home {_show(h)}: not a latitude, longitude and altitude in range")
    for k, it in enumerate(plan["items"]):
        try:
            _check_item(item_label(k, it["command"]), it, it["command"] in POSITIONAL)
        except PlanError as e:
            raise PlanError(pre + str(e)) from None
    for name, what in (("fence", "fence item"), ("rally", "rally point")):
        for k, it in enumerate(plan[name]):
            try:
                _check_item(item_label(k, it["command"], what), it, True)
            except PlanError as e:
                raise PlanError(pre + str(e)) from None
    return plan


def read_plan(data):
    """A plan file's bytes as a checked plan: a `QGC WPL 110` file or a QGroundControl .plan
    (JSON). PlanError, one line, for bytes that are no text, no file at all (empty), not JSON,
    not a QGC plan, or a plan the runner cannot send (parse_plan_json, parse_wpl, check_plan)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise PlanError(f"not text: byte {e.start} (0x{data[e.start]:02x}) is not UTF-8") from None
    if not text.strip():
        raise PlanError("empty file" if not text else "empty file (only white space)")
    if text.lstrip().startswith("QGC WPL"):
        return check_plan(parse_wpl(text))
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except RecursionError:
        raise PlanError("not a QGC plan: JSON nested too deep") from None
    return check_plan(parse_plan_json(obj))


def load(path):
    """The plan in the file at `path` (read_plan); PlanError if it cannot be read."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise PlanError(f"cannot read it: {e.strerror or e}") from None
    return read_plan(data)


def shifted(plan, home):
    """The plan moved so that its home is `home` (lat, lon): each point keeps its north/east
    metres from the plan's home. Returns (plan, the offset in metres or None)."""
    ph = plan["home"]
    if any(math.isnan(v) for v in ph[:2]) or ne_between(ph[0], ph[1], home[0], home[1]) == (0.0, 0.0):
        return plan, None
    off = ne_between(ph[0], ph[1], home[0], home[1])

    def move(it):
        if it["frame"] not in GLOBAL_FRAMES or math.isnan(it["lat"]) or (it["lat"] == 0 and it["lon"] == 0):
            return dict(it)
        n, e = ne_between(ph[0], ph[1], it["lat"], it["lon"])
        lat, lon = offset(home[0], home[1], n, e)
        z = it["z"]
        if it["frame"] in (GLOBAL, GLOBAL_INT) and not math.isnan(ph[2]):
            z = z - ph[2] + home[2]
        return dict(it, lat=lat, lon=lon, z=z)

    out = dict(plan, home=[home[0], home[1], home[2]],
               items=[move(i) for i in plan["items"]], fence=[move(i) for i in plan["fence"]],
               rally=[move(i) for i in plan["rally"]])
    return out, off


def legs_ne(plan, home):
    """Each item's north/east (metres from home) or None for DO items."""
    out = []
    for it in plan["items"]:
        if it["command"] in POSITIONAL and it["frame"] in GLOBAL_FRAMES and not math.isnan(it["lat"]) \
                and not (it["lat"] == 0 and it["lon"] == 0):
            out.append(ne_between(home[0], home[1], it["lat"], it["lon"]))
        else:
            out.append(None)  # DO items; TAKEOFF/LAND here (NaN lat/lon): filled in from the flight
    return out


# --- flying -------------------------------------------------------------------------------------

def item_xyz(i):
    """MISSION_ITEM_INT's x, y (degE7 in a global frame, NaN as 0; 0 in any other) and z (0 for
    NaN or in frame MISSION). check_plan keeps them within int32 and float32."""
    glob = i["frame"] in GLOBAL_FRAMES
    deg = lambda v: round(v * 1e7) if glob and not math.isnan(v) else 0
    z = 0.0 if i["frame"] == FRAME_MISSION or math.isnan(i["z"]) else i["z"]
    return deg(i["lat"]), deg(i["lon"]), z


def upload(c, items, kind):
    """MISSION_COUNT, then MISSION_ITEM_INT for each MISSION_REQUEST(_INT); the MISSION_ACK type."""
    if not items and kind != MISSION:
        return 0
    c.m.mav.mission_count_send(c.target_system, 1, len(items), kind)
    while True:
        msg = c.wait(f"MISSION_REQUEST or MISSION_ACK (type {kind})",
                     lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                     and m.mission_type == kind, wall_s=15.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        i = items[msg.seq]
        c.m.mav.mission_item_int_send(c.target_system, 1, msg.seq, i["frame"], i["command"], 0,
                                      int(i["autocontinue"]), *i["p"], *item_xyz(i), kind)


def arm_in_mission(c, step, last=None):
    """AUTO.MISSION, then ARM, tried until both are accepted; `step(k)` moves on to the k-th
    next chance (a hold of our own SITL, or a wait on one we attached to). Returns what the last
    step returned (`last` if none was needed)."""
    k, mission_mode = 0, False
    while not (mission_mode := mission_mode or c.command(DO_SET_MODE, 1, 4, 4) == ACCEPTED) \
            or c.command(ARM, 1) != ACCEPTED:
        k += 1
        if k * HOLD_STEP_S > READY_LIMIT_S:
            raise RuntimeError(f"not ready to arm within {READY_LIMIT_S:g} s: " + "; ".join(c.texts[-3:]))
        last = step(k)
    return last


def sim_hold(c, at_s, events=0, sim_s=30.0):
    """KES_CMD_SIM_HOLD(at_s, events) and its final COMMAND_ACK (IN_PROGRESS first while the
    simulation runs there): the simulated time the loop holds at, s. Resent as a ground station
    resends (confirmation counting up); the loop never holds twice for one request."""
    match = lambda m: m.get_type() == "COMMAND_ACK" and m.command == KES_CMD_SIM_HOLD
    for confirmation in range(5):
        c.m.mav.command_long_send(c.target_system, c.target_component, KES_CMD_SIM_HOLD, confirmation,
                                  float(at_s), float(events), 0, 0, 0, 0, 0)
        ack = c.wait("", match, wall_s=1.0, fail=False)
        if ack is not None:
            break
    else:
        raise RuntimeError(f"no answer to KES_CMD_SIM_HOLD({at_s}, {events})")
    if ack.result == IN_PROGRESS:
        ack = c.wait(f"the hold at {at_s} s (events {events})", lambda m: match(m) and m.result != IN_PROGRESS,
                     sim_s=sim_s + 5.0)
    if ack.result != ACCEPTED:
        raise RuntimeError(f"KES_CMD_SIM_HOLD({at_s}, {events}) answered {ack.result}")
    return ack.result_param2 / 1000.0


def logged_reached(log_text):
    """(seq, simulated time) of each `Mission item N reached` in the autopilot's log: exact, where
    MISSION_ITEM_REACHED carries no time (the client's clock lags the simulation at --speed max)."""
    import re
    return [(int(m.group(2)), float(m.group(1)))
            for m in re.finditer(r"\[\s*([0-9.]+) s\] Mission item (\d+) reached", log_text)]


def sim_budget(plan, ne):
    pts = [p for p in ne if p is not None]
    length = sum(math.dist(a, b) for a, b in zip([(0.0, 0.0)] + pts, pts + [(0.0, 0.0)]))
    repeats = 1 + sum(max(0, i["p"][1]) for i in plan["items"] if i["command"] == DO_JUMP and not math.isnan(i["p"][1]))
    holds = sum(i["p"][0] for i in plan["items"] if i["command"] in (WAYPOINT, LOITER_TIME) and not math.isnan(i["p"][0]))
    return 120.0 + repeats * (length / 1.5 + holds + 10.0 * len(plan["items"]))


def fly_held(sitl, plan, held, on_reached=lambda seq: None):
    """A plan flown on our own SITL, held at `held` s: the uploads, then AUTO.MISSION and ARM at
    the first hold (every HOLD_STEP_S) at which the autopilot takes both (it answers from its
    state at that sample), then a hold on the end: disarmed, or, for a mission that ends in the
    air, the last item done; bounded by the plan's budget of simulated time. Returns the arming
    and end times, every hold, each MISSION_ITEM_REACHED as (seq, client's simulated s), and the
    BATTERY_STATUS before and after."""
    for kind, name in ((MISSION, "items"), (FENCE, "fence"), (RALLY, "rally")):
        if plan[name] or kind == MISSION:
            result = upload(sitl, plan[name], kind)
            if result != 0:
                raise RuntimeError(f"upload of the {name} refused: MAV_MISSION_RESULT {result}")
    reached = []

    def watch(m):
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.append((m.seq, sitl.sim_ms / 1000.0))
            on_reached(m.seq)

    sitl.watchers.append(watch)
    holds = [held]
    b0 = sitl.fresh(147, "BATTERY_STATUS")
    t0 = arm_in_mission(sitl, lambda k: sim_hold(sitl, k * HOLD_STEP_S, sim_s=HOLD_STEP_S), held)
    holds.append(t0)
    items = plan["items"]
    last_nav = max((k for k, it in enumerate(items) if it["command"] in POSITIONAL | {RETURN}), default=len(items) - 1)
    ends_landed = bool(items) and items[last_nav]["command"] in (LAND, RETURN)
    events = HOLD_ON_DISARMED if ends_landed else HOLD_ON_DISARMED | HOLD_ON_MISSION_COMPLETE
    budget = sim_budget(plan, legs_ne(plan, PLANT_HOME))
    t_end = sim_hold(sitl, t0 + budget, events, sim_s=budget)
    holds.append(t_end)
    if t_end >= t0 + budget - 1e-3:
        raise RuntimeError(f"the mission did not end within {budget:.0f} s of simulated time")
    b1 = sitl.fresh(147, "BATTERY_STATUS")
    return {"t0": t0, "t_end": t_end, "holds": holds, "reached": reached, "battery": [b0, b1]}


def fly(plan, args, work):
    from evaluation.flight import Spawner
    from sitl import Sitl

    spawner = Spawner(work)
    console = io.StringIO()
    rep = dict(reached=[], result="failed")
    try:
        with contextlib.redirect_stdout(console):
            extra = ["--controller", args.controller, "--seed", str(args.seed), "--hil-transport", args.hil_transport]
            kw = {} if args.instance is None else {"instance": args.instance}
            sitl = Sitl(spawner, work, *extra, "--start-held", speed=args.speed, truth_log=True, **kw)
            sitl.heartbeat_wall_s = 1.0  # as a ground station beats (on the wall clock): it must not change the flight
            sitl.wait_heartbeat()
            held = sim_hold(sitl, 0.0)  # --start-held: held at the second sample already
            sitl.set_params(COM_DISARM_PRFLT=0.0)
        from tqdm import tqdm
        bar = tqdm(total=len(plan["items"]), desc="items reached", unit="item", file=sys.stderr)
        seen = set()

        def on_reached(seq):
            if seq not in seen:
                seen.add(seq)
                bar.update(1)

        with contextlib.redirect_stdout(console):
            flown = fly_held(sitl, plan, held, on_reached)
        bar.close()
        t0, t_end = flown["t0"], flown["t_end"]
        rep.update(t0=t0, t_end=t_end, duration_s=round(t_end - t0, 3), reached=flown["reached"], holds=flown["holds"],
                   texts=list(sitl.texts[-30:]), battery=flown["battery"])
        rep["result"] = "completed"
    except Exception as e:
        rep["error"] = f"{type(e).__name__}: {e}"[-3000:]
    finally:
        # stopped while held at the end: the truth log ends at that sample
        with contextlib.redirect_stdout(console):
            spawner.close()
        (Path(work) / "console.txt").write_text(console.getvalue())
    log = Path(work) / "sitl.log"
    exact = logged_reached(log.read_text(errors="replace")) if log.exists() else []
    if exact and "t0" in rep:
        rep["reached"] = exact
    return rep


# --- attached to a running SITL -------------------------------------------------------------------

API_BIND_PORT = 14580  # kestrel's API link binds 127.0.0.1:14580+i: scripts talk to it from any port
TRUTH_PORT = 19410  # `kestrel sitl` has its plant stream ground truth to 127.0.0.1:19410+i
PROBE_WALL_S = 1.5  # how long the runner looks for a running SITL before it starts its own
MAV_TYPE_ONBOARD_CONTROLLER = 18
HOME_POSITION, EXTENDED_SYS_STATE, GPS_GLOBAL_ORIGIN, HEARTBEAT_ID = 242, 245, 49, 0
REQUEST_MESSAGE, NAV_LAND_CMD = 512, 21
ON_GROUND = 1  # MAV_LANDED_STATE
HOME_SAME_M = 0.05  # a vehicle this close to the plan's home stands at it (no shift)
POLL_S = 0.5  # while waiting for the disarm, the armed state is asked this often (simulated s)


def parse_connect(text):
    """`--connect`'s address: ("out", host, port) for `[udp:|udpout:]HOST:PORT`, the autopilot's
    own port (the runner talks to it from a port of its own and the autopilot answers it as a
    peer), or ("in", host, port) for `udpin:HOST:PORT`, the port the autopilot streams to (the
    runner binds it, as MAVSDK binds 14540)."""
    kind, rest = "out", text.strip()
    for prefix, k in (("udpin:", "in"), ("udpout:", "out"), ("udp:", "out")):
        if rest.startswith(prefix):
            kind, rest = k, rest[len(prefix):]
            break
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--connect {text!r}: not [udpin:|udpout:]HOST:PORT")
    return kind, host or "127.0.0.1", int(port)


def parse_addr(text):
    """HOST:PORT, or None for "none"."""
    if text.strip().lower() == "none":
        return None
    host, sep, port = text.strip().rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r}: not HOST:PORT or none")
    return host or "127.0.0.1", int(port)


def choose(args):
    """What the runner does: "own" (start a SITL), "attach" (to --connect's address), or "probe"
    (attach to 127.0.0.1:14580+i if a Kestrel answers there within PROBE_WALL_S, else start
    one); and the address to attach to."""
    i = args.instance or 0
    if args.own_sitl:
        return "own", None
    if args.connect:
        return "attach", parse_connect(args.connect)
    return "probe", ("out", "127.0.0.1", API_BIND_PORT + i)


def hil_state_ne(msg, ref):
    """(time s, north, east, down m) of a HIL_STATE_QUATERNION relative to ref (lat, lon, alt m MSL)."""
    n, e = ne_between(ref[0], ref[1], msg.lat * 1e-7, msg.lon * 1e-7)
    return msg.time_usec * 1e-6, n, e, ref[2] - msg.alt * 1e-3


def track_array(rows):
    """Rows of (time_s, x_m, y_m, z_m) as the truth log's columns (a numpy record array)."""
    import numpy as np
    a = np.array(sorted(rows), dtype=float).reshape(-1, 4)
    return np.rec.fromarrays(a.T, names="time_s,x_m,y_m,z_m")


def estimate_error(truth, est):
    """The autopilot's horizontal position error in flight: each LOCAL_POSITION_NED against the
    truth sample nearest in time; {median, max} in m, or None without samples."""
    import numpy as np
    if not est or not len(truth):
        return None
    t = truth["time_s"]
    d = []
    for ts, n, e, _ in est:
        k = min(int(np.searchsorted(t, ts)), len(t) - 1)
        if abs(t[k] - ts) <= 0.05:
            d.append(math.hypot(n - truth["x_m"][k], e - truth["y_m"][k]))
    return None if not d else dict(median=round(float(np.median(d)), 3), max=round(max(d), 3), samples=len(d))


class _NotOurs:
    """Stands in for the harness's Process: the SITL is someone else's (no log, never stopped)."""

    class proc:
        @staticmethod
        def poll():
            return None

    @staticmethod
    def tail(lines=40):
        return "(attached to a running SITL: its log is not the runner's)"


SO_TIMESTAMPNS = 35  # Linux's: each datagram keeps the kernel's arrival time


def arrival_ns(ancillary):
    """The kernel's arrival time (ns) in recvmsg's ancillary data, or now without one."""
    import struct
    for level, kind, data in ancillary:
        if kind == SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack("qq", data[:16])
            return sec * 1_000_000_000 + nsec
    return time.time_ns()


class Stamped:
    """A UDP socket that keeps the kernel's arrival time of the datagram it read last (pymavlink
    reads it with recvfrom): a message is stamped by when it arrived, not by when this process
    got round to it."""

    def __init__(self, sock):
        import socket
        self._sock, self.arrival_ns = sock, 0
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass  # no kernel stamps: arrival_ns() says now

    def recvfrom(self, n):
        data, anc, _, addr = self._sock.recvmsg(n, 256)
        self.arrival_ns = arrival_ns(anc)
        return data, addr

    def __getattr__(self, name):
        return getattr(self._sock, name)


def _link(kind, host, port):
    """A pymavlink UDP connection: bound to a port of its own and talking to (host, port) ("out"),
    or bound to (host, port) ("in")."""
    import socket
    from sitl import RCVBUF, client
    from conftest import set_rcvbuf
    if kind == "in":
        m = client()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        set_rcvbuf(sock, RCVBUF)
        sock.bind((host, port))  # no SO_REUSEADDR: a port someone else holds is an error, not shared
        sock.setblocking(False)
        m.port.close()
        m.port, m.fd = Stamped(sock), sock.fileno()
        return m
    m = client()
    m.port = Stamped(m.port)
    addr = (socket.gethostbyname(host), port)
    m.clients.add(addr)  # pymavlink's udpin sends to the addresses it heard from: this one first
    m.clients_last_alive[addr] = time.time()
    return m


def attached_client(kind, host, port, truth_addr):
    """A harness client of a SITL the runner did not start, with the truth listener."""
    from sitl import CLOCKED, Client

    class Attached(Client):
        """Beats as a companion computer, not a ground station: a GCS HEARTBEAT would start the
        autopilot's data-link-loss clock, which would run out after the runner left. Drains the
        plant's truth stream while it waits and keeps its clock from it (at --speed max the
        autopilot's telemetry is decimated; the truth is not)."""

        truth_ms = 0.0  # the truth's clock, the latest sample drained
        ap_ms = 0  # the autopilot's clock, in the order its messages come (self.sim_ms runs ahead with the truth)
        pending = ()

        def stamp(self):
            """Now, as [the autopilot's clock at its last clocked message, at its next one, the
            truth's clock], ms. The truth's clock is that of the last truth sample that arrived
            before the message being handled (kernel arrival times: a stall of this process, at
            --speed max seconds of simulated time, does not move it); the autopilot's clock, in
            the order of its messages, bounds it either side."""
            import bisect
            k = bisect.bisect_right(self.truth_arrivals, self.m.port.arrival_ns) - 1
            truth = self.truth_msgs[k].time_usec / 1000.0 if k >= 0 else (self.truth_ms or None)
            st = [self.ap_ms, None, truth]
            self.pending = (*self.pending, st)
            return st

        @staticmethod
        def resolved(st):
            """A stamp in s: the truth's clock within the autopilot's two bounds; without truth the
            middle of the bounds when they are at most 1 s apart, else the earlier."""
            lo, hi, truth = st
            if truth:
                return min(max(truth, lo), hi if hi is not None else math.inf) / 1000.0
            return (lo + hi) / 2000.0 if hi is not None and hi - lo <= 1000 else lo / 1000.0

        def _note(self, msg):
            if msg.get_type() in CLOCKED:
                for st in self.pending:
                    st[1] = msg.time_boot_ms
                self.pending = ()
                self.ap_ms = max(self.ap_ms, msg.time_boot_ms)
            return super()._note(msg)

        def send_heartbeat(self):
            self.m.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4)  # MAV_AUTOPILOT_INVALID, ACTIVE

        def _tick(self, now):
            self.drain_truth()
            super()._tick(now)

        def drain_truth(self):
            if self.truth_sock is None:
                return
            while True:
                try:
                    data, anc, _, _ = self.truth_sock.recvmsg(2048, 256)
                except OSError:  # EAGAIN: drained
                    return
                arrived = arrival_ns(anc)
                try:
                    msgs = self.truth_parser.parse_buffer(data) or []
                except Exception:
                    self.truth_bad += 1  # untrusted input: counted, never fatal
                    continue
                for msg in msgs:
                    if msg.get_type() == "HIL_STATE_QUATERNION":
                        self.truth_msgs.append(msg)
                        self.truth_arrivals.append(arrived)
                        self.truth_ms = max(self.truth_ms, msg.time_usec / 1000.0)
                        self.sim_ms = max(self.sim_ms, msg.time_usec // 1000)

    c = Attached(_link(kind, host, port), _NotOurs(), "1", name="attached")
    c.truth_sock, c.truth_msgs, c.truth_arrivals, c.truth_bad, c.truth_error = None, [], [], 0, None
    if truth_addr is not None:
        import socket
        from pymavlink import mavutil
        from conftest import set_rcvbuf
        from sitl import RCVBUF
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        set_rcvbuf(s, RCVBUF)
        try:
            s.bind(truth_addr)
            s.setblocking(False)
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            c.truth_sock = s
            c.truth_parser = mavutil.mavlink.MAVLink(None)
            c.truth_parser.robust_parsing = True
        except OSError as e:
            s.close()
            c.truth_error = f"cannot listen for truth on {truth_addr[0]}:{truth_addr[1]}: {e}"
    return c


def probe(c, wall_s=PROBE_WALL_S):
    """The autopilot's HEARTBEAT within wall_s of wall time (asked for by REQUEST_MESSAGE, so a
    Kestrel answers at once), or None. In "in" mode nothing can be sent before the stream comes."""
    deadline = time.monotonic() + wall_s
    hb = lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != 6
    count = {"sent": 0, "acks": 0}

    def ack(m):
        if m.get_type() == "COMMAND_ACK" and m.command == REQUEST_MESSAGE:
            count["acks"] += 1

    c.watchers.append(ack)
    try:
        while time.monotonic() < deadline:
            c.send_heartbeat()
            c.m.mav.command_long_send(0, 0, REQUEST_MESSAGE, 0, HEARTBEAT_ID, 0, 0, 0, 0, 0, 0)
            count["sent"] += 1
            got = c.wait("", hb, wall_s=min(0.5, max(0.01, deadline - time.monotonic())), fail=False)
            if got is not None:
                c.target_system, c.target_component = got.get_srcSystem(), got.get_srcComponent()
                return got
        return None
    finally:
        c.watchers.remove(ack)
        # the probe's ACKs still to come are no answer to a later REQUEST_MESSAGE
        c._stale_acks[REQUEST_MESSAGE] += max(0, count["sent"] - count["acks"])


def poll_armed(c):
    """A REQUEST_MESSAGE(HEARTBEAT) whose ACK nobody waits for (the HEARTBEATs stream at 1 Hz of
    wall time: at --speed max a minute of simulated time apart)."""
    c._stale_acks[REQUEST_MESSAGE] += 1
    c.m.mav.command_long_send(c.target_system, c.target_component, REQUEST_MESSAGE, 0, HEARTBEAT_ID, 0, 0, 0, 0, 0, 0)


def wait_disarmed(c, sim_s):
    """A HEARTBEAT without the armed flag, after one with it (a HEARTBEAT built before the arming
    may still be on its way), within sim_s of simulated time; the armed state asked every POLL_S."""
    seen = {"armed": False}

    def disarmed(m):
        if m.get_type() != "HEARTBEAT" or m.get_srcComponent() != 1 or m.type == 6:
            return False
        seen["armed"] = seen["armed"] or bool(m.base_mode & 128)
        return seen["armed"] and not m.base_mode & 128

    h = c.every(POLL_S, lambda: poll_armed(c))
    try:
        return c.wait("the disarm", disarmed, sim_s=sim_s)
    finally:
        c.stop(h)


def leave_landed(c, sim_s=120.0):
    """Whatever happened: the vehicle landed and disarmed (a landing where it is if it flies), the
    SITL left running. Returns what it left, in words."""
    result, hb = c.request_message(HEARTBEAT_ID, "HEARTBEAT")
    if hb is None:
        return f"unknown (no HEARTBEAT: REQUEST_MESSAGE said {result})"
    if not hb.base_mode & 128:
        return "landed, disarmed"
    _, ext = c.request_message(EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE")
    if ext is not None and ext.landed_state == ON_GROUND:
        c.command(ARM, 0)
    else:
        c.command(NAV_LAND_CMD)
    wait_disarmed(c, sim_s)
    return "landed, disarmed (the runner landed it)" if ext is None or ext.landed_state != ON_GROUND \
        else "landed, disarmed (the runner disarmed it)"


def fly_attached(plan0, c, args):
    """Uploads, arms in AUTO.MISSION, flies and measures on a SITL someone else runs; leaves it
    landed, disarmed and running. The plan is shifted to the vehicle's home (HOME_POSITION)."""
    console = io.StringIO()
    rep = dict(reached=[], result="failed", plan=plan0, home=None, off=None, truth=None)
    est = []  # (time s, north, east, down) from LOCAL_POSITION_NED, the fallback track
    left = None
    armed_by_us = False
    try:
        with contextlib.redirect_stdout(console):
            c.heartbeat_wall_s = 1.0  # a peer silent for 10 s is forgotten by the link
            hb = c.last.get("HEARTBEAT")
            if hb is not None and hb.base_mode & 128:
                raise RuntimeError("the vehicle is armed: the runner flies a mission only from the ground")
            # the vehicle's home (set at its first fix): the plan goes there, the truth is measured from it
            k = 0
            while True:
                result, home_msg = c.request_message(HOME_POSITION, "HOME_POSITION")
                if home_msg is not None:
                    break
                k += 1
                if k * HOLD_STEP_S > READY_LIMIT_S:
                    raise RuntimeError(f"no home position within {READY_LIMIT_S:g} s (REQUEST_MESSAGE said {result})")
                c.wait_for(HOLD_STEP_S)
            home = (home_msg.latitude * 1e-7, home_msg.longitude * 1e-7, home_msg.altitude * 1e-3)
            _, origin = c.request_message(GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")
            if not c.truth_msgs:
                c.wait("", lambda m: bool(c.truth_msgs), wall_s=1.0, fail=False)
        # the plan goes where the vehicle truly stands (as the own SITL's plan goes to the plant's
        # home), not to its estimated home, which is off by the estimate's error
        ref, rep["home_from"] = home, "HOME_POSITION (the estimate)"
        if c.truth_msgs:
            m = c.truth_msgs[-1]
            ref, rep["home_from"] = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3), "the truth where the vehicle stood"
        ph = plan0["home"]
        if not any(math.isnan(v) for v in ph) and math.hypot(*ne_between(ph[0], ph[1], ref[0], ref[1])) < HOME_SAME_M:
            ref = tuple(ph)  # the plan's home: not shifted by the truth's 1e-7 degree steps
        home = ref
        plan, off = shifted(plan0, home)
        check_plan(plan, "shifted to the vehicle's home")  # far from its own home, a plan may not shift in range
        rep.update(plan=plan, home=list(home), off=off)
        origin_ne = (0.0, 0.0, 0.0) if origin is None else (
            *ne_between(home[0], home[1], origin.latitude * 1e-7, origin.longitude * 1e-7),
            home[2] - origin.altitude * 1e-3)
        for kind, name in ((MISSION, "items"), (FENCE, "fence"), (RALLY, "rally")):
            if plan[name] or kind == MISSION:
                with contextlib.redirect_stdout(console):
                    result = upload(c, plan[name], kind)
                if result != 0:
                    raise RuntimeError(f"upload of the {name} refused: MAV_MISSION_RESULT {result}")
        from tqdm import tqdm
        total = len(plan["items"])
        bar = tqdm(total=total, desc="items reached", unit="item", file=sys.stderr)
        reached, state = [], {"seen": set(), "complete": False}

        def watch(m):
            t = m.get_type()
            if t == "MISSION_ITEM_REACHED":
                reached.append((m.seq, c.stamp()))
                if m.seq not in state["seen"]:
                    state["seen"].add(m.seq)
                    bar.update(1)
            elif t == "MISSION_CURRENT" and m.mission_state == COMPLETE:
                state["complete"] = True
            elif t == "LOCAL_POSITION_NED":
                est.append((m.time_boot_ms / 1000.0, m.x + origin_ne[0], m.y + origin_ne[1], m.z + origin_ne[2]))

        c.watchers.append(watch)
        with contextlib.redirect_stdout(console):
            b0 = c.fresh(147, "BATTERY_STATUS")
            arm_in_mission(c, lambda k: c.wait_for(HOLD_STEP_S))
            armed_by_us = True
            t0 = c.stamp()
            last_nav = max((k for k, it in enumerate(plan["items"]) if it["command"] in POSITIONAL | {RETURN}),
                           default=total - 1)
            ends_landed = bool(plan["items"]) and plan["items"][last_nav]["command"] in (LAND, RETURN)
            budget = sim_budget(plan, legs_ne(plan, home))
            if not ends_landed:
                c.wait("the mission complete", lambda m: state["complete"], sim_s=budget)
                c.command(NAV_LAND_CMD)  # ending in the air: landed where it is, as the runner leaves it landed
            wait_disarmed(c, budget)
            t_end = c.stamp()
            b1 = c.fresh(147, "BATTERY_STATUS")  # its clocked messages settle the stamps
        bar.close()
        t0, t_end = c.resolved(t0), c.resolved(t_end)
        reached = [(seq, c.resolved(st)) for seq, st in reached]
        rep.update(t0=t0, t_end=t_end, duration_s=round(t_end - t0, 3), reached=reached, texts=list(c.texts[-30:]),
                   battery=[b0, b1])
        rep["result"] = "completed"
    except Exception as e:
        rep["error"] = f"{type(e).__name__}: {e}"[-3000:]
    finally:
        with contextlib.redirect_stdout(console):
            try:
                left = leave_landed(c) if armed_by_us or "error" in rep else "landed, disarmed"
            except Exception as e:
                left = f"unknown ({type(e).__name__}: {e})"[:500]
            c.drain_truth()
            c.close()
            if c.truth_sock is not None:
                c.truth_sock.close()
    rep["console"] = console.getvalue()
    rep["left"] = left
    t0 = rep.get("t0", -math.inf)
    t1 = rep.get("t_end", math.inf)
    home = rep["home"]
    truth = [hil_state_ne(m, home) for m in c.truth_msgs if t0 - 1.0 <= m.time_usec * 1e-6 <= t1 + 1.0] if home else []
    if truth and "t0" in rep:
        rep["track"], rep["truth"] = "truth", track_array(truth)
        rep["estimate_error_m"] = estimate_error(rep["truth"], [r for r in est if t0 <= r[0] <= t1])
    elif est and "t0" in rep:
        rep["track"], rep["truth"] = "estimate", track_array([r for r in est if t0 - 1.0 <= r[0] <= t1 + 1.0] or est)
    else:
        rep["track"] = None
    rep["truth_samples"], rep["estimate_samples"], rep["truth_bad"] = len(c.truth_msgs), len(est), c.truth_bad
    rep["truth_error"] = c.truth_error
    return rep


# --- measuring ----------------------------------------------------------------------------------

def load_truth(path):
    import numpy as np
    data = np.genfromtxt(path, delimiter=",", names=True)
    return data


def seg_dist(p, a, b):
    import numpy as np
    a, b = np.asarray(a), np.asarray(b)
    d = b - a
    s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


# attached, a MISSION_ITEM_REACHED leaves the autopilot's links thread when that thread runs: at
# --speed max (about 200x, both processes and all their threads on one CPU) a few ms of wall time
# late are a second or more of simulated time, and its arrival only bounds the reach
REACH_SLACK_S = 2.0


def nearest_approach(plan, reached, truth, home=PLANT_HOME, slack_s=REACH_SLACK_S):
    """Each corner's time (a waypoint flown through onto the next positional item) moved to
    where the truth came nearest it (horizontally) within slack_s of the time its
    MISSION_ITEM_REACHED gave, as the autopilot reckons a corner reached where its reference
    comes nearest. A late corner would lengthen the leg before it into the next one; the other
    items keep their times (a late stop only adds samples at rest on its point). Returns the
    list and the largest move, s."""
    import numpy as np
    ne = legs_ne(plan, home)
    t = truth["time_s"]
    xy = np.column_stack([truth["x_m"], truth["y_m"]])
    items = plan["items"]

    def flown_through(k):
        # as the autopilot flies it: a waypoint without a hold time whose next item in the plan,
        # past DO items other than DO_JUMP, is a waypoint
        after = next((it["command"] for it in items[k + 1:]
                      if it["command"] in POSITIONAL or it["command"] in (DO_JUMP, RETURN)), None)
        return items[k]["command"] == WAYPOINT and not items[k]["p"][0] and after == WAYPOINT

    corners = {k for k in range(len(items)) if ne[k] is not None and flown_through(k)}
    out, moved = [], 0.0
    for seq, ts in reached:
        m = (t >= ts - slack_s) & (t <= ts + slack_s) if seq in corners else None
        if m is None or not m.any():
            out.append((seq, ts))
            continue
        d = np.hypot(xy[m, 0] - ne[seq][0], xy[m, 1] - ne[seq][1])
        near = float(t[m][int(np.argmin(d))])
        moved = max(moved, abs(near - ts))
        out.append((seq, near))
    return out, round(moved, 3)


def measure(plan, rep, truth, home=PLANT_HOME):
    """Cross-track per leg: between reaching item a and reaching the next positional item b, the
    horizontal distance of the truth (north/east metres from `home`) from the segment a-b
    (repeated legs of a DO_JUMP pooled)."""
    import numpy as np
    ne = legs_ne(plan, home)
    t = truth["time_s"]
    xy = np.column_stack([truth["x_m"], truth["y_m"]])
    where = {}
    for seq, ts in rep["reached"]:  # where each item was (TAKEOFF / LAND with NaN: the truth there)
        if ne[seq] is None and plan["items"][seq]["command"] in (TAKEOFF, LAND):
            k = min(np.searchsorted(t, ts), len(t) - 1)
            where[seq] = tuple(xy[k])
    pos = lambda s: ne[s] if ne[s] is not None else where.get(s)
    nav = [(s, ts) for s, ts in rep["reached"] if pos(s) is not None]
    legs = {}
    for (sa, ta), (sb, tb) in zip(nav, nav[1:]):
        a, b = pos(sa), pos(sb)
        if math.dist(a, b) < 1.0:
            continue  # vertical (takeoff, landing) or a hold in place
        m = (t >= ta) & (t <= tb)
        if not m.any():
            continue
        d = seg_dist(xy[m], a, b)
        leg = legs.setdefault(f"{sa}->{sb}", dict(start=[round(v, 3) for v in a], end=[round(v, 3) for v in b], d=[]))
        leg["d"].extend(d.tolist())
    out = {}
    for k, leg in legs.items():
        d = np.asarray(leg.pop("d"))
        out[k] = dict(leg, max_m=round(float(d.max()), 3), rms_m=round(float(np.sqrt((d * d).mean())), 3), samples=len(d))
    return out


def plot(plan, rep, truth, png, home=PLANT_HOME, label="flown (truth)"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ne = legs_ne(plan, home)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5))
    ax.plot(truth["y_m"], truth["x_m"], lw=1.0, label=label)
    pts = [(k, p) for k, p in enumerate(ne) if p is not None]
    if pts:
        ax.plot([p[1] for _, p in pts], [p[0] for _, p in pts], "o--", color="C3", ms=5, lw=0.8, label="plan")
        for k, p in pts:
            ax.annotate(str(k), (p[1], p[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    poly = [ne_between(home[0], home[1], i["lat"], i["lon"]) for i in plan["fence"] if i["command"] == POLY_IN]
    if poly:
        poly.append(poly[0])
        ax.plot([p[1] for p in poly], [p[0] for p in poly], color="C2", lw=1.0, label="fence (inclusion)")
    ax.plot([0], [0], "k^", label="home")
    ax.set_xlabel("east (m)"), ax.set_ylabel("north (m)"), ax.set_aspect("equal", "datalim")
    ax.set_title("top view"), ax.legend(fontsize=8), ax.grid(alpha=0.3)
    bx.plot(truth["time_s"], -truth["z_m"], lw=1.0)
    for seq, ts in rep.get("reached", []):
        bx.axvline(ts, color="0.8", lw=0.6)
    bx.set_xlabel("simulated time (s)"), bx.set_ylabel("altitude above home (m)"), bx.set_title("altitude profile")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def default_out(src):
    """The report's folder for the plan file `src` without --out: runs/STEM-HASH (see --out)."""
    import hashlib
    src = Path(src)
    digest = hashlib.sha256(str(src.resolve()).encode("utf-8", "surrogateescape")).hexdigest()[:8]
    return Path("runs") / f"{src.stem}-{digest}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--speed", default=None, help="own SITL: simulated s per wall s, or max (default max)")
    ap.add_argument("--seed", type=int, default=None, help="own SITL: the plant's seed (default 1)")
    ap.add_argument("--controller", choices=["pid", "lqr"], default=None, help="own SITL: pid (default) or lqr")
    ap.add_argument("--hil-transport", choices=["udp", "shm"], default=None,
                    help="own SITL: the link between plant and autopilot, udp (default) or shm (shared memory, faster)")
    ap.add_argument("--out", type=Path, metavar="DIR",
                    help="the folder for report.json, report.png (and console.txt when the mission did not "
                    "complete); default runs/STEM-HASH/ in the current folder: STEM the plan file's name "
                    "without its suffix, HASH 8 hex digits of the SHA-256 of the file's full path (symlinks "
                    "resolved), so two plans of the same name in different folders never overwrite each "
                    "other's report, and a plan flown again replaces its own")
    ap.add_argument("--instance", type=int, help="instance i: attach to 127.0.0.1:14580+i, truth on 19410+i; "
                    "or start the own SITL as instance i")
    ap.add_argument("--own-sitl", action="store_true", help="always start an own SITL (deterministic), never attach")
    ap.add_argument("--connect", metavar="ADDR", help="attach to the autopilot at [udpout:]HOST:PORT (its own "
                    "port: 14580+i the API link, 18570+i the GCS link), or listen on udpin:HOST:PORT where it streams")
    ap.add_argument("--truth-addr", metavar="ADDR|none", help="attached: where to listen for the plant's truth "
                    "(default 127.0.0.1:19410+i); none: measure the estimate")
    args = ap.parse_args(argv)
    if args.own_sitl and args.connect:
        ap.error("--own-sitl and --connect exclude each other")
    try:
        how, where = choose(args)
        i = args.instance or 0
        truth_addr = parse_addr(args.truth_addr) if args.truth_addr else ("127.0.0.1", TRUTH_PORT + i)
    except ValueError as e:
        ap.error(str(e))
    src = Path(args.file)
    # a plan the runner cannot fly is refused in one line (exit 2) before any SITL or socket
    try:
        plan0 = load(src)
    except PlanError as e:
        print(f"run_mission: {src}: {e}", file=sys.stderr)
        return 2
    wall0 = time.monotonic()
    c = None
    if how != "own":
        c = attached_client(*where, truth_addr)
        if probe(c) is None:
            with contextlib.redirect_stdout(io.StringIO()):
                c.close()
            if c.truth_sock is not None:
                c.truth_sock.close()
            c = None
            if how == "attach":
                print(f"no Kestrel answered on {args.connect} within {PROBE_WALL_S:g} s", file=sys.stderr)
                return 2
    attached = c is not None
    if not attached:
        # its own SITL: the plan goes to the plant's home, known before the SITL starts (attached,
        # fly_attached checks it where the vehicle stands)
        plan, off = shifted(plan0, PLANT_HOME)
        try:
            check_plan(plan, "shifted to the plant's home")
        except PlanError as e:
            print(f"run_mission: {src}: {e}", file=sys.stderr)
            return 2
    out = args.out or default_out(src)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"run_mission: {out}: cannot make the report's folder: {e.strerror or e}", file=sys.stderr)
        if attached:
            with contextlib.redirect_stdout(io.StringIO()):
                c.close()
            if c.truth_sock is not None:
                c.truth_sock.close()
        return 2
    if attached:
        print(f"attached to the SITL at {where[1]}:{where[2]} ({'listening' if where[0] == 'in' else 'talking to it'}); "
              "the flight is not deterministic", file=sys.stderr)
        ignored = [f for f in ("speed", "seed", "controller", "hil_transport") if getattr(args, f) is not None]
        if ignored:
            print("attached, ignored (the running SITL's): " + ", ".join("--" + f.replace("_", "-") for f in ignored),
                  file=sys.stderr)
    args.speed = args.speed or "max"
    args.seed = 1 if args.seed is None else args.seed
    args.controller = args.controller or "pid"
    args.hil_transport = args.hil_transport or "udp"
    with tempfile.TemporaryDirectory(prefix="run_mission_") as work:
        if attached:
            rep = fly_attached(plan0, c, args)
            plan, off, home = rep["plan"], rep["off"], rep["home"] or list(PLANT_HOME)
            truth, truth_path = rep["truth"], None
            (Path(work) / "console.txt").write_text(rep["console"])
            if rep["track"] == "truth":  # (only with a flight: "t0" in rep)
                rep["reached"], rep["reached_shift_s"] = nearest_approach(plan, rep["reached"], truth, home)
        else:
            home = list(PLANT_HOME)
            rep = fly(plan, args, Path(work))
            truth_path = Path(work) / "truth.csv"
            truth = load_truth(truth_path) if truth_path.exists() and truth_path.stat().st_size > 0 else None
        report = dict(plan=str(src), attached=attached, result=rep["result"], error=rep.get("error"),
                      **({"home_from": rep.get("home_from")} if attached else {}),
                      wall_s=round(time.monotonic() - wall0, 2), home=list(home), plan_home=plan0["home"],
                      shifted_m=None if off is None else [round(off[0], 3), round(off[1], 3)],
                      items=len(plan["items"]), fence_items=len(plan["fence"]), rally_points=len(plan["rally"]))
        if attached:
            report.update(connect=f"{'udpin' if where[0] == 'in' else 'udpout'}:{where[1]}:{where[2]}",
                          track=rep["track"], truth_addr=None if truth_addr is None else f"{truth_addr[0]}:{truth_addr[1]}",
                          truth_samples=rep["truth_samples"], estimate_samples=rep["estimate_samples"],
                          estimate_error_m=rep.get("estimate_error_m"), armed_at_s=rep.get("t0"),
                          reached_from=("the truth's nearest approach to each waypoint within "
                                        f"{REACH_SLACK_S:g} s of its MISSION_ITEM_REACHED (moved up to "
                                        f"{rep['reached_shift_s']:.2f} s)" if "reached_shift_s" in rep
                                        else "each MISSION_ITEM_REACHED's arrival"),
                          left=rep["left"],
                          determinism="none: attached to a running SITL, the runner neither starts nor holds it")
            if rep["track"] == "estimate":
                why = (rep["truth_error"] or ("not listened for (--truth-addr none)" if truth_addr is None
                                              else f"nothing arrived on {report['truth_addr']}"))
                report["track_note"] = (f"no ground truth ({why}): the track and the legs' cross-track are the "
                                        "autopilot's estimate (LOCAL_POSITION_NED), not truth")
        else:
            report.update(speed=args.speed, seed=args.seed, controller=args.controller)
        if off is not None:
            report["note"] = (f"the plan's home differs from the vehicle's: items shifted {off[0]:.1f} m north, "
                              f"{off[1]:.1f} m east" + ("" if attached else " (no home flag on firmware-sim)"))
        if "t0" in rep:
            report["duration_s"] = rep["duration_s"]
            if not attached:
                # the simulated times the runner held at: its start, the arming, the end
                report["holds_s"] = dict(zip(("start", "armed", "end"), rep["holds"]))
            report["reached"] = [dict(seq=s, t_s=round(ts - rep["t0"], 3)) for s, ts in rep["reached"]]
            report["not_reached"] = [k for k, it in enumerate(plan["items"]) if it["command"] in POSITIONAL
                                     and k not in {s for s, _ in rep["reached"]}]
            b0, b1 = rep["battery"]
            report["energy"] = dict(
                mAh=None if b1.current_consumed < 0 else b1.current_consumed - max(b0.current_consumed, 0),
                hJ=None if b1.energy_consumed < 0 else b1.energy_consumed - max(b0.energy_consumed, 0),
                Wh=None if b1.energy_consumed < 0 else round((b1.energy_consumed - max(b0.energy_consumed, 0)) * 100 / 3600, 3),
                remaining_pct=[b0.battery_remaining, b1.battery_remaining])
            # energy_consumed is -1 (not sent): an estimate from the charge at the mean cell-pack voltage
            volts = [v / 1000.0 for b in (b0, b1) for v in b.voltages[:1] if 0 < v < 65535]
            if report["energy"]["Wh"] is None and report["energy"]["mAh"] is not None and volts:
                report["energy"]["Wh_estimate"] = round(report["energy"]["mAh"] / 1000.0 * sum(volts) / len(volts), 3)
            report["statustexts"] = rep["texts"]
            if report["not_reached"]:
                report["result"] = "incomplete"
        if truth_path is not None and truth is not None:
            import hashlib
            # the same plan, seed and speed max give the same truth log (issue 10 item 5): compare this
            report["truth_sha256"] = hashlib.sha256(truth_path.read_bytes()).hexdigest()
        if truth is not None and len(truth):
            report["legs"] = measure(plan, rep, truth, home) if "t0" in rep else {}
            label = "flown (estimate)" if attached and rep["track"] == "estimate" else "flown (truth)"
            plot(plan, rep, truth, out / "report.png", home, label)
            report["png"] = str(out / "report.png")
        (out / "report.json").write_text(json.dumps(report, indent=1, default=str))
        if rep["result"] != "completed":
            (out / "console.txt").write_text((Path(work) / "console.txt").read_text())
    print(json.dumps({k: v for k, v in report.items() if k != "statustexts"}, indent=1, default=str))
    print(f"report: {out / 'report.json'}")
    return 0 if report["result"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
