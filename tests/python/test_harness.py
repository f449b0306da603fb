"""The harness itself: a lost COMMAND_ACK makes a command fail within its bound, with a message
that names the command and shows the log, instead of hanging; a few lost ACKs are outlived by
resending; a message that never comes fails on the simulated bound, a simulation that crawls on
the wall bound."""

import collections
import math
import select
import threading
import time

import pytest

from kestrel_tools.harness import mavclient as harness  # its session-wide RESENDS
from kestrel_tools.harness import RCVBUF, Sitl, bound_udp_socket

ARM, REQUEST_MESSAGE, AUTOPILOT_VERSION = 400, 512, 148
COMMAND_ACK = 77


def frames(data):
    """(message id, payload) of each MAVLink 2 frame in a datagram."""
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        n, incompat = data[i + 1], data[i + 2]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        yield msgid, data[i + 10:i + 10 + n] + bytes(2)  # MAVLink 2 trims trailing zeros
        i += 12 + n + (13 if incompat & 1 else 0)


class AckDropper:
    """A UDP proxy between the autopilot's GCS link and the client that forwards everything
    both ways but the first `count` COMMAND_ACKs of `command`."""

    def __init__(self, command, count=math.inf):
        self.command, self.count = command, count
        self.sock = bound_udp_socket(RCVBUF)
        self.dropped = self.forwarded = 0
        self.client = self.autopilot = None
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def via(self, client_port):
        """For Sitl(gcs_via=...): the port the autopilot should stream to (the thread starts
        after the autopilot, not to fork it from a threaded process)."""
        self.client = ("127.0.0.1", client_port)
        return self.sock.getsockname()[1]

    def run(self):
        while not self.stopping.is_set():
            if not select.select([self.sock], [], [], 0.1)[0]:
                continue
            data, addr = self.sock.recvfrom(65536)
            if addr == self.client:
                if self.autopilot:
                    self.sock.sendto(data, self.autopilot)
                continue
            self.autopilot = addr
            if self.dropped < self.count and any(
                    msgid == COMMAND_ACK and int.from_bytes(p[:2], "little") == self.command for msgid, p in frames(data)):
                self.dropped += 1
                continue
            self.forwarded += 1
            self.sock.sendto(data, self.client)

    def stop(self):
        self.stopping.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        self.sock.close()


@pytest.fixture(autouse=True)
def own_resend_count(monkeypatch):
    """The resends these tests cause on purpose stay out of the session's count."""
    monkeypatch.setattr(harness, "RESENDS", collections.Counter())


def proxied(spawn, tmp_path, dropper):
    sitl = Sitl(spawn, tmp_path, gcs_via=dropper.via)
    dropper.thread.start()
    spawn.on_teardown(dropper.stop)
    sitl.wait_heartbeat()
    return sitl


@pytest.mark.timeout(60)
def test_a_lost_ack_fails_the_command_within_its_bound_naming_it(spawn, tmp_path):
    dropper = AckDropper(ARM)
    sitl = proxied(spawn, tmp_path, dropper)
    # the proxy passes everything else: another command is answered through it
    assert sitl.command(REQUEST_MESSAGE, AUTOPILOT_VERSION) == 0
    start = time.monotonic()
    with pytest.raises(AssertionError) as failure:
        sitl.command(ARM, 1, attempts=3)
    wall = time.monotonic() - start
    message = str(failure.value)
    print(message)
    assert 2.9 < wall < 6.0, wall  # three sends one second apart, then the failure
    assert "COMMAND_ACK of MAV_CMD_COMPONENT_ARM_DISARM (400)" in message, message
    assert "no answer to 3 sends (confirmation 0..2)" in message, message
    assert "wall time" in message and "simulated time" in message, message
    assert f"last 40 lines of {tmp_path / 'sitl.log'}" in message, message
    assert "plant pid" in message and "firmware-sim: " in message, message  # both processes' lines
    assert dropper.dropped >= 1, "the autopilot answered none of the three sends"


@pytest.mark.timeout(60)
def test_lost_acks_are_outlived_by_resending(spawn, tmp_path):
    dropper = AckDropper(ARM, count=2)
    sitl = proxied(spawn, tmp_path, dropper)
    start = time.monotonic()
    # answered on the third send (accepted, or denied if not ready to arm yet)
    assert sitl.command(ARM, 1) in (0, 2)
    assert dropper.dropped == 2
    assert 1.9 < time.monotonic() - start < 10.0


@pytest.mark.timeout(60)
def test_a_message_that_never_comes_fails_on_the_simulated_bound(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path)
    sitl.wait_heartbeat()
    start = time.monotonic()
    with pytest.raises(AssertionError) as failure:
        sitl.recv(["HIGH_LATENCY2"], sim_s=2.0)
    message = str(failure.value)
    assert "waited for a message of ['HIGH_LATENCY2']: not within 2 s of simulated time" in message, message
    assert "plant pid" in message and "firmware-sim: " in message, message
    # at --speed max, 2 s of simulated time take milliseconds
    assert time.monotonic() - start < 5.0


@pytest.mark.timeout(60)
def test_a_crawling_simulation_fails_on_the_wall_bound(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="0.2")
    sitl.wait_heartbeat()
    start = time.monotonic()
    with pytest.raises(AssertionError) as failure:
        sitl.wait("simulated time 60 s", lambda m: sitl.sim_ms >= 60_000, sim_s=100.0, wall_s=2.0)
    message = str(failure.value)
    assert "waited for simulated time 60 s: not within 2.0 s of wall time (nor 100 s of simulated time)" in message, message
    assert 2.0 <= time.monotonic() - start < 4.0


def test_every_test_has_a_timeout(request):
    assert request.config.pluginmanager.hasplugin("timeout"), "pytest-timeout is not installed"
    assert float(request.config.getini("timeout")) > 0
