"""Untrusted input on the autopilot's HIL link — garbage, MAVLink 1, wrong system id, samples out
of time order, NaN, a second plant — never stops it; a sensor timeout shows in SYS_STATUS and
STATUSTEXT.

The test is the plant here, so there is no simulated clock but the samples it sends: its waits
are in wall time, each bounded."""

import re
import socket
import time

from pymavlink.dialects.v20 import common as mavlink2

from kestrel_tools.binaries import find as binary
from kestrel_tools.harness import WALL_FACTOR, bound_udp_socket, client, has_flag

GYRO_ACCEL = 0x1 | 0x2
FIELDS = 0x1FFF


class FakePlant:
    """A simulator on a loopback port the kernel picks (bound before the autopilot starts)."""

    def __init__(self, system_id=1):
        self.sock = bound_udp_socket()
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=51)
        self.mav.robust_parsing = True
        self.autopilot = None

    def wait_for_autopilot(self, ap, wall_s=20.0):
        deadline = time.monotonic() + wall_s * WALL_FACTOR
        while self.autopilot is None:
            assert time.monotonic() < deadline and ap.proc.poll() is None, \
                f"no HEARTBEAT from the autopilot within {wall_s} s of wall time\n{ap.tail()}"
            self.sock.settimeout(0.5)
            try:
                data, addr = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT":
                    self.autopilot = addr

    def send(self, msg, sock=None):
        (sock or self.sock).sendto(msg.pack(self.mav), self.autopilot)

    def sensor(self, t, **over):
        v = dict(xacc=0.0, yacc=0.0, zacc=-9.81, xgyro=0.0, ygyro=0.0, zgyro=0.0, xmag=0.21, ymag=0.01, zmag=0.42,
                 abs_pressure=955.0, diff_pressure=0.0, pressure_alt=488.0, temperature=15.0, fields_updated=FIELDS, id=0)
        v.update(over)
        return mavlink2.MAVLink_hil_sensor_message(t, **v)

    def answers_until(self, last, wall_s=10.0):
        """HIL_ACTUATOR_CONTROLS time stamps, up to the answer to the sample stamped `last` (the
        autopilot takes its input in order, so every sample sent before it has been dealt with
        by then); fails after `wall_s` of wall time."""
        deadline = time.monotonic() + wall_s * WALL_FACTOR
        seen = []
        while not seen or seen[-1] != last:
            left = deadline - time.monotonic()
            assert left > 0, f"no answer to the sample at {last} us within {wall_s} s of wall time; answers: {seen}"
            self.sock.settimeout(min(left, 0.5))
            try:
                data, _ = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    seen.append(m.time_usec)
        return seen


def test_bad_hil_input_is_refused_and_a_timeout_reported(spawn, tmp_path):
    # every socket bound before the autopilot starts; the API stream goes to one nobody reads
    plant, ground, api_sink = FakePlant(), client(), bound_udp_socket()
    gcs, api = ground.port.getsockname()[1], api_sink.getsockname()[1]
    ap = spawn([binary("kestrel"), "--hil", f"127.0.0.1:{plant.port}", "--gcs", f"127.0.0.1:{gcs}", "--gcs-bind", "127.0.0.1:0",
                "--api", f"127.0.0.1:{api}", "--api-bind", "127.0.0.1:0",
                # no TCP server on 5760 (a suite beside this one may hold it), no tlog in the tree
                *(["--tcp-gcs", "none"] if has_flag("--tcp-gcs") else []),
                *(["--log-dir", tmp_path / "logs"] if has_flag("--log-dir") else [])], "kestrel")
    spawn.on_teardown(lambda: [s.close() for s in (plant.sock, ground, api_sink)])
    plant.wait_for_autopilot(ap)

    for k in range(1, 51):
        plant.send(plant.sensor(k * 4000))
    assert plant.answers_until(200_000) == [k * 4000 for k in range(1, 51)]

    plant.sock.sendto(b"\xfd\x10garbage that is not mavlink at all", plant.autopilot)
    plant.sock.sendto(bytes(range(256)), plant.autopilot)
    plant.sock.sendto(plant.sensor(204_000).pack(plant.mav, force_mavlink1=True), plant.autopilot)  # MAVLink 1: refused
    plant.send(plant.sensor(204_000))  # valid: answered
    plant.send(plant.sensor(100_000))  # out of time order: refused
    plant.send(plant.sensor(208_000, xgyro=float("nan")))  # NaN: refused
    intruder = FakePlant(system_id=1)
    spawn.on_teardown(intruder.sock.close)
    intruder.autopilot = plant.autopilot
    intruder.send(intruder.sensor(212_000))  # a second plant: refused
    wrong = FakePlant(system_id=42)
    spawn.on_teardown(wrong.sock.close)
    wrong.autopilot = plant.autopilot
    plant.sock.sendto(wrong.sensor(212_000).pack(wrong.mav), plant.autopilot)  # wrong system id
    # still flying the loop afterwards: the next valid sample is answered, and of all the above
    # only the valid one was
    plant.send(plant.sensor(212_000))
    answered = plant.answers_until(212_000)
    assert answered == [204_000, 212_000], answered
    assert ap.proc.poll() is None

    # the plant goes silent: within a few seconds of wall time the GCS hears about it, and the
    # SYS_STATUS that follows has the IMU unhealthy
    deadline = time.monotonic() + 10 * WALL_FACTOR
    texts, after_timeout = [], []
    while time.monotonic() < deadline and not after_timeout:
        m = ground.recv_match(type=["STATUSTEXT", "SYS_STATUS"], blocking=True, timeout=1)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif any("Sensor timeout" in t for t in texts):
            after_timeout.append(m.onboard_control_sensors_health)
    assert any("Sensor timeout" in t for t in texts), (texts, ap.tail())
    assert after_timeout and not after_timeout[0] & GYRO_ACCEL, (after_timeout, ap.tail())
    log = ap.stop()
    # each counted once in the summary (whatever punctuation follows)
    for counter in [r"MAVLink 1 1\b", r"out of order 1\b", r"refused 1\)", r"second plant 1\b", r"wrong system id 1\b",
                    r"sensor timeouts 1\b"]:
        assert re.search(counter, log), (counter, log)
