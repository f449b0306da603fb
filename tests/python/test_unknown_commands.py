"""Commands whose id the MAVLink dialect does not define (0, 3, 12345, 65535) are answered
UNSUPPORTED like any unknown command, and leave the vehicle as it was: the autopilot reads their
id from the raw frame, since the message does not decode."""

from sitl import ARMED, Sitl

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
