"""Loopback sockets of the harness: free ports for a child process to bind, sockets the harness
binds itself (port 0), receive buffers and the kernel's count of what a full one dropped."""

import os
import socket
from pathlib import Path

from .. import host


def free_port(tcp: bool = True) -> int:
    """A free loopback port (UDP, and TCP too unless told otherwise) for a process to bind
    (kestrel_tools.host: picked below the ephemeral range, never handed out twice). Use it only for
    addresses a child process must bind itself: sockets the harness owns bind port 0."""
    return host.free_port(tcp=tcp)


def bound_udp_socket(rcvbuf: int = 0) -> socket.socket:
    """A UDP socket on a loopback port the kernel picks (no SO_REUSEADDR: no one can share it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if rcvbuf:
        set_rcvbuf(s, rcvbuf)
    s.bind(("127.0.0.1", 0))
    return s


def set_rcvbuf(s: socket.socket, size: int) -> int:
    """Asks for a receive buffer of `size` bytes (beyond net.core.rmem_max when root); returns
    what the kernel granted."""
    try:
        s.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), size)
    except OSError:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def udp_drops(s: socket.socket) -> int:
    """Datagrams the kernel dropped on this socket (a full receive buffer): /proc/net/udp."""
    inode = os.fstat(s.fileno()).st_ino
    try:
        for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
            fields = line.split()
            if int(fields[9]) == inode:
                return int(fields[-1])
    except (OSError, ValueError, IndexError):
        pass
    return -1
