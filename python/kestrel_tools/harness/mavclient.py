"""A ground station's pymavlink client of Kestrel: waits, commands and parameter sets.

Every wait here is bounded twice: in simulated time (the autopilot's clock, from the time_boot_ms
of its telemetry), which is what a test means, and in wall time, generously, so that a simulation
that stopped (or a machine that crawls) fails instead of hanging. A failed wait raises an
AssertionError saying what it waited for, how long in both clocks, and the tail of the log of
`kestrel sitl` (which holds the plant's stderr too). Commands and parameter sets are resent as
ground stations resend them (QGroundControl, MAVSDK): after about a second of wall time without
an answer, a few times, COMMAND_LONG with `confirmation` counting up.

KESTREL_WALL_FACTOR=N multiplies every wall-time bound (a very slow machine)."""

import collections
import math
import os
import time

from pymavlink import mavutil

from .mavlink import ACCEPTED, ARMED, CLOCKED, LANDED_NAMES, MAV_RESULT_IN_PROGRESS, MAV_TYPE_GCS, PREARM_CHECK, \
    cmd_name, custom_mode, int32, mode_name
from .sockets import bound_udp_socket, set_rcvbuf, udp_drops

WALL_FACTOR = float(os.environ.get("KESTREL_WALL_FACTOR", "1"))
MIN_WALL_S = 20.0  # the least wall time any wait gets
MAX_PACE = 10.0  # the least real-time factor of --speed max the wall bounds allow for
RCVBUF = int(os.environ.get("KESTREL_CLIENT_RCVBUF", 8 << 20))  # the client's UDP receive buffer, bytes: a burst at --speed max must not overflow it
RESEND_WALL_S = 1.0  # a ground station's wait for an answer before it sends again
ATTEMPTS = 5  # sends of one command or parameter before giving up

# resends of the whole session, by what was resent, and datagrams the clients' full sockets
# dropped: the terminal summary shows them
RESENDS = collections.Counter()
CLIENT_DROPS = 0


def client(port=0):
    """A pymavlink `udpin:` connection as a ground station's, on 127.0.0.1:`port` (0: a loopback
    port the kernel picks, bound before anything is started, so nothing can take it), without the
    SO_REUSEADDR pymavlink sets (with which two sockets may share a port), with a receive buffer
    of RCVBUF."""
    m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    if port:
        import socket
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        set_rcvbuf(sock, RCVBUF)
        sock.bind(("127.0.0.1", port))
    else:
        sock = bound_udp_socket(RCVBUF)
    sock.setblocking(False)
    m.port.close()
    m.port, m.fd = sock, sock.fileno()
    return m


class Client:
    """One MAVLink connection to the autopilot (a UDP link's client, a TCP client), with the waits,
    commands and parameter sets of a ground station. Keeps the autopilot's simulated clock from
    that connection's telemetry, its STATUSTEXTs (chunks joined) and what it heard.

    While waiting it also does what a ground station does on its own: a GCS HEARTBEAT every
    `heartbeat_wall_s` of wall time (None: none), and the senders added with every(), each on its
    period of simulated time (offboard setpoints, a virtual joystick)."""

    def __init__(self, m, proc, speed, name="GCS"):
        self.m, self.proc, self.speed, self.name = m, proc, speed, name
        self.sim_ms = 0  # the autopilot's clock, from its telemetry
        self.texts = []  # STATUSTEXTs, chunks joined
        self._text_ids = {}
        self.heard = collections.Counter()
        self.target_system, self.target_component = 1, 1
        self._stale_acks = collections.Counter()  # answers still to come for resent commands
        self._stale_params = collections.Counter()
        self.heartbeat_wall_s = None
        self._last_heartbeat = -math.inf
        self._senders = {}
        self._next_sender = 0
        self.last = {}  # the last message of each type
        self.watchers = []  # fn(msg) called on every message received (a track, a maximum)

    def close(self):
        global CLIENT_DROPS
        try:
            drops = udp_drops(self.m.port)
        except Exception:
            drops = -1
        CLIENT_DROPS += max(drops, 0)
        print(f"{self.name}: simulated time at the end {self.sim_ms / 1000:.3f} s; client socket drops {drops}; heard "
              + ", ".join(f"{k} {v}" for k, v in self.heard.most_common()))
        print(f"{self.name} STATUSTEXTs:" + "".join(f"\n  {t}" for t in self.texts))
        self.m.close()

    # --- what a ground station sends on its own --------------------------------------------------

    def send_heartbeat(self):
        self.m.mav.heartbeat_send(MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                  mavutil.mavlink.MAV_STATE_ACTIVE)

    def every(self, period_s, send):
        """Calls send() every `period_s` of simulated time while this client waits (catching up
        at most 4 periods at once when the clock jumps); returns a handle for stop()."""
        handle = self._next_sender
        self._next_sender += 1
        self._senders[handle] = [period_s * 1000.0, send, self.sim_ms]
        send()
        self._senders[handle][2] = self.sim_ms + period_s * 1000.0
        return handle

    def stop(self, handle):
        self._senders.pop(handle, None)

    def _tick(self, now):
        if self.heartbeat_wall_s is not None and now - self._last_heartbeat >= self.heartbeat_wall_s:
            self._last_heartbeat = now
            self.send_heartbeat()
        for entry in list(self._senders.values()):
            period, send, due = entry
            if self.sim_ms >= due:
                n = min(4, int((self.sim_ms - due) // period) + 1)
                for _ in range(n):
                    send()
                entry[2] = due + n * period if self.sim_ms < due + n * period else self.sim_ms + period

    # --- bounds and failures -------------------------------------------------------------------

    def wall_bound(self, sim_s):
        """Wall time allowed for `sim_s` of simulated time: 3x the nominal pace (max counts as
        10x real time: it runs 40-120x on 2 loaded cores), plus MIN_WALL_S; times
        KESTREL_WALL_FACTOR."""
        pace = MAX_PACE if self.speed == "max" else float(self.speed)
        return WALL_FACTOR * (MIN_WALL_S + 3.0 * sim_s / pace)

    def fail(self, what, sim_start_ms, wall_start, why):
        heard = ", ".join(f"{k} {v}" for k, v in self.heard.most_common(8)) or "nothing"
        texts = "\n".join(f"  {t}" for t in self.texts[-6:]) or "  none"
        raise AssertionError(
            f"waited for {what}: {why}\n"
            f"({self.name} client) simulated time {sim_start_ms / 1000:.3f} s -> {self.sim_ms / 1000:.3f} s "
            f"({(self.sim_ms - sim_start_ms) / 1000:.3f} s), wall time {time.monotonic() - wall_start:.1f} s\n"
            f"heard: {heard}\nlast STATUSTEXTs:\n{texts}\n{self.proc.tail(40)}"
        )

    # --- receiving -------------------------------------------------------------------------------

    def _note(self, msg):
        """Keeps the clock, the texts and the counts; False for a message nobody should see (a
        late answer to a command or parameter already answered)."""
        t = msg.get_type()
        self.heard[t] += 1
        for watch in self.watchers:
            watch(msg)
        if msg.get_srcComponent() == 1 or t != "HEARTBEAT":
            self.last[t] = msg
        if t in CLOCKED:
            self.sim_ms = max(self.sim_ms, msg.time_boot_ms)
        elif t == "STATUSTEXT":
            # MAVLink 2 chunks share a non-zero id: join them
            chunk_id = getattr(msg, "id", 0)
            if chunk_id and getattr(msg, "chunk_seq", 0) > 0 and chunk_id in self._text_ids:
                self.texts[self._text_ids[chunk_id]] += msg.text
            else:
                self.texts.append(msg.text)
                if chunk_id:
                    self._text_ids[chunk_id] = len(self.texts) - 1
        elif t == "COMMAND_ACK" and self._stale_acks[msg.command] > 0 and msg.result != MAV_RESULT_IN_PROGRESS:
            self._stale_acks[msg.command] -= 1
            return False
        elif t == "PARAM_VALUE" and self._stale_params[msg.param_id] > 0:
            self._stale_params[msg.param_id] -= 1
            return False
        return True

    def wait(self, what, match, sim_s=None, wall_s=None, grace_wall_s=0.0, fail=True):
        """The first message for which match(msg) is true; fails (or returns None, if not `fail`)
        after `sim_s` of simulated time or `wall_s` of wall time (default: wall_bound(sim_s)).
        A condition only a wall-paced message can show (HEARTBEAT at 1 Hz) gets `grace_wall_s`
        past the simulated bound to see one more."""
        sim_start, wall_start = self.sim_ms, time.monotonic()
        if wall_s is None:
            wall_s = self.wall_bound(sim_s if sim_s is not None else 0.0)
        wall_deadline = wall_start + wall_s
        sim_deadline = None if sim_s is None else sim_start + sim_s * 1000
        grace_end = None
        last_poll = wall_start
        while True:
            msg = self.m.recv_msg()
            now = time.monotonic()
            self._tick(now)
            if msg is not None and msg.get_type() != "BAD_DATA":
                if self._note(msg) and match(msg):
                    return msg
            elif msg is None:
                if now >= wall_deadline:
                    break
                self.m.select(min(0.05, wall_deadline - now))
            if sim_deadline is not None and self.sim_ms > sim_deadline:
                if grace_end is None:
                    grace_end = now + grace_wall_s * WALL_FACTOR
                if now >= grace_end:
                    if not fail:
                        return None
                    self.fail(what, sim_start, wall_start, f"not within {sim_s:g} s of simulated time")
            if now - last_poll > 0.2:
                last_poll = now
                if self.proc.proc.poll() is not None:
                    self.fail(what, sim_start, wall_start, "`kestrel sitl` exited")
            if now >= wall_deadline:
                break
        if not fail:
            return None
        self.fail(what, sim_start, wall_start, f"not within {wall_s:.1f} s of wall time"
                  + (f" (nor {sim_s:g} s of simulated time)" if sim_s is not None else ""))

    def recv(self, types, sim_s=10.0, what=None):
        """The next message of one of `types`."""
        types = set(types)
        return self.wait(what or f"a message of {sorted(types)}", lambda m: m.get_type() in types, sim_s=sim_s)

    def expect_none(self, what, match, sim_s, wall_s=None):
        """Fails if a message for which match(msg) is true arrives within `sim_s` of simulated
        time (at least `wall_s`, default 1 s, of wall time: an answer takes wall time too)."""
        wall_start = time.monotonic()
        wall_min = (1.0 if wall_s is None else wall_s) * WALL_FACTOR
        sim_start = self.sim_ms
        msg = self.wait(what, lambda m: match(m), sim_s=sim_s, grace_wall_s=wall_min, fail=False)
        if msg is not None:
            self.fail(f"no {what}", sim_start, wall_start, f"got {msg}")

    def wait_heartbeat(self, wall_s=20.0):
        """The autopilot's HEARTBEAT (1 Hz of wall time); takes its system and component ids."""
        hb = self.wait("the autopilot's HEARTBEAT",
                       lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                       and m.type != mavutil.mavlink.MAV_TYPE_GCS,
                       wall_s=wall_s * WALL_FACTOR)
        self.target_system, self.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        return hb

    def wait_until(self, sim_s):
        """Until the simulated clock reads `sim_s`."""
        target = sim_s * 1000
        if self.sim_ms >= target:
            return
        self.wait(f"simulated time {sim_s:.3f} s", lambda m: self.sim_ms >= target,
                  wall_s=self.wall_bound((target - self.sim_ms) / 1000))

    def wait_for(self, sim_s):
        """For `sim_s` of simulated time from now."""
        self.wait_until(self.sim_ms / 1000 + sim_s)

    def wait_ready(self, sim_limit_s=40):
        """HEARTBEAT, then a SYS_STATUS with PREARM_CHECK healthy, within `sim_limit_s` of
        simulated time."""
        self.wait_heartbeat()
        self.wait("ready to arm (SYS_STATUS with PREARM_CHECK healthy)",
                  lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & PREARM_CHECK,
                  sim_s=sim_limit_s)

    def wait_text(self, what, pred, since=0, sim_s=5.0):
        """The first STATUSTEXT (chunks joined) from index `since` on for which pred(text) is
        true; returns it."""
        def found():
            return next((t for t in self.texts[since:] if pred(t)), None)

        if found() is None:
            self.wait(f"STATUSTEXT {what}", lambda m: found() is not None, sim_s=sim_s)
        return found()

    def _autopilot_heartbeat(self, m):
        return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != MAV_TYPE_GCS

    def wait_disarmed(self, sim_limit_s):
        """A HEARTBEAT without the armed flag, within `sim_limit_s` of simulated time from now."""
        return self.wait("a HEARTBEAT without the armed flag (disarmed)",
                         lambda m: self._autopilot_heartbeat(m) and not m.base_mode & ARMED,
                         sim_s=sim_limit_s, grace_wall_s=2.5)

    def wait_armed(self, sim_limit_s=5.0):
        """A HEARTBEAT with the armed flag."""
        return self.wait("a HEARTBEAT with the armed flag (armed)",
                         lambda m: self._autopilot_heartbeat(m) and m.base_mode & ARMED,
                         sim_s=sim_limit_s, grace_wall_s=2.5)

    def wait_mode(self, name, sim_s=5.0):
        """A HEARTBEAT whose custom_mode is PX4's `name` (MODES), with CUSTOM_MODE_ENABLED."""
        want = custom_mode(name)
        return self.wait(f"a HEARTBEAT in mode {name} (custom_mode {want})",
                         lambda m: self._autopilot_heartbeat(m) and m.custom_mode == want and m.base_mode & 1,
                         sim_s=sim_s, grace_wall_s=2.5)

    def mode(self):
        """The mode of the next HEARTBEAT."""
        hb = self.wait("the autopilot's HEARTBEAT", self._autopilot_heartbeat, wall_s=5.0 * WALL_FACTOR)
        return mode_name(hb.custom_mode)

    def wait_landed_state(self, state, sim_s=10.0):
        """An EXTENDED_SYS_STATE with `landed_state` = state."""
        return self.wait(f"EXTENDED_SYS_STATE landed_state {LANDED_NAMES.get(state, state)}",
                         lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == state, sim_s=sim_s)

    def wait_position(self, what, pred, sim_s=30.0):
        """A LOCAL_POSITION_NED for which pred(msg) holds."""
        return self.wait(f"LOCAL_POSITION_NED {what}", lambda m: m.get_type() == "LOCAL_POSITION_NED" and pred(m),
                         sim_s=sim_s)

    def wait_global(self, what, pred, sim_s=30.0):
        """A GLOBAL_POSITION_INT for which pred(msg) holds."""
        return self.wait(f"GLOBAL_POSITION_INT {what}", lambda m: m.get_type() == "GLOBAL_POSITION_INT" and pred(m),
                         sim_s=sim_s)

    def fresh(self, msg_id, kind):
        """`kind` now, by REQUEST_MESSAGE(msg_id) (at --speed max the streams are decimated to
        one message in many seconds of simulated time); the stream's next one if the request is
        refused."""
        result, msg = self.request_message(msg_id, kind)
        return msg if msg is not None else self.recv([kind], sim_s=120.0, what=f"{kind} (REQUEST_MESSAGE said {result})")

    # --- commands and parameters ---------------------------------------------------------------

    def _command(self, cmd, send, p, attempts, resend_wall_s, full):
        sim_start, wall_start = self.sim_ms, time.monotonic()
        match = lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
        for confirmation in range(attempts):
            if confirmation:
                RESENDS[f"COMMAND {cmd_name(cmd)}"] += 1
                print(f"no COMMAND_ACK of {cmd_name(cmd)} within {resend_wall_s:g} s of wall time: "
                      f"resent with confirmation {confirmation}")
            send(confirmation)
            ack = self.wait("", match, wall_s=resend_wall_s * WALL_FACTOR, fail=False)
            while ack is not None and ack.result == MAV_RESULT_IN_PROGRESS:
                ack = self.wait(f"the final COMMAND_ACK of {cmd_name(cmd)}", match, wall_s=self.wall_bound(30))
            if ack is not None:
                self._stale_acks[cmd] += confirmation  # the other sends may be answered too
                return ack if full else ack.result
        self._stale_acks[cmd] += attempts
        self.fail(f"COMMAND_ACK of {cmd_name(cmd)} params {p}", sim_start, wall_start,
                  f"no answer to {attempts} sends (confirmation 0..{attempts - 1}), "
                  f"{resend_wall_s * WALL_FACTOR:g} s of wall time apart")

    def command(self, cmd, *params, attempts=ATTEMPTS, resend_wall_s=RESEND_WALL_S, full=False):
        """COMMAND_LONG to the autopilot; the result of its COMMAND_ACK (the ACK itself if
        `full`). Resent with `confirmation` 1, 2, ... after `resend_wall_s` of wall time without
        an answer, `attempts` sends in all (MAV_RESULT_IN_PROGRESS waits without resending)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        send = lambda c: self.m.mav.command_long_send(self.target_system, self.target_component, cmd, c, *p)
        return self._command(cmd, send, p, attempts, resend_wall_s, full)

    def command_int(self, cmd, frame, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0, attempts=ATTEMPTS,
                    resend_wall_s=RESEND_WALL_S, full=False):
        """COMMAND_INT (x, y as integers, degE7 for a global frame); resent as command()."""
        p = [float(p1), float(p2), float(p3), float(p4), int(x), int(y), float(z)]
        send = lambda c: self.m.mav.command_int_send(self.target_system, self.target_component, frame, cmd, 0, 0, *p)
        return self._command(cmd, send, [frame] + p, attempts, resend_wall_s, full)

    def set_mode(self, name, attempts=3, resend_wall_s=1.5):
        """Legacy SET_MODE as QGroundControl sends it for PX4 (base_mode CUSTOM_MODE_ENABLED,
        custom_mode), resent until a HEARTBEAT shows the mode; returns that HEARTBEAT or None."""
        want = custom_mode(name)
        match = lambda m: self._autopilot_heartbeat(m) and m.custom_mode == want
        for n in range(attempts):
            if n:
                RESENDS[f"SET_MODE {name}"] += 1
            self.m.mav.set_mode_send(self.target_system, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, want)
            hb = self.wait("", match, wall_s=resend_wall_s * WALL_FACTOR, fail=False)
            if hb is not None:
                return hb
        return None

    def set_param(self, name, value, kind=mavutil.mavlink.MAV_PARAM_TYPE_REAL32, attempts=ATTEMPTS,
                  resend_wall_s=RESEND_WALL_S):
        """PARAM_SET, resent until a PARAM_VALUE of that name arrives; returns the PARAM_VALUE
        (its value is the one the autopilot holds: the old one if it refused)."""
        sim_start, wall_start = self.sim_ms, time.monotonic()
        match = lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
        for n in range(attempts):
            if n:
                RESENDS[f"PARAM_SET {name}"] += 1
                print(f"no PARAM_VALUE of {name} within {resend_wall_s:g} s of wall time: resent")
            self.m.mav.param_set_send(self.target_system, self.target_component, name.encode(), value, kind)
            v = self.wait("", match, wall_s=resend_wall_s * WALL_FACTOR, fail=False)
            if v is not None:
                self._stale_params[name] += n
                return v
        self._stale_params[name] += attempts
        self.fail(f"PARAM_VALUE of {name} after PARAM_SET {value}", sim_start, wall_start,
                  f"no answer to {attempts} sends, {resend_wall_s * WALL_FACTOR:g} s of wall time apart")

    def set_params(self, **values):
        """Several PARAM_SETs (REAL32; an int value is sent as INT32, as a pymavlink script casts
        it); each must be taken as given."""
        for name, value in values.items():
            kind = mavutil.mavlink.MAV_PARAM_TYPE_INT32 if isinstance(value, int) else mavutil.mavlink.MAV_PARAM_TYPE_REAL32
            got = self.set_param(name, float(value), kind)
            held = int32(got.param_value) if kind == mavutil.mavlink.MAV_PARAM_TYPE_INT32 else got.param_value
            assert held == value or math.isclose(held, value, rel_tol=1e-6), f"{name} refused: holds {held}, not {value}"

    def get_param(self, name, attempts=ATTEMPTS):
        """PARAM_REQUEST_READ by name; the PARAM_VALUE."""
        sim_start, wall_start = self.sim_ms, time.monotonic()
        match = lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
        for n in range(attempts):
            self.m.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)
            v = self.wait("", match, wall_s=RESEND_WALL_S * WALL_FACTOR, fail=False)
            if v is not None:
                self._stale_params[name] += n
                return v
        self.fail(f"PARAM_VALUE of {name} after PARAM_REQUEST_READ", sim_start, wall_start, f"no answer to {attempts} sends")

    def request_message(self, msg_id, kind, wall_s=1.0):
        """REQUEST_MESSAGE(msg_id): (the ACK's result, the message within `wall_s` of wall time
        of an ACCEPTED, or None)."""
        ack = self.command(512, msg_id, full=True)
        if ack.result != ACCEPTED:
            return ack.result, None
        msg = self.wait(f"{kind} after REQUEST_MESSAGE({msg_id}) was ACCEPTED",
                        lambda m: m.get_type() in (kind, f"UNKNOWN_{msg_id}"), wall_s=wall_s * WALL_FACTOR, fail=False)
        return ack.result, msg


def tcp_client(port, wall_s=10.0):
    """A pymavlink TCP client of 127.0.0.1:port, as MAVProxy or QGC connects (retried for
    `wall_s` while the server comes up)."""
    deadline = time.monotonic() + wall_s * WALL_FACTOR
    while True:
        try:
            return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                              retries=0)
        except Exception as e:  # ConnectionRefusedError, or pymavlink's wrapping of it
            if time.monotonic() > deadline:
                raise AssertionError(f"no TCP server on 127.0.0.1:{port} within {wall_s * WALL_FACTOR:.0f} s of wall time: {e}")
            time.sleep(0.2)  # the server's bind lives in wall time
