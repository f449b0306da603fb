//! The generator. Every field comes from a short list of values that mean something (shrinking
//! goes toward the first) or, less often, from the hostile ones.

use kestrel::commander::FlightMode;
use mavlink::dialects::common::{MavCmd, MavFrame};
use proptest::prelude::*;
use proptest::sample::select;
use proptest::strategy::Union;

use super::*;

const WEIRD_F32: [f32; 8] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    1e38,
    -1e38,
    f32::MAX,
    f32::MIN,
    -0.0,
];
const WEIRD_I32: [i32; 4] = [i32::MAX, i32::MIN, 0, -1];

fn value(normal: &[f32]) -> BoxedStrategy<f32> {
    Union::new_weighted(vec![
        (6, select(normal.to_vec()).boxed()),
        (1, select(WEIRD_F32.to_vec()).boxed()),
    ])
    .boxed()
}

fn vec3(normal: &[f32]) -> BoxedStrategy<[f32; 3]> {
    (value(normal), value(normal), value(normal))
        .prop_map(|(a, b, c)| [a, b, c])
        .boxed()
}

/// Offsets from home, m, for positions.
const OFFSETS: [f64; 9] = [0.0, 5.0, -10.0, 20.0, -30.0, 60.0, 100.0, -150.0, 400.0];

/// x, y (degE7) near home, or INT32 extremes.
fn lat_lon_int() -> BoxedStrategy<(i32, i32)> {
    let near = (select(OFFSETS.to_vec()), select(OFFSETS.to_vec())).prop_map(|(n, e)| deg_e7(n, e));
    let weird = (select(WEIRD_I32.to_vec()), select(WEIRD_I32.to_vec()));
    Union::new_weighted(vec![(6, near.boxed()), (1, weird.boxed())]).boxed()
}

/// Latitude and longitude in degrees (COMMAND_LONG's param5/6) near home, or hostile.
fn lat_lon_deg() -> BoxedStrategy<(f32, f32)> {
    let near = (select(OFFSETS.to_vec()), select(OFFSETS.to_vec())).prop_map(|(n, e)| {
        let (x, y) = deg_e7(n, e);
        ((x as f64 * 1e-7) as f32, (y as f64 * 1e-7) as f32)
    });
    let weird = (select(WEIRD_F32.to_vec()), select(WEIRD_F32.to_vec()));
    let none = Just((f32::NAN, f32::NAN));
    Union::new_weighted(vec![
        (5, near.boxed()),
        (1, weird.boxed()),
        (1, none.boxed()),
    ])
    .boxed()
}

/// Altitudes, AMSL or above home by frame: small AMSL values (the z = 10), home's 488 m
/// and above it, heights, beyond the fence.
const ALTITUDES: [f32; 13] = [
    10.0, 498.0, 0.0, 5.0, 20.0, 478.0, 488.0, 493.0, 508.0, 540.0, 100.0, -5.0, 60.0,
];

fn frame_int() -> BoxedStrategy<MavFrame> {
    select(vec![
        MavFrame::MAV_FRAME_GLOBAL,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        MavFrame::MAV_FRAME_GLOBAL_INT,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        MavFrame::MAV_FRAME_LOCAL_NED,
    ])
    .boxed()
}

/// Every mode PX4 names (main, sub), Kestrel's and a few it does not have.
const MODES: [(f32, f32); 12] = [
    (4.0, 3.0),
    (4.0, 2.0),
    (4.0, 4.0),
    (4.0, 5.0),
    (4.0, 6.0),
    (3.0, 0.0),
    (2.0, 0.0),
    (6.0, 0.0),
    (1.0, 0.0),
    (5.0, 0.0),
    (4.0, 9.0),
    (7.0, 0.0),
];

fn command() -> BoxedStrategy<Command> {
    use MavCmd::*;
    let nan = f32::NAN;
    let arm = (value(&[1.0, 0.0]), value(&[0.0, 21196.0])).prop_map(move |(a, f)| {
        Command::long(
            MAV_CMD_COMPONENT_ARM_DISARM,
            [a, f, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    });
    let takeoff_long = value(&[nan, 10.0, 498.0, 5.0, 508.0, 30.0, 488.0, 150.0, 0.0])
        .prop_map(move |z| Command::long(MAV_CMD_NAV_TAKEOFF, [nan, 0.0, 0.0, nan, nan, nan, z]));
    let takeoff_int = (frame_int(), value(&ALTITUDES)).prop_map(move |(fr, z)| {
        Command::int(
            MAV_CMD_NAV_TAKEOFF,
            fr,
            0,
            0,
            [nan, 0.0, 0.0, nan, 0.0, 0.0, z],
        )
    });
    let land = Just(Command::long(
        MAV_CMD_NAV_LAND,
        [0.0, 0.0, 0.0, nan, nan, nan, nan],
    ));
    let rtl = Just(Command::long(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]));
    let set_mode =
        (value(&[1.0, 217.0, 0.0]), select(MODES.to_vec())).prop_map(|(base, (main, sub))| {
            Command::long(MAV_CMD_DO_SET_MODE, [base, main, sub, 0.0, 0.0, 0.0, 0.0])
        });
    let speed = value(&[-1.0, 5.0, 2.0, 15.0, 30.0, 100.0, -2.0, 0.0]);
    let flags = value(&[1.0, 0.0]);
    let yaw = value(&[nan, 0.0, 90.0, -170.0, 400.0]);
    let reposition_int = (
        frame_int(),
        lat_lon_int(),
        value(&ALTITUDES),
        speed.clone(),
        flags.clone(),
        yaw.clone(),
    )
        .prop_map(move |(fr, (x, y), z, s, fl, yw)| {
            Command::int(
                MAV_CMD_DO_REPOSITION,
                fr,
                x,
                y,
                [s, fl, 0.0, yw, 0.0, 0.0, z],
            )
        });
    // QGC's change of altitude and MAVSDK's goto: frame 0, z AMSL (small ones included)
    let reposition_global = (
        lat_lon_int(),
        value(&[10.0, 498.0, 0.0, 493.0, 508.0, 478.0, 540.0]),
    )
        .prop_map(move |((x, y), z)| {
            Command::int(
                MAV_CMD_DO_REPOSITION,
                MavFrame::MAV_FRAME_GLOBAL,
                x,
                y,
                [-1.0, 1.0, 0.0, nan, 0.0, 0.0, z],
            )
        });
    let reposition_long = (lat_lon_deg(), value(&ALTITUDES), speed, flags, yaw).prop_map(
        |((lat, lon), z, s, fl, yw)| {
            Command::long(MAV_CMD_DO_REPOSITION, [s, fl, 0.0, yw, lat, lon, z])
        },
    );
    let change_speed = (
        value(&[1.0, 0.0, 2.0, nan]),
        value(&[8.0, 1.0, 3.0, 15.0, 25.0, 100.0, -1.0, -2.0, 0.0]),
    )
        .prop_map(|(kind, s)| {
            Command::long(MAV_CMD_DO_CHANGE_SPEED, [kind, s, -1.0, 0.0, 0.0, 0.0, 0.0])
        });
    let mission_start = value(&[nan, 0.0, 1.0, 2.0, 70000.0]).prop_map(|first| {
        Command::long(MAV_CMD_MISSION_START, [first, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    });
    Union::new_weighted(vec![
        (4, arm.boxed()),
        (2, takeoff_long.boxed()),
        (1, takeoff_int.boxed()),
        (2, land.boxed()),
        (1, rtl.boxed()),
        (4, set_mode.boxed()),
        (3, reposition_int.boxed()),
        (3, reposition_global.boxed()),
        (1, reposition_long.boxed()),
        (1, change_speed.boxed()),
        (1, mission_start.boxed()),
    ])
    .boxed()
}

fn setpoint() -> BoxedStrategy<Setpoint> {
    // MAVSDK's offboard_position_ned ends at z = 0 (home's ground); below the ground too
    let position = (
        value(&[0.0, 5.0, -10.0, 30.0, 100.0]),
        value(&[0.0, 10.0, -20.0, 100.0]),
        value(&[-5.0, 0.0, -10.0, 5.0, -2.0, 1.0, -60.0]),
        value(&[0.0, 90.0, 180.0]),
    )
        .prop_map(|(x, y, z, yaw_deg)| Setpoint::Position {
            ned: [x, y, z],
            yaw_deg,
        });
    let velocity = (vec3(&[0.0, 2.0, -3.0, 8.0, 20.0, -1.0]), any::<bool>())
        .prop_map(|(ned, body)| Setpoint::Velocity { ned, body });
    let position_velocity = (vec3(&[0.0, -5.0, 5.0, 20.0]), vec3(&[0.0, 1.0, -2.0, 15.0]))
        .prop_map(|(ned, velocity)| Setpoint::PositionVelocity { ned, velocity });
    let acceleration = vec3(&[0.0, 1.0, -3.0, 8.0]).prop_map(|ned| Setpoint::Acceleration { ned });
    let global = (
        lat_lon_int(),
        value(&[10.0, 498.0, 0.0, 5.0, 60.0]),
        any::<bool>(),
    )
        .prop_map(|((x, y), alt, relative)| Setpoint::Global {
            x,
            y,
            alt,
            relative,
        });
    let attitude = (
        vec3(&[0.0, 10.0, -20.0, 45.0, 120.0]),
        value(&[0.5, 0.3, 0.7, 0.0, 1.0, 1.5]),
    )
        .prop_map(|(euler_deg, thrust)| Setpoint::Attitude { euler_deg, thrust });
    let rates = (vec3(&[0.0, 0.5, -1.0, 3.0]), value(&[0.5, 0.35, 0.8, 0.0]))
        .prop_map(|(rates, thrust)| Setpoint::Rates { rates, thrust });
    Union::new_weighted(vec![
        (5, position.boxed()),
        (3, velocity.boxed()),
        (1, position_velocity.boxed()),
        (1, acceleration.boxed()),
        (1, global.boxed()),
        (2, attitude.boxed()),
        (1, rates.boxed()),
    ])
    .boxed()
}

fn sticks() -> BoxedStrategy<Sticks> {
    let axis = select(vec![
        0,
        500,
        -1000,
        1000,
        250,
        -400,
        i16::MAX,
        i16::MIN,
        3000,
    ]);
    let throttle = select(vec![500, 0, 1000, 700, 300, i16::MAX, -1000]);
    (axis.clone(), axis.clone(), throttle, axis)
        .prop_map(|(x, y, z, r)| Sticks { x, y, z, r })
        .boxed()
}

fn plan() -> BoxedStrategy<Plan> {
    let waypoint = (
        select(vec![10.0f32, -20.0, 40.0, 0.0, 100.0]),
        select(vec![0.0f32, 15.0, -30.0, 100.0]),
        select(vec![10.0f32, 5.0, 20.0, 2.0, 60.0]),
    );
    (
        select(vec![None, Some(10.0f32), Some(5.0), Some(60.0)]),
        prop::collection::vec(waypoint, 1..=3),
        select(vec![
            MissionEnd::Land,
            MissionEnd::Return,
            MissionEnd::Nothing,
        ]),
    )
        .prop_map(|(takeoff, waypoints, end)| Plan {
            takeoff,
            waypoints,
            end,
        })
        .boxed()
}

fn act() -> BoxedStrategy<Act> {
    let rate = || select(vec![20.0, 50.0, 5.0, 2.0, 1.0]);
    let offboard =
        (setpoint(), rate(), select(vec![true, false])).prop_map(|(setpoint, rate, engage)| {
            Act::Offboard {
                setpoint,
                rate,
                engage,
            }
        });
    let manual = (
        sticks(),
        rate(),
        select(vec![
            Some(FlightMode::Position),
            Some(FlightMode::Altitude),
            None,
        ]),
    )
        .prop_map(|(sticks, rate, engage)| Act::Sticks {
            sticks,
            rate,
            engage,
        });
    let mission =
        (plan(), select(vec![true, false])).prop_map(|(plan, start)| Act::Mission { plan, start });
    Union::new_weighted(vec![
        (10, command().prop_map(Act::Command).boxed()),
        (4, offboard.boxed()),
        (1, Just(Act::StopOffboard).boxed()),
        (2, manual.boxed()),
        (1, Just(Act::StopSticks).boxed()),
        (1, mission.boxed()),
    ])
    .boxed()
}

/// Waits after a step, s: none (two commands in one period), short and long ones.
const WAITS: [f64; 10] = [0.0, 0.1, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0];

/// Random cases of 1 to `max_steps` steps.
pub fn cases(max_steps: usize) -> BoxedStrategy<Case> {
    let step = (act(), select(WAITS.to_vec())).prop_map(|(act, wait)| Step { act, wait });
    (
        select(vec![Start::Hovering, Start::Ground]),
        select(vec![Controller::Pid, Controller::Lqr]),
        select(vec![3, 2, 5, 4]),
        0u64..4,
        prop::collection::vec(step, 1..=max_steps),
    )
        .prop_map(|(start, controller, fence_action, seed, steps)| Case {
            start,
            controller,
            fence_action,
            seed,
            steps,
        })
        .boxed()
}
