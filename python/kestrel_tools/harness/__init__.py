"""The harness every Kestrel client here flies with (the tests, the mission runner, the
evaluation): `kestrel sitl` on free ports, waits bounded in simulated and in wall time, commands
and parameters resent until answered, processes that always get stopped.

The names most used are here; the rooms: mavlink (numbers, modes), mavclient (the ground station's
waits and commands), sitl (starting one), process (child processes), sockets (loopback ports),
hold (the simulation hold), ports (the port plan), flight (takeoff, offboard and joystick streams)."""

from .mavclient import ATTEMPTS, RCVBUF, RESEND_WALL_S, WALL_FACTOR, Client, client, tcp_client
from .mavlink import (ACCEPTED, ARMED, CLOCKED, DENIED, FAILED, IN_AIR, LANDING, MODES, ON_GROUND, PREARM_CHECK,
                      TAKING_OFF, TEMPORARILY_REJECTED, UNSUPPORTED, custom_mode, int32, mode_name, protocol_version)
from .ports import PortPlan, port_plan
from .process import Process, Spawner
from .sitl import Sitl, has_flag, rms, sitl_help, tcp_server_flag
from .sockets import bound_udp_socket, free_port, set_rcvbuf, udp_drops

__all__ = [
    "ATTEMPTS", "RCVBUF", "RESEND_WALL_S", "WALL_FACTOR", "Client", "client", "tcp_client",
    "ACCEPTED", "ARMED", "CLOCKED", "DENIED", "FAILED", "IN_AIR", "LANDING", "MODES", "ON_GROUND", "PREARM_CHECK",
    "TAKING_OFF", "TEMPORARILY_REJECTED", "UNSUPPORTED", "custom_mode", "int32", "mode_name", "protocol_version",
    "PortPlan", "port_plan", "Process", "Spawner", "Sitl", "has_flag", "rms", "sitl_help", "tcp_server_flag",
    "bound_udp_socket", "free_port", "set_rcvbuf", "udp_drops",
]
