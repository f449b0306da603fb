"""MAVLink 2 signing, failing closed (issue 20): with `--signing-key FILE --require-signing`,
pymavlink's `setup_signing` client arms while an unsigned ARM, a frame signed with another key, a
replayed datagram and a MAVLink 1 PARAM_SET are dropped (no answer, counted in the link summary);
the vehicle's own frames verify with the key; SETUP_SIGNING signed with the key rotates it (a
STATUSTEXT says so, the key file holds the new key with mode 0600, the old key is then refused);
a loose key file, a missing one and --require-signing without a key are refused at start with
their one line and exit status 2; MAVProxy 1.8.75's `signing` module (`signing key PASSPHRASE`:
the key is sha256 of the passphrase) arms and takes off on a link that requires signing."""

import hashlib
import os
import re
import stat
import subprocess
import time

import pytest
from pymavlink.dialects.v10 import common as v10
from pymavlink.dialects.v20 import common as v20

from kestrel_tools.binaries import find as binary
from kestrel_tools.harness import ACCEPTED, Sitl, free_port, int32

ARM = 400
REQUEST_MESSAGE = 512
AUTOPILOT_VERSION = 148
# the signing timestamp's epoch, 2015-01-01, in Unix seconds
EPOCH_2015 = 1420070400


def signing_now():
    """The wall clock as a signing timestamp (10 µs units since 2015-01-01)."""
    return int((time.time() - EPOCH_2015) * 100_000)


def write_key(path, key, mode=0o600):
    path.write_text(key.hex() + "\n")
    os.chmod(path, mode)
    return path


def crafter(key=None, link_id=9):
    """A MAVLink 2 packer as a stranger's ground station (signing with `key`, if any)."""
    mav = v20.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_now()
    return mav


def no_ack(sitl, command, sim_s=3.0):
    """True when no COMMAND_ACK of `command` comes within `sim_s` of simulated time."""
    return sitl.wait("", lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, sim_s=sim_s,
                     fail=False) is None


def signing_counts(log, link="gcs"):
    """The link summary's signing counts: {"signed": n, "unsigned dropped": n, ...}."""
    line = next((l for l in log.splitlines() if re.match(rf"\s*{link} link\s", l)), "")
    found = re.search(r"signing: signed (\d+), unsigned dropped (\d+), bad signature (\d+), replayed (\d+), "
                      r"key changes refused (\d+)", line)
    assert found, f"no signing counts in the {link} link's summary:\n{log[-3000:]}"
    names = ["signed", "unsigned dropped", "bad signature", "replayed", "key changes refused"]
    return dict(zip(names, map(int, found.groups())))


@pytest.mark.timeout(300)
def test_signing_required_with_pymavlink(spawn, tmp_path):
    key = os.urandom(32)
    keyfile = write_key(tmp_path / "signing.key", key)
    sitl = Sitl(spawn, tmp_path, "--signing-key", keyfile, "--require-signing")
    sitl.m.setup_signing(key, sign_outgoing=True, link_id=1)
    sitl.wait_ready()
    # the vehicle's frames verify with the key (pymavlink checks every one: none went bad)
    signing = sitl.m.mav.signing
    assert signing.goodsig_count >= 10 and signing.badsig_count == 0, vars(signing)
    assert sitl.heard["BAD_DATA"] == 0, sitl.heard
    # MAV_SIGN_CFG says "required", and no PARAM_SET changes it (the old value echoed)
    assert int32(sitl.get_param("MAV_SIGN_CFG").param_value) == 2
    held = sitl.set_param("MAV_SIGN_CFG", 0.0, kind=v20.MAV_PARAM_TYPE_INT32)
    assert int32(held.param_value) == 2
    sitl.wait_text("MAV_SIGN_CFG read-only", lambda t: "MAV_SIGN_CFG is read-only" in t)

    # an unsigned ARM: dropped at the door, no answer, still disarmed
    stranger = crafter()
    sitl.m.write(stranger.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(stranger))
    assert no_ack(sitl, ARM), "an unsigned ARM was answered"
    # signed with another key: dropped too
    forger = crafter(os.urandom(32))
    sitl.m.write(forger.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(forger))
    assert no_ack(sitl, ARM), "an ARM signed with another key was answered"
    sitl.wait_disarmed(1.0)
    # a MAVLink 1 PARAM_SET (it cannot be signed): dropped, the gain stays
    before = sitl.get_param("MPC_XY_P").param_value
    old = v10.MAVLink(None, srcSystem=255, srcComponent=190)
    sitl.m.write(old.param_set_encode(1, 1, b"MPC_XY_P", before / 2, v10.MAV_PARAM_TYPE_REAL32).pack(old))
    sitl.wait_for(2.0)
    assert sitl.get_param("MPC_XY_P").param_value == pytest.approx(before)

    # a signed ARM: accepted
    assert sitl.command(ARM, 1) == ACCEPTED
    sitl.wait_armed()
    assert sitl.command(ARM, 0) == ACCEPTED
    sitl.wait_disarmed(3.0)

    # a signed datagram sent again byte for byte: the first answered, the replay dropped
    request = sitl.m.mav.command_long_encode(1, 1, REQUEST_MESSAGE, 0, AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    datagram = request.pack(sitl.m.mav)
    sitl.m.write(datagram)
    ack = sitl.wait("the signed REQUEST_MESSAGE's ACK",
                    lambda m: m.get_type() == "COMMAND_ACK" and m.command == REQUEST_MESSAGE, sim_s=5.0)
    assert ack.result == ACCEPTED
    sitl.m.write(datagram)
    assert no_ack(sitl, REQUEST_MESSAGE), "a replayed datagram was answered"

    # SETUP_SIGNING unsigned: dropped at the door, the key file unchanged
    new = os.urandom(32)
    sitl.m.write(stranger.setup_signing_encode(1, 1, list(new), signing_now()).pack(stranger))
    sitl.wait_for(2.0)
    assert keyfile.read_text().strip() == key.hex()
    # signed with the key: the key rotates, a STATUSTEXT says so (without the key)
    since = len(sitl.texts)
    sitl.m.mav.setup_signing_send(1, 1, list(new), signing_now())
    sitl.m.setup_signing(new, sign_outgoing=True, link_id=1)
    text = sitl.wait_text("Signing key updated", lambda t: "Signing key updated" in t, since=since)
    assert new.hex() not in text
    assert keyfile.read_text().strip() == new.hex()
    assert stat.S_IMODE(keyfile.stat().st_mode) == 0o600
    good = signing.goodsig_count
    assert sitl.command(REQUEST_MESSAGE, AUTOPILOT_VERSION) == ACCEPTED
    assert signing.goodsig_count > good, "the vehicle's frames do not verify with the new key"
    # the old key is refused now
    former = crafter(key, link_id=3)
    sitl.m.write(former.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(former))
    assert no_ack(sitl, ARM), "an ARM signed with the old key was answered"

    counts = signing_counts(sitl.proc.stop())
    assert counts["unsigned dropped"] >= 3, counts  # the ARM, the MAVLink 1 PARAM_SET, the SETUP_SIGNING
    assert counts["bad signature"] >= 2, counts  # another key's ARM, the old key's ARM
    assert counts["replayed"] >= 1, counts
    assert counts["signed"] >= 5, counts  # the client's commands and parameter requests


def kestrel(args, cwd, timeout=60):
    return subprocess.run([str(binary("kestrel")), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


@pytest.mark.parametrize("command", [["sitl"], []], ids=["sitl", "run"])
def test_a_loose_or_missing_key_refuses_to_start(tmp_path, command):
    key = os.urandom(32)
    loose = write_key(tmp_path / "loose.key", key, mode=0o644)
    private = write_key(tmp_path / "private.key", key)
    short = tmp_path / "short.key"
    short.write_text(key.hex()[:60])
    os.chmod(short, 0o600)
    cases = [
        (["--signing-key", loose, "--require-signing"], "readable by group or others"),
        (["--signing-key", loose], "readable by group or others"),
        (["--signing-key", tmp_path / "missing.key", "--require-signing"], "missing.key"),
        (["--signing-key", short], "64 hex characters"),
        (["--require-signing"], "--require-signing needs --signing-key"),
    ]
    for flags, why in cases:
        got = kestrel([*command, *flags, "--log-dir", tmp_path / "logs"], tmp_path)
        last = got.stderr.strip().splitlines()[-1] if got.stderr.strip() else ""
        assert got.returncode == 2, f"{flags}: exit {got.returncode}\n{got.stderr[-2000:]}"
        assert why in last and last.startswith("kestrel: "), f"{flags}: {last!r}"
        assert key.hex() not in got.stderr
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir()), "a refused start left a log"
    assert private.exists()


@pytest.mark.timeout(300)
def test_mavproxy_signing_module_flies_a_signed_link(spawn, tmp_path):
    from test_mavproxy import MavProxy

    passphrase = "kestrel-signing-test"
    key = hashlib.sha256(passphrase.encode("ascii")).digest()  # what `signing key` makes of it
    keyfile = write_key(tmp_path / "signing.key", key)
    port = free_port(tcp=False)
    sitl = Sitl(spawn, tmp_path, "--signing-key", keyfile, "--require-signing", speed="4", gcs_to=port)
    sitl.m.setup_signing(key, sign_outgoing=True, link_id=1)
    mp = MavProxy(spawn, tmp_path, port, sitl)
    sitl.wait_ready()
    mp.expect("the vehicle detected", r"Detected vehicle \d+:1 on link", since=0)
    mp.send("module load signing")  # MAVProxy loads it by default; asking again is harmless
    mp.expect("the signing module", r"Loaded module signing|module signing already loaded")
    mp.send(f"signing key {passphrase}")
    mp.expect("the key set", r"Setup signing key")
    mp.send("arm throttle")
    mp.ack("the arming ACK", "COMPONENT_ARM_DISARM")
    sitl.wait_armed()
    mp.send("takeoff 10")
    mp.ack("the takeoff ACK", "NAV_TAKEOFF")
    sitl.wait_global("at 9.7 m above home after `takeoff 10`", lambda g: g.relative_alt >= 9700, sim_s=20.0)
    log = mp.proc.text()
    assert "Traceback" not in log, log[-3000:]
    counts = signing_counts(sitl.proc.stop())
    assert counts["signed"] > 0 and counts["bad signature"] == 0, counts
