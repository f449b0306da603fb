"""MAVSDK-Python 4.1 (the native binding, MAVSDK's C++ library in-process) flies Kestrel's
missions as it flies PX4's: the `mission` plugin uploads a plan of MissionItems with speeds, a
hold time, a loiter time and a takeoff, downloads it back the same, starts it, reports
mission_progress item by item and is_mission_finished at the end, returns to launch after it
(set_return_to_launch_after_mission) and clears it; a plan with a camera action and gimbal
angles (items Kestrel keeps and passes over, as PX4 without a camera does) round-trips too. The
`mission_raw` plugin round-trips raw items of every command and frame Kestrel flies, the
geofence and the rally points, and a QGroundControl plan imported by MAVSDK.

MAVSDK keeps wall time only for its protocol timeouts here (no setpoint streams), so the SITL
runs in lockstep at --speed max; every await is bounded by asyncio.wait_for, in wall time
derived from the simulated time it stands for (sitl.wall_bound)."""

import asyncio
import math
from pathlib import Path

import mavsdk
import pytest
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission import MissionItem, MissionPlan
from mavsdk.plugins.mission_raw import MissionItem as RawItem

from kestrel_tools.geodesy import ne_between, offset
from kestrel_tools.harness import Sitl, free_port
from test_mavsdk import connected, ready
from test_missions import FENCE_ITEMS, MISSION_ITEMS, RALLY_ITEMS, same

SPEED = "max"
ROOT = Path(__file__).resolve().parents[2]
NAN = float("nan")


def fly(spawn, tmp_path, body, wall_s=120.0):
    """Runs body(vehicle) against `kestrel sitl --speed max --api 127.0.0.1:PORT`, MAVSDK on
    PORT, with the mission and mission_raw plugins as vehicle.mission, vehicle.raw."""
    port = free_port(tcp=False)
    sitl = Sitl(spawn, tmp_path, speed=SPEED, api_to=port)

    async def main():
        v = await connected(sitl, port)
        v.mission = MissionAsync(v.system)
        v.raw = MissionRawAsync(v.system)
        try:
            await body(v)
        finally:
            v.sdk.destroy()

    asyncio.run(asyncio.wait_for(main(), wall_s))


def close(a, b, tol=1e-4):
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol


def same_plan_item(a, b):
    """MissionItem a (uploaded) as MAVSDK reads b (downloaded) back: positions to degE7."""
    return (close(a.latitude_deg, b.latitude_deg, 2e-7) and close(a.longitude_deg, b.longitude_deg, 2e-7)
            and close(a.relative_altitude_m, b.relative_altitude_m) and close(a.speed_m_s, b.speed_m_s)
            and a.is_fly_through == b.is_fly_through and close(a.loiter_time_s, b.loiter_time_s)
            and a.vehicle_action == b.vehicle_action and a.camera_action == b.camera_action
            and close(a.gimbal_pitch_deg, b.gimbal_pitch_deg) and close(a.gimbal_yaw_deg, b.gimbal_yaw_deg))


def raw(items, mission_type):
    """test_missions' item dicts as MAVSDK's raw MissionItems (seq in order, the first current)."""
    return [RawItem(seq, i["frame"], i["command"], int(seq == 0), 1, *map(float, i["p"]), i["x"], i["y"],
                    float(i["z"]), mission_type) for seq, i in enumerate(items)]


def as_dict(r):
    return dict(command=r.command, frame=r.frame, p=(r.param1, r.param2, r.param3, r.param4), x=r.x, y=r.y, z=r.z)


def point(home, north, east, up, **kwargs):
    lat, lon = offset(home.latitude_deg, home.longitude_deg, north, east)
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=up, **kwargs)


async def flown(v, items, progress, sim_s):
    """start_mission, then mission_progress until current == total; is_mission_finished."""
    done = asyncio.Event()

    async def watch():
        async for p in v.mission.subscribe_mission_progress():
            progress.append((p.current, p.total))
            if p.total == len(items) and p.current == p.total:
                done.set()

    watcher = asyncio.create_task(watch())
    try:
        await v.bounded("start_mission", v.mission.start_mission())
        await v.bounded("mission_progress current == total (the plan flown)", done.wait(), sim_s=sim_s)
    finally:
        watcher.cancel()
    assert await v.bounded("is_mission_finished", v.mission.is_mission_finished())
    currents = [c for c, t in progress if t == len(items)]
    assert currents == sorted(currents) and set(range(len(items) + 1)) <= set(currents), progress


async def round_trip(v, items):
    await v.bounded("upload_mission", v.mission.upload_mission(MissionPlan(items)), sim_s=10.0)
    back = (await v.bounded("download_mission", v.mission.download_mission(), sim_s=10.0)).mission_items
    assert len(back) == len(items), [str(i) for i in back]
    for a, b in zip(items, back):
        assert same_plan_item(a, b), f"uploaded {a}\ndownloaded {b}"


@pytest.mark.timeout(180)
def test_mavsdk_mission_uploads_flies_reports_progress_finishes_returns_and_clears(spawn, tmp_path):
    progress, back_home = [], []

    async def body(v):
        await ready(v)
        await v.bounded("set COM_DISARM_PRFLT 0", v.param.set_param_float("COM_DISARM_PRFLT", 0.0))
        await v.bounded("set RTL_RETURN_ALT 6", v.param.set_param_float("RTL_RETURN_ALT", 6.0))
        await v.bounded("set RTL_DESCEND_ALT 4", v.param.set_param_float("RTL_DESCEND_ALT", 4.0))
        home = await v.latest("home", v.telemetry.subscribe_home())
        # MAVSDK's example mission: no takeoff item (from the ground Kestrel climbs to the first
        # waypoint first, as PX4 does), waypoints flown through and held at (0.5 s), a speed on
        # each (the last MAVLink item is a DO_CHANGE_SPEED), a loiter (NAV_DELAY)
        items = [
            point(home, 0.0, 0.0, 6.0, is_fly_through=False, acceptance_radius_m=1.0, speed_m_s=8.0),
            point(home, 15.0, 0.0, 6.0, speed_m_s=6.0, is_fly_through=True, acceptance_radius_m=2.0),
            point(home, 15.0, 10.0, 6.0, speed_m_s=4.0, is_fly_through=False, acceptance_radius_m=1.0,
                  loiter_time_s=1.0),
            point(home, 0.0, 0.0, 6.0, speed_m_s=5.0, is_fly_through=False, acceptance_radius_m=1.0),
        ]
        await round_trip(v, items)
        assert not await v.bounded("get_return_to_launch_after_mission", v.mission.get_return_to_launch_after_mission())
        assert not await v.bounded("is_mission_finished before the start", v.mission.is_mission_finished())
        await v.bounded("arm", v.action.arm())
        # up 6 m, then about 45 m at 4-8 m/s, holds of 0.5 s, a 1 s loiter
        await flown(v, items, progress, sim_s=60.0)
        assert await v.latest("armed", v.telemetry.subscribe_armed()), "still flying after the plan"

        # again in the air, returning to launch after it (an RTL item MAVSDK appends)
        await v.bounded("set_return_to_launch_after_mission(True)", v.mission.set_return_to_launch_after_mission(True))
        short = [point(home, 0.0, 10.0, 6.0, speed_m_s=5.0, is_fly_through=False, acceptance_radius_m=1.0)]
        await round_trip(v, short)
        assert await v.bounded("get_return_to_launch_after_mission", v.mission.get_return_to_launch_after_mission())
        await flown(v, short, back_home, sim_s=30.0)
        await v.until("landed and disarmed after the return", v.telemetry.subscribe_armed(), lambda a: not a,
                      sim_s=40.0)
        here = await v.latest("position", v.telemetry.subscribe_position())
        assert math.hypot(*ne_between(home.latitude_deg, home.longitude_deg, here.latitude_deg,
                                      here.longitude_deg)) < 1.5, vars(here)
        await v.bounded("clear_mission", v.mission.clear_mission())
        assert await v.bounded("download_mission (mission_raw) after the clear", v.raw.download_mission()) == []

    fly(spawn, tmp_path, body, wall_s=160.0)
    print("mission_progress (current, total):", progress, "then", back_home)


@pytest.mark.timeout(150)
def test_mavsdk_mission_raw_round_trips_every_item_frame_and_list_and_a_qgc_plan(spawn, tmp_path):
    async def body(v):
        await ready(v)
        home = await v.latest("home", v.telemetry.subscribe_home())
        # a takeoff, a landing, a camera action and gimbal angles: MAVSDK writes NAV_TAKEOFF,
        # NAV_LAND, IMAGE_START_CAPTURE and DO_MOUNT_CONTROL (no gimbal manager answers), which
        # Kestrel keeps as PX4 does
        shots = [point(home, 0.0, 0.0, 8.0, vehicle_action=MissionItem.VehicleAction.TAKEOFF, acceptance_radius_m=1.0,
                       is_fly_through=False),
                 point(home, 10.0, 0.0, 8.0, is_fly_through=True, gimbal_pitch_deg=-45.0, gimbal_yaw_deg=0.0,
                       camera_action=MissionItem.CameraAction.TAKE_PHOTO),
                 point(home, 10.0, 10.0, 8.0, is_fly_through=False, camera_action=MissionItem.CameraAction.START_VIDEO),
                 point(home, 0.0, 10.0, 8.0, is_fly_through=False, camera_action=MissionItem.CameraAction.STOP_VIDEO),
                 point(home, 0.0, 0.0, 8.0, is_fly_through=False, vehicle_action=MissionItem.VehicleAction.LAND)]
        await round_trip(v, shots)

        # every command and frame Kestrel flies, as raw items
        for name, upload, download, items, kind in [
                ("mission", v.raw.upload_mission, v.raw.download_mission, MISSION_ITEMS, 0),
                ("geofence", v.raw.upload_geofence, v.raw.download_geofence, FENCE_ITEMS, 1),
                ("rally points", v.raw.upload_rally_points, v.raw.download_rallypoints, RALLY_ITEMS, 2)]:
            await v.bounded(f"upload {name}", upload(raw(items, kind)), sim_s=10.0)
            got = await v.bounded(f"download {name}", download(), sim_s=10.0)
            assert len(got) == len(items), (name, [vars(g) for g in got])
            for a, b in zip(items, got):
                assert same(a, as_dict(b)) and b.mission_type == kind, (name, a, vars(b))

        # a QGroundControl plan as MAVSDK imports it: its mission, fence and rally points
        plan = ROOT / "tools" / "missions" / "fenced.plan"
        imported = await v.bounded(f"import_qgroundcontrol_mission({plan.name})",
                                   v.raw.import_qgroundcontrol_mission(str(plan)))
        assert imported.mission_items, "the plan has a mission"
        lists = [("mission", v.raw.upload_mission, v.raw.download_mission, imported.mission_items),
                 ("geofence", v.raw.upload_geofence, v.raw.download_geofence, imported.geofence_items),
                 ("rally points", v.raw.upload_rally_points, v.raw.download_rallypoints, imported.rally_items)]
        for name, upload, download, items in lists:
            if not items:
                continue
            await v.bounded(f"upload imported {name}", upload(items), sim_s=10.0)
            got = await v.bounded(f"download imported {name}", download(), sim_s=10.0)
            assert len(got) == len(items), (name, [vars(g) for g in got])
            for a, b in zip(items, got):
                assert same(as_dict(a), as_dict(b)) and a.mission_type == b.mission_type, (name, vars(a), vars(b))
        assert len(imported.geofence_items) == 4 and len(imported.rally_items) == 1, "fenced.plan's fence and rally point"

        await v.bounded("clear_mission (mission_raw)", v.raw.clear_mission())
        assert await v.bounded("download_mission after the clear", v.raw.download_mission()) == []
        # the fence stays
        assert len(await v.bounded("download_geofence after the mission's clear", v.raw.download_geofence())) == \
            len(imported.geofence_items)

    fly(spawn, tmp_path, body, wall_s=130.0)
