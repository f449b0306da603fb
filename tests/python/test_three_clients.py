"""Three clients at once — the GCS link (UDP, QGC's 14550), the API link (UDP, MAVSDK's 14540)
and the TCP server (5760+i, where QGC and MAVProxy can connect) — all see the vehicle and all
command it, each answered on its own connection; and a client that starts listening after the
SITL is up sees it within 2 s of wall time."""

import time

import pytest

from kestrel_tools.harness import ACCEPTED, IN_AIR, WALL_FACTOR, Client, Sitl, client, free_port
from kestrel_tools.harness.flight import ARM, LAND, NAN, TAKEOFF

CAPABILITIES = 520


def counting_acks(c):
    """Counts the COMMAND_ACKs `c` receives, by command."""
    c.heard_acks = {}
    note = c._note

    def _note(msg):
        if msg.get_type() == "COMMAND_ACK":
            c.heard_acks[msg.command] = c.heard_acks.get(msg.command, 0) + 1
        return note(msg)

    c._note = _note
    return c


@pytest.mark.timeout(180)
def test_gcs_api_and_tcp_clients_all_see_and_command_the_vehicle(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path, speed="10", api_client=True)
    gcs, api = counting_acks(sitl), counting_acks(sitl.api)
    gcs.wait_ready()
    tcp = counting_acks(sitl.tcp())
    for c in (gcs, api, tcp):
        beat = c.wait_heartbeat()
        assert (beat.type, beat.autopilot) == (2, 12), f"{c.name}: {beat}"
        c.recv(["GLOBAL_POSITION_INT"], what=f"GLOBAL_POSITION_INT on the {c.name} client")
        c.recv(["SYS_STATUS"], what=f"SYS_STATUS on the {c.name} client")
    # each asks something: the answer comes to it alone
    assert gcs.set_param("COM_DISARM_PRFLT", 0.0).param_value == 0.0
    assert api.command(CAPABILITIES, 1) == ACCEPTED
    api.recv(["AUTOPILOT_VERSION"], sim_s=2.0)
    # the API client arms, the TCP client takes off, the GCS client lands
    assert api.command(ARM, 1) == ACCEPTED
    for c in (gcs, tcp):
        c.wait_armed()
    assert tcp.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    for c in (gcs, api, tcp):
        c.wait_landed_state(IN_AIR, sim_s=10.0)
        c.wait_global("2 m above home", lambda g: g.relative_alt >= 2000, sim_s=10.0)
    assert gcs.command(LAND) == ACCEPTED
    for c in (gcs, api, tcp):
        c.wait_mode("AUTO.LAND")
    tcp.wait_disarmed(40.0)
    for c in (gcs, api):
        c.wait_for(0.5)
    # COMMAND_ACK only to the requester
    assert gcs.heard_acks.get(ARM, 0) == 0 and tcp.heard_acks.get(ARM, 0) == 0, "the API client's ARM ACK reached others"
    assert gcs.heard_acks.get(TAKEOFF, 0) == 0 and api.heard_acks.get(TAKEOFF, 0) == 0, "the TCP client's ACK reached others"
    assert api.heard_acks.get(LAND, 0) == 0 and tcp.heard_acks.get(LAND, 0) == 0, "the GCS client's ACK reached others"
    assert "Landed: disarmed" in " ".join(tcp.texts), tcp.texts  # STATUSTEXT reaches the TCP client too


def test_a_client_that_listens_late_sees_the_vehicle_within_2_s(spawn, tmp_path):
    late_port = free_port(tcp=False)
    # the GCS link streams to a port nobody listens on yet; the harness's client is on the API link
    sitl = Sitl(spawn, tmp_path, gcs_to=late_port)
    sitl.wait_ready()
    sitl.wait_for(5.0)
    start = time.monotonic()
    late = sitl.connect(Client(client(late_port), sitl.proc, sitl.speed, name="late GCS"))
    late.wait_heartbeat(wall_s=2.0)
    took = time.monotonic() - start
    assert took <= 2.0 * WALL_FACTOR, f"the late UDP listener saw a HEARTBEAT after {took:.2f} s"
    late.recv(["GLOBAL_POSITION_INT"], sim_s=30.0)
    # a TCP client connecting now
    start = time.monotonic()
    tcp = sitl.tcp(wall_s=2.0)
    tcp.wait_heartbeat(wall_s=2.0)
    took = time.monotonic() - start
    assert took <= 2.0 * WALL_FACTOR, f"the late TCP client saw a HEARTBEAT after {took:.2f} s"
    assert tcp.command(CAPABILITIES, 1) == ACCEPTED
