"""The port plan, as `kestrel` computes it (src/run/ports.rs; docs/PORTS-AND-MESSAGES.md, "Ports and
ids"): every default port of instance i, one block of BLOCK ports per kind, no block touching
another, so no port of one instance is a port of another. tests/python/test_ports.py checks that
both sides agree."""

from dataclasses import dataclass

BLOCK = 840  # 18570+i (the GCS binds) stops at 19410, where the truth stream's block starts
MAX_INSTANCE = BLOCK - 1
PX4_API_INSTANCES = 10  # MAVSDK's 14540+i for PX4's own instances (14540+10 is QGroundControl's 14550)

HIL_BASE = 4560  # the plant binds it
TCP_BASE = 5760  # the ground stations' TCP server
GCS_TARGET = 14550  # QGroundControl's: every instance's GCS stream (told apart by system id)
API_TARGET_PX4_BASE = 14540  # MAVSDK's, instances 0-9
API_TARGET_BASE = 15540  # MAVSDK's, instances 10 and up: a block nothing else touches
API_BIND_BASE = 14580  # the API link's own port: scripts talk to it from any port
GCS_BIND_BASE = 18570  # the GCS link's own port
TRUTH_BASE = 19410  # `kestrel sitl`'s plant streams ground truth there


@dataclass(frozen=True)
class PortPlan:
    hil: int
    gcs_bind: int
    gcs_target: int
    api_bind: int
    api_target: int
    tcp: int
    truth: int

    def own_ports(self):
        """The ports that are this instance's alone (all but the shared GCS target), by name."""
        return {"hil": self.hil, "gcs_bind": self.gcs_bind, "api_bind": self.api_bind,
                "api_target": self.api_target, "tcp": self.tcp, "truth": self.truth}


def port_plan(instance) -> PortPlan:
    """Instance i's default ports (ValueError outside 0..MAX_INSTANCE, as kestrel refuses it)."""
    i = int(instance)
    if not 0 <= i <= MAX_INSTANCE:
        raise ValueError(f"instance must be 0-{MAX_INSTANCE} (the port plan has {BLOCK} ports of each kind), got {i}")
    api_target = (API_TARGET_PX4_BASE if i < PX4_API_INSTANCES else API_TARGET_BASE) + i
    return PortPlan(hil=HIL_BASE + i, gcs_bind=GCS_BIND_BASE + i, gcs_target=GCS_TARGET, api_bind=API_BIND_BASE + i,
                    api_target=api_target, tcp=TCP_BASE + i, truth=TRUTH_BASE + i)
