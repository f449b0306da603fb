"""Commands whose id the MAVLink dialect does not define (0, 3, 12345, 65535) are answered
UNSUPPORTED like any unknown command, and leave the vehicle as it was: the autopilot reads their
id from the raw frame, since the message does not decode."""

from kestrel_tools.harness import ARMED, Sitl

UNSUPPORTED = 3


def test_command_ids_the_dialect_lacks_get_unsupported(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path)
    hb = sitl.wait_heartbeat()
    for cmd in (0, 3, 12345, 65535):
        assert sitl.command(cmd, 1, 1, 1, 1, 1, 1, 1) == UNSUPPORTED, cmd
    # another system's: not for us, so no answer and no effect (one send, it must not be ACKed)
    sitl.m.mav.command_long_send(sitl.target_system + 1, 1, 12345, 0, 0, 0, 0, 0, 0, 0, 0)
    assert sitl.command(400, 0) == 0  # a known command still works afterwards (disarm: a no-op)
    after = sitl.wait_heartbeat()
    assert not after.base_mode & ARMED and after.custom_mode == hb.custom_mode
    log = sitl.proc.stop()
    assert "unsupported commands 4," in log, log[-2000:]
    assert "not for us 1," in log, log[-2000:]


def test_a_flood_of_unknown_parameters_is_counted_not_broadcast(spawn, tmp_path):
    sitl = Sitl(spawn, tmp_path)
    sitl.wait_heartbeat()
    real = sitl.m.mav.param_set_send
    for k in range(300):
        # names with control characters, as a hostile client sent them
        real(sitl.target_system, 1, b"NO_\x1b[31m%03d\x07" % k, 1.0, 9)
    # the link still answers, and at most a couple of STATUSTEXTs said it (one a second)
    assert sitl.set_param("MPC_XY_P", 1.5).param_value == 1.5
    sitl.wait_for(1.0)
    said = [t for t in sitl.texts if "unknown parameter" in t]
    assert 1 <= len(said) <= 3, said
    assert all(c.isprintable() for t in said for c in t), said
    log = sitl.proc.stop()
    assert "parameters 300," in log, log[-2000:]
