"""`kestrel sitl` on free ports with a pymavlink client on its GCS link (and, if asked, its API
link): what this build's `--help` offers, the ports and folders of one run, the plant's truth log."""

import csv
import functools
import math
import random
import re
import subprocess

from ..binaries import find as binary
from .mavclient import Client, client, tcp_client
from .ports import port_plan
from .sockets import bound_udp_socket, free_port, set_rcvbuf


@functools.lru_cache(maxsize=None)
def sitl_help() -> str:
    """`kestrel sitl --help`: which flags this build has (features land one by one)."""
    out = subprocess.run([str(binary("kestrel")), "sitl", "--help"], capture_output=True, timeout=30)
    return out.stdout.decode(errors="replace")


def has_flag(flag) -> bool:
    return re.search(rf"^\s*(-\w, )?{re.escape(flag)}\b", sitl_help(), re.M) is not None


def tcp_server_flag():
    """The flag that places the ground-station TCP server (its help names 5760), and whether it
    takes an address (else a port); None when this build has none."""
    if has_flag("--tcp-gcs"):
        return "--tcp-gcs", True
    for line in sitl_help().splitlines():
        found = re.match(r"^\s*(--[\w-]+)(?:\s+<(\w+)>)?\s+(.*)$", line)
        if found and "5760" in found.group(3) and found.group(1) not in ("--instance", "--gcs", "--api"):
            return found.group(1), (found.group(2) or "ADDR").upper() != "PORT"
    return None



def takes_keyword(f, name) -> bool:
    """Whether f accepts the keyword `name` (harness.process.Spawner stands in for the tests'
    spawn fixture, with fewer keywords)."""
    import inspect
    try:
        params = inspect.signature(f).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


class Sitl(Client):
    """`kestrel sitl` on free ports, flown by a pymavlink client on its GCS link.

    gcs_via(port) -> port: where the autopilot's GCS stream goes, given the client's port (a
    proxy in between); the client answers whoever talks to it.
    gcs_to=PORT: the GCS link streams to another program listening there (MAVProxy), and this
    client sits on the API link instead. api_to=PORT: the API link streams to another program
    (MAVSDK's `udpin://0.0.0.0:PORT`). api_client=True: a second pymavlink client on the API link,
    `self.api`. Otherwise the API stream goes to a socket nobody reads.
    `self.tcp_port`: the ground-station TCP server's port (a free one when this build has a flag
    for it, else the plan's 5760+i of a random instance). `self.log_dir`: where the tlog goes (the process runs in
    tmp_path, so the default `logs/` lands there too; log_dir=False passes no --log-dir)."""

    def __init__(self, spawn, tmp_path, *args, speed="max", truth_log=False, gcs_via=None, gcs_to=None, api_to=None,
                 api_client=False, instance=None, log_dir=True):
        # the client's socket first: the port the autopilot streams to is ours before it starts
        super().__init__(client(), None, speed, name="API" if gcs_to is not None else "GCS")
        own_port = self.m.port.getsockname()[1]
        self.api_sink = None
        self.api = None
        if gcs_to is not None:
            self.gcs_port, self.api_port = gcs_to, own_port
            gcs_target = gcs_to
        else:
            self.gcs_port = own_port
            gcs_target = gcs_via(own_port) if gcs_via else own_port
            if api_to is not None:
                self.api_port = api_to
            elif api_client:
                self.api = Client(client(), None, speed, name="API")
                self.api_port = self.api.m.port.getsockname()[1]
            else:
                # the API stream goes to a socket we hold and never read, so it can reach no one else
                self.api_sink = bound_udp_socket()
                set_rcvbuf(self.api_sink, 4096)
                self.api_port = self.api_sink.getsockname()[1]
        self.hil_port = free_port(tcp=True)
        self.truth_log = tmp_path / "truth.csv" if truth_log else None
        self.log_dir = tmp_path / "logs"
        extra = []
        if log_dir and has_flag("--log-dir"):
            extra += ["--log-dir", self.log_dir]
        tcp = tcp_server_flag()
        if tcp:
            self.tcp_port = free_port(tcp=True)
            extra += [tcp[0], f"127.0.0.1:{self.tcp_port}" if tcp[1] else str(self.tcp_port)]
            self.instance = instance or 0
        else:
            # no flag for the TCP server: a random instance keeps suites side by side apart
            self.instance = instance if instance is not None else random.SystemRandom().randrange(1, 200)
            self.tcp_port = port_plan(self.instance).tcp
        if self.instance:
            extra += ["--instance", str(self.instance)]
        plant_args = []
        if "--" in args:
            cut = list(args).index("--")
            args, plant_args = args[:cut], args[cut:]
        self.proc = spawn(
            [binary("kestrel"), "sitl", "--speed", speed, "--hil", f"127.0.0.1:{self.hil_port}",
             "--gcs", f"127.0.0.1:{gcs_target}", "--gcs-bind", "127.0.0.1:0",
             "--api", f"127.0.0.1:{self.api_port}", "--api-bind", "127.0.0.1:0",
             "--truth-addr", "none", *(["--truth-log", self.truth_log] if truth_log else []), *extra, *args,
             *plant_args],
            "sitl", **({"cwd": tmp_path} if takes_keyword(spawn, "cwd") else {}),
        )
        if self.api is not None:
            self.api.proc = self.proc
        self.extra_clients = []
        spawn.on_teardown(self.close)

    def connect(self, client_):
        """Another client of this SITL (its failures show this SITL's log); closed at teardown."""
        client_.proc = self.proc
        self.extra_clients.append(client_)
        return client_

    def tcp(self, wall_s=10.0):
        """A TCP client of the ground-station server (the plan's 5760+i), waiting for its first HEARTBEAT."""
        c = self.connect(Client(tcp_client(self.tcp_port, wall_s), self.proc, self.speed, name="TCP"))
        c.send_heartbeat()  # a TCP peer is known from its connection; say who we are anyway
        return c

    def close(self):
        """At teardown; what it prints shows with a failed test's report."""
        for c in [self.api] + self.extra_clients:
            if c is not None:
                c.close()
        super().close()
        if self.api_sink is not None:
            self.api_sink.close()

    def tlogs(self):
        """The tlog files the run wrote (in log_dir, or the default logs/ under the test's folder)."""
        return sorted(self.log_dir.glob("**/*.tlog"))

    def truth(self):
        """The plant's truth log (after the processes stopped): a list of dicts of floats."""
        assert self.truth_log is not None, "Sitl(..., truth_log=True) writes the truth log"
        with open(self.truth_log) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values))
