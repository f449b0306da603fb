"""What a stranger on the host cannot do to a SITL (issue 20): hold its simulation unless it
was started to be held (--start-held, --allow-sim-hold), or make a PARAM_SET flood into a
PARAM_VALUE flood to every ground station (the sender is answered at once, the others hear each
changed parameter at most every 100 ms)."""

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from kestrel_tools.harness import ACCEPTED, DENIED, Sitl
from kestrel_tools.harness.hold import KES_CMD_SIM_HOLD, sim_hold

HOLD_DENIED = "Simulation hold denied"


@pytest.mark.timeout(120)
def test_a_stranger_s_sim_hold_is_denied_and_the_simulation_runs_on(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="4")
    sitl.wait_heartbeat()
    sitl.recv(["ATTITUDE"], what="the simulated clock")
    ack = sitl.command(KES_CMD_SIM_HOLD, 0, full=True)
    assert ack.result == DENIED, f"KES_CMD_SIM_HOLD answered {ack.result} on a SITL not started to be held"
    sitl.wait_text("why the hold was denied", lambda t: HOLD_DENIED in t)
    # not held: simulated time goes on (a held simulation fails this wait within its wall bound)
    t0 = sitl.sim_ms
    sitl.wait_for(2.0)
    assert sitl.sim_ms >= t0 + 2000


@pytest.mark.timeout(120)
@pytest.mark.parametrize("flag", ["--start-held", "--allow-sim-hold"])
def test_a_simulation_started_to_be_held_is_held_as_asked(spawn, tmp_path, flag):
    sitl = Sitl(spawn, tmp_path, flag, speed="max")
    sitl.wait_heartbeat()
    if flag == "--allow-sim-hold":
        sitl.recv(["ATTITUDE"], what="the simulated clock")
    held = sim_hold(sitl, sitl.sim_ms / 1000.0 + 1.0 if flag == "--allow-sim-hold" else 0.0)
    # held: the clock stands
    sitl.wait("", lambda m: False, wall_s=1.0, fail=False)
    assert sitl.sim_ms <= held * 1000 + 5, (sitl.sim_ms, held)
    assert sitl.command(KES_CMD_SIM_HOLD, -1) == ACCEPTED
    sitl.wait_for(1.0)
    assert not any(HOLD_DENIED in t for t in sitl.texts)


FLOOD_RATE = 5000  # PARAM_SET a second
FLOOD_S = 3.0
FLOODED_PARAM = b"MPC_XY_CRUISE"  # a harmless one on the ground: the speed of a mission leg


def flood(autopilot, stranger, stop):
    """PARAM_SETs of FLOODED_PARAM (5 and 6 m/s alternating) at FLOOD_RATE from `stranger` until
    `stop` or FLOOD_S; returns how many were sent."""
    mav = mavlink2.MAVLink(None, srcSystem=77, srcComponent=1)
    frames = [mav.param_set_encode(1, 1, FLOODED_PARAM, v, mavlink2.MAV_PARAM_TYPE_REAL32).pack(mav)
              for v in (5.0, 6.0)]
    sent, start = 0, time.monotonic()
    while not stop.is_set() and time.monotonic() - start < FLOOD_S:
        due = int((time.monotonic() - start) * FLOOD_RATE)
        while sent < due:
            try:
                stranger.sendto(frames[sent % 2], autopilot)
            except BlockingIOError:
                pass
            sent += 1
        time.sleep(0.002)
    return sent


def param_values(sock):
    """The PARAM_VALUEs of FLOODED_PARAM in what `sock` has received so far."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    n = 0
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, socket.timeout):
            return n
        for m in parser.parse_buffer(data) or []:
            n += m.get_type() == "PARAM_VALUE" and m.param_id == FLOODED_PARAM.decode()


@pytest.mark.timeout(180)
def test_a_param_set_flood_is_answered_to_its_sender_and_not_multiplied_to_the_ground_station(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="1", api_client=True)
    sitl.wait_heartbeat()
    sitl.recv(["ATTITUDE"], what="the simulated clock")
    autopilot = next(iter(sitl.m.clients))  # the GCS link's own address: where its stream comes from
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    # the quiet ground station at rest, then under the flood, counted over wall time
    before = sum(sitl.heard.values())
    t = time.monotonic()
    sitl.wait("", lambda m: False, wall_s=2.0, fail=False)
    at_rest = (sum(sitl.heard.values()) - before) / (time.monotonic() - t)
    stop, result = threading.Event(), {}
    flooder = threading.Thread(target=lambda: result.update(sent=flood(autopilot, stranger, stop)))
    answers = 0
    before = sum(sitl.heard.values())
    t = time.monotonic()
    flooder.start()
    try:
        while flooder.is_alive():
            sitl.wait("", lambda m: False, wall_s=0.2, fail=False)
            answers += param_values(stranger)
    finally:
        stop.set()
        flooder.join()
    flooded_s = time.monotonic() - t
    under_flood = (sum(sitl.heard.values()) - before) / flooded_s
    answers += param_values(stranger)
    print(f"ground station: {at_rest:.0f}/s at rest, {under_flood:.0f}/s under {result['sent']} PARAM_SET in "
          f"{flooded_s:.1f} s; the flooder's answers {answers}")
    assert result["sent"] >= FLOOD_RATE * FLOOD_S * 0.8, result
    assert under_flood <= 200, f"the ground station received {under_flood:.0f} messages a second under the flood"
    # the flooder is answered (within its own send budget, 1 500 a second)
    assert answers >= 500, f"the flooder got {answers} answers to {result['sent']} sets"
    # a normal set from the API client is confirmed to it and reaches the ground station (the
    # flood's last coalesced values, at most 100 ms late, read first)
    for c in (sitl, sitl.api):
        c.wait("", lambda m: False, wall_s=0.5, fail=False)
    got = sitl.api.set_param(FLOODED_PARAM.decode(), 8.0)
    assert got.param_value == 8.0
    sitl.wait("PARAM_VALUE MPC_XY_CRUISE 8 on the GCS link", lambda m: m.get_type() == "PARAM_VALUE"
              and m.param_id == FLOODED_PARAM.decode() and m.param_value == 8.0, sim_s=1.0)
