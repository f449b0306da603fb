//! The autopilot's side of PX4's simulator MAVLink API: HIL_SENSOR, HIL_GPS and
//! HIL_STATE_QUATERNION in, HIL_ACTUATOR_CONTROLS out. Pure conversions between MAVLink units
//! and SI; the loop that uses them is `crate::scheduler`.

use mavlink::dialects::common::*;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::autopilot::{ActuatorOutput, OdometrySample, TruthSample};
use crate::estimation::{GpsInput, ImuInput};
use crate::model::geodesy::GeoPoint;

const ACCEL: u32 = 0x7;
const GYRO: u32 = 0x38;
const MAG: u32 = 0x1C0;
const BARO: u32 = 0x1A00;

/// Which sensor groups have arrived at least once (for the arming checks' messages).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorGroups {
    pub imu: bool,
    pub mag: bool,
    pub baro: bool,
    pub gps: bool,
}

/// HIL_SENSOR → one IMU sample. None when the accelerometer and gyro groups are not both
/// complete or a value is not finite: the sample is refused.
pub fn imu_from_hil_sensor(s: &HIL_SENSOR_DATA) -> Option<ImuInput> {
    let bits = s.fields_updated.bits();
    if bits & (ACCEL | GYRO) != ACCEL | GYRO {
        return None;
    }
    let v = |x: f32, y: f32, z: f32| Vector3::new(x as f64, y as f64, z as f64);
    let accel = v(s.xacc, s.yacc, s.zacc);
    let gyro = v(s.xgyro, s.ygyro, s.zgyro);
    if !accel.iter().chain(gyro.iter()).all(|x| x.is_finite()) {
        return None;
    }
    let mag = (bits & MAG == MAG)
        .then(|| v(s.xmag, s.ymag, s.zmag))
        .filter(|m| m.iter().all(|x| x.is_finite()) && m.norm() > 1e-6);
    // PX4 reads the pressure; the altitude follows from it by the ISA
    let baro_altitude = (bits & BARO == BARO && s.abs_pressure.is_finite() && s.abs_pressure > 0.0)
        .then(|| crate::model::atmosphere::pressure_altitude(s.abs_pressure as f64 * 100.0));
    Some(ImuInput {
        time_us: s.time_usec,
        accel,
        gyro,
        mag,
        baro_altitude,
    })
}

/// HIL_GPS → one fix (eph/epv in cm, velocities in cm/s, altitude in mm).
pub fn gps_from_hil_gps(g: &HIL_GPS_DATA) -> GpsInput {
    let accuracy = |cm: u16| {
        if cm == u16::MAX || cm == 0 {
            5.0
        } else {
            cm as f64 / 100.0
        }
    };
    GpsInput {
        time_us: g.time_usec,
        position: GeoPoint {
            latitude: g.lat as f64 * 1e-7,
            longitude: g.lon as f64 * 1e-7,
            altitude: g.alt as f64 * 1e-3,
        },
        velocity: Vector3::new(g.vn as f64, g.ve as f64, g.vd as f64) / 100.0,
        eph: accuracy(g.eph),
        epv: accuracy(g.epv),
        fix_type: g.fix_type,
        satellites: g.satellites_visible,
    }
}

/// Ground truth from HIL_STATE_QUATERNION; None when it does not make sense.
pub fn truth_from_hil_state(s: &HIL_STATE_QUATERNION_DATA) -> Option<TruthSample> {
    let [w, x, y, z] = s.attitude_quaternion.map(|c| c as f64);
    let q = Quaternion::new(w, x, y, z);
    if !(q.norm() > 0.5 && q.coords.iter().all(|c| c.is_finite())) {
        return None;
    }
    let rates = Vector3::new(s.rollspeed as f64, s.pitchspeed as f64, s.yawspeed as f64);
    if !rates.iter().all(|r| r.is_finite()) {
        return None;
    }
    Some(TruthSample {
        position: GeoPoint {
            latitude: s.lat as f64 * 1e-7,
            longitude: s.lon as f64 * 1e-7,
            altitude: s.alt as f64 * 1e-3,
        },
        velocity: Vector3::new(s.vx as f64, s.vy as f64, s.vz as f64) / 100.0,
        attitude: UnitQuaternion::from_quaternion(q),
        body_rates: rates,
    })
}

/// Ground truth in float from the plant's ODOMETRY: the pose in MAV_FRAME_LOCAL_NED, the twist
/// in MAV_FRAME_BODY_FRD (turned into NED here) or in MAV_FRAME_LOCAL_NED; None for other
/// frames or values that do not make sense.
pub fn truth_from_odometry(o: &ODOMETRY_DATA) -> Option<OdometrySample> {
    if o.frame_id != MavFrame::MAV_FRAME_LOCAL_NED {
        return None;
    }
    let v = |x: f32, y: f32, z: f32| Vector3::new(x as f64, y as f64, z as f64);
    let [w, x, y, z] = o.q.map(|c| c as f64);
    let q = Quaternion::new(w, x, y, z);
    let position = v(o.x, o.y, o.z);
    let twist = v(o.vx, o.vy, o.vz);
    let rates = v(o.rollspeed, o.pitchspeed, o.yawspeed);
    let finite = q.coords.iter().chain(&position).chain(&twist).chain(&rates);
    if !(q.norm() > 0.5 && finite.into_iter().all(|c| c.is_finite())) {
        return None;
    }
    let attitude = UnitQuaternion::from_quaternion(q);
    let velocity = match o.child_frame_id {
        MavFrame::MAV_FRAME_BODY_FRD => attitude * twist,
        MavFrame::MAV_FRAME_LOCAL_NED => twist,
        _ => return None,
    };
    Some(OdometrySample {
        time_us: o.time_usec,
        position,
        velocity,
        attitude,
        body_rates: rates,
    })
}

/// HIL_ACTUATOR_CONTROLS answering the sample of `time_usec`: motors in controls[0..4], the
/// lockstep flag, and the armed flag in `mode` only while armed (flags built explicitly: the
/// generated `Default` would set them).
pub fn actuator_message(time_usec: u64, out: &ActuatorOutput) -> MavMessage {
    let mut controls = [0.0f32; 16];
    for (c, v) in controls.iter_mut().zip(out.controls) {
        *c = v as f32;
    }
    let mut mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if out.armed {
        mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
        time_usec,
        flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
        controls,
        mode,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_needs_accel_and_gyro_and_takes_what_else_came() {
        let mut s = HIL_SENSOR_DATA {
            time_usec: 4000,
            zacc: -9.81,
            xmag: 0.2,
            zmag: 0.4,
            abs_pressure: 950.0,
            fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x3F),
            ..HIL_SENSOR_DATA::default()
        };
        let imu = imu_from_hil_sensor(&s).unwrap();
        assert!(imu.mag.is_none() && imu.baro_altitude.is_none());
        s.fields_updated = HilSensorUpdatedFlags::from_bits_truncate(0x1FFF);
        let imu = imu_from_hil_sensor(&s).unwrap();
        assert!(imu.mag.is_some());
        assert!((imu.baro_altitude.unwrap() - 540.0).abs() < 5.0);
        s.fields_updated = HilSensorUpdatedFlags::from_bits_truncate(0x7);
        assert!(imu_from_hil_sensor(&s).is_none());
        s.fields_updated = HilSensorUpdatedFlags::from_bits_truncate(0x3F);
        s.xgyro = f32::NAN;
        assert!(imu_from_hil_sensor(&s).is_none());
    }

    #[test]
    fn odometry_is_float_truth_in_ned() {
        // pitched 30° nose up at yaw 90°: body forward is world east, tilted up
        let attitude = UnitQuaternion::from_euler_angles(
            0.0,
            std::f64::consts::FRAC_PI_6,
            std::f64::consts::FRAC_PI_2,
        );
        let q = attitude.quaternion();
        let mut o = ODOMETRY_DATA {
            time_usec: 12_000,
            x: 0.123_456,
            y: -2.5,
            z: -8.0,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: 1.0,
            rollspeed: 0.1,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..ODOMETRY_DATA::default()
        };
        let t = truth_from_odometry(&o).unwrap();
        assert_eq!(t.time_us, 12_000);
        assert!((t.position - Vector3::new(0.123_456, -2.5, -8.0)).norm() < 1e-6);
        // 1 m/s forward in the body is east and up in NED
        assert!(
            (t.velocity - Vector3::new(0.0, 0.866, -0.5)).norm() < 1e-3,
            "{}",
            t.velocity
        );
        assert!((t.body_rates.x - 0.1).abs() < 1e-7);
        o.child_frame_id = MavFrame::MAV_FRAME_LOCAL_NED;
        assert!((truth_from_odometry(&o).unwrap().velocity - Vector3::x()).norm() < 1e-7);
        o.child_frame_id = MavFrame::MAV_FRAME_GLOBAL;
        assert!(truth_from_odometry(&o).is_none());
        o.child_frame_id = MavFrame::MAV_FRAME_BODY_FRD;
        o.frame_id = MavFrame::MAV_FRAME_LOCAL_FRD;
        assert!(truth_from_odometry(&o).is_none());
        o.frame_id = MavFrame::MAV_FRAME_LOCAL_NED;
        o.x = f32::NAN;
        assert!(truth_from_odometry(&o).is_none());
        o.x = 0.0;
        o.q = [0.0; 4];
        assert!(truth_from_odometry(&o).is_none());
    }

    #[test]
    fn actuator_flags_are_explicit() {
        let m = actuator_message(
            8000,
            &ActuatorOutput {
                controls: [0.5; 4],
                armed: false,
            },
        );
        let MavMessage::HIL_ACTUATOR_CONTROLS(a) = m else {
            unreachable!()
        };
        assert!(!a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        assert_eq!(a.time_usec, 8000);
        assert_eq!(a.controls[4], 0.0);
        let m = actuator_message(
            8000,
            &ActuatorOutput {
                controls: [0.5; 4],
                armed: true,
            },
        );
        let MavMessage::HIL_ACTUATOR_CONTROLS(a) = m else {
            unreachable!()
        };
        assert!(a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }
}
