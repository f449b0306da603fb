"""MAVSDK-Python (the `mavsdk` package 4.1, the native binding: MAVSDK's C++ library in-process)
flies Kestrel as it flies PX4: it connects on `udpin://0.0.0.0:PORT` with Kestrel's API link
pointed there, reports health_all_ok and is_armable, gets and sets parameters, arms, takes off,
goes to a point, holds, returns, lands, flies offboard, and reads position, battery, flight mode,
in-air and landed state.

MAVSDK keeps wall time (its 20 Hz offboard stream, its command timeouts), so these run at 4x
real time: MAVSDK's 20 Hz is 5 Hz of simulated time, above the 2 Hz OFFBOARD needs. Every await
is bounded by asyncio.wait_for, in wall time derived from the simulated time it stands for."""

import asyncio
import math

# a pinned dependency (requirements.txt): missing, the tests fail rather than skip
import mavsdk
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from kestrel_tools.geodesy import ne_between, offset
from kestrel_tools.harness import Sitl, free_port

SPEED = "4"


class Vehicle:
    """A MAVSDK connection and its plugins, with bounded waits."""

    def __init__(self, sitl, sdk, system):
        self.sitl, self.sdk, self.system = sitl, sdk, system
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)
        self.offboard = OffboardAsync(system)

    def wall(self, sim_s):
        return self.sitl.wall_bound(sim_s)

    async def bounded(self, what, awaitable, sim_s=2.0):
        """An await bounded by the wall time `sim_s` of simulated time may take; its failure
        names what it awaited and shows the SITL's log."""
        try:
            return await asyncio.wait_for(awaitable, self.wall(sim_s))
        except asyncio.TimeoutError:
            raise AssertionError(f"MAVSDK: {what}: no result within {self.wall(sim_s):.0f} s of wall time "
                                 f"({sim_s:g} s of simulated time)\n{self.sitl.proc.tail(30)}") from None
        except mavsdk.MavsdkError as e:
            raise AssertionError(f"MAVSDK: {what}: {e!r}\n{self.sitl.proc.tail(30)}") from None

    async def until(self, what, subscription, pred, sim_s):
        """The first update of `subscription` for which pred holds."""
        async def first():
            last = None
            async for value in subscription:
                last = value
                if pred(value):
                    return value
            return last

        return await self.bounded(f"waiting for {what}", first(), sim_s)

    async def latest(self, what, subscription, sim_s=3.0):
        return await self.until(what, subscription, lambda _: True, sim_s)


async def connected(sitl, port):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    sdk = Mavsdk(config)
    await asyncio.wait_for(sdk.add_any_connection(f"udpin://0.0.0.0:{port}"), 10)
    system = await sdk.first_autopilot(timeout_s=sitl.wall_bound(5.0))
    assert system is not None, f"MAVSDK found no autopilot on udpin://0.0.0.0:{port}\n{sitl.proc.tail(30)}"
    return Vehicle(sitl, sdk, system)


def fly(spawn, tmp_path, body, wall_s=150.0):
    """Runs body(vehicle) against `kestrel sitl --speed 4 --api 127.0.0.1:PORT`, MAVSDK on PORT."""
    port = free_port(tcp=False)
    sitl = Sitl(spawn, tmp_path, speed=SPEED, api_to=port)

    async def main():
        v = await connected(sitl, port)
        try:
            await body(v)
        finally:
            v.sdk.destroy()

    asyncio.run(asyncio.wait_for(main(), wall_s))


async def ready(v):
    await v.until("health_all_ok (is_home_position_ok and the rest)", v.telemetry.subscribe_health_all_ok(),
                  lambda ok: ok, sim_s=10.0)
    health = await v.latest("health", v.telemetry.subscribe_health())
    assert health.is_armable and health.is_global_position_ok and health.is_home_position_ok, vars(health)


async def take_off(v, height):
    await ready(v)
    await v.bounded("set COM_DISARM_PRFLT 0", v.param.set_param_float("COM_DISARM_PRFLT", 0.0))
    await v.bounded(f"set_takeoff_altitude({height})", v.action.set_takeoff_altitude(height))
    await v.bounded("arm", v.action.arm())
    await v.bounded("takeoff", v.action.takeoff())
    await v.until("in_air", v.telemetry.subscribe_in_air(), lambda air: air, sim_s=10.0)
    await v.until(f"{height - 0.3:.1f} m above home", v.telemetry.subscribe_position(),
                  lambda p: p.relative_altitude_m >= height - 0.3, sim_s=20.0)


def test_mavsdk_connects_healthy_armable_params_and_telemetry(spawn, tmp_path):
    async def body(v):
        await ready(v)
        assert await v.bounded("get_param_float MIS_TAKEOFF_ALT", v.param.get_param_float("MIS_TAKEOFF_ALT")) == 2.5
        await v.bounded("set_param_float MPC_XY_CRUISE 4", v.param.set_param_float("MPC_XY_CRUISE", 4.0))
        assert await v.bounded("get_param_float MPC_XY_CRUISE", v.param.get_param_float("MPC_XY_CRUISE")) == 4.0
        assert await v.bounded("get_param_int SYS_AUTOSTART", v.param.get_param_int("SYS_AUTOSTART")) != 0
        await v.bounded("set_param_int NAV_DLL_ACT 2", v.param.set_param_int("NAV_DLL_ACT", 2))
        assert await v.bounded("get_param_int NAV_DLL_ACT", v.param.get_param_int("NAV_DLL_ACT")) == 2
        await v.bounded("set_takeoff_altitude(7)", v.action.set_takeoff_altitude(7.0))
        assert await v.bounded("get_takeoff_altitude", v.action.get_takeoff_altitude()) == pytest.approx(7.0)
        assert await v.bounded("MIS_TAKEOFF_ALT", v.param.get_param_float("MIS_TAKEOFF_ALT")) == pytest.approx(7.0)
        position = await v.latest("position", v.telemetry.subscribe_position())
        assert abs(position.latitude_deg - 47.397742) < 1e-4 and abs(position.absolute_altitude_m - 488.0) < 2.0, vars(position)
        home = await v.latest("home", v.telemetry.subscribe_home())
        assert abs(home.latitude_deg - 47.397742) < 1e-4, vars(home)
        battery = await v.latest("battery", v.telemetry.subscribe_battery())
        assert 99.0 <= battery.remaining_percent <= 100.0 and 15.0 < battery.voltage_v < 17.0, vars(battery)
        assert await v.latest("flight_mode", v.telemetry.subscribe_flight_mode()) == FlightMode.HOLD
        assert await v.latest("in_air", v.telemetry.subscribe_in_air()) is False
        assert await v.latest("landed_state", v.telemetry.subscribe_landed_state()) == LandedState.ON_GROUND
        assert await v.latest("armed", v.telemetry.subscribe_armed()) is False

    fly(spawn, tmp_path, body)


@pytest.mark.timeout(240)
def test_mavsdk_takeoff_goto_hold_return_and_land(spawn, tmp_path):
    async def body(v):
        await take_off(v, 6.0)
        # near the top the climb may still be braking onto its target (TAKING_OFF): IN_AIR follows
        await v.until("landed_state IN_AIR after the climb", v.telemetry.subscribe_landed_state(),
                      lambda s: s == LandedState.IN_AIR, sim_s=5.0)
        home = await v.latest("home", v.telemetry.subscribe_home())
        lat, lon = offset(home.latitude_deg, home.longitude_deg, 20.0, 0.0)
        await v.bounded("goto_location 20 m north", v.action.goto_location(lat, lon, home.absolute_altitude_m + 8.0, 0.0))
        at = await v.until("within 1 m of the go-to point", v.telemetry.subscribe_position(),
                           lambda p: math.hypot(*ne_between(lat, lon, p.latitude_deg, p.longitude_deg)) < 1.0, sim_s=30.0)
        assert abs(at.relative_altitude_m - 8.0) < 0.5, at
        assert await v.latest("flight_mode", v.telemetry.subscribe_flight_mode()) == FlightMode.HOLD
        # hold mid-way back
        await v.bounded("goto_location home", v.action.goto_location(home.latitude_deg, home.longitude_deg,
                                                                     home.absolute_altitude_m + 8.0, 0.0))
        await v.until("moving over 2 m/s", v.telemetry.subscribe_velocity_ned(),
                      lambda s: math.hypot(s.north_m_s, s.east_m_s) > 2.0, sim_s=10.0)
        await v.bounded("hold", v.action.hold())
        await v.until("flight_mode HOLD", v.telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, sim_s=3.0)
        stopped = await v.until("stopped (below 0.2 m/s)", v.telemetry.subscribe_velocity_ned(),
                                lambda s: math.hypot(s.north_m_s, s.east_m_s) < 0.2, sim_s=8.0)
        assert stopped
        where = await v.latest("position", v.telemetry.subscribe_position())
        assert math.hypot(*ne_between(home.latitude_deg, home.longitude_deg, where.latitude_deg, where.longitude_deg)) > 3.0
        # return to launch, at RTL_RETURN_ALT 10
        await v.bounded("set RTL_RETURN_ALT 10", v.param.set_param_float("RTL_RETURN_ALT", 10.0))
        await v.bounded("return_to_launch", v.action.return_to_launch())
        await v.until("flight_mode RETURN_TO_LAUNCH", v.telemetry.subscribe_flight_mode(),
                      lambda m: m == FlightMode.RETURN_TO_LAUNCH, sim_s=3.0)
        await v.until("landed (ON_GROUND) after the return", v.telemetry.subscribe_landed_state(),
                      lambda s: s == LandedState.ON_GROUND, sim_s=90.0)
        back = await v.latest("position", v.telemetry.subscribe_position())
        assert math.hypot(*ne_between(home.latitude_deg, home.longitude_deg, back.latitude_deg, back.longitude_deg)) < 1.5
        await v.until("disarmed after the return", v.telemetry.subscribe_armed(), lambda a: not a, sim_s=10.0)
        # again: up, and land where it is
        await take_off(v, 3.0)
        await v.bounded("land", v.action.land())
        await v.until("flight_mode LAND", v.telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, sim_s=3.0)
        await v.until("landed_state LANDING", v.telemetry.subscribe_landed_state(), lambda s: s == LandedState.LANDING,
                      sim_s=3.0)
        await v.until("in_air False", v.telemetry.subscribe_in_air(), lambda air: not air, sim_s=30.0)
        await v.until("disarmed after landing", v.telemetry.subscribe_armed(), lambda a: not a, sim_s=10.0)

    fly(spawn, tmp_path, body, wall_s=220.0)


@pytest.mark.timeout(240)
def test_mavsdk_offboard_position_and_velocity(spawn, tmp_path):
    async def body(v):
        await take_off(v, 5.0)
        here = await v.latest("position_velocity_ned", v.telemetry.subscribe_position_velocity_ned())
        n0, e0, d0 = here.position.north_m, here.position.east_m, here.position.down_m
        # MAVSDK needs a setpoint before start(); it then streams it at 20 Hz of wall time
        await v.bounded("offboard set_position_ned (here)", v.offboard.set_position_ned(PositionNedYaw(n0, e0, d0, 0.0)))
        await v.bounded("offboard start", v.offboard.start())
        await v.until("flight_mode OFFBOARD", v.telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD,
                      sim_s=3.0)
        await v.bounded("set_position_ned 5 m north", v.offboard.set_position_ned(PositionNedYaw(n0 + 5.0, e0, d0, 0.0)))
        await v.until("within 0.3 m of 5 m north", v.telemetry.subscribe_position_velocity_ned(),
                      lambda s: abs(s.position.north_m - n0 - 5.0) < 0.3 and abs(s.position.east_m - e0) < 0.3, sim_s=10.0)
        await v.bounded("set_velocity_ned 1 m/s east", v.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 0.0)))
        # the vehicle may still be braking from the position step when it reaches 1 m/s east: one
        # wait for the whole velocity, not its first sample near 1 m/s east
        await v.until("flying east at 1 m/s, nothing north or down", v.telemetry.subscribe_position_velocity_ned(),
                      lambda s: abs(s.velocity.east_m_s - 1.0) < 0.1 and abs(s.velocity.north_m_s) < 0.2
                      and abs(s.velocity.down_m_s) < 0.2, sim_s=8.0)
        await v.bounded("offboard stop", v.offboard.stop())
        await v.until("flight_mode HOLD after offboard stop", v.telemetry.subscribe_flight_mode(),
                      lambda m: m == FlightMode.HOLD, sim_s=4.0)
        await v.bounded("land", v.action.land())
        await v.until("disarmed after landing", v.telemetry.subscribe_armed(), lambda a: not a, sim_s=40.0)

    fly(spawn, tmp_path, body, wall_s=200.0)
