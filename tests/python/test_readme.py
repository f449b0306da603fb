"""The README's "Flying it" snippet, run as it stands (extracted from README.md) with this venv's
Python against `kestrel sitl` at ten times real time: it exits 0, and the vehicle climbed, landed
and disarmed.

The snippet listens on the fixed UDP port 14550, as a newcomer's would: suites running side by
side take turns on a lock file, and the test refuses to start while anything else listens or
streams there."""

import csv
import errno
import fcntl
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from kestrel_tools.binaries import find as binary
from kestrel_tools.harness import WALL_FACTOR, bound_udp_socket, free_port

ROOT = Path(__file__).resolve().parents[2]

GCS_PORT = 14550
LOCK_WAIT_S = 150.0
RUN_WALL_S = 180.0
INSTANCE = 2  # system id 3: the snippet must take it from the heartbeat


def snippet() -> str:
    """The first ```python block under "## Flying it" in README.md."""
    text = (ROOT / "README.md").read_text()
    section = re.search(r"^## Flying it\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, 'README.md has no "## Flying it" section'
    block = re.search(r"^```python\n(.*?)^```", section.group(1), re.S | re.M)
    assert block, 'no ```python block under "## Flying it"'
    return block.group(1)


def lock_port(wall_s):
    """An exclusive lock on UDP 14550 among suites on this machine, waited for at most `wall_s`."""
    path = Path(tempfile.gettempdir()) / f"kestrel-test-udp{GCS_PORT}.lock"
    f = open(path, "a+")
    deadline = time.monotonic() + wall_s
    while True:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return f
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES):
                raise
        if time.monotonic() > deadline:
            f.close()
            pytest.fail(f"{path} stayed locked for {wall_s:.0f} s of wall time: another suite's README test "
                        f"holds UDP {GCS_PORT} (or hangs)")
        time.sleep(0.2)  # the lock lives in wall time


def check_port_is_quiet():
    """Nothing listens on 14550 and nothing streams to it (a ground station, another SITL)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", GCS_PORT))
    except OSError as e:
        pytest.fail(f"UDP 127.0.0.1:{GCS_PORT} is taken ({e}): the README snippet needs it; stop whatever listens there")
    s.settimeout(1.5)
    try:
        _, sender = s.recvfrom(4096)
        pytest.fail(f"{sender} streams to UDP {GCS_PORT} (another SITL?): the README snippet would hear two vehicles")
    except socket.timeout:
        pass
    finally:
        s.close()


@pytest.mark.timeout(LOCK_WAIT_S + RUN_WALL_S * WALL_FACTOR + 60)
def test_readme_snippet_flies_a_circuit_verbatim(spawn, tmp_path):
    script = tmp_path / "flying_it.py"
    script.write_text(snippet())
    lock = lock_port(LOCK_WAIT_S)
    spawn.on_teardown(lock.close)
    check_port_is_quiet()
    api_sink = bound_udp_socket()
    spawn.on_teardown(api_sink.close)
    truth_log = tmp_path / "truth.csv"
    sitl = spawn([binary("kestrel"), "sitl", "--speed", "10", "--instance", INSTANCE,
                  "--gcs", f"127.0.0.1:{GCS_PORT}", "--gcs-bind", "127.0.0.1:0",
                  "--hil", f"127.0.0.1:{free_port()}",
                  "--api", f"127.0.0.1:{api_sink.getsockname()[1]}", "--api-bind", "127.0.0.1:0",
                  "--truth-addr", "none", "--truth-log", truth_log], "sitl", cwd=tmp_path)  # its logs/ (tlog) here
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}  # the snippet must set it itself
    try:
        run = subprocess.run([sys.executable, script], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=RUN_WALL_S * WALL_FACTOR)
    except subprocess.TimeoutExpired as e:
        raise AssertionError(f"the README snippet ran over {RUN_WALL_S * WALL_FACTOR:.0f} s of wall time\n"
                             f"stdout:\n{e.stdout}\nstderr:\n{e.stderr}\n{sitl.tail()}") from None
    print(run.stdout)
    report = f"exit code {run.returncode}\nstdout:\n{run.stdout}\nstderr:\n{run.stderr}\n{sitl.tail()}"
    assert run.returncode == 0, report
    for line in [f"vehicle {INSTANCE + 1} component 1", "arm accepted", "takeoff accepted", "at 9.5 m",
                 "land accepted", "landed and disarmed"]:
        assert line in run.stdout.splitlines(), (line, report)
    log = sitl.stop()
    # the plant's view: it climbed to 10 m, and it rests on the ground with its rotors stopped
    with open(truth_log) as f:
        rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    assert rows, log
    home = rows[0]["z_m"]
    top = max(home - r["z_m"] for r in rows)
    assert 9.5 <= top <= 10.5, top
    last = rows[-1]
    assert last["landed"] == 1.0 and abs(last["z_m"] - home) < 0.05, last
    assert max(abs(last[f"rotor{i}_radps"]) for i in range(1, 5)) < 1.0, last
    assert "hard landings 0" in log, log
