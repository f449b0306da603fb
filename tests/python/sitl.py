"""Helpers for tests that fly `kestrel sitl` with pymavlink: start it on free ports, wait in
simulated time, read the plant's truth log.

Every wait here is bounded twice: in simulated time (the autopilot's clock, from the time_boot_ms
of its telemetry), which is what a test means, and in wall time, generously, so that a simulation
that stopped (or a machine that crawls) fails instead of hanging. A failed wait raises an
AssertionError saying what it waited for, how long in both clocks, and the tail of the log of
`kestrel sitl` (which holds the plant's stderr too). Commands and parameter sets are resent as
ground stations resend them (QGroundControl, MAVSDK): after about a second of wall time without
an answer, a few times, COMMAND_LONG with `confirmation` counting up.

KESTREL_WALL_FACTOR=N multiplies every wall-time bound (a very slow machine)."""

import collections
import csv
import math
import os
import time

from pymavlink import mavutil

from conftest import binary, bound_udp_socket, free_port, set_rcvbuf, udp_drops

PREARM_CHECK = 0x10000000
ARMED = 128
MAV_RESULT_IN_PROGRESS = 5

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

CLOCKED = {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "ATTITUDE_QUATERNION"}


def cmd_name(cmd):
    entry = mavutil.mavlink.enums["MAV_CMD"].get(cmd)
    return f"{entry.name} ({cmd})" if entry else f"command {cmd}"


def client():
    """A pymavlink `udpin:` connection as a ground station's, on a loopback port the kernel
    picks, bound before anything is started (so nothing can take it), without the SO_REUSEADDR
    pymavlink sets (with which two sockets may share a port), with a receive buffer of RCVBUF."""
    m = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    sock = bound_udp_socket(RCVBUF)
    sock.setblocking(False)
    m.port.close()
    m.port, m.fd = sock, sock.fileno()
    return m


class Sitl:
    """`kestrel sitl` on free ports, flown by a pymavlink client.

    gcs_via(port) -> port: where the autopilot's GCS stream goes, given the client's port (a
    proxy in between); the client answers whoever talks to it."""

    def __init__(self, spawn, tmp_path, *args, speed="max", truth_log=False, gcs_via=None):
        self.speed = speed
        # the client's socket first: the port the autopilot streams to is ours before it starts
        self.m = client()
        self.gcs_port = self.m.port.getsockname()[1]
        # the API stream goes to a socket we hold and never read, so it can reach no one else
        self.api_sink = bound_udp_socket()
        set_rcvbuf(self.api_sink, 4096)
        self.api_port = self.api_sink.getsockname()[1]
        self.hil_port = free_port(tcp=True)
        self.truth_log = tmp_path / "truth.csv" if truth_log else None
        gcs_target = gcs_via(self.gcs_port) if gcs_via else self.gcs_port
        self.proc = spawn(
            [binary("kestrel"), "sitl", "--speed", speed, "--hil", f"127.0.0.1:{self.hil_port}",
             "--gcs", f"127.0.0.1:{gcs_target}", "--gcs-bind", "127.0.0.1:0",
             "--api", f"127.0.0.1:{self.api_port}", "--api-bind", "127.0.0.1:0",
             "--truth-addr", "none", *(["--truth-log", self.truth_log] if truth_log else []), *args],
            "sitl",
        )
        spawn.on_teardown(self.close)
        self.sim_ms = 0  # the autopilot's clock, from its telemetry
        self.texts = []  # STATUSTEXTs, chunks joined
        self._text_ids = {}
        self.heard = collections.Counter()
        self.target_system, self.target_component = 1, 1
        self._stale_acks = collections.Counter()  # answers still to come for resent commands
        self._stale_params = collections.Counter()

    def close(self):
        """At teardown; what it prints shows with a failed test's report."""
        global CLIENT_DROPS
        drops = udp_drops(self.m.port)
        CLIENT_DROPS += max(drops, 0)
        print(f"simulated time at the end {self.sim_ms / 1000:.3f} s; client socket drops {drops}; heard "
              + ", ".join(f"{k} {v}" for k, v in self.heard.most_common()))
        print("STATUSTEXTs:" + "".join(f"\n  {t}" for t in self.texts))
        self.m.close()
        self.api_sink.close()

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
            f"simulated time {sim_start_ms / 1000:.3f} s -> {self.sim_ms / 1000:.3f} s "
            f"({(self.sim_ms - sim_start_ms) / 1000:.3f} s), wall time {time.monotonic() - wall_start:.1f} s\n"
            f"heard: {heard}\nlast STATUSTEXTs:\n{texts}\n{self.proc.tail(40)}"
        )

    # --- receiving -------------------------------------------------------------------------------

    def _note(self, msg):
        """Keeps the clock, the texts and the counts; False for a message nobody should see (a
        late answer to a command or parameter already answered)."""
        t = msg.get_type()
        self.heard[t] += 1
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

    def wait_disarmed(self, sim_limit_s):
        """A HEARTBEAT without the armed flag, within `sim_limit_s` of simulated time from now."""
        self.wait("a HEARTBEAT without the armed flag (disarmed)",
                  lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and not m.base_mode & ARMED,
                  sim_s=sim_limit_s, grace_wall_s=2.5)

    # --- commands and parameters ---------------------------------------------------------------

    def command(self, cmd, *params, attempts=ATTEMPTS, resend_wall_s=RESEND_WALL_S):
        """COMMAND_LONG to the autopilot; the result of its COMMAND_ACK. Resent with
        `confirmation` 1, 2, ... after `resend_wall_s` of wall time without an answer, `attempts`
        sends in all (MAV_RESULT_IN_PROGRESS waits without resending)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        sim_start, wall_start = self.sim_ms, time.monotonic()
        match = lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
        for confirmation in range(attempts):
            if confirmation:
                RESENDS[f"COMMAND_LONG {cmd_name(cmd)}"] += 1
                print(f"no COMMAND_ACK of {cmd_name(cmd)} within {resend_wall_s:g} s of wall time: "
                      f"resent with confirmation {confirmation}")
            self.m.mav.command_long_send(self.target_system, self.target_component, cmd, confirmation, *p)
            ack = self.wait("", match, wall_s=resend_wall_s * WALL_FACTOR, fail=False)
            while ack is not None and ack.result == MAV_RESULT_IN_PROGRESS:
                ack = self.wait(f"the final COMMAND_ACK of {cmd_name(cmd)}", match, wall_s=self.wall_bound(30))
            if ack is not None:
                self._stale_acks[cmd] += confirmation  # the other sends may be answered too
                return ack.result
        self._stale_acks[cmd] += attempts
        self.fail(f"COMMAND_ACK of {cmd_name(cmd)} params {p}", sim_start, wall_start,
                  f"no answer to {attempts} sends (confirmation 0..{attempts - 1}), "
                  f"{resend_wall_s * WALL_FACTOR:g} s of wall time apart")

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

    def truth(self):
        """The plant's truth log (after the processes stopped): a list of dicts of floats."""
        assert self.truth_log is not None, "Sitl(..., truth_log=True) writes the truth log"
        with open(self.truth_log) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))
