//! Offboard setpoints and the virtual joystick: SET_POSITION_TARGET_LOCAL_NED,
//! SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET and MANUAL_CONTROL decoded into the
//! commander's inputs (local NED, SI), type_mask honoured. Pure: the vehicle's origin, home and
//! yaw come in. A setpoint that cannot be honoured is refused whole (Err names why).

// BODY_NED and the *_INT frames are superseded in MAVLink, yet MAVSDK and ROS send them
#![allow(deprecated)]

use mavlink::dialects::common::*;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::commander::{ManualInput, OffboardSetpoint};
use crate::model::geodesy::GeoPoint;

/// What the decoding needs of the vehicle.
#[derive(Clone, Copy, Debug, Default)]
pub struct Frame {
    /// The local NED origin (None: global setpoints are refused).
    pub origin: Option<GeoPoint>,
    /// Home, AMSL m (for relative altitudes).
    pub home_altitude: Option<f64>,
    /// Heading, rad (for body-frame velocities).
    pub yaw: f64,
}

type Mask = PositionTargetTypemask;

/// Velocity, acceleration, yaw and yaw rate of a setpoint, each given or not.
type Motion = (
    Option<Vector3<f64>>,
    Option<Vector3<f64>>,
    Option<f64>,
    Option<f64>,
);

/// A vector whose three components are all given (Some), all ignored (None), or a refusal.
fn vector(
    mask: Mask,
    bits: [Mask; 3],
    v: [f32; 3],
    what: &str,
) -> Result<Option<Vector3<f64>>, String> {
    let ignored = bits.iter().filter(|b| mask.contains(**b)).count();
    match ignored {
        3 => Ok(None),
        0 => {
            let v = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            if v.iter().all(|x| x.is_finite()) {
                Ok(Some(v))
            } else {
                Err(format!("{what} not finite"))
            }
        }
        _ => Err(format!("{what}: give all three components or none")),
    }
}

fn scalar(ignore: bool, x: f32, what: &str) -> Result<Option<f64>, String> {
    match (ignore, x.is_finite()) {
        (true, _) => Ok(None),
        (false, true) => Ok(Some(x as f64)),
        (false, false) => Err(format!("{what} not finite")),
    }
}

/// Velocity, acceleration, yaw and yaw rate: shared by the local and global setpoints.
fn motion(mask: Mask, v: [f32; 3], a: [f32; 3], yaw: f32, yaw_rate: f32) -> Result<Motion, String> {
    if mask.contains(Mask::POSITION_TARGET_TYPEMASK_FORCE_SET) {
        return Err("force setpoints are not supported".into());
    }
    let velocity = vector(
        mask,
        [
            Mask::POSITION_TARGET_TYPEMASK_VX_IGNORE,
            Mask::POSITION_TARGET_TYPEMASK_VY_IGNORE,
            Mask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        ],
        v,
        "velocity",
    )?;
    let acceleration = vector(
        mask,
        [
            Mask::POSITION_TARGET_TYPEMASK_AX_IGNORE,
            Mask::POSITION_TARGET_TYPEMASK_AY_IGNORE,
            Mask::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
        ],
        a,
        "acceleration",
    )?;
    let yaw = scalar(
        mask.contains(Mask::POSITION_TARGET_TYPEMASK_YAW_IGNORE),
        yaw,
        "yaw",
    )?;
    let yaw_rate = scalar(
        mask.contains(Mask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE),
        yaw_rate,
        "yaw rate",
    )?;
    Ok((velocity, acceleration, yaw, yaw_rate))
}

fn position_bits() -> [Mask; 3] {
    [
        Mask::POSITION_TARGET_TYPEMASK_X_IGNORE,
        Mask::POSITION_TARGET_TYPEMASK_Y_IGNORE,
        Mask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    ]
}

fn trajectory(position: Option<Vector3<f64>>, m: Motion) -> Result<OffboardSetpoint, String> {
    let (velocity, acceleration, yaw, yaw_rate) = m;
    if position.is_none() && velocity.is_none() && acceleration.is_none() {
        return Err("no position, velocity or acceleration given".into());
    }
    Ok(OffboardSetpoint::Trajectory {
        position,
        velocity,
        acceleration,
        yaw,
        yaw_rate,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED: frame LOCAL_NED, or BODY_NED for velocity and acceleration
/// (rotated by the heading, as PX4 does).
pub fn local_ned(
    s: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    f: &Frame,
) -> Result<OffboardSetpoint, String> {
    let mask = s.type_mask;
    let position = vector(mask, position_bits(), [s.x, s.y, s.z], "position")?;
    let mut m = motion(
        mask,
        [s.vx, s.vy, s.vz],
        [s.afx, s.afy, s.afz],
        s.yaw,
        s.yaw_rate,
    )?;
    match s.coordinate_frame {
        MavFrame::MAV_FRAME_LOCAL_NED => {}
        MavFrame::MAV_FRAME_BODY_NED if position.is_none() => {
            let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), f.yaw);
            m.0 = m.0.map(|v| r * v);
            m.1 = m.1.map(|a| r * a);
        }
        other => return Err(format!("frame {other:?} is not supported")),
    }
    trajectory(position, m)
}

/// SET_POSITION_TARGET_GLOBAL_INT: GLOBAL_INT (altitude AMSL) or GLOBAL_RELATIVE_ALT_INT
/// (above home), converted to local NED from the origin.
pub fn global_int(
    s: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    f: &Frame,
) -> Result<OffboardSetpoint, String> {
    let mask = s.type_mask;
    let given = vector(
        mask,
        position_bits(),
        [s.lat_int as f32, s.lon_int as f32, s.alt],
        "position",
    )?;
    let position = match given {
        None => None,
        Some(_) => {
            let origin = f.origin.ok_or("no local origin yet")?;
            let altitude = match s.coordinate_frame {
                MavFrame::MAV_FRAME_GLOBAL | MavFrame::MAV_FRAME_GLOBAL_INT => s.alt as f64,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                    s.alt as f64 + f.home_altitude.ok_or("no home yet")?
                }
                other => return Err(format!("frame {other:?} is not supported")),
            };
            let target = GeoPoint {
                latitude: s.lat_int as f64 * 1e-7,
                longitude: s.lon_int as f64 * 1e-7,
                altitude,
            };
            if target.latitude.abs() > 90.0 || target.longitude.abs() > 180.0 {
                return Err("latitude or longitude out of range".into());
            }
            Some(origin.ned_to(&target))
        }
    };
    let m = motion(
        mask,
        [s.vx, s.vy, s.vz],
        [s.afx, s.afy, s.afz],
        s.yaw,
        s.yaw_rate,
    )?;
    trajectory(position, m)
}

/// SET_ATTITUDE_TARGET: attitude and/or body rates (all three or none), thrust 0..1.
pub fn attitude_target(s: &SET_ATTITUDE_TARGET_DATA) -> Result<OffboardSetpoint, String> {
    type A = AttitudeTargetTypemask;
    let mask = s.type_mask;
    if mask.contains(A::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET) {
        return Err("thrust_body is not supported".into());
    }
    let attitude = if mask.contains(A::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
        None
    } else {
        let [w, x, y, z] = s.q.map(|c| c as f64);
        let q = Quaternion::new(w, x, y, z);
        if !(q.coords.iter().all(|c| c.is_finite()) && q.norm() > 0.5) {
            return Err("attitude quaternion not finite or not of unit norm".into());
        }
        Some(UnitQuaternion::from_quaternion(q))
    };
    let rate_bits = [
        A::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
        A::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
        A::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
    ];
    let body_rates = match rate_bits.iter().filter(|b| mask.contains(**b)).count() {
        3 => None,
        0 => {
            let r = Vector3::new(
                s.body_roll_rate as f64,
                s.body_pitch_rate as f64,
                s.body_yaw_rate as f64,
            );
            if !r.iter().all(|x| x.is_finite()) {
                return Err("body rates not finite".into());
            }
            Some(r)
        }
        _ => return Err("body rates: give all three or none".into()),
    };
    if mask.contains(A::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE) {
        return Err("a thrust is needed".into());
    }
    if !(s.thrust.is_finite() && (0.0..=1.0).contains(&s.thrust)) {
        return Err(format!("thrust {} outside 0..1", s.thrust));
    }
    if attitude.is_none() && body_rates.is_none() {
        return Err("no attitude or body rates given".into());
    }
    Ok(OffboardSetpoint::Attitude {
        attitude,
        body_rates,
        thrust: s.thrust as f64,
    })
}

/// MANUAL_CONTROL as QGC's virtual joystick sends it: x pitch, y roll, r yaw ±1000; z 0..1000
/// (500 holds the altitude). An axis sent as INT16_MAX ("not used") is centred.
pub fn manual(m: &MANUAL_CONTROL_DATA) -> ManualInput {
    let axis = |v: i16, centre: f64| {
        if v == i16::MAX {
            centre
        } else {
            v as f64 / 1000.0
        }
    };
    ManualInput {
        pitch: axis(m.x, 0.0).clamp(-1.0, 1.0),
        roll: axis(m.y, 0.0).clamp(-1.0, 1.0),
        yaw: axis(m.r, 0.0).clamp(-1.0, 1.0),
        throttle: axis(m.z, 0.5).clamp(0.0, 1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn local(mask: u16, frame: MavFrame) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 1.0,
            y: 2.0,
            z: -3.0,
            vx: 1.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.5,
            yaw_rate: 0.0,
            type_mask: Mask::from_bits_truncate(mask),
            target_system: 1,
            target_component: 1,
            coordinate_frame: frame,
        }
    }

    #[test]
    fn the_type_mask_says_what_is_given() {
        let f = Frame::default();
        // MAVSDK's set_position_ned: position and yaw
        let sp = local_ned(&local(0b1001_1111_1000, MavFrame::MAV_FRAME_LOCAL_NED), &f).unwrap();
        assert_eq!(
            sp,
            OffboardSetpoint::Trajectory {
                position: Some(Vector3::new(1.0, 2.0, -3.0)),
                velocity: None,
                acceleration: None,
                yaw: Some(0.5),
                yaw_rate: None
            }
        );
        // velocity only, in the body frame at a heading of 90 degrees: east
        let f = Frame {
            yaw: std::f64::consts::FRAC_PI_2,
            ..Frame::default()
        };
        let OffboardSetpoint::Trajectory { velocity, .. } =
            local_ned(&local(0b1101_1100_0111, MavFrame::MAV_FRAME_BODY_NED), &f).unwrap()
        else {
            unreachable!()
        };
        let v = velocity.unwrap();
        assert!(v.x.abs() < 1e-9 && (v.y - 1.0).abs() < 1e-9);
        // half a vector, force, an unknown frame, everything ignored, NaN: refused
        assert!(local_ned(&local(0b1101_1111_1001, MavFrame::MAV_FRAME_LOCAL_NED), &f).is_err());
        assert!(local_ned(&local(0b0010_0000_0000, MavFrame::MAV_FRAME_LOCAL_NED), &f).is_err());
        assert!(local_ned(&local(0, MavFrame::MAV_FRAME_GLOBAL), &f).is_err());
        assert!(local_ned(&local(0b1101_1111_1111, MavFrame::MAV_FRAME_LOCAL_NED), &f).is_err());
        let mut nan = local(0b1101_1111_1000, MavFrame::MAV_FRAME_LOCAL_NED);
        nan.x = f32::NAN;
        assert!(local_ned(&nan, &f).is_err());
    }

    #[test]
    fn global_setpoints_become_local_with_the_origin() {
        let origin = GeoPoint::default();
        let target = origin.offset(&Vector3::new(10.0, -5.0, -20.0));
        let s = SET_POSITION_TARGET_GLOBAL_INT_DATA {
            time_boot_ms: 0,
            lat_int: (target.latitude * 1e7).round() as i32,
            lon_int: (target.longitude * 1e7).round() as i32,
            alt: 20.0,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: Mask::from_bits_truncate(0b1101_1111_1000),
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        };
        let f = Frame {
            origin: Some(origin),
            home_altitude: Some(origin.altitude),
            yaw: 0.0,
        };
        let OffboardSetpoint::Trajectory { position, .. } = global_int(&s, &f).unwrap() else {
            unreachable!()
        };
        let p = position.unwrap();
        assert!((p - Vector3::new(10.0, -5.0, -20.0)).norm() < 0.05, "{p}");
        assert!(global_int(&s, &Frame::default()).is_err());
    }

    #[test]
    fn attitude_targets_and_the_joystick() {
        let mut s = SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: 0,
            q: [1.0, 0.0, 0.0, 0.0],
            body_roll_rate: 0.0,
            body_pitch_rate: 0.0,
            body_yaw_rate: 0.0,
            thrust: 0.6,
            target_system: 1,
            target_component: 1,
            type_mask: AttitudeTargetTypemask::from_bits_truncate(7),
            thrust_body: [0.0; 3],
        };
        assert!(matches!(
            attitude_target(&s),
            Ok(OffboardSetpoint::Attitude {
                attitude: Some(_),
                body_rates: None,
                ..
            })
        ));
        s.thrust = 1.5;
        assert!(attitude_target(&s).is_err());
        s.thrust = 0.5;
        s.q = [0.0; 4];
        assert!(attitude_target(&s).is_err());
        let m = manual(&MANUAL_CONTROL_DATA {
            x: 1000,
            y: -500,
            z: 500,
            r: i16::MAX,
            target: 1,
            ..Default::default()
        });
        assert_eq!(
            m,
            ManualInput {
                pitch: 1.0,
                roll: -0.5,
                yaw: 0.0,
                throttle: 0.5
            }
        );
        assert_eq!(
            manual(&MANUAL_CONTROL_DATA {
                x: -30000,
                z: 2000,
                ..Default::default()
            })
            .pitch,
            -1.0
        );
    }
}
