//! What a case is made of: its start, controller and steps (commands, setpoint and stick
//! streams, missions), each printed as a person would read it.

use std::fmt;

use kestrel::commander::mission_items::{cmd, frame, MissionItem};
use kestrel::commander::{FlightMode, OffboardSetpoint};
use kestrel::link::gcs::commands::{CommandIn, IntArgs};
use kestrel::link::gcs::offboard;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavFrame, PositionTargetTypemask, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_GLOBAL_INT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::UnitQuaternion;

use super::*;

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
    pub(super) fn kes_ctrl(self) -> f32 {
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
