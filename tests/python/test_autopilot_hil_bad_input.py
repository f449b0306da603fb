"""Untrusted input on the autopilot's HIL link — garbage, MAVLink 1, wrong system id, samples out
of time order, NaN, a second plant — never stops it; a sensor timeout shows in SYS_STATUS and
STATUSTEXT."""

import socket
import time

from pymavlink.dialects.v20 import common as mavlink2

from conftest import binary, free_udp_port

GYRO_ACCEL = 0x1 | 0x2
FIELDS = 0x1FFF


class FakePlant:
    def __init__(self, port, system_id=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(5.0)
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=51)
        self.mav.robust_parsing = True
        self.autopilot = None

    def wait_for_autopilot(self):
        while self.autopilot is None:
            data, addr = self.sock.recvfrom(4096)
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

    def answers(self, wait=0.5):
        """HIL_ACTUATOR_CONTROLS time stamps received within `wait` s of wall time."""
        self.sock.settimeout(wait)
        seen = []
        try:
            while True:
                data, _ = self.sock.recvfrom(4096)
                for m in self.mav.parse_buffer(data) or []:
                    if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                        seen.append(m.time_usec)
        except socket.timeout:
            pass
        return seen


def test_bad_hil_input_is_refused_and_a_timeout_reported(spawn):
    from pymavlink import mavutil

    hil, gcs = free_udp_port(), free_udp_port()
    ap = spawn([binary("kestrel"), "--hil", f"127.0.0.1:{hil}", "--gcs", f"127.0.0.1:{gcs}", "--gcs-bind", "127.0.0.1:0",
                "--api", f"127.0.0.1:{free_udp_port()}", "--api-bind", "127.0.0.1:0"], "kestrel")
    plant = FakePlant(hil)
    ground = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs}", source_system=255)
    plant.wait_for_autopilot()

    for k in range(1, 51):
        plant.send(plant.sensor(k * 4000))
    assert plant.answers()[-1] == 200_000

    plant.sock.sendto(b"\xfd\x10garbage that is not mavlink at all", plant.autopilot)
    plant.sock.sendto(bytes(range(256)), plant.autopilot)
    plant.sock.sendto(plant.sensor(204_000).pack(plant.mav, force_mavlink1=True), plant.autopilot)  # MAVLink 1: refused
    plant.send(plant.sensor(204_000))  # valid: answered
    plant.send(plant.sensor(100_000))  # out of time order: refused
    plant.send(plant.sensor(208_000, xgyro=float("nan")))  # NaN: refused
    intruder = FakePlant(free_udp_port(), system_id=1)
    intruder.autopilot = plant.autopilot
    intruder.send(intruder.sensor(212_000))  # a second plant: refused
    wrong = FakePlant(free_udp_port(), system_id=42)
    wrong.autopilot = plant.autopilot
    plant.sock.sendto(wrong.sensor(212_000).pack(wrong.mav), plant.autopilot)  # wrong system id
    answered = plant.answers()
    assert answered == [204_000], answered
    # still flying the loop afterwards
    plant.send(plant.sensor(212_000))
    assert plant.answers() == [212_000]
    assert ap.proc.poll() is None

    # the plant goes silent: within a few seconds of wall time the GCS hears about it, and the
    # SYS_STATUS that follows has the IMU unhealthy
    deadline = time.time() + 10
    texts, after_timeout = [], []
    while time.time() < deadline and not after_timeout:
        m = ground.recv_match(type=["STATUSTEXT", "SYS_STATUS"], blocking=True, timeout=2)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif any("Sensor timeout" in t for t in texts):
            after_timeout.append(m.onboard_control_sensors_health)
    assert any("Sensor timeout" in t for t in texts), texts
    assert after_timeout and not after_timeout[0] & GYRO_ACCEL, after_timeout
    log = ap.stop()
    for counter in ["MAVLink 1 1,", "out of order 1,", "refused 1)", "second plant 1,", "wrong system id 1;", "sensor timeouts 1;"]:
        assert counter in log, (counter, log)
