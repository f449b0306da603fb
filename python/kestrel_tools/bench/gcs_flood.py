"""Benchmark of the ground-station links under a flood (a benchmark, not a test: issue 9's
"Performance" figures for the README).

Each phase starts its own `kestrel sitl --speed 1 --instance N` (a random free
instance, its own temporary folder and --log-dir; killed at the end whatever happens) and
connects three clients, each sending a GCS heartbeat at 1 Hz:

- GCS, UDP: bound on the address given as `--gcs`, talking to kestrel's 18570+N. In the flood
  phase this client also floods the GCS port at `--rate` messages/s (default 10 000) from a
  separate process, paced by a token bucket on the wall clock: PARAM_REQUEST_READ (by name, by
  index, unknown), COMMAND_LONG REQUEST_MESSAGE (served and unsupported ids), HEARTBEAT, garbage
  datagrams (random bytes, and frames with a bad CRC) and PARAM_SET of unknown names.
- API, UDP: bound on the address given as `--api`, talking to 14580+N; sends
  REQUEST_MESSAGE(PROTOCOL_VERSION) every 0.5 s and times its COMMAND_ACK.
- TCP: connected to 5760+N; sends ARM and DISARM alternately every 2 s and times the ACK.
  (The GCS client also times a GET_HOME_POSITION every second, inside its own flood.)

A phase: start, wait for all three clients to hear a heartbeat, warm up (`--warmup`, the flood
already running in the flood phase), measure over `--seconds` of wall time, stop kestrel with
SIGINT and read both exit summaries (the plant's answer latency/period statistics cover its
whole lockstep run: the warm-up too, which is flooded in the flood phase).

Measured per phase: the control loop's rate (iterations per wall second: the slope of the API
client's ATTITUDE time_boot_ms against wall time, times the 250 Hz loop rate; and the whole
run's from kestrel's summary), the loop period p50/p99/max and the sample-to-answer latency
(plant's summary), the autopilot's CPU (% of one core, kestrel's /proc/PID/stat, all its threads,
also split per thread) and RSS (peak VmHWM, final, growth over the window), the clients' view
(heartbeat gaps, stream gaps, ACK latencies, unanswered commands) and kestrel's link counters.

Phases are interleaved ABBA (quiet, flood, flood, quiet, ...) so the machine's load affects both
alike; the load average is printed with each phase. `--runs` repetitions (default 3); the table
gives the medians and the flood/quiet ratio.

`--require-signing`: every phase runs kestrel with `--signing-key` (a fresh key, mode 0600) and
`--require-signing`; the three clients sign with pymavlink, the flooder does not (its frames are
dropped at the door and counted): the autopilot's CPU under the flood with signing required.

Usage: kestrel-bench gcs-flood [--runs 3] [--seconds 20] [--json FILE] [--require-signing]
Needs `cargo build --release --workspace` (the kestrel found as kestrel_tools.binaries says).
"""

import argparse
import json
import multiprocessing as mp
import os
import random
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .. import binaries
from ..harness import port_plan
from ..host import child_pids, cpu_seconds, status_kib, threads_cpu, threads_percent

KESTREL = None  # binaries.sitl(), set by main
LOOP_HZ = 250.0
PAGE_KIB = os.sysconf("SC_PAGE_SIZE") // 1024

GCS_ID = (255, 190)  # QGroundControl's
API_ID = (245, 190)  # MAVSDK's
TCP_ID = (250, 190)

MAV_CMD_ARM = 400
MAV_CMD_GET_HOME = 410
MAV_CMD_REQUEST_MESSAGE = 512
ACK_TIMEOUT = 2.0
PROBE_COMPID = 200  # probe commands go out as components 200..215

_children = []  # kestrel processes (own sessions) to kill whatever happens


# --------------------------------------------------------------------------- helpers

def now():
    return time.monotonic()


def port_free(port, kind):
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def pick_instance():
    """A random instance whose default ports (HIL 4560+i, API bind 14580+i, GCS bind 18570+i,
    TCP 5760+i) are free now."""
    for _ in range(200):
        i = random.randint(20, 250)
        plan = port_plan(i)
        udp = [plan.hil, plan.api_bind, plan.gcs_bind]
        if all(port_free(p, socket.SOCK_DGRAM) for p in udp) and port_free(plan.tcp, socket.SOCK_STREAM):
            return i
    raise RuntimeError("no free instance found")


def kill_group(proc):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def kill_all_children():
    for p in _children:
        kill_group(p)


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else None


def med(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


class Packer:
    """Encodes messages with one sender identity, counting the sequence."""

    def __init__(self, ids, key=None, link_id=0):
        self.mav = mavlink2.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        if key is not None:  # MAVLink 2 signing, timestamps from the wall clock (10 µs since 2015)
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.lock = threading.Lock()

    def __call__(self, msg):
        with self.lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            return buf

    def heartbeat(self):
        return self(self.mav.heartbeat_encode(6, 8, 0, 0, 4, 3))  # GCS, INVALID autopilot

    def command(self, sysid, cmd, *params, compid=None):
        """COMMAND_LONG, sent as component `compid` (the ACK's target_component names it)."""
        p = list(params) + [0.0] * (7 - len(params))
        with self.lock:
            own = self.mav.srcComponent
            if compid is not None:
                self.mav.srcComponent = compid
            try:
                buf = self.mav.command_long_encode(sysid, 1, cmd, 0, *p).pack(self.mav)
            finally:
                self.mav.srcComponent = own
            self.mav.seq = (self.mav.seq + 1) % 256
            return buf


def frames(datagram):
    """(sysid, compid, msgid, payload) of each MAVLink frame in a datagram; cheap, no CRC check."""
    out = []
    i, n = 0, len(datagram)
    while i + 8 <= n:
        b = datagram[i]
        if b == 0xFD and i + 12 <= n:
            ln, inc = datagram[i + 1], datagram[i + 2]
            msgid = datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16
            out.append((datagram[i + 5], datagram[i + 6], msgid, datagram[i + 10:i + 10 + ln]))
            i += 12 + ln + (13 if inc & 1 else 0)
        elif b == 0xFE:
            ln = datagram[i + 1]
            out.append((datagram[i + 3], datagram[i + 4], datagram[i + 5], datagram[i + 6:i + 6 + ln]))
            i += 8 + ln
        else:
            break
    return out


# --------------------------------------------------------------------------- the flood

def flood_mix(sysid, seed=7):
    """A few hundred ready datagrams of the flood's mix, and the name of each one's kind."""
    rng = random.Random(seed)
    p = Packer(GCS_ID)
    m = p.mav
    known = [b"MPC_XY_VEL_MAX", b"COM_DL_LOSS_T", b"SYS_AUTOSTART", b"NAV_DLL_ACT", b"BAT1_N_CELLS",
             b"MIS_TAKEOFF_ALT", b"CAL_GYRO0_ID", b"RTL_RETURN_ALT"]
    requested = [148, 300, 242, 1, 30, 245, 24, 12345]
    kinds = (["param_request_read"] * 30 + ["request_message"] * 25 + ["heartbeat"] * 15
             + ["garbage"] * 15 + ["param_set_unknown"] * 15)
    out = []
    for k in range(600):
        kind = rng.choice(kinds)
        if kind == "param_request_read":
            r = rng.random()
            if r < 0.5:
                buf = p(m.param_request_read_encode(sysid, 1, rng.choice(known), -1))
            elif r < 0.85:
                buf = p(m.param_request_read_encode(sysid, 1, b"", rng.randint(0, 60)))
            else:
                buf = p(m.param_request_read_encode(sysid, 1, b"NO_SUCH_%04d" % k, -1))
        elif kind == "request_message":
            buf = p(m.command_long_encode(sysid, 1, MAV_CMD_REQUEST_MESSAGE, 0, rng.choice(requested),
                                          0, 0, 0, 0, 0, 0))
        elif kind == "heartbeat":
            buf = p.heartbeat()
        elif kind == "param_set_unknown":
            buf = p(m.param_set_encode(sysid, 1, b"FLOOD_%08d" % rng.randint(0, 10**8), rng.random(),
                                       mavlink2.MAV_PARAM_TYPE_REAL32))
        else:
            if rng.random() < 0.5:  # a frame's look with a wrong CRC
                good = bytearray(p(m.param_request_read_encode(sysid, 1, b"GARBAGE", -1)))
                good[-1] ^= 0x5A
                good[-2] ^= 0xA5
                buf = bytes(good)
            else:
                buf = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280)))
        out.append((kind, buf))
    return out


def flooder(sock, target, rate, mix, go, stop, sent, errors, by_kind):
    """Child process: sends the mix at `rate` datagrams/s, token bucket on the wall clock."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    kinds = sorted({k for k, _ in mix})
    kind_index = [kinds.index(k) for k, _ in mix]
    bufs = [b for _, b in mix]
    counts = [0] * len(kinds)
    n_mix = len(bufs)
    go.wait()
    burst = max(1.0, rate * 0.005)
    tokens, last, j, n, err = 0.0, now(), 0, 0, 0
    send = sock.sendto
    while not stop.is_set():
        t = now()
        tokens = min(burst, tokens + rate * (t - last))
        last = t
        k = int(tokens)
        tokens -= k
        for _ in range(k):
            try:
                send(bufs[j], target)
            except OSError:
                err += 1
            counts[kind_index[j]] += 1
            j += 1
            if j == n_mix:
                j = 0
        n += k
        sent.value = n
        errors.value = err
        time.sleep(0.0005)
        for i in range(len(kinds)):
            by_kind[i] = counts[i]


# --------------------------------------------------------------------------- clients

class ClientLog:
    """What one client saw: heartbeats, messages, ACK latencies (wall, monotonic clock)."""

    def __init__(self, name):
        self.name = name
        self.heartbeats = []
        self.any_msg = []
        self.attitude = []  # (wall, time_boot_ms)
        self.msgs = 0
        self.acks = []  # (sent_at, latency or None, command, result)
        self.pending = []  # (command, component id, sent_at), oldest first
        self.probe = 0
        self.lock = threading.Lock()

    def heard(self, t, sysid, compid, msgid):
        self.msgs += 1
        self.any_msg.append(t)
        if msgid == 0 and compid == 1:
            self.heartbeats.append(t)

    def ack(self, t, command, result, compid):
        with self.lock:
            for i, (c, k, sent_at) in enumerate(self.pending):
                if c == command and k == compid:
                    del self.pending[i]
                    self.acks.append((sent_at, t - sent_at, command, result))
                    return

    def send_command(self, command, send):
        """Sends a command as the next probe component id (one of 16), so that each ACK is
        matched to its own command by its target_component."""
        with self.lock:
            self.probe = (self.probe + 1) % 16
            compid = PROBE_COMPID + self.probe
            self.pending = [p for p in self.pending if p[1] != compid or self._expire_one(p)]
            self.pending.append((command, compid, now()))
        send(compid)

    def _expire_one(self, p):
        self.acks.append((p[2], None, p[0], None))
        return False

    def expire(self):
        with self.lock:
            t = now()
            while self.pending and t - self.pending[0][2] > ACK_TIMEOUT:
                c, _, sent_at = self.pending.pop(0)
                self.acks.append((sent_at, None, c, None))

    def summary(self, w0, w1):
        hb = [t for t in self.heartbeats if w0 <= t <= w1]
        edges = [w0] + hb + [w1]
        gaps = np.diff(edges) if len(edges) > 1 else np.array([])
        am = [t for t in self.any_msg if w0 <= t <= w1]
        sgaps = np.diff([w0] + am + [w1])
        acks = [a for a in self.acks if w0 <= a[0] <= w1 - ACK_TIMEOUT]
        lat = [a[1] * 1000 for a in acks if a[1] is not None]
        results = {}
        for a in acks:
            if a[3] is not None:
                results[str(a[3])] = results.get(str(a[3]), 0) + 1
        return {
            "heartbeats": len(hb),
            "heartbeat_gap_max_s": float(gaps.max()) if len(gaps) else None,
            "heartbeat_gaps_over_1_5s": int((gaps > 1.5).sum()),
            "messages_per_s": len(am) / (w1 - w0),
            "stream_gap_max_ms": float(sgaps.max() * 1000) if len(sgaps) else None,
            "commands": len(acks),
            "unanswered": sum(1 for a in acks if a[1] is None),
            "ack_ms_p50": pct(lat, 50),
            "ack_ms_p99": pct(lat, 99),
            "ack_ms_max": max(lat) if lat else None,
            "ack_results": results,
        }


def udp_receiver(sock, log, stop, sysid, on_ack=None, full_parse=False):
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data, _ = sock.recvfrom(65536)
        except socket.timeout:
            continue
        except OSError:
            return
        t = now()
        if full_parse:
            handle_parsed(mav.parse_buffer(data) or [], t, log, sysid)
        else:
            for sid, cid, msgid, payload in frames(data):
                if sid != sysid:
                    continue
                log.heard(t, sid, cid, msgid)
                if msgid == 77:  # command u16, result, progress, result_param2 i32, target sys, comp
                    pl = payload + bytes(10)
                    log.ack(t, pl[0] | pl[1] << 8, pl[2], pl[9])


def handle_parsed(msgs, t, log, sysid):
    for msg in msgs:
        if msg.get_srcSystem() != sysid:
            continue
        log.heard(t, msg.get_srcSystem(), msg.get_srcComponent(), msg.get_msgId())
        mtype = msg.get_type()
        if mtype == "ATTITUDE":
            log.attitude.append((t, msg.time_boot_ms))
        elif mtype == "COMMAND_ACK":
            log.ack(t, msg.command, msg.result, msg.target_component)


def tcp_receiver(sock, log, stop, sysid):
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        except OSError:
            return
        if not data:
            return
        t = now()
        handle_parsed(mav.parse_buffer(data) or [], t, log, sysid)


# --------------------------------------------------------------------------- summaries

def parse_timing(line):
    m = re.search(r"p50 (\d+) µs, p99 (\d+) µs, max (\d+) µs \(n (\d+)\)", line)
    return dict(zip(("p50_us", "p99_us", "max_us", "n"), map(int, m.groups()))) if m else None


LINK_FIELDS = ["datagrams", "garbage", "bad frames", "not for us", "unsupported commands", "parameters",
               "busy", "unhandled", "setpoints", "retries answered", "over budget", "send failures",
               "texts suppressed", "peers evicted", "tlog frames dropped"]


def parse_summaries(text):
    out = {"links": {}, "link_lines": {}}
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("simulated time"):
            m = re.search(r"([\d.]+) s in ([\d.]+) s wall", s)
            out["plant_sim_s"], out["plant_wall_s"] = float(m.group(1)), float(m.group(2))
        elif s.startswith("physics steps"):
            out["sensor_periods"] = int(re.search(r"sensor periods (\d+)", s).group(1))
        elif s.startswith("actuator messages"):
            nums = re.findall(r"(stale|late|missed periods|resent samples) (\d+)", s)
            out["plant_actuators"] = {k: int(v) for k, v in nums}
        elif s.startswith("answer latency"):
            out["answer_latency"] = parse_timing(s)
        elif s.startswith("answer period"):
            out["answer_period"] = parse_timing(s)
        elif s.startswith("iterations"):
            m = re.search(r"iterations\s+(\d+) of (\d+) HIL_SENSOR.*overruns (\d+)", s)
            out["iterations"], out["hil_sensor"], out["overruns"] = map(int, m.groups())
        elif s.startswith("events"):
            out["sensor_timeouts"] = int(re.search(r"sensor timeouts (\d+)", s).group(1))
        else:
            m = re.match(r"(\w+) link\s+(\d+) datagrams", s)
            if m:
                name = m.group(1)
                counters = {"datagrams": int(m.group(2))}
                for f in LINK_FIELDS[1:]:
                    mm = re.search(re.escape(f) + r" (\d+)", s)
                    if mm:
                        counters[f] = int(mm.group(1))
                out["links"][name] = counters
                out["link_lines"][name] = s
    return out


# --------------------------------------------------------------------------- one phase

def run_phase(mode, args, run_no):
    flood = mode == "flood"
    instance = pick_instance()
    sysid = instance + 1
    tmp = Path(tempfile.mkdtemp(prefix=f"bench_gcs_flood_{mode}_"))
    result = {"mode": mode, "run": run_no, "instance": instance, "load_start": list(os.getloadavg())}
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    gcs_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    api_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    api_sock.bind(("127.0.0.1", 0))
    plan = port_plan(instance)
    gcs_target = ("127.0.0.1", plan.gcs_bind)
    api_target = ("127.0.0.1", plan.api_bind)
    tcp_target = ("127.0.0.1", plan.tcp)

    # the flooder is forked before any thread starts; it waits for `go`
    ctx = mp.get_context("fork")
    go, stop_flood = ctx.Event(), ctx.Event()
    sent, send_errors = ctx.Value("q", 0, lock=False), ctx.Value("q", 0, lock=False)
    mix = flood_mix(sysid) if flood else []
    kinds = sorted({k for k, _ in mix})
    by_kind = ctx.Array("q", max(1, len(kinds)), lock=False)
    fl = None
    if flood:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fl = ctx.Process(target=flooder, daemon=True,
                             args=(gcs_sock, gcs_target, args.rate, mix, go, stop_flood, sent,
                                   send_errors, by_kind))
            fl.start()

    log_path = tmp / "kestrel-console.txt"
    console = open(log_path, "w")
    cmd = [str(KESTREL), "sitl", "--speed", "1", "--instance", str(instance),
           "--gcs", "127.0.0.1:%d" % gcs_sock.getsockname()[1],
           "--api", "127.0.0.1:%d" % api_sock.getsockname()[1],
           "--log-dir", str(tmp / "logs"), "--truth-addr", "none"]
    key = os.urandom(32) if args.require_signing else None
    if key is not None:
        key_file = tmp / "signing.key"
        key_file.write_text(key.hex() + "\n")
        key_file.chmod(0o600)
        cmd += ["--signing-key", str(key_file), "--require-signing"]
    proc = subprocess.Popen(cmd, cwd=tmp, stdout=console, stderr=subprocess.STDOUT, start_new_session=True)
    _children.append(proc)
    stop = threading.Event()
    threads = []
    tcp_sock = None
    logs = {n: ClientLog(n) for n in ("gcs", "api", "tcp")}
    rss = []  # (t, kib)
    try:
        # the TCP server is up once the links are; retry the connection
        t_end = now() + 15
        while True:
            try:
                tcp_sock = socket.create_connection(tcp_target, timeout=1)
                break
            except OSError:
                if now() > t_end or proc.poll() is not None:
                    raise RuntimeError(f"kestrel did not open its TCP link: see {log_path}")
                time.sleep(0.1)
        packers = {"gcs": Packer(GCS_ID, key, 1), "api": Packer(API_ID, key, 2), "tcp": Packer(TCP_ID, key, 3)}
        senders = {
            "gcs": lambda b: gcs_sock.sendto(b, gcs_target),
            "api": lambda b: api_sock.sendto(b, api_target),
            "tcp": lambda b: tcp_sock.sendall(b),
        }
        threads += [
            threading.Thread(target=udp_receiver, args=(gcs_sock, logs["gcs"], stop, sysid)),
            threading.Thread(target=udp_receiver, args=(api_sock, logs["api"], stop, sysid), kwargs={"full_parse": True}),
            threading.Thread(target=tcp_receiver, args=(tcp_sock, logs["tcp"], stop, sysid)),
        ]

        def heartbeats():
            while not stop.is_set():
                for n in ("gcs", "api", "tcp"):
                    try:
                        senders[n](packers[n].heartbeat())
                    except OSError:
                        pass
                stop.wait(1.0)

        def probes():
            k = 0
            while not stop.is_set():
                for lg in logs.values():
                    lg.expire()
                if k % 5 == 0:  # API: REQUEST_MESSAGE(PROTOCOL_VERSION) every 0.5 s
                    logs["api"].send_command(MAV_CMD_REQUEST_MESSAGE, lambda c: senders["api"](
                        packers["api"].command(sysid, MAV_CMD_REQUEST_MESSAGE, 300, compid=c)))
                if k % 20 == 3:  # TCP: ARM / DISARM alternately every 2 s
                    arm = 1.0 if (k // 20) % 2 == 0 else 0.0
                    logs["tcp"].send_command(MAV_CMD_ARM, lambda c: senders["tcp"](
                        packers["tcp"].command(sysid, MAV_CMD_ARM, arm, compid=c)))
                if k % 10 == 7:  # GCS (the flooding client): GET_HOME_POSITION every second
                    logs["gcs"].send_command(MAV_CMD_GET_HOME, lambda c: senders["gcs"](
                        packers["gcs"].command(sysid, MAV_CMD_GET_HOME, compid=c)))
                k += 1
                stop.wait(0.1)

        def sampler():
            while not stop.is_set():
                try:
                    rss.append((now(), status_kib(proc.pid, "VmRSS")))
                except (OSError, TypeError):
                    return
                stop.wait(0.5)

        for t in threads:
            t.start()
        t_end = now() + 15
        while not all(lg.heartbeats for lg in logs.values()):
            if now() > t_end or proc.poll() is not None:
                raise RuntimeError("not every client heard kestrel: " + ", ".join(
                    f"{n} {len(lg.heartbeats)}" for n, lg in logs.items()) + f"; see {log_path}")
            time.sleep(0.05)
        for f in (heartbeats, sampler):
            th = threading.Thread(target=f)
            th.start()
            threads.append(th)
        if flood:
            go.set()
        time.sleep(args.warmup)
        probe = threading.Thread(target=probes)
        probe.start()
        threads.append(probe)
        time.sleep(1.0)  # the probes' first commands

        plant = child_pids(proc.pid)
        plant = plant[0] if plant else None
        w0 = now()
        th0 = threads_cpu(proc.pid)
        c0 = sum(th0.values())
        p0 = cpu_seconds(plant) if plant else None
        me0 = os.times()
        f0 = cpu_seconds(fl.pid) if fl is not None else None
        s0 = sent.value
        rss0 = status_kib(proc.pid, "VmRSS")
        slices = []
        last_c, last_t = c0, w0
        while now() < w0 + args.seconds:
            time.sleep(min(5.0, w0 + args.seconds - now()))
            c = cpu_seconds(proc.pid)
            t = now()
            slices.append(100 * (c - last_c) / (t - last_t))
            last_c, last_t = c, t
        w1 = now()
        th1 = threads_cpu(proc.pid)
        c1 = sum(th1.values())
        p1 = cpu_seconds(plant) if plant else None
        me1 = os.times()
        f1 = cpu_seconds(fl.pid) if fl is not None else None
        s1 = sent.value
        rss1 = status_kib(proc.pid, "VmRSS")
        hwm = status_kib(proc.pid, "VmHWM")
        time.sleep(ACK_TIMEOUT + 0.2)  # the window's last commands' answers
        wall = w1 - w0
        att = [(t, ms) for t, ms in logs["api"].attitude if w0 <= t <= w1]
        if len(att) > 10:
            slope = np.polyfit([a[0] - w0 for a in att], [a[1] / 1000.0 for a in att], 1)[0]
            rate = slope * LOOP_HZ
        else:
            rate = None
        per_thread, groups = {}, {"control": 0.0, "links": 0.0, "tlog": 0.0, "other": 0.0}
        for k, pct in threads_percent(th0, th1, wall).items():
            per_thread[k] = pct
            comm, tid = k.rsplit("/", 1)
            # the control loop is kestrel's unnamed thread; the main one (tid = pid) watches
            g = ("control" if comm == "kestrel" and int(tid) != proc.pid else
                 comm if comm in groups else "other")
            groups[g] += pct
        result.update({
            "window_s": wall,
            "loop_rate_hz": rate,
            "cpu_pct": 100 * (c1 - c0) / wall,
            "cpu_pct_slices": slices,
            "cpu_pct_threads": dict(sorted(per_thread.items(), key=lambda kv: -kv[1])),
            "cpu_pct_by_thread": groups,
            "plant_cpu_pct": 100 * (p1 - p0) / wall if plant else None,
            "bench_cpu_pct": 100 * ((me1.user + me1.system) - (me0.user + me0.system)) / wall,
            "flooder_cpu_pct": 100 * (f1 - f0) / wall if fl is not None else 0.0,
            "rss_mib_start": rss0 / 1024,
            "rss_mib_final": rss1 / 1024,
            "rss_mib_peak": hwm / 1024,
            "rss_mib_growth": (rss1 - rss0) / 1024,
            "flood_rate_sent": (s1 - s0) / wall if flood else 0.0,
            "clients": {n: lg.summary(w0, w1) for n, lg in logs.items()},
        })
    finally:
        stop.set()
        stop_flood.set()
        go.set()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                result["stop"] = "killed: no exit 15 s after SIGINT"
        kill_group(proc)
        result["exit_code"] = proc.returncode
        for th in threads:
            th.join(timeout=5)
        if fl is not None:
            fl.join(timeout=5)
            if fl.is_alive():
                fl.kill()
            result["flood_total_sent"] = sent.value
            result["flood_send_errors"] = send_errors.value
            result["flood_mix_sent"] = {k: by_kind[i] for i, k in enumerate(kinds)}
        for s in (gcs_sock, api_sock, tcp_sock):
            if s is not None:
                s.close()
        console.close()
        text = log_path.read_text(errors="replace")
        result.update(parse_summaries(text))
        result["load_end"] = list(os.getloadavg())
        tlogs = list((tmp / "logs").glob("*.tlog"))
        result["tlog_mib"] = sum(f.stat().st_size for f in tlogs) / 2**20
        if args.keep:
            result["folder"] = str(tmp)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
        if not text.count("firmware-sim summary"):
            result["console_tail"] = text[-3000:]
    if result.get("iterations") and result.get("plant_wall_s"):
        result["loop_rate_run_hz"] = result["iterations"] / result["plant_wall_s"]
    return result


# --------------------------------------------------------------------------- report

ROWS = [
    # label, getter, bound (None, "min" flood >= 0.9 quiet, "max" flood <= 1.1 quiet)
    ("control loop rate, window (it/s, ATTITUDE time vs wall)", lambda r: r.get("loop_rate_hz"), "min"),
    ("control loop rate, whole run (it/s, kestrel summary)", lambda r: r.get("loop_rate_run_hz"), None),
    ("loop period p50 (µs, plant, between answers)", lambda r: (r.get("answer_period") or {}).get("p50_us"), None),
    ("loop period p99 (µs)", lambda r: (r.get("answer_period") or {}).get("p99_us"), "max"),
    ("loop period max (µs)", lambda r: (r.get("answer_period") or {}).get("max_us"), None),
    ("sample→answer p50 (µs, plant)", lambda r: (r.get("answer_latency") or {}).get("p50_us"), None),
    ("sample→answer p99 (µs)", lambda r: (r.get("answer_latency") or {}).get("p99_us"), None),
    ("sample→answer max (µs)", lambda r: (r.get("answer_latency") or {}).get("max_us"), None),
    ("autopilot CPU (% of one core), whole process", lambda r: r.get("cpu_pct"), "max"),
    ("  control-loop thread", lambda r: r["cpu_pct_by_thread"]["control"], "max"),
    ("  links thread (tokio)", lambda r: r["cpu_pct_by_thread"]["links"], None),
    ("  tlog writer thread", lambda r: r["cpu_pct_by_thread"]["tlog"], None),
    ("  other threads", lambda r: r["cpu_pct_by_thread"]["other"], None),
    ("autopilot RSS peak (MiB, VmHWM)", lambda r: r.get("rss_mib_peak"), None),
    ("autopilot RSS final (MiB)", lambda r: r.get("rss_mib_final"), None),
    ("autopilot RSS growth over the window (MiB)", lambda r: r.get("rss_mib_growth"), None),
    ("plant CPU (% of one core)", lambda r: r.get("plant_cpu_pct"), None),
    ("telemetry log at exit (MiB, whole run)", lambda r: r.get("tlog_mib"), None),
    ("this benchmark's CPU: clients / flooder (% of one core)",
     lambda r: r.get("bench_cpu_pct", 0) + r.get("flooder_cpu_pct", 0), None),
    ("flood sent (messages/s)", lambda r: r.get("flood_rate_sent"), None),
    ("overruns (iterations > 4 ms, kestrel)", lambda r: r.get("overruns"), None),
    ("sensor timeouts (kestrel)", lambda r: r.get("sensor_timeouts"), None),
    ("late+missed+resent (plant)", lambda r: sum((r.get("plant_actuators") or {}).get(k, 0)
                                                  for k in ("late", "missed periods", "resent samples")), None),
]
for _c in ("api", "tcp", "gcs"):
    ROWS += [
        (f"{_c}: heartbeat gap max (s)", lambda r, c=_c: r["clients"][c]["heartbeat_gap_max_s"], None),
        (f"{_c}: stream gap max (ms)", lambda r, c=_c: r["clients"][c]["stream_gap_max_ms"], None),
        (f"{_c}: messages received (/s)", lambda r, c=_c: r["clients"][c]["messages_per_s"], None),
        (f"{_c}: ACK latency p50 (ms)", lambda r, c=_c: r["clients"][c]["ack_ms_p50"], None),
        (f"{_c}: ACK latency max (ms)", lambda r, c=_c: r["clients"][c]["ack_ms_max"], None),
        (f"{_c}: unanswered commands", lambda r, c=_c: r["clients"][c]["unanswered"], None),
    ]
for _l in ("gcs", "api", "tcp"):
    for _f in ("datagrams", "garbage", "bad frames", "unsupported commands", "parameters", "over budget",
               "send failures", "texts suppressed"):
        ROWS.append((f"{_l} link: {_f}", lambda r, l=_l, f=_f: r.get("links", {}).get(l, {}).get(f), None))


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        return f"{v:.2f}"
    return str(v)


def valid_runs(results, args):
    """The runs (quiet and flood pair) whose flood reached 95 % of the asked rate: below it the
    machine was saturated (the flooder starved), and both phases of that run are left out."""
    runs = sorted({r["run"] for r in results})
    good, left_out = [], []
    for n in runs:
        pair = [r for r in results if r["run"] == n and "cpu_pct" in r]
        fl = [r for r in pair if r["mode"] == "flood"]
        if len(pair) == 2 and fl and fl[0]["flood_rate_sent"] >= 0.95 * args.rate:
            good.append(n)
        else:
            left_out.append(n)
    return good, left_out


def report(results, args):
    good, left_out = valid_runs(results, args)
    note = ""
    if not good:  # nothing clean: show everything rather than nothing
        good, left_out = sorted({r["run"] for r in results}), []
        note = f" (no run's flood reached 95 % of {args.rate:.0f}/s: the machine was saturated; all runs shown)"
    quiet = [r for r in results if r["mode"] == "quiet" and "cpu_pct" in r and r["run"] in good]
    flood = [r for r in results if r["mode"] == "flood" and "cpu_pct" in r and r["run"] in good]
    lines = [f"runs used: {good}{note}" + (f"; left out (flood below 95 % of {args.rate:.0f}/s, machine saturated): "
                                     f"{left_out}" if left_out else ""), "",
             "| measure (median of %d quiet, %d flood runs) | quiet | flood | flood/quiet | paired ratio, median | bound |"
             % (len(quiet), len(flood)),
             "|---|---|---|---|---|---|"]
    table, verdicts = [], {}
    for label, get, bound in ROWS:
        def values(rs):
            out = []
            for r in rs:
                try:
                    out.append(get(r))
                except (KeyError, TypeError):
                    out.append(None)
            return out
        q, f = med(values(quiet)), med(values(flood))
        ratio = f / q if (q not in (None, 0) and f is not None) else None
        pairs = []
        for n in good:
            rq = [v for r, v in zip(quiet, values(quiet)) if r["run"] == n]
            rf = [v for r, v in zip(flood, values(flood)) if r["run"] == n]
            if rq and rf and rq[0] not in (None, 0) and rf[0] is not None:
                pairs.append(rf[0] / rq[0])
        paired = med(pairs)
        verdict = ""
        if bound and ratio is not None:
            ok = ratio >= 0.9 if bound == "min" else ratio <= 1.1
            verdict = ("holds" if ok else "EXCEEDED") + (" (≥ 0.90)" if bound == "min" else " (≤ 1.10)")
            verdicts[label] = ok
        table.append({"measure": label, "quiet": q, "flood": f, "ratio": ratio, "paired_ratio": paired,
                      "bound": verdict,
                      "quiet_runs": values(quiet), "flood_runs": values(flood)})
        lines.append(f"| {label} | {fmt(q)} | {fmt(f)} | {fmt(ratio) if ratio is not None else '-'} "
                     f"| {fmt(paired) if paired is not None else '-'} | {verdict} |")
    return "\n".join(lines), table, verdicts


def main(argv=None):
    global KESTREL
    ap = argparse.ArgumentParser(prog="kestrel-bench gcs-flood", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="repetitions of each phase (median)")
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window, wall seconds")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds after connecting before the window")
    ap.add_argument("--rate", type=float, default=10000.0, help="flood rate, messages/s")
    ap.add_argument("--json", type=Path, help="write every figure here")
    ap.add_argument("--keep", action="store_true", help="keep each phase's folder (console, tlog)")
    ap.add_argument("--require-signing", action="store_true",
                    help="kestrel requires MAVLink 2 signing: the clients sign, the flooder does not")
    args = ap.parse_args(argv)
    try:
        KESTREL = binaries.sitl()
    except binaries.BinaryNotFound as e:
        sys.exit(f"kestrel-bench gcs-flood: {e}")

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    started_load = list(os.getloadavg())
    print(f"# GCS flood benchmark: {args.runs} runs × (quiet, flood), window {args.seconds:.0f} s, "
          f"warm-up {args.warmup:.0f} s, flood {args.rate:.0f} msg/s"
          f"{' (unsigned) into links requiring signing' if args.require_signing else ''}; {os.cpu_count()} CPUs; "
          f"load average {started_load}", flush=True)
    results = []
    try:
        for run in range(args.runs):
            order = ("quiet", "flood") if run % 2 == 0 else ("flood", "quiet")
            for mode in order:
                try:
                    r = run_phase(mode, args, run)
                except (RuntimeError, OSError) as e:  # e.g. a port taken between check and bind
                    results.append({"mode": mode, "run": run, "error": str(e)})
                    print(f"run {run} {mode:5}: failed: {e}", flush=True)
                    continue
                results.append(r)
                ap_ = r.get("answer_period") or {}
                c = r.get("clients", {})
                print(f"run {run} {mode:5}: instance {r['instance']}, load {r['load_start']} → {r['load_end']}; "
                      f"loop {fmt(r.get('loop_rate_hz'))} it/s, period p99 {ap_.get('p99_us')} µs max {ap_.get('max_us')} µs, "
                      f"CPU {fmt(r.get('cpu_pct'))} % (slices {[round(x, 1) for x in r.get('cpu_pct_slices', [])]}), "
                      f"RSS {fmt(r.get('rss_mib_final'))} MiB (peak {fmt(r.get('rss_mib_peak'))}), "
                      f"flood {fmt(r.get('flood_rate_sent'))} msg/s; "
                      + "; ".join(f"{n}: hb gap {fmt(v['heartbeat_gap_max_s'])} s, ack max {fmt(v['ack_ms_max'])} ms, "
                                  f"unanswered {v['unanswered']}/{v['commands']}" for n, v in c.items()),
                      flush=True)
                if "console_tail" in r:
                    print("  no plant summary; console tail:\n" + r["console_tail"], flush=True)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
    finally:
        kill_all_children()
    text, table, verdicts = report(results, args)
    print()
    print(text)
    print()
    ok = all(verdicts.values()) if verdicts else None
    for label, v in verdicts.items():
        print(f"  {label}: {'holds' if v else 'EXCEEDED'}")
    print("issue 9 bounds (rate ≥ 90 %, period p99 and CPU ≤ 110 % of quiet): "
          + ("hold" if ok else "do NOT hold" if ok is False else "not measured")
          + f"; load average at start {started_load}, at end {list(os.getloadavg())}")
    for mode in ("quiet", "flood"):
        last = [r for r in results if r["mode"] == mode and r.get("link_lines")]
        if last:
            print(f"kestrel link counters, last {mode} run:")
            for name, line in last[-1]["link_lines"].items():
                print(f"  {line}")
    fl = [r for r in results if r["mode"] == "flood" and r.get("flood_mix_sent")]
    if fl:
        print(f"flood mix sent (last run): {fl[-1]['flood_mix_sent']}, send errors {fl[-1].get('flood_send_errors')}")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "load_start": started_load, "load_end": list(os.getloadavg()),
                                         "cpus": os.cpu_count(), "table": table,
                                         "bounds_hold": ok, "runs": results}, indent=1))
        print(f"figures: {args.json}")
