"""The port plan (issue 20, item 5): every port of an instance from one rule, kestrel's
(src/run/ports.rs) and the package's (kestrel_tools.harness.ports) the same; no port of one
instance is a port of another, none but the GCS stream goes to QGroundControl's 14550, and PX4's
instances 0-9 keep today's numbers. Two instances 40 apart flown side by side on their default
ports: tests/ports.rs."""

import json
import subprocess

import pytest

from kestrel_tools.binaries import find as binary
from kestrel_tools.harness import port_plan
from kestrel_tools.harness.ports import GCS_TARGET, MAX_INSTANCE

# PX4's range, the edge at 10, the old collisions (i and i + 40; 10 on 14550), the system ids'
# last (253), the first that needs --sysid, and the plan's last
SAMPLE = [0, 1, 9, 10, 11, 39, 40, 41, 201, 241, 253, 254, 500, 799, MAX_INSTANCE]


def kestrel_ports(*args):
    return subprocess.run([str(binary("kestrel")), "ports", *args], capture_output=True, text=True, timeout=30)


def test_no_port_of_one_instance_is_a_port_of_another():
    owner = {}
    for i in range(MAX_INSTANCE + 1):
        plan = port_plan(i)
        assert plan.gcs_target == GCS_TARGET
        for kind, port in plan.own_ports().items():
            assert port != GCS_TARGET, (i, kind)
            assert port not in owner, f"port {port}: instance {i}'s {kind} and {owner[port]}"
            owner[port] = (i, kind)
    for bad in (-1, MAX_INSTANCE + 1):
        with pytest.raises(ValueError):
            port_plan(bad)


def test_px4_s_instances_keep_today_s_ports_and_instance_10_is_off_14550():
    for i in range(10):
        p = port_plan(i)
        assert (p.hil, p.gcs_bind, p.gcs_target, p.api_bind, p.api_target, p.tcp, p.truth) == (
            4560 + i, 18570 + i, 14550, 14580 + i, 14540 + i, 5760 + i, 19410 + i)
    assert port_plan(10).api_target == 15550
    # the old plan streamed instance 241's API telemetry into instance 201's API link
    assert port_plan(241).api_target != port_plan(201).api_bind and port_plan(40).api_target != port_plan(0).api_bind


@pytest.mark.parametrize("instance", SAMPLE)
def test_kestrel_and_the_package_compute_the_same_plan(instance):
    run = kestrel_ports("--instance", str(instance))
    assert run.returncode == 0, run.stderr
    said = json.loads(run.stdout)
    port = lambda key: int(said[key].rpartition(":")[2])
    plan = port_plan(instance)
    assert said["instance"] == instance
    for key in ("hil", "gcs_bind", "gcs_target", "api_bind", "api_target", "tcp", "truth"):
        assert said[key].startswith("127.0.0.1:"), (key, said)
        assert port(key) == getattr(plan, key), (key, said, plan)


def test_both_refuse_the_instance_past_the_plan_and_flags_replace_its_ports():
    run = kestrel_ports("--instance", str(MAX_INSTANCE + 1))
    assert run.returncode == 2
    assert run.stderr.strip().splitlines()[-1] == (
        f"kestrel: --instance must be at most {MAX_INSTANCE} (the port plan has {MAX_INSTANCE + 1} ports of "
        f"each kind), got {MAX_INSTANCE + 1}")
    run = kestrel_ports("--instance", "3", "--api", "127.0.0.1:9", "--tcp-gcs", "none")
    said = json.loads(run.stdout)
    assert said["api_target"] == "127.0.0.1:9" and said["tcp"] is None and said["hil"] == "127.0.0.1:4563", said
