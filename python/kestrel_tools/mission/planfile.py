"""Reading a mission plan (a QGroundControl `.plan` or a `QGC WPL 110` file) and checking that the
runner can send it (MISSION_ITEM_INT), before anything starts; moving it to the vehicle's home.
Pure functions: no SITL, no socket."""

import json
import math
from pathlib import Path

from pymavlink import mavutil

from ..geodesy import ne_between, offset  # the WGS-84 tangent plane of the plant and the autopilot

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
