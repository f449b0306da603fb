"""The mission protocol (mission, fence, rally) from pymavlink, and AUTO.MISSION flown: upload and
download of every item and frame, malformed uploads refused with their MAV_MISSION_RESULT and
the stored mission untouched, a square flown on its legs (cross-track from the plant's truth),
pause and resume, and the lists kept across a restart. Lockstep at --speed max; every wait bounded
in simulated and wall time."""

import math

import pytest
from pymavlink import mavutil

from kestrel_tools.geodesy import offset
from kestrel_tools.harness import ACCEPTED, MODES, Sitl
from kestrel_tools.harness.flight import MISSION_START, NAN, REPOSITION, RTL, SET_MODE, take_off

MISSION, FENCE, RALLY = 0, 1, 2
# MAV_MISSION_RESULT
M_ACCEPTED, M_UNSUPPORTED_FRAME, M_UNSUPPORTED, M_INVALID_PARAM1, M_INVALID_SEQUENCE, M_DENIED, M_CANCELLED = (
    0, 2, 3, 6, 13, 14, 15)
# MISSION_STATE
NO_MISSION, NOT_STARTED, ACTIVE, PAUSED, COMPLETE = 1, 2, 3, 4, 5
# MAV_CMD
WAYPOINT, LOITER_UNLIM, LOITER_TIME, RETURN, LAND, NAV_TAKEOFF, DELAY = 16, 17, 19, 20, 21, 22, 93
DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME, DO_SET_SERVO = 177, 178, 179, 183
FENCE_RETURN, POLY_IN, POLY_OUT, CIRCLE_IN, CIRCLE_OUT, RALLY_POINT = 5000, 5001, 5002, 5003, 5004, 5100
# MAV_FRAME
GLOBAL, FRAME_MISSION, REL, GLOBAL_INT, REL_INT, LOCAL_NED = 0, 2, 3, 5, 6, 1
LAT0, LON0 = 47.397742, 8.545594  # the plant's start


def item(command, frame=REL, p=(0.0, 0.0, 0.0, 0.0), north=0.0, east=0.0, z=10.0):
    lat, lon = offset(LAT0, LON0, north, east)
    x, y = (round(lat * 1e7), round(lon * 1e7)) if frame != FRAME_MISSION else (0, 0)
    return dict(command=command, frame=frame, p=tuple(p), x=x, y=y, z=z if frame != FRAME_MISSION else 0.0)


def ready(spawn, tmp_path, *args, **kwargs):
    sitl = Sitl(spawn, tmp_path, *args, **kwargs)
    sitl.wait_ready()
    return sitl


def is_answer(kind):
    return lambda m: (m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                      and m.mission_type == kind)


def send_item(c, i, seq, kind, use_float=False):
    if use_float:
        x, y = (i["x"] * 1e-7, i["y"] * 1e-7) if i["frame"] != FRAME_MISSION else (0.0, 0.0)
        c.m.mav.mission_item_send(c.target_system, 1, seq, i["frame"], i["command"], 0, 1, *i["p"], x, y, i["z"],
                                  kind)
    else:
        c.m.mav.mission_item_int_send(c.target_system, 1, seq, i["frame"], i["command"], 0, 1, *i["p"], i["x"],
                                      i["y"], i["z"], kind)


def upload(c, items, kind=MISSION, use_float=False, stop_after=None, wrong_seq=False):
    """MISSION_COUNT, then each item the autopilot asks for; the MISSION_ACK. `stop_after`: fall
    silent after so many items; `wrong_seq`: answer the second request with the third item."""
    c.m.mav.mission_count_send(c.target_system, 1, len(items), kind)
    sent = 0
    while True:
        msg = c.wait(f"MISSION_REQUEST or MISSION_ACK (type {kind})", is_answer(kind), wall_s=15.0)
        if msg.get_type() == "MISSION_ACK":
            return msg
        if stop_after is not None and sent >= stop_after:
            continue  # silent: the autopilot asks again, then gives up
        seq = msg.seq
        if wrong_seq and seq == 1:
            seq = 2
        send_item(c, items[seq], seq, kind, use_float)
        sent += 1


def download(c, kind=MISSION):
    c.m.mav.mission_request_list_send(c.target_system, 1, kind)
    count = c.wait("MISSION_COUNT", lambda m: m.get_type() == "MISSION_COUNT" and m.mission_type == kind, wall_s=5.0)
    items = []
    for seq in range(count.count):
        c.m.mav.mission_request_int_send(c.target_system, 1, seq, kind)
        it = c.wait(f"MISSION_ITEM_INT {seq}", lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq
                    and m.mission_type == kind, wall_s=5.0)
        items.append(dict(command=it.command, frame=it.frame, p=(it.param1, it.param2, it.param3, it.param4), x=it.x,
                          y=it.y, z=it.z))
    c.m.mav.mission_ack_send(c.target_system, 1, 0, kind)
    return items


def same(a, b, tolerance_e7=0):
    def eq(u, v):
        return (math.isnan(u) and math.isnan(v)) or u == pytest.approx(v, abs=1e-4)
    return (a["command"] == b["command"] and a["frame"] == b["frame"] and all(map(eq, a["p"], b["p"]))
            and abs(a["x"] - b["x"]) <= tolerance_e7 and abs(a["y"] - b["y"]) <= tolerance_e7 and eq(a["z"], b["z"]))


def mission_current(c, pred, what, sim_s=10.0):
    return c.wait(f"MISSION_CURRENT {what}", lambda m: m.get_type() == "MISSION_CURRENT" and pred(m), sim_s=sim_s)


def set_mode(c, name):
    main, sub = MODES[name]
    return c.command(SET_MODE, 1, main, sub)


MISSION_ITEMS = [
    item(NAV_TAKEOFF, REL, (0, 0, 0, NAN), z=10.0),
    item(WAYPOINT, REL, (1.0, 2.0, 0, 90.0), north=10.0),
    item(WAYPOINT, GLOBAL, (0, 0, 0, NAN), north=10.0, east=10.0, z=498.0),
    item(WAYPOINT, GLOBAL_INT, (0, 0, 0, NAN), east=10.0, z=498.0),
    item(WAYPOINT, REL_INT, (0, 0, 0, NAN), z=10.0),
    item(DO_CHANGE_SPEED, FRAME_MISSION, (1, 3.0, -1, 0)),
    item(LOITER_TIME, REL, (2.0, 0, 0, NAN), north=5.0),
    item(DO_JUMP, FRAME_MISSION, (1, 2, 0, 0)),
    item(DELAY, FRAME_MISSION, (1.0, -1, -1, -1)),
    item(DO_SET_HOME, FRAME_MISSION, (1, 0, 0, 0)),
    item(LOITER_UNLIM, REL, (0, 0, 0, NAN), north=2.0),
    item(LAND, REL, (0, 0, 0, NAN), z=0.0),
    item(RETURN, FRAME_MISSION),
]
FENCE_ITEMS = [
    *[item(POLY_IN, GLOBAL, (4, 0, 0, 0), north=n, east=e, z=0.0) for n, e in [(-50, -50), (50, -50), (50, 50), (-50, 50)]],
    item(CIRCLE_OUT, GLOBAL_INT, (5.0, 0, 0, 0), north=20.0, z=0.0),
    item(CIRCLE_IN, REL, (200.0, 0, 0, 0), z=0.0),
    item(FENCE_RETURN, REL_INT, north=1.0, z=10.0),
]
RALLY_ITEMS = [item(RALLY_POINT, REL, north=30.0, z=15.0), item(RALLY_POINT, GLOBAL_INT, east=-30.0, z=500.0)]


@pytest.mark.timeout(180)
def test_every_item_and_frame_round_trips_for_the_three_lists(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    current = sitl.fresh(42, "MISSION_CURRENT")
    assert (current.total, current.mission_state) == (0, NO_MISSION), current
    for kind, items in [(MISSION, MISSION_ITEMS), (FENCE, FENCE_ITEMS), (RALLY, RALLY_ITEMS)]:
        ack = upload(sitl, items, kind)
        assert ack.type == M_ACCEPTED, (kind, ack)
        back = download(sitl, kind)
        assert len(back) == len(items), (kind, back)
        for a, b in zip(items, back):
            assert same(a, b), (kind, a, b)
    mission_current(sitl, lambda m: m.total == len(MISSION_ITEMS) and m.mission_state == NOT_STARTED,
                    f"total {len(MISSION_ITEMS)}, NOT_STARTED")
    # a client that answers with MISSION_ITEM (degrees in floats) is served too
    ack = upload(sitl, RALLY_ITEMS, RALLY, use_float=True)
    assert ack.type == M_ACCEPTED, ack
    for a, b in zip(RALLY_ITEMS, download(sitl, RALLY)):
        assert same(a, b, tolerance_e7=60), (a, b)  # an f32 of degrees: about 0.5 m
    # clearing one list leaves the others
    sitl.m.mav.mission_clear_all_send(sitl.target_system, 1, FENCE)
    ack = sitl.wait("MISSION_ACK of the clear", lambda m: m.get_type() == "MISSION_ACK" and m.mission_type == FENCE,
                    wall_s=5.0)
    assert ack.type == M_ACCEPTED
    assert download(sitl, FENCE) == []
    assert len(download(sitl, MISSION)) == len(MISSION_ITEMS)


SHORT = [item(WAYPOINT, REL, north=8.0, z=6.0), item(WAYPOINT, REL, north=8.0, east=8.0, z=6.0)]


@pytest.mark.timeout(240)
def test_malformed_uploads_are_refused_and_the_old_mission_still_flies(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    assert upload(sitl, SHORT).type == M_ACCEPTED
    bad_frame = [SHORT[0], dict(SHORT[1], frame=LOCAL_NED)]
    unknown = [SHORT[0], dict(SHORT[1], command=DO_SET_SERVO)]
    bad_param = [SHORT[0], dict(SHORT[1], p=(-5.0, 0, 0, NAN))]
    undefined = [SHORT[0], dict(SHORT[1], command=65000)]  # no dialect defines it
    for what, items, result in [("bad frame", bad_frame, M_UNSUPPORTED_FRAME), ("unknown command", unknown, M_UNSUPPORTED),
                                ("undefined command id", undefined, M_UNSUPPORTED),
                                ("negative hold time", bad_param, M_INVALID_PARAM1)]:
        ack = upload(sitl, items)
        assert ack.type == result, (what, ack)
    ack = upload(sitl, SHORT * 2, wrong_seq=True)
    assert ack.type == M_INVALID_SEQUENCE, ack
    # a count that never completes: re-requested, then cancelled (wall time: the client's clock)
    ack = upload(sitl, SHORT * 2, stop_after=1)
    assert ack.type == M_CANCELLED, ack
    back = download(sitl)
    assert len(back) == 2 and all(same(a, b) for a, b in zip(SHORT, back)), back
    # the old mission flies: take off, AUTO.MISSION, both items reached
    take_off(sitl, 6.0)
    assert set_mode(sitl, "AUTO.MISSION") == ACCEPTED
    for seq in (0, 1):
        sitl.wait(f"MISSION_ITEM_REACHED {seq}", lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == seq,
                  sim_s=40.0)
    mission_current(sitl, lambda m: m.mission_state == COMPLETE, "COMPLETE", sim_s=20.0)
    # finished: AUTO.MISSION refused with a reason, MISSION_START from 0 accepted
    # (legacy SET_MODE: a DO_SET_MODE as the one accepted a moment of wall time ago would be
    # answered from the link's retry memory)
    since = len(sitl.texts)
    sitl.m.mav.set_mode_send(sitl.target_system, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                             (4 << 16) | (4 << 24))
    sitl.wait_text("'Mission denied: mission finished'", lambda t: "mission finished" in t, since=since)
    assert sitl.command(MISSION_START, 0, 1) == ACCEPTED
    sitl.wait("MISSION_ITEM_REACHED 1 again", lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 1,
              sim_s=40.0)


def cross_track(p, a, b):
    """Distance of p from the segment a-b (2-D), and how far along it p is (0..1)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length2 = dx * dx + dy * dy
    s = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2
    return abs((p[0] - a[0]) * dy - (p[1] - a[1]) * dx) / math.sqrt(length2), s


@pytest.mark.timeout(300)
def test_a_square_is_flown_on_its_legs_with_every_corner_reached(spawn, tmp_path):
    sitl = ready(spawn, tmp_path, "--", "--gps-error", "white", truth_log=True)
    sitl.set_params(MPC_XY_CRUISE=5.0)
    corners = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)]
    square = [item(WAYPOINT, REL, (0, 0, 0, NAN), north=n, east=e, z=10.0) for n, e in corners]
    assert upload(sitl, square).type == M_ACCEPTED
    take_off(sitl, 10.0)
    t_start = sitl.sim_ms / 1000.0
    assert set_mode(sitl, "AUTO.MISSION") == ACCEPTED
    reached = []
    for seq in range(4):
        sitl.wait(f"MISSION_ITEM_REACHED {seq}", lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == seq,
                  sim_s=40.0)
        reached.append(sitl.sim_ms / 1000.0)
    mission_current(sitl, lambda m: m.mission_state == COMPLETE, "COMPLETE")
    sitl.proc.stop()
    rows = [r for r in sitl.truth() if t_start <= r["time_s"] <= reached[-1]]
    legs = list(zip([(0.0, 0.0)] + corners[:-1], corners))
    worst = [0.0] * 4
    for r in rows:
        p = (r["x_m"], r["y_m"])
        # the nearest leg the vehicle is along
        d, k = min((cross_track(p, a, b)[0], k) for k, (a, b) in enumerate(legs) if -0.05 <= cross_track(p, a, b)[1] <= 1.05)
        worst[k] = max(worst[k], d)
    print("cross-track from truth, worst per leg (m):", [round(w, 3) for w in worst],
          "corners reached at", [round(t - t_start, 1) for t in reached])
    assert max(worst) <= 1.0, worst


@pytest.mark.timeout(240)
def test_hold_pauses_and_auto_mission_resumes_where_it_paused(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    line = [item(WAYPOINT, REL, north=40.0, z=8.0), item(WAYPOINT, REL, north=40.0, east=10.0, z=8.0)]
    assert upload(sitl, line).type == M_ACCEPTED
    take_off(sitl, 8.0)
    assert set_mode(sitl, "AUTO.MISSION") == ACCEPTED
    sitl.wait_global("10 m north", lambda g: (g.lat * 1e-7 - LAT0) * 111_000 > 10.0, sim_s=30.0)
    assert set_mode(sitl, "AUTO.LOITER") == ACCEPTED
    mission_current(sitl, lambda m: m.mission_state == PAUSED and m.seq == 0, "PAUSED at 0")
    sitl.wait_for(6.0)
    g0 = sitl.fresh(33, "GLOBAL_POSITION_INT")
    sitl.wait_for(3.0)
    g1 = sitl.fresh(33, "GLOBAL_POSITION_INT")
    assert abs(g1.lat - g0.lat) < 50 and (g1.lat * 1e-7 - LAT0) * 111_000 < 38.0, (g0, g1)  # still, short of it
    since = len(sitl.texts)
    # legacy SET_MODE, as QGC resumes (the same DO_SET_MODE as a moment of wall time ago would be
    # answered from the link's retry memory)
    assert sitl.set_mode("AUTO.MISSION") is not None
    sitl.wait_text("'Mission resumed at item 0'", lambda t: "Mission resumed at item 0" in t, since=since)
    for seq in (0, 1):
        sitl.wait(f"MISSION_ITEM_REACHED {seq}", lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == seq,
                  sim_s=40.0)


@pytest.mark.timeout(180)
def test_the_lists_persist_beside_the_parameter_file(spawn, tmp_path):
    params = tmp_path / "params.toml"
    first = ready(spawn, tmp_path, "--params", params)
    assert upload(first, SHORT).type == M_ACCEPTED
    assert upload(first, RALLY_ITEMS, RALLY).type == M_ACCEPTED
    first.proc.stop()
    assert (tmp_path / "params.mission").exists() and (tmp_path / "params.rally").exists()
    second = ready(spawn, tmp_path, "--params", params)
    back = download(second)
    assert len(back) == 2 and all(same(a, b) for a, b in zip(SHORT, back)), back
    assert len(download(second, RALLY)) == 2
    mission_current(second, lambda m: m.total == 2 and m.mission_state == NOT_STARTED, "total 2 after the restart")


@pytest.mark.timeout(180)
def test_a_fence_breach_holds_and_a_return_goes_to_the_nearest_rally_point(spawn, tmp_path):
    sitl = ready(spawn, tmp_path)
    fence = [item(POLY_IN, GLOBAL, (4, 0, 0, 0), north=n, east=e, z=0.0) for n, e in [(-15, -15), (15, -15), (15, 15), (-15, 15)]]
    assert upload(sitl, fence, FENCE).type == M_ACCEPTED
    assert upload(sitl, [item(RALLY_POINT, REL, north=10.0, z=5.0)], RALLY).type == M_ACCEPTED
    take_off(sitl, 5.0)
    # a reposition 40 m north: stopped shortly past the fence, in Hold (GF_ACTION 2)
    lat, lon = offset(LAT0, LON0, 40.0, 0.0)
    since = len(sitl.texts)
    assert sitl.command(REPOSITION, -1, 1, 0, NAN, lat, lon, NAN) == ACCEPTED
    sitl.wait_text("'Geofence breached'", lambda t: "Geofence breached" in t, since=since, sim_s=20.0)
    sitl.wait_for(8.0)
    g = sitl.fresh(33, "GLOBAL_POSITION_INT")
    north = (g.lat * 1e-7 - LAT0) * 111_200
    assert 14.0 < north < 25.0, north
    # the return: to the rally point 10 m north (nearer than home)
    since = len(sitl.texts)
    assert sitl.command(RTL) == ACCEPTED
    sitl.wait_text("'Returning to rally point 0'", lambda t: "Returning to rally point 0" in t, since=since)
    sitl.wait_disarmed(80.0)
    g = sitl.fresh(33, "GLOBAL_POSITION_INT")
    north = (g.lat * 1e-7 - LAT0) * 111_200
    assert abs(north - 10.0) < 1.5, north
