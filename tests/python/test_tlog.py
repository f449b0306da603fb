"""Each run writes a MAVLink telemetry log (tlog) of the GCS link where `--log-dir` says, by
default the current folder's `logs/`; pymavlink's mavlogdump.py reads it."""

import subprocess
import sys
from pathlib import Path

import pytest

from kestrel_tools.harness import ACCEPTED, Sitl, has_flag
from kestrel_tools.harness.flight import ARM

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def dump(path, types):
    out = subprocess.run([sys.executable, MAVLOGDUMP, "--types", types, str(path)], capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr.decode(errors="replace")[-2000:]
    return out.stdout.decode(errors="replace")


@pytest.mark.parametrize("where", ["--log-dir", "default logs/"])
def test_the_gcs_link_is_logged_to_a_tlog_mavlogdump_reads(spawn, tmp_path, where):
    if where == "--log-dir":
        assert has_flag("--log-dir"), "`kestrel sitl --help` has no --log-dir"
    sitl = Sitl(spawn, tmp_path, log_dir=(where == "--log-dir"))
    if where == "--log-dir":
        sitl.log_dir = tmp_path / "logs"  # the harness passes tmp_path/logs
    sitl.wait_ready()
    sitl.set_params(COM_DISARM_PRFLT=0.0)
    assert sitl.command(ARM, 1) == ACCEPTED
    sitl.wait_armed()
    sitl.wait_for(2.0)
    sitl.proc.stop()
    logs = sorted((tmp_path / "logs").glob("**/*.tlog"))
    assert logs, f"no *.tlog under {tmp_path / 'logs'}: {sorted(p.name for p in tmp_path.rglob('*'))}"
    assert len(logs) == 1, logs
    text = dump(logs[0], "HEARTBEAT,STATUSTEXT,COMMAND_ACK,ATTITUDE")
    assert "HEARTBEAT" in text and "ATTITUDE" in text, text[:2000]
    assert "Armed" in text, "the STATUSTEXT 'Armed' is not in the tlog"
    assert "COMMAND_ACK" in text, "the arming's COMMAND_ACK is not in the tlog"
    print(f"{logs[0].name}: {logs[0].stat().st_size} bytes; commands logged too: {'COMMAND_LONG' in dump(logs[0], 'COMMAND_LONG')}")
