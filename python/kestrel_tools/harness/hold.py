"""The control loop's simulation hold (KES_CMD_SIM_HOLD, MAV_CMD_USER_1: docs/PORTS-AND-MESSAGES.md)
driven from a client: a `kestrel sitl --start-held` simulation stands at a sample while commands
are sent, and moves on to the next hold; what the mission runner and the evaluation fly by, so
that a flight gives the same truth log bytes on every run."""

KES_CMD_SIM_HOLD = 31010  # MAV_CMD_USER_1: param1 hold at this simulated time (s; < 0 run free), param2 events
HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE = 1, 2
HOLD_STEP_S = 0.5  # the steps in which the runner advances the held simulation until it arms
READY_LIMIT_S = 60.0  # ready to arm within this much simulated time, or fail
ACCEPTED, DENIED, IN_PROGRESS, CANCELLED = 0, 2, 5, 6  # MAV_RESULT


def sim_hold(c, at_s, events=0, sim_s=30.0):
    """KES_CMD_SIM_HOLD(at_s, events) and its final COMMAND_ACK (IN_PROGRESS first while the
    simulation runs there): the simulated time the loop holds at, s. Resent as a ground station
    resends (confirmation counting up); the loop never holds twice for one request."""
    match = lambda m: m.get_type() == "COMMAND_ACK" and m.command == KES_CMD_SIM_HOLD
    for confirmation in range(5):
        c.m.mav.command_long_send(c.target_system, c.target_component, KES_CMD_SIM_HOLD, confirmation,
                                  float(at_s), float(events), 0, 0, 0, 0, 0)
        ack = c.wait("", match, wall_s=1.0, fail=False)
        if ack is not None:
            break
    else:
        raise RuntimeError(f"no answer to KES_CMD_SIM_HOLD({at_s}, {events})")
    if ack.result == DENIED:
        # only a SITL started to be held obeys (a stranger on the host must not freeze it)
        raise RuntimeError("KES_CMD_SIM_HOLD denied: the SITL was not started with --start-held or --allow-sim-hold")
    if ack.result == IN_PROGRESS:
        ack = c.wait(f"the hold at {at_s} s (events {events})", lambda m: match(m) and m.result != IN_PROGRESS,
                     sim_s=sim_s + 5.0)
    if ack.result != ACCEPTED:
        raise RuntimeError(f"KES_CMD_SIM_HOLD({at_s}, {events}) answered {ack.result}")
    return ack.result_param2 / 1000.0
