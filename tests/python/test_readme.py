"""Every runnable snippet of README.md, as it stands there (extracted from the file):

- "Flying it": the pymavlink script, with this venv's Python, against `kestrel sitl` at ten
  times real time: it exits 0, and the vehicle climbed, landed and disarmed;
- every line of every ```sh block is classified below (run to completion, started and stopped
  as a long-running job, or skipped with the reason): a line the table does not know, or a
  classified line the README no longer has, fails the first test;
- the main job (`cargo run --release -- sitl`) comes up ready to arm and stops cleanly on
  Ctrl-C; the PX4 recipe's plant comes up with the quad_x vehicle and waits for PX4;
- the tools' install (a fresh venv, `pip install -e .` from the package index, network allowed),
  the square flown by `kestrel-mission` and the quick evaluation, in a folder that looks like the
  repository's root.

The snippets use the fixed UDP port 14550, as a newcomer's would: suites running side by side
take turns on a lock file, and the tests refuse to start while anything else listens or streams
there."""

import csv
import errno
import fcntl
import json
import os
import re
import signal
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


# Every line of the README's ```sh blocks, and what this file does with it.
MAIN_JOB = "cargo run --release -- sitl"
PX4_PLANT = "cargo run --release -p firmware-sim -- --tcp --vehicle vehicles/quad_x_1kg.toml"
TOOLS = [  # run in order, each to exit 0, in a folder that looks like the repository's root
    "python3 -m venv tools-venv",
    "tools-venv/bin/pip install -e .",
    "tools-venv/bin/kestrel-mission tools/missions/square.plan --speed max",
    "tools-venv/bin/kestrel-evaluate --scenarios S1 --sources truth --no-s7 --out results-S1",
]
KEY_RECIPE = "printf %s my-passphrase | sha256sum | cut -c1-64 > signing.key && chmod 600 signing.key"
LONG_RUNNING = {MAIN_JOB: "Ready to arm", PX4_PLANT: "waiting for an autopilot"}  # the line that says it is up
SKIPPED = {
    "bash tools/test-all.sh": "the suite itself",
    "tools-venv/bin/kestrel-evaluate": "the whole evaluation (76 flights, a minute or more): test_evaluate.py flies "
                                       "its S1 and S6, results/README.md records its last run",
}


def sh_lines():
    """Every non-blank line of every ```sh block in README.md."""
    text = (ROOT / "README.md").read_text()
    return [line for block in re.findall(r"^```sh\n(.*?)^```", text, re.S | re.M)
            for line in block.splitlines() if line.strip()]


def test_every_shell_line_of_the_readme_is_run_or_skipped_with_a_reason():
    lines = sh_lines()
    known = set(TOOLS) | set(LONG_RUNNING) | set(SKIPPED) | {KEY_RECIPE}
    unknown = [line for line in lines if line not in known]
    assert not unknown, f"README lines this test neither runs nor skips: {unknown}"
    gone = sorted(known - set(lines))
    assert not gone, f"lines this test runs that the README no longer has: {gone}"
    fences = re.findall(r"^```(\w*)$", (ROOT / "README.md").read_text(), re.M)
    openers = fences[0::2]
    assert set(openers) <= {"sh", "python", "text"}, f"a README block of another kind: {openers}"


def start_and_stop(line, ready, tmp_path, wall_s=600.0):
    """`line` from the repository's root (a shell, as a user types it), until it prints
    `ready` (or exits, or `wall_s` of wall time pass: a build may come first); then Ctrl-C. Its
    whole output and exit status."""
    out_path = tmp_path / "out.log"
    with open(out_path, "w") as out:
        proc = subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + wall_s * WALL_FACTOR
    try:
        while ready not in out_path.read_text() and proc.poll() is None:
            assert time.monotonic() < deadline, f"{line!r} did not print {ready!r}:\n{out_path.read_text()[-3000:]}"
            time.sleep(0.2)  # a real-time process: its output is watched on the wall clock
        assert proc.poll() is None, f"{line!r} exited ({proc.returncode}):\n{out_path.read_text()[-3000:]}"
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in the terminal: the whole foreground group
        status = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return out_path.read_text(), status


@pytest.mark.timeout(LOCK_WAIT_S + 700 * WALL_FACTOR)
def test_the_main_job_comes_up_ready_to_arm_and_stops_on_ctrl_c(spawn, tmp_path):
    lock = lock_port(LOCK_WAIT_S)
    spawn.on_teardown(lock.close)
    check_port_is_quiet()
    output, status = start_and_stop(MAIN_JOB, LONG_RUNNING[MAIN_JOB], tmp_path)
    print(output[-3000:])
    tlog = re.search(r"telemetry log (\S+\.tlog)", output)
    assert tlog, output[-3000:]
    (ROOT / tlog.group(1)).unlink(missing_ok=True)  # the run's own tlog: a test leaves none in the checkout
    assert status == 0, f"exit status {status}\n{output[-3000:]}"
    assert "Home set" in output and "firmware-sim summary" in output, output[-3000:]


@pytest.mark.timeout(700 * WALL_FACTOR)
def test_the_px4_recipe_s_plant_flies_the_quad_x_and_waits_for_px4(tmp_path):
    output, status = start_and_stop(PX4_PLANT, LONG_RUNNING[PX4_PLANT], tmp_path)
    print(output[-2000:])
    assert status == 0, f"exit status {status}\n{output[-3000:]}"
    assert "quad_x" in output and "on TCP 127.0.0.1:4560" in output, output[-3000:]


@pytest.mark.timeout(900)
def test_the_tools_install_alone_and_fly_the_square_and_the_quick_evaluation(tmp_path):
    """The install a user makes (network to the package index allowed, no pins: what pip picks
    today), in a folder with the checkout's pyproject.toml, python/ and tools/ (so `.` and the
    plan's relative path are what they are at the root), the binaries from KESTREL_BIN_DIR."""
    root = tmp_path / "checkout"
    root.mkdir()
    (root / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    for name in ("python", "tools"):
        (root / name).symlink_to(ROOT / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if not p.startswith(sys.prefix))
    for line in TOOLS:
        t0 = time.monotonic()
        run = subprocess.run(["bash", "-c", line], cwd=root, env=env, capture_output=True, text=True, timeout=600)
        print(f"{line}: exit {run.returncode} in {time.monotonic() - t0:.1f} s of wall time")
        assert run.returncode == 0, f"{line}\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    reports = list((root / "runs").glob("square-*/report.json"))
    assert len(reports) == 1, list((root / "runs").glob("*"))
    report = json.loads(reports[0].read_text())
    assert report["result"] == "completed" and report["not_reached"] == [], report
    assert (reports[0].parent / "report.png").stat().st_size > 10_000
    summary = (root / "results-S1" / "evaluation.md").read_text()
    assert "S1" in summary and "LQ-servo" in summary, summary[:2000]


@pytest.mark.timeout(120)
def test_the_signing_recipe_makes_a_key_a_sitl_that_requires_signing_starts_with(tmp_path):
    """The Security section's key, then the SITL it names with it (on instance 700's ports, the
    GCS stream to the discard port: no client is disturbed), for 2 simulated seconds."""
    run = subprocess.run(["bash", "-c", KEY_RECIPE], cwd=tmp_path, capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    key = tmp_path / "signing.key"
    assert re.fullmatch(r"[0-9a-f]{64}\n?", key.read_text()), key.read_text()
    assert key.stat().st_mode & 0o077 == 0, oct(key.stat().st_mode)
    sitl = subprocess.run([str(binary("kestrel")), "sitl", "--signing-key", "signing.key", "--require-signing",
                           "--instance", "700", "--sysid", "77", "--gcs", "127.0.0.1:9", "--speed", "max", "--duration", "2",
                           "--log-dir", str(tmp_path / "logs")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60 * WALL_FACTOR)
    assert sitl.returncode == 0, sitl.stderr[-3000:]
    assert "signing with the key in signing.key: required on every link" in sitl.stderr, sitl.stderr[-3000:]
