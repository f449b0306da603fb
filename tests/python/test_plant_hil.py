"""pymavlink stands in for an autopilot and drives firmware-sim over UDP (MAVLink 2).

The test is the autopilot: the plant steps only when it answers, so the simulated clock is the
samples' own; each wait is bounded in wall time."""

import time

from pymavlink import mavutil

from kestrel_tools.binaries import find as binary
from kestrel_tools.harness import WALL_FACTOR, free_port

ARMED = 128
ACCEL_GYRO = 0x3F
MAG = 0x1C0
BARO = 0x1A00


def connect(port, plant):
    """Heartbeats until the plant answers: the first may be sent before it listens."""
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    for _ in range(int(50 * WALL_FACTOR)):
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        if m.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.2) is not None:
            return m
    raise AssertionError(f"the plant never answered 50 heartbeats 0.2 s apart\n{plant.tail()}")


def answer(m, time_usec, throttle, armed):
    m.mav.hil_actuator_controls_send(time_usec, [throttle] * 4 + [0.0] * 12, ARMED if armed else 0, 1)


def test_pymavlink_autopilot_drives_the_plant(spawn):
    port = free_port(tcp=False)
    plant = spawn([binary("firmware-sim"), "--speed", "max", "--bind", f"127.0.0.1:{port}", "--truth-addr", "none"], "plant")
    m = connect(port, plant)
    spawn.on_teardown(m.close)
    sensor_times, gps_times, groups, altitudes = [], [], {}, []
    phase_end = {"climb": 1.0, "fall": 8.0}
    answered = 0
    deadline = time.monotonic() + 60 * WALL_FACTOR  # 8 s of simulated time take about 1 s
    while True:
        assert time.monotonic() < deadline, f"8 s of simulated time took over a minute of wall time\n{plant.tail()}"
        msg = m.recv_match(type=["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION"], blocking=True, timeout=2)
        assert msg is not None, f"the plant went silent for 2 s of wall time\n{plant.tail()}"
        kind = msg.get_type()
        if kind == "HIL_GPS":
            assert msg.fix_type == 3
            if not gps_times or msg.time_usec != gps_times[-1]:  # freewheel repeats of t = 0
                gps_times.append(msg.time_usec)
            continue
        if kind == "HIL_STATE_QUATERNION":
            altitudes.append((msg.time_usec / 1e6, msg.alt / 1000.0, msg.vz / 100.0))
            continue
        t = msg.time_usec / 1e6
        if sensor_times and msg.time_usec == sensor_times[-1]:
            # a freewheel repeat of the first sample, or a resend (every 0.5 s of wall time) of
            # one whose answer was lost: answer that again, as the autopilot does (an answer
            # stamped 0 would step any sample, so the first one is answered once)
            if msg.time_usec and t < phase_end["fall"]:
                answer(m, msg.time_usec, 1.0 if t < phase_end["climb"] else 0.0, t < phase_end["climb"])
            continue
        sensor_times.append(msg.time_usec)
        assert msg.fields_updated & ACCEL_GYRO == ACCEL_GYRO
        groups[msg.fields_updated] = groups.get(msg.fields_updated, 0) + 1
        # mag and baro at 50 Hz, on the 20 ms grid of simulated time
        assert (msg.time_usec % 20_000 == 0) == (msg.fields_updated == ACCEL_GYRO | MAG | BARO), (
            msg.time_usec, msg.fields_updated)
        if t < phase_end["climb"]:
            answer(m, msg.time_usec, 1.0, True)  # full throttle
        elif t < phase_end["fall"]:
            answer(m, msg.time_usec, 0.0, False)  # motors stopped
        else:
            break
        answered += 1
    log = plant.stop()

    # 250 Hz in simulated time: every sample 4000 µs after the last, one per answer. The clock
    # starts one period in and runs at real time until the first answer (the plant's boot, as
    # Gazebo's for PX4), so the first sample seen here is a few periods in: `connect` took one.
    assert sensor_times[0] > 0
    steps = {b - a for a, b in zip(sensor_times, sensor_times[1:])}
    assert steps == {4000}, steps
    assert len(sensor_times) == (8_000_000 - sensor_times[0]) // 4000 + 1
    assert answered == len(sensor_times) - 1
    assert groups.get(ACCEL_GYRO | MAG | BARO, 0) == sum(1 for t in sensor_times if t % 20_000 == 0), groups
    assert set(groups) == {ACCEL_GYRO, ACCEL_GYRO | MAG | BARO}
    # GPS at 10 Hz of simulated time (the first fix comes with the first sample, off the grid)
    gps_steps = {b - a for a, b in zip(gps_times[1:], gps_times[2:])}
    assert gps_steps == {100_000}, gps_steps
    # it climbed at full throttle, then fell back to the ground when the motors stopped
    home = altitudes[0][1]
    peak = max(a for _, a, _ in altitudes)
    assert peak - home > 10.0, f"climbed only {peak - home:.1f} m"
    t_peak = next(t for t, a, _ in altitudes if a == peak)
    assert 1.5 < t_peak < 4.0, t_peak
    falling = [vz for t, _, vz in altitudes if t > t_peak + 0.5 and vz != 0]
    assert falling and min(falling) > 0.0 and max(falling) > 8.0  # NED: positive vz is down; drag caps it near 10 m/s
    assert abs(altitudes[-1][1] - home) < 0.01, "back on the ground"
    assert "hard landings 1" in log, log
