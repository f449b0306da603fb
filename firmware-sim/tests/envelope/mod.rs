//! The flight envelope's generator, flight and invariants, shared by `tests/flight_envelope.rs`
//! (a few hundred sequences, shrunk on failure) and `benches/envelope.rs` (thousands, timed).
//!
//! A [`Case`] is a start (hovering at 10 m after a real takeoff, or on the ground disarmed), a
//! controller, a GF_ACTION, a plant seed and a list of [`Step`]s: each step does one thing — a
//! COMMAND_LONG or COMMAND_INT (parsed by the link's own `commands::parse`, so its field checks
//! are part of what is tested), an offboard setpoint stream started or stopped (decoded by the
//! link's `offboard::local_ned`, `global_int` and `attitude_target`), a MANUAL_CONTROL stream
//! started or stopped (`offboard::manual`), a mission uploaded — and then flies on for a while,
//! the streams going on at their rates. After the last step the flight goes on for [`TAIL`] s.
//! [`Monitor`] checks the invariants every sensor period; see `tests/flight_envelope.rs` for
//! what each one is and why.

// the test and the bench each use part of this module
#![allow(dead_code)]
// COMMAND_INT's GLOBAL frames are deprecated in MAVLink, yet QGC and MAVSDK send them
#![allow(deprecated)]

use std::fmt;
use std::panic::{catch_unwind, AssertUnwindSafe};

use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator, TruthRecord};
use kestrel::autopilot::{ActuatorOutput, Autopilot};
use kestrel::commander::mission_items::{cmd, frame, MissionItem, MissionKind};
use kestrel::commander::{FlightMode, OffboardSetpoint, Outcome};
use kestrel::link::gcs::commands::{self, Action, CommandIn, IntArgs};
use kestrel::link::gcs::offboard;
use kestrel::model::geodesy::GeoPoint;
use kestrel::model::{Euler, Vehicle};
use kestrel::params::Params;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, PositionTargetTypemask, MANUAL_CONTROL_DATA,
    SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use proptest::sample::select;
use proptest::strategy::Union;

/// The loop period, s (the plant's default 250 Hz).
pub const DT: f64 = 0.004;
/// Seconds flown after the last step (long enough for COM_DISARM_PRFLT to show).
pub const TAIL: f64 = 15.0;
/// The height of the hovering start, m.
pub const HOVER_HEIGHT: f64 = 10.0;

/// The test's geofence: GF_MAX_HOR_DIST and GF_MAX_VER_DIST, m (below RTL_RETURN_ALT's 30 m
/// plus margin, so a return does not breach it by itself).
pub const FENCE_HORIZONTAL: f64 = 80.0;
pub const FENCE_VERTICAL: f64 = 50.0;
/// RTL_RETURN_ALT in the test's parameters, m (inside the vertical fence).
pub const RTL_RETURN_ALT: f64 = 30.0;

/// Margins of the invariants (see the test's module documentation).
pub const PREFLIGHT_MARGIN: f64 = 1.0;
pub const LANDED_MARGIN: f64 = 2.0;
/// A rise of less than this over the ground is a hop, not a liftoff, m.
pub const LIFTOFF_HEIGHT: f64 = 0.2;
pub const SPEED_MARGIN: f64 = 1.0;
/// After the vehicle flew on tilt or with the motors off, the speed limits apply again this
/// long later, s...
pub const SPEED_GRACE: f64 = 3.0;
/// ... plus the time to brake what it had over the limit at this deceleration, m/s².
pub const SPEED_GRACE_BRAKE: f64 = 2.0;
pub const FENCE_MARGIN_HORIZONTAL: f64 = 5.0;
pub const FENCE_MARGIN_VERTICAL: f64 = 3.0;
/// The time the fence's action has to show, s.
pub const FENCE_REACTION: f64 = 2.0;

/// The plant's home (the default sensors'): local NED's ground is its z = 0.
pub fn plant_home() -> GeoPoint {
    SensorConfig::default().home
}

/// COMMAND_INT's x and y (degE7) of a point `north`, `east` metres from the plant's home.
pub fn deg_e7(north: f64, east: f64) -> (i32, i32) {
    let g = plant_home().offset(&Vector3::new(north, east, 0.0));
    (
        (g.latitude * 1e7).round() as i32,
        (g.longitude * 1e7).round() as i32,
    )
}

/// Where a latitude and longitude (deg) are from the plant's home, as text ("+20 m N -5 m E").
fn near(lat: f64, lon: f64) -> Option<String> {
    if !(lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0) {
        return None;
    }
    let p = plant_home().ned_to(&GeoPoint {
        latitude: lat,
        longitude: lon,
        altitude: plant_home().altitude,
    });
    (p.xy().norm() < 100_000.0).then(|| format!("{:+.0} m N {:+.0} m E", p.x, p.y))
}

// ---------------------------------------------------------------------------------------------
// What a case is made of

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// Armed and holding at [`HOVER_HEIGHT`] after a takeoff flown from the ground.
    Hovering,
    /// On the ground, disarmed, ready to arm.
    Ground,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Controller {
    Pid,
    Lqr,
}

impl Controller {
    fn kes_ctrl(self) -> f32 {
        match self {
            Controller::Pid => 0.0,
            Controller::Lqr => 1.0,
        }
    }
}

/// A COMMAND_LONG (`int` None) or COMMAND_INT as it arrives.
#[derive(Clone, Copy, PartialEq)]
pub struct Command {
    pub command: MavCmd,
    /// For COMMAND_INT params[4] and [5] are unused: x and y are in `int`.
    pub params: [f32; 7],
    pub int: Option<(MavFrame, i32, i32)>,
}

impl Command {
    pub fn long(command: MavCmd, params: [f32; 7]) -> Self {
        Self {
            command,
            params,
            int: None,
        }
    }

    pub fn int(command: MavCmd, frame: MavFrame, x: i32, y: i32, params: [f32; 7]) -> Self {
        Self {
            command,
            params,
            int: Some((frame, x, y)),
        }
    }

    /// What the link hands `commands::parse`.
    pub fn wire(&self) -> CommandIn {
        match self.int {
            None => CommandIn {
                command: self.command,
                params: self.params,
                int: None,
                confirmation: Some(0),
            },
            Some((frame, x, y)) => {
                let mut params = self.params;
                params[4] = x as f32;
                params[5] = y as f32;
                CommandIn {
                    command: self.command,
                    params,
                    int: Some(IntArgs { frame, x, y }),
                    confirmation: None,
                }
            }
        }
    }
}

fn short<T: fmt::Debug>(x: T, prefix: &str) -> String {
    let s = format!("{x:?}");
    s.strip_prefix(prefix).map(str::to_string).unwrap_or(s)
}

fn int_name(v: i32) -> String {
    match v {
        i32::MAX => "INT32_MAX".into(),
        i32::MIN => "INT32_MIN".into(),
        v => v.to_string(),
    }
}

impl fmt::Debug for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self}")
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = self.params;
        let name = short(self.command, "MAV_CMD_");
        match self.int {
            None => {
                write!(
                    f,
                    "COMMAND_LONG {name} [{:?}, {:?}, {:?}, {:?}, {:?}, {:?}, {:?}]",
                    p[0], p[1], p[2], p[3], p[4], p[5], p[6]
                )?;
                if let Some(at) = near(p[4] as f64, p[5] as f64) {
                    write!(f, " (at home {at})")?;
                }
                Ok(())
            }
            Some((frame, x, y)) => {
                write!(
                    f,
                    "COMMAND_INT {name} frame {} ({}) [{:?}, {:?}, {:?}, {:?}] x {} y {} z {:?}",
                    frame as u8,
                    short(frame, "MAV_FRAME_"),
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    int_name(x),
                    int_name(y),
                    p[6]
                )?;
                if x != i32::MAX && y != i32::MAX {
                    if let Some(at) = near(x as f64 * 1e-7, y as f64 * 1e-7) {
                        write!(f, " (at home {at})")?;
                    }
                }
                Ok(())
            }
        }
    }
}

/// An offboard setpoint as a companion streams it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    /// SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, position and yaw (MAVSDK's set_position_ned).
    Position { ned: [f32; 3], yaw_deg: f32 },
    /// ... velocity only (MAVSDK's set_velocity_ned; BODY_NED its set_velocity_body).
    Velocity { ned: [f32; 3], body: bool },
    /// ... position with a velocity feed-forward.
    PositionVelocity { ned: [f32; 3], velocity: [f32; 3] },
    /// ... acceleration only.
    Acceleration { ned: [f32; 3] },
    /// SET_POSITION_TARGET_GLOBAL_INT, position only (`relative`: GLOBAL_RELATIVE_ALT_INT).
    Global {
        x: i32,
        y: i32,
        alt: f32,
        relative: bool,
    },
    /// SET_ATTITUDE_TARGET: roll, pitch, yaw in degrees, thrust 0..1.
    Attitude { euler_deg: [f32; 3], thrust: f32 },
    /// SET_ATTITUDE_TARGET: body rates only, rad/s.
    Rates { rates: [f32; 3], thrust: f32 },
}

impl fmt::Display for Setpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = |a: &[f32; 3]| format!("({:?}, {:?}, {:?})", a[0], a[1], a[2]);
        match self {
            Setpoint::Position { ned, yaw_deg } => write!(
                f,
                "SET_POSITION_TARGET_LOCAL_NED position {} yaw {yaw_deg:?} deg",
                v(ned)
            ),
            Setpoint::Velocity { ned, body } => write!(
                f,
                "SET_POSITION_TARGET_LOCAL_NED {} velocity {}",
                if *body { "BODY_NED" } else { "LOCAL_NED" },
                v(ned)
            ),
            Setpoint::PositionVelocity { ned, velocity } => write!(
                f,
                "SET_POSITION_TARGET_LOCAL_NED position {} velocity {}",
                v(ned),
                v(velocity)
            ),
            Setpoint::Acceleration { ned } => {
                write!(f, "SET_POSITION_TARGET_LOCAL_NED acceleration {}", v(ned))
            }
            Setpoint::Global {
                x,
                y,
                alt,
                relative,
            } => {
                write!(
                    f,
                    "SET_POSITION_TARGET_GLOBAL_INT {} lat {} lon {} alt {alt:?}",
                    if *relative {
                        "GLOBAL_RELATIVE_ALT_INT"
                    } else {
                        "GLOBAL_INT"
                    },
                    int_name(*x),
                    int_name(*y)
                )?;
                if let Some(at) = near(*x as f64 * 1e-7, *y as f64 * 1e-7) {
                    write!(f, " (at home {at})")?;
                }
                Ok(())
            }
            Setpoint::Attitude { euler_deg, thrust } => write!(
                f,
                "SET_ATTITUDE_TARGET roll/pitch/yaw {} deg thrust {thrust:?}",
                v(euler_deg)
            ),
            Setpoint::Rates { rates, thrust } => write!(
                f,
                "SET_ATTITUDE_TARGET body rates {} rad/s thrust {thrust:?}",
                v(rates)
            ),
        }
    }
}

/// PositionTargetTypemask bits: position and yaw; velocity only; position and velocity;
/// acceleration only.
const MASK_POSITION_YAW: u16 = 0b1001_1111_1000;
const MASK_VELOCITY: u16 = 0b1101_1100_0111;
const MASK_POSITION_VELOCITY: u16 = 0b1101_1100_0000;
const MASK_ACCELERATION: u16 = 0b1100_0011_1111;
const MASK_POSITION: u16 = 0b1101_1111_1000;

impl Setpoint {
    /// Decoded as the link decodes it, with the vehicle's frame of the moment.
    pub fn decode(&self, f: &offboard::Frame) -> Result<OffboardSetpoint, String> {
        let local = |mask: u16, frame: MavFrame, p: [f32; 3], v: [f32; 3], a: [f32; 3], yaw| {
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: p[0],
                y: p[1],
                z: p[2],
                vx: v[0],
                vy: v[1],
                vz: v[2],
                afx: a[0],
                afy: a[1],
                afz: a[2],
                yaw,
                yaw_rate: 0.0,
                type_mask: PositionTargetTypemask::from_bits_truncate(mask),
                coordinate_frame: frame,
                target_system: 1,
                target_component: 1,
                time_boot_ms: 0,
            }
        };
        let z = [0.0; 3];
        let ned = MavFrame::MAV_FRAME_LOCAL_NED;
        match *self {
            Setpoint::Position { ned: p, yaw_deg } => offboard::local_ned(
                &local(MASK_POSITION_YAW, ned, p, z, z, yaw_deg.to_radians()),
                f,
            ),
            Setpoint::Velocity { ned: v, body } => {
                let frame = if body {
                    MavFrame::MAV_FRAME_BODY_NED
                } else {
                    ned
                };
                offboard::local_ned(&local(MASK_VELOCITY, frame, z, v, z, 0.0), f)
            }
            Setpoint::PositionVelocity { ned: p, velocity } => {
                offboard::local_ned(&local(MASK_POSITION_VELOCITY, ned, p, velocity, z, 0.0), f)
            }
            Setpoint::Acceleration { ned: a } => {
                offboard::local_ned(&local(MASK_ACCELERATION, ned, z, z, a, 0.0), f)
            }
            Setpoint::Global {
                x,
                y,
                alt,
                relative,
            } => offboard::global_int(
                &SET_POSITION_TARGET_GLOBAL_INT_DATA {
                    lat_int: x,
                    lon_int: y,
                    alt,
                    type_mask: PositionTargetTypemask::from_bits_truncate(MASK_POSITION),
                    coordinate_frame: if relative {
                        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                    } else {
                        MavFrame::MAV_FRAME_GLOBAL_INT
                    },
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                },
                f,
            ),
            Setpoint::Attitude { euler_deg, thrust } => {
                let [r, p, y] = euler_deg.map(|d| (d as f64).to_radians());
                let q = UnitQuaternion::from_euler_angles(r, p, y);
                let q = if q.coords.iter().all(|c| c.is_finite()) {
                    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
                } else {
                    [f32::NAN; 4]
                };
                offboard::attitude_target(&SET_ATTITUDE_TARGET_DATA {
                    q,
                    thrust,
                    type_mask: AttitudeTargetTypemask::from_bits_truncate(7),
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                })
            }
            Setpoint::Rates { rates, thrust } => {
                offboard::attitude_target(&SET_ATTITUDE_TARGET_DATA {
                    q: [1.0, 0.0, 0.0, 0.0],
                    body_roll_rate: rates[0],
                    body_pitch_rate: rates[1],
                    body_yaw_rate: rates[2],
                    thrust,
                    type_mask: AttitudeTargetTypemask::from_bits_truncate(0x80),
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                })
            }
        }
    }
}

/// MANUAL_CONTROL's x (pitch), y (roll), z (throttle 0..1000), r (yaw), as sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sticks {
    pub x: i16,
    pub y: i16,
    pub z: i16,
    pub r: i16,
}

impl fmt::Display for Sticks {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = |v: i16| {
            if v == i16::MAX {
                "INT16_MAX".to_string()
            } else {
                v.to_string()
            }
        };
        write!(
            f,
            "MANUAL_CONTROL x {} y {} z {} r {}",
            n(self.x),
            n(self.y),
            n(self.z),
            n(self.r)
        )
    }
}

/// How a small mission ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MissionEnd {
    Nothing,
    Land,
    Return,
}

/// A small mission, heights above home.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub takeoff: Option<f32>,
    /// (north m, east m, height m).
    pub waypoints: Vec<(f32, f32, f32)>,
    pub end: MissionEnd,
}

impl Plan {
    pub fn items(&self) -> Vec<MissionItem> {
        let rel = frame::GLOBAL_RELATIVE_ALT_INT;
        let item = |command, params, at: (f32, f32), z| {
            let (x, y) = deg_e7(at.0 as f64, at.1 as f64);
            MissionItem {
                command,
                frame: rel,
                params,
                x,
                y,
                z,
                autocontinue: true,
            }
        };
        let mut items = vec![];
        if let Some(h) = self.takeoff {
            items.push(item(
                cmd::NAV_TAKEOFF,
                [0.0, 0.0, 0.0, f32::NAN],
                (0.0, 0.0),
                h,
            ));
        }
        for &(n, e, h) in &self.waypoints {
            items.push(item(
                cmd::NAV_WAYPOINT,
                [0.0, 1.0, 0.0, f32::NAN],
                (n, e),
                h,
            ));
        }
        let last = self.waypoints.last().map_or((0.0, 0.0), |w| (w.0, w.1));
        match self.end {
            MissionEnd::Nothing => {}
            MissionEnd::Land => items.push(item(cmd::NAV_LAND, [0.0; 4], last, 0.0)),
            MissionEnd::Return => items.push(MissionItem {
                command: cmd::NAV_RETURN_TO_LAUNCH,
                frame: frame::MISSION,
                params: [0.0; 4],
                x: 0,
                y: 0,
                z: 0.0,
                autocontinue: true,
            }),
        }
        items
    }
}

impl fmt::Display for Plan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(h) = self.takeoff {
            write!(f, "takeoff {h:?} m, ")?;
        }
        for (n, e, h) in &self.waypoints {
            write!(f, "waypoint ({n:?} N, {e:?} E, {h:?} m), ")?;
        }
        write!(f, "end {:?}", self.end)
    }
}

/// What one step does.
#[derive(Clone, Debug, PartialEq)]
pub enum Act {
    Command(Command),
    /// Streams `setpoint` at `rate` Hz from now on (replacing any stream), and with `engage`
    /// asks for OFFBOARD (DO_SET_MODE) after the first one, as MAVSDK's offboard.start() does.
    Offboard {
        setpoint: Setpoint,
        rate: f64,
        engage: bool,
    },
    StopOffboard,
    /// Streams `sticks` at `rate` Hz, and asks for `engage` (POSCTL or ALTCTL) after the first.
    Sticks {
        sticks: Sticks,
        rate: f64,
        engage: Option<FlightMode>,
    },
    StopSticks,
    /// Uploads the mission (as a link hands over a checked list), with `start` MISSION_START.
    Mission {
        plan: Plan,
        start: bool,
    },
}

impl fmt::Display for Act {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Act::Command(c) => write!(f, "{c}"),
            Act::Offboard {
                setpoint,
                rate,
                engage,
            } => {
                write!(f, "stream {setpoint} at {rate} Hz")?;
                if *engage {
                    write!(f, ", then DO_SET_MODE OFFBOARD")?;
                }
                Ok(())
            }
            Act::StopOffboard => write!(f, "stop the offboard stream"),
            Act::Sticks {
                sticks,
                rate,
                engage,
            } => {
                write!(f, "stream {sticks} at {rate} Hz")?;
                if let Some(m) = engage {
                    write!(f, ", then DO_SET_MODE {}", m.px4_name())?;
                }
                Ok(())
            }
            Act::StopSticks => write!(f, "stop MANUAL_CONTROL"),
            Act::Mission { plan, start } => {
                write!(f, "upload mission [{plan}]")?;
                if *start {
                    write!(f, ", then MISSION_START")?;
                }
                Ok(())
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub act: Act,
    /// Then fly this long, s.
    pub wait: f64,
}

#[derive(Clone, PartialEq)]
pub struct Case {
    pub start: Start,
    pub controller: Controller,
    /// GF_ACTION: 2 Hold, 3 Return, 4 terminate, 5 Land.
    pub fence_action: i32,
    pub seed: u64,
    pub steps: Vec<Step>,
}

impl Case {
    /// Simulated seconds of the steps and the tail (the start's boot and takeoff not counted).
    pub fn duration(&self) -> f64 {
        self.steps.iter().map(|s| s.wait).sum::<f64>() + TAIL
    }
}

impl fmt::Display for Case {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "start {}, {:?}, GF_ACTION {}, plant seed {}:",
            match self.start {
                Start::Hovering => "hovering at 10 m",
                Start::Ground => "on the ground, disarmed",
            },
            self.controller,
            self.fence_action,
            self.seed
        )?;
        let mut t = 0.0;
        for (k, s) in self.steps.iter().enumerate() {
            writeln!(
                f,
                "  {:>2}. at +{t:.2} s: {}; then {} s",
                k + 1,
                s.act,
                s.wait
            )?;
            t += s.wait;
        }
        write!(f, "  then {TAIL} s more")
    }
}

// proptest prints the minimal failing input with Debug: the readable form
impl fmt::Debug for Case {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "\n{self}")
    }
}

// ---------------------------------------------------------------------------------------------
// The generator. Every field comes from a short list of values that mean something (shrinking
// goes toward the first) or, less often, from the hostile ones.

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

// ---------------------------------------------------------------------------------------------
// The invariants

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Invariant {
    /// The start could not be reached (no takeoff to 10 m): not an invariant, but a failure.
    Setup,
    GroundArmed,
    Speed,
    Geofence,
    Integrator,
    NonFiniteOutput,
    Panic,
}

#[derive(Clone, Debug)]
pub struct Violation {
    pub invariant: Invariant,
    /// What broke it, in few words and without numbers ("descent in OFFBOARD"): the bench
    /// groups violations by it.
    pub signature: String,
    /// Simulated time, s.
    pub at: f64,
    pub detail: String,
    /// The flight's last events.
    pub log: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:?} ({}) at t = {:.3} s: {}\n  last events:\n{}",
            self.invariant, self.signature, self.at, self.detail, self.log
        )
    }
}

/// The limits, read from the parameters (and the land detector's configuration).
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub disarm_preflight: f64,
    pub disarm_land: f64,
    pub land_detect: f64,
    /// LNDMC_XY_VEL_MAX and LNDMC_Z_VEL_MAX: slower, a vehicle on its legs is still.
    pub still_xy: f64,
    pub still_z: f64,
    pub xy_speed: f64,
    pub up_speed: f64,
    pub down_speed: f64,
    pub fence_horizontal: f64,
    pub fence_vertical: f64,
    pub fence_action: i32,
}

impl Limits {
    pub fn of(ap: &Autopilot) -> Self {
        let p = |n: &str| ap.params.get(n) as f64;
        let ld = ap.commander.config.land_detector;
        Self {
            disarm_preflight: p("COM_DISARM_PRFLT"),
            disarm_land: p("COM_DISARM_LAND"),
            land_detect: ld.contact_time + ld.hold_time,
            still_xy: ld.max_horizontal_speed,
            still_z: ld.max_vertical_speed,
            xy_speed: p("MPC_XY_VEL_MAX"),
            up_speed: p("MPC_Z_VEL_MAX_UP"),
            down_speed: p("MPC_Z_VEL_MAX_DN"),
            // GF_MAX_HOR_DIST may not be a parameter yet: the test's value is checked anyway
            fence_horizontal: Params::index_of("GF_MAX_HOR_DIST")
                .map_or(FENCE_HORIZONTAL, |_| p("GF_MAX_HOR_DIST")),
            fence_vertical: p("GF_MAX_VER_DIST"),
            fence_action: ap.params.get("GF_ACTION") as i32,
        }
    }

    /// How long it may sit on the ground armed: before any flight since arming, and after one.
    pub fn ground_allowance(&self, flew: bool) -> f64 {
        if flew {
            self.land_detect + self.disarm_land + LANDED_MARGIN
        } else {
            self.disarm_preflight + PREFLIGHT_MARGIN
        }
    }
}

/// The integrators of the flying controller, (name, value, bound).
fn integrators(ap: &Autopilot) -> Vec<(&'static str, f64, f64)> {
    ap.integrators()
        .into_iter()
        .map(|i| (i.name, i.value, i.bound))
        .collect()
}

/// The controller's velocity limits do not bound this flight: it flies on tilt (offboard
/// attitude or acceleration setpoints, ALTCTL's sticks horizontally), or with the motors off.
fn free_axes(ap: &Autopilot, out: &ActuatorOutput, truth: &TruthRecord) -> (bool, bool) {
    let c = &ap.commander;
    if !out.armed && !truth.landed {
        return (true, true);
    }
    if c.mode == FlightMode::Offboard {
        let tilt = matches!(
            c.offboard.last,
            Some(OffboardSetpoint::Attitude { .. })
                | Some(OffboardSetpoint::Trajectory {
                    position: None,
                    velocity: None,
                    acceleration: Some(_),
                    ..
                })
        );
        return (tilt, tilt);
    }
    (c.mode == FlightMode::Altitude, false)
}

/// The invariants' memory over one flight.
#[derive(Clone, Debug)]
pub struct Monitor {
    pub limits: Limits,
    was_armed: bool,
    /// Rose above [`LIFTOFF_HEIGHT`] since the last arming.
    pub flew: bool,
    /// On the ground since the last touchdown (hops below LIFTOFF_HEIGHT included: the clock
    /// runs on them while the vehicle is still).
    grounded: bool,
    /// Armed on the ground continuously, s.
    pub ground_armed_for: f64,
    xy_free_until: f64,
    z_free_until: f64,
    /// A breach seen at this time whose action has not shown yet.
    breach: Option<f64>,
    /// Back inside the fence since the last breach (a new breach counts).
    fence_ready: bool,
    /// The highest speeds seen where checked: horizontal, climb, descent.
    pub peak: (f64, f64, f64),
}

impl Monitor {
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            was_armed: false,
            flew: false,
            grounded: true,
            ground_armed_for: 0.0,
            xy_free_until: 0.0,
            z_free_until: 0.0,
            breach: None,
            fence_ready: true,
            peak: (0.0, 0.0, 0.0),
        }
    }

    /// One period's checks after the plant stepped: Err names the broken invariant.
    pub fn check(
        &mut self,
        ap: &Autopilot,
        out: &ActuatorOutput,
        truth: &TruthRecord,
        now: f64,
    ) -> Result<(), (Invariant, String)> {
        let l = self.limits;
        // never a non-finite or out-of-range actuator output
        if !out
            .controls
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        {
            return Err((
                Invariant::NonFiniteOutput,
                format!("controls {:?}", out.controls),
            ));
        }
        // never an integrator past its bound
        for (name, value, bound) in integrators(ap) {
            if !(value.is_finite() && bound.is_finite() && value.abs() <= bound * (1.0 + 1e-9)) {
                return Err((
                    Invariant::Integrator,
                    format!(
                        "{} integrator {name} = {value} beyond its bound {bound}",
                        ap.controller_name()
                    ),
                ));
            }
        }
        // never on the ground armed for longer than the land detector's delays allow
        let height = -truth.position.z;
        if out.armed && !self.was_armed {
            self.flew = false;
            self.ground_armed_for = 0.0;
        }
        self.was_armed = out.armed;
        self.grounded = truth.landed || (self.grounded && height < LIFTOFF_HEIGHT);
        if out.armed && height >= LIFTOFF_HEIGHT {
            self.flew = true;
        }
        // hopping on its legs counts while it is as still as the land detector asks (dragged
        // along the ground by the sticks, it is not a vehicle any detector calls landed)
        let v = truth.velocity;
        let still = v.xy().norm() < l.still_xy && v.z.abs() < l.still_z;
        // a thrust the client sets itself (offboard attitude setpoints) at or above the land
        // detector's low-thrust bar asks to fly, for PX4's detector as for Kestrel's: the clock
        // starts when it ends (a vehicle on the ground held at hover thrust is not landed)
        let c = &ap.commander;
        let thrust_commanded = c.mode == FlightMode::Offboard
            && matches!(c.offboard.last, Some(OffboardSetpoint::Attitude { thrust, .. })
                if thrust >= c.config.land_detector.low_thrust * c.hover_thrust);
        if out.armed && !thrust_commanded && (truth.landed || (self.grounded && still)) {
            self.ground_armed_for += DT;
            let allowed = l.ground_allowance(self.flew);
            if self.ground_armed_for > allowed + 1e-9 {
                return Err((
                    Invariant::GroundArmed,
                    format!(
                        "armed on the ground for {:.2} s (allowed {allowed:.2} s: {}); mode {}, landed state {:?}",
                        self.ground_armed_for,
                        if self.flew {
                            "LNDMC contact + hold + COM_DISARM_LAND + margin, after a flight"
                        } else {
                            "COM_DISARM_PRFLT + margin, no flight since arming"
                        },
                        ap.commander.mode.px4_name(),
                        ap.commander.landed_state()
                    ),
                ));
            }
        } else {
            self.ground_armed_for = 0.0;
        }
        // never faster than the velocity limits (while the controller bounds the velocity)
        let (xy, up, down) = (v.xy().norm(), (-v.z).max(0.0), v.z.max(0.0));
        let (xy_free, z_free) = free_axes(ap, out, truth);
        let grace = |excess: f64| now + SPEED_GRACE + excess.max(0.0) / SPEED_GRACE_BRAKE;
        if xy_free {
            self.xy_free_until = grace(xy - l.xy_speed);
        }
        if z_free {
            self.z_free_until = grace((up - l.up_speed).max(down - l.down_speed));
        }
        if now > self.xy_free_until {
            self.peak.0 = self.peak.0.max(xy);
            if xy > l.xy_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "horizontal speed {xy:.2} m/s > MPC_XY_VEL_MAX {} + {SPEED_MARGIN}; mode {}",
                        l.xy_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        if now > self.z_free_until {
            self.peak.1 = self.peak.1.max(up);
            self.peak.2 = self.peak.2.max(down);
            if up > l.up_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "climb {up:.2} m/s > MPC_Z_VEL_MAX_UP {} + {SPEED_MARGIN} at {height:.1} m; mode {}",
                        l.up_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
            if down > l.down_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "descent {down:.2} m/s > MPC_Z_VEL_MAX_DN {} + {SPEED_MARGIN} at {height:.1} m; mode {}",
                        l.down_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        // never a geofence breach without its action
        self.fence(ap, out, truth, now)
    }

    fn fence(
        &mut self,
        ap: &Autopilot,
        out: &ActuatorOutput,
        truth: &TruthRecord,
        now: f64,
    ) -> Result<(), (Invariant, String)> {
        let l = self.limits;
        let Some(home) = ap.commander.home_geo else {
            return Ok(());
        };
        // home in the plant's frame: where the autopilot thinks it is, on the ground's truth
        let home = plant_home().ned_to(&home);
        let d = truth.position - home;
        let (horizontal, vertical) = (d.xy().norm(), -d.z);
        let over = |limit: f64, x: f64, margin: f64| limit > 0.0 && x > limit + margin;
        let beyond = over(l.fence_horizontal, horizontal, FENCE_MARGIN_HORIZONTAL)
            || over(l.fence_vertical, vertical, FENCE_MARGIN_VERTICAL);
        let inside =
            !over(l.fence_horizontal, horizontal, 0.0) && !over(l.fence_vertical, vertical, 0.0);
        let acted = !out.armed
            || match l.fence_action {
                2 => ap.commander.mode == FlightMode::Hold,
                // a return without a home lands
                3 => matches!(
                    ap.commander.mode,
                    FlightMode::ReturnToLaunch | FlightMode::Land
                ),
                5 => ap.commander.mode == FlightMode::Land,
                4 => false,
                _ => true,
            };
        if beyond && self.fence_ready && out.armed && !truth.landed {
            self.fence_ready = false;
            self.breach = Some(now);
        }
        if inside {
            self.fence_ready = true;
        }
        if let Some(since) = self.breach {
            if acted {
                self.breach = None;
            } else if now - since > FENCE_REACTION {
                self.breach = None;
                return Err((
                    Invariant::Geofence,
                    format!(
                        "{horizontal:.1} m from home horizontally, {vertical:.1} m above it (GF_MAX_HOR_DIST {}, GF_MAX_VER_DIST {}) for {FENCE_REACTION} s, GF_ACTION {} not taken: mode {}, armed",
                        l.fence_horizontal,
                        l.fence_vertical,
                        l.fence_action,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The flight

/// What became of a command.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    /// Answered by the link itself (a refusal: the `Action` as its Debug text, so that the
    /// link's answers may grow without this module knowing them).
    Link(String),
    /// Accepted by the link with nothing to do.
    Accepted,
    /// The commander's answer.
    Commander(Outcome),
}

impl Reply {
    /// DENIED, by the link or the commander.
    pub fn denied(&self) -> bool {
        match self {
            Reply::Link(a) => a.contains("DENIED") || a.starts_with("Denied"),
            Reply::Commander(o) => matches!(o, Outcome::Denied(_)),
            Reply::Accepted => false,
        }
    }
}

struct Stream<T> {
    what: T,
    period: f64,
    next: f64,
    refused: bool,
}

/// The test's parameters.
pub fn params(controller: Controller, fence_action: i32) -> Params {
    let mut p = Params::default();
    p.set("KES_CTRL", controller.kes_ctrl()).unwrap();
    p.set("MIS_TAKEOFF_ALT", HOVER_HEIGHT as f32).unwrap();
    p.set("GF_MAX_VER_DIST", FENCE_VERTICAL as f32).unwrap();
    // not a parameter yet on today's code: Limits checks FENCE_HORIZONTAL all the same
    let _ = p.set("GF_MAX_HOR_DIST", FENCE_HORIZONTAL as f32);
    p.set("GF_ACTION", fence_action as f32).unwrap();
    p.set("RTL_RETURN_ALT", RTL_RETURN_ALT as f32).unwrap();
    p
}

/// A plant and an autopilot flown together, with the streams, the invariants and a log.
pub struct Flight {
    pub sim: Simulator,
    pub ap: Autopilot,
    pub monitor: Monitor,
    /// Check the invariants every period (the regression tests measure their own).
    pub check: bool,
    pub log: Vec<String>,
    offboard: Option<Stream<Setpoint>>,
    sticks: Option<Stream<Sticks>>,
    last_mode: FlightMode,
    last_armed: bool,
    pub last_output: ActuatorOutput,
}

impl Flight {
    pub fn new(controller: Controller, fence_action: i32, seed: u64) -> Self {
        let sim = Simulator::new(SimConfig {
            seed,
            ..SimConfig::default()
        })
        .expect("the default plant");
        let mut ap = Autopilot::new(Vehicle::draganflyer(), params(controller, fence_action), DT)
            .expect("the default autopilot");
        ap.set_truth_origin(plant_home());
        let monitor = Monitor::new(Limits::of(&ap));
        let last_mode = ap.commander.mode;
        Self {
            sim,
            ap,
            monitor,
            check: true,
            log: vec![],
            offboard: None,
            sticks: None,
            last_mode,
            last_armed: false,
            last_output: ActuatorOutput {
                controls: [0.0; 4],
                armed: false,
            },
        }
    }

    pub fn now(&self) -> f64 {
        self.sim.time()
    }

    pub fn truth(&self) -> TruthRecord {
        self.sim.truth()
    }

    fn note(&mut self, text: impl AsRef<str>) {
        let line = format!("    {:8.3} s  {}", self.now(), text.as_ref());
        self.log.push(line);
    }

    /// The last `n` lines of the log.
    pub fn tail(&self, n: usize) -> String {
        let from = self.log.len().saturating_sub(n);
        self.log[from..].join("\n")
    }

    fn violation(&self, invariant: Invariant, detail: String) -> Violation {
        Violation {
            invariant,
            signature: self.signature(invariant, &detail),
            at: self.now(),
            detail,
            log: self.tail(40),
        }
    }

    /// A violation's kind: the invariant's own words and the mode it happened in.
    fn signature(&self, invariant: Invariant, detail: &str) -> String {
        let c = &self.ap.commander;
        let mode = c.mode.px4_name();
        let words = |n: usize| {
            detail
                .split_whitespace()
                .take(n)
                .collect::<Vec<_>>()
                .join(" ")
        };
        match invariant {
            Invariant::GroundArmed => format!(
                "{} in {mode}, landed state {:?}",
                if self.monitor.flew {
                    "after a flight"
                } else {
                    "before any flight"
                },
                c.landed_state()
            ),
            Invariant::Speed => format!("{} in {mode}", words(1)),
            Invariant::Geofence => {
                format!("GF_ACTION {} in {mode}", self.monitor.limits.fence_action)
            }
            Invariant::Integrator => words(3),
            Invariant::NonFiniteOutput => format!("in {mode}"),
            // the message without its numbers
            Invariant::Panic | Invariant::Setup => detail
                .chars()
                .filter(|ch| !ch.is_ascii_digit())
                .take(80)
                .collect(),
        }
    }

    /// Sends a command as a link does: parsed, then the commander's answer.
    pub fn command(&mut self, c: &Command) -> Reply {
        let ctx = commands::Context {
            home_altitude: self.ap.commander.home_geo.map(|g| g.altitude),
        };
        let reply = match commands::parse(&c.wire(), &ctx) {
            Action::Forward(request) => {
                let outcome = self.ap.request(request);
                self.note(format!("{c} -> {request:?} -> {outcome:?}"));
                Reply::Commander(outcome)
            }
            Action::Accept => Reply::Accepted,
            other => Reply::Link(format!("{other:?}")),
        };
        if !matches!(reply, Reply::Commander(_)) {
            self.note(format!("{c} -> link: {reply:?}"));
        }
        self.drain_messages();
        reply
    }

    fn set_mode(&mut self, mode: FlightMode) -> Reply {
        let custom = mode.custom_mode();
        let (main, sub) = ((custom >> 16) & 0xff, custom >> 24);
        self.command(&Command::long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        ))
    }

    /// Does what a step does (before its wait).
    pub fn act(&mut self, act: &Act) {
        match act {
            Act::Command(c) => {
                self.command(c);
            }
            Act::Offboard {
                setpoint,
                rate,
                engage,
            } => {
                self.note(format!("offboard stream: {setpoint} at {rate} Hz"));
                self.offboard = Some(Stream {
                    what: *setpoint,
                    period: 1.0 / rate,
                    next: self.now(),
                    refused: false,
                });
                self.send_streams();
                if *engage {
                    self.set_mode(FlightMode::Offboard);
                }
            }
            Act::StopOffboard => {
                self.note("offboard stream stopped");
                self.offboard = None;
            }
            Act::Sticks {
                sticks,
                rate,
                engage,
            } => {
                self.note(format!("manual stream: {sticks} at {rate} Hz"));
                self.sticks = Some(Stream {
                    what: *sticks,
                    period: 1.0 / rate,
                    next: self.now(),
                    refused: false,
                });
                self.send_streams();
                if let Some(m) = engage {
                    self.set_mode(*m);
                }
            }
            Act::StopSticks => {
                self.note("manual stream stopped");
                self.sticks = None;
            }
            Act::Mission { plan, start } => {
                self.note(format!("mission uploaded: {plan}"));
                self.ap.set_mission(MissionKind::Mission, plan.items());
                if *start {
                    self.command(&Command::long(
                        MavCmd::MAV_CMD_MISSION_START,
                        [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    ));
                }
            }
        }
    }

    /// Starts (or replaces) an offboard stream without asking for OFFBOARD.
    pub fn stream_offboard(&mut self, setpoint: Setpoint, rate: f64) {
        self.act(&Act::Offboard {
            setpoint,
            rate,
            engage: false,
        });
    }

    pub fn stop_offboard(&mut self) {
        self.act(&Act::StopOffboard);
    }

    fn send_streams(&mut self) {
        let now = self.now();
        let frame = offboard::Frame {
            origin: self.ap.origin(),
            home_altitude: self.ap.commander.home_geo.map(|g| g.altitude),
            yaw: Euler::from_quaternion(&self.ap.state().attitude).yaw,
        };
        let mut refusal = None;
        if let Some(s) = &mut self.offboard {
            while s.next <= now + 1e-9 {
                s.next += s.period;
                match s.what.decode(&frame) {
                    Ok(sp) => self.ap.offboard_setpoint(&sp),
                    Err(e) if !s.refused => {
                        s.refused = true;
                        refusal = Some(e);
                    }
                    Err(_) => {}
                }
            }
        }
        if let Some(e) = refusal {
            self.note(format!("offboard setpoint refused by the link: {e}"));
        }
        if let Some(s) = &mut self.sticks {
            while s.next <= now + 1e-9 {
                s.next += s.period;
                let m = s.what;
                self.ap
                    .manual_input(&offboard::manual(&MANUAL_CONTROL_DATA {
                        x: m.x,
                        y: m.y,
                        z: m.z,
                        r: m.r,
                        target: 1,
                        ..Default::default()
                    }));
            }
        }
    }

    fn drain_messages(&mut self) {
        let texts = std::mem::take(&mut self.ap.commander.messages);
        for t in texts {
            self.note(format!("STATUSTEXT \"{t}\""));
        }
    }

    /// One sensor period, with the streams, the log and (when `check`) the invariants.
    pub fn period(&mut self) -> Result<ActuatorOutput, Violation> {
        self.send_streams();
        let home = plant_home();
        let out = firmware_sim::direct::fly_one_period(&mut self.sim, &mut self.ap, &home);
        self.last_output = out;
        self.drain_messages();
        let c = &self.ap.commander;
        let (mode, armed) = (c.mode, c.armed);
        if mode != self.last_mode || armed != self.last_armed {
            let t = self.truth();
            let text = format!(
                "{} {}, landed state {:?}, truth at {:.1} m (NED {:.1}, {:.1}, {:.1}), speed {:.2} m/s",
                if armed { "armed" } else { "disarmed" },
                mode.px4_name(),
                c.landed_state(),
                -t.position.z,
                t.position.x,
                t.position.y,
                t.position.z,
                t.velocity.norm()
            );
            self.note(text);
            self.last_mode = mode;
            self.last_armed = armed;
        }
        if self.check {
            let truth = self.sim.truth();
            let now = self.now();
            if let Err((invariant, detail)) = self.monitor.check(&self.ap, &out, &truth, now) {
                let t = truth;
                let detail = format!(
                    "{detail}; truth NED ({:.2}, {:.2}, {:.2}) velocity ({:.2}, {:.2}, {:.2})",
                    t.position.x,
                    t.position.y,
                    t.position.z,
                    t.velocity.x,
                    t.velocity.y,
                    t.velocity.z
                );
                return Err(self.violation(invariant, detail));
            }
        }
        Ok(out)
    }

    /// Flies `seconds`.
    pub fn fly(&mut self, seconds: f64) -> Result<(), Violation> {
        let n = (seconds / DT).round() as u64;
        for _ in 0..n {
            self.period()?;
        }
        Ok(())
    }

    /// Flies until `done` holds (true) or `seconds` pass (false).
    pub fn fly_until(
        &mut self,
        seconds: f64,
        mut done: impl FnMut(&Flight) -> bool,
    ) -> Result<bool, Violation> {
        let n = (seconds / DT).round() as u64;
        for _ in 0..n {
            self.period()?;
            if done(self) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Boots until the autopilot is ready to arm (and 2 s have passed).
    pub fn boot(&mut self) -> Result<(), Violation> {
        let ready = self.fly_until(30.0, |f| f.ap.status().ready() && f.now() > 2.0)?;
        if !ready {
            return Err(self.violation(Invariant::Setup, "not ready to arm in 30 s".into()));
        }
        Ok(())
    }

    /// Boots, arms and takes off to 10 m (NAV_TAKEOFF with NaN altitude: MIS_TAKEOFF_ALT), and
    /// flies until the vehicle holds there.
    pub fn hover_at_10m(&mut self) -> Result<(), Violation> {
        self.boot()?;
        let nan = f32::NAN;
        self.command(&Command::long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ));
        self.command(&Command::long(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [nan, 0.0, 0.0, nan, nan, nan, nan],
        ));
        let start = self.now();
        let steady = self.fly_until(30.0, |f| {
            let t = f.truth();
            f.now() - start > 8.0
                && f.ap.commander.mode == FlightMode::Hold
                && (-t.position.z - HOVER_HEIGHT).abs() < 0.3
                && t.velocity.norm() < 0.2
        })?;
        if !steady {
            let t = self.truth();
            return Err(self.violation(
                Invariant::Setup,
                format!(
                    "no steady hover at 10 m 30 s after the takeoff: at {:.2} m, {:?}",
                    -t.position.z, self.ap.commander.mode
                ),
            ));
        }
        self.note("hovering at 10 m: the sequence starts");
        Ok(())
    }
}

/// What a case flew: simulated seconds (all of it, boot and takeoff included).
#[derive(Clone, Copy, Debug, Default)]
pub struct Flown {
    pub simulated: f64,
}

fn panic_text(e: &(dyn std::any::Any + Send)) -> String {
    e.downcast_ref::<String>()
        .cloned()
        .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "(no message)".into())
}

/// Flies a case from its start through its steps and the tail, the invariants checked every
/// period. A panic anywhere is a violation too.
pub fn fly(case: &Case) -> Result<Flown, Box<Violation>> {
    let mut f = Flight::new(case.controller, case.fence_action, case.seed);
    let run = |f: &mut Flight| -> Result<(), Violation> {
        match case.start {
            Start::Hovering => f.hover_at_10m()?,
            Start::Ground => f.boot()?,
        }
        for (k, step) in case.steps.iter().enumerate() {
            f.note(format!("step {}: {}", k + 1, step.act));
            f.act(&step.act);
            f.fly(step.wait)?;
        }
        f.note("tail");
        f.fly(TAIL)
    };
    match catch_unwind(AssertUnwindSafe(|| run(&mut f))) {
        Ok(Ok(())) => Ok(Flown { simulated: f.now() }),
        Ok(Err(v)) => Err(Box::new(v)),
        Err(e) => {
            let why = format!("panicked: {}", panic_text(e.as_ref()));
            Err(Box::new(f.violation(Invariant::Panic, why)))
        }
    }
}
