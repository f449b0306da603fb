"""Flying a plan on a SITL someone else runs (`--connect`, or one found on 127.0.0.1:14580+i): a
companion computer's client of its link, the plant's truth stream listened for (arrival times
from the kernel), the plan shifted to where the vehicle stands; the vehicle left landed, disarmed
and running."""

import contextlib
import io
import math
import sys
import time

from ..geodesy import ne_between
from ..harness import CLOCKED, RCVBUF, Client, client, port_plan, set_rcvbuf
from ..harness.hold import HOLD_STEP_S, READY_LIMIT_S
from .flying import arm_in_mission, sim_budget, upload
from .planfile import (ARM, COMPLETE, FENCE, LAND, MISSION, POSITIONAL, RALLY, RETURN, check_plan, legs_ne,
                       shifted)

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
    # the API link's own port (the plan's 14580+i): scripts talk to it from any port
    return "probe", ("out", "127.0.0.1", port_plan(i).api_bind)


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
