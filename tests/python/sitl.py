"""Helpers for tests that fly `kestrel sitl` with pymavlink: start it on free ports, wait in
simulated time, read the plant's truth log."""

import csv
import math

from pymavlink import mavutil

from conftest import binary, free_udp_port

PREARM_CHECK = 0x10000000
ARMED = 128


class Sitl:
    def __init__(self, spawn, tmp_path, *args, speed="max"):
        self.gcs_port = free_udp_port()
        self.hil_port = free_udp_port()
        self.api_port = free_udp_port()
        self.truth_log = tmp_path / "truth.csv"
        self.proc = spawn(
            [binary("kestrel"), "sitl", "--speed", speed, "--hil", f"127.0.0.1:{self.hil_port}",
             "--gcs", f"127.0.0.1:{self.gcs_port}", "--gcs-bind", "127.0.0.1:0",
             "--api", f"127.0.0.1:{self.api_port}", "--api-bind", "127.0.0.1:0",
             "--truth-addr", "none", "--truth-log", self.truth_log, *args],
            "sitl",
        )
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.gcs_port}", source_system=255, source_component=190)
        self.sim_ms = 0  # the autopilot's clock, from its telemetry
        self.texts = []

    def recv(self, types, timeout=10):
        """The next message of `types`, keeping the simulated clock and STATUSTEXTs."""
        wanted = set(types) | {"LOCAL_POSITION_NED", "ATTITUDE", "STATUSTEXT"}
        while True:
            msg = self.m.recv_match(type=list(wanted), blocking=True, timeout=timeout)
            assert msg is not None, f"no {types} within {timeout} s of wall time"
            t = msg.get_type()
            if hasattr(msg, "time_boot_ms"):
                self.sim_ms = max(self.sim_ms, msg.time_boot_ms)
            if t == "STATUSTEXT":
                # MAVLink 2 chunks share an id: join them
                if getattr(msg, "id", 0) and getattr(msg, "chunk_seq", 0) > 0 and self.texts:
                    self.texts[-1] += msg.text
                else:
                    self.texts.append(msg.text)
            if t in types:
                return msg

    def wait_until(self, sim_s):
        while self.sim_ms < sim_s * 1000:
            self.recv(["LOCAL_POSITION_NED"])

    def wait_ready(self, sim_limit_s=30):
        self.m.wait_heartbeat(timeout=10)
        while True:
            s = self.recv(["SYS_STATUS"])
            if s.onboard_control_sensors_health & PREARM_CHECK:
                return
            assert self.sim_ms < sim_limit_s * 1000, "never ready to arm"

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        while True:
            ack = self.recv(["COMMAND_ACK"])
            if ack.command == cmd:
                return ack.result

    def set_param(self, name, value, kind=mavutil.mavlink.MAV_PARAM_TYPE_REAL32):
        self.m.mav.param_set_send(1, 1, name.encode(), value, kind)
        while True:
            v = self.recv(["PARAM_VALUE"])
            if v.param_id == name:
                return v

    def wait_disarmed(self, sim_limit_s):
        while True:
            hb = self.recv(["HEARTBEAT"])
            if not hb.base_mode & ARMED:
                return
            assert self.sim_ms < sim_limit_s * 1000, "did not disarm"

    def truth(self):
        """The plant's truth log: a list of dicts of floats."""
        with open(self.truth_log) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))
