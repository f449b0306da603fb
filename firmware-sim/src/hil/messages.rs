//! The messages the plant sends, encoded from its samples and its true state: HIL_SENSOR,
//! HIL_GPS, HIL_STATE_QUATERNION and ODOMETRY, each field in the unit PX4 reads. Pure.

use kestrel::mavlink::dialects::common::*;
use kestrel::model::geodesy::GeoPoint;

use crate::sensors::{GpsSample, ImuSample};
use crate::sim::TruthRecord;

/// The plant's MAVLink identity (PX4 ignores it; tools can tell the plant apart by it).
pub const PLANT_SYSTEM_ID: u8 = 1;
pub const PLANT_COMPONENT_ID: u8 = 51;

/// HIL_SENSOR for one IMU sample, `fields_updated` by PX4's groups.
pub fn hil_sensor(imu: &ImuSample, time_us: u64, send_mag: bool, send_baro: bool) -> MavMessage {
    let mut fields = HilSensorUpdatedFlags::empty();
    fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XGYRO
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YGYRO
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZGYRO;
    let mut msg = HIL_SENSOR_DATA {
        time_usec: time_us,
        xacc: imu.accel.x as f32,
        yacc: imu.accel.y as f32,
        zacc: imu.accel.z as f32,
        xgyro: imu.gyro.x as f32,
        ygyro: imu.gyro.y as f32,
        zgyro: imu.gyro.z as f32,
        xmag: 0.0,
        ymag: 0.0,
        zmag: 0.0,
        abs_pressure: 0.0,
        diff_pressure: 0.0,
        pressure_alt: 0.0,
        temperature: 0.0,
        fields_updated: HilSensorUpdatedFlags::empty(),
        id: 0,
    };
    if let (Some(m), true) = (imu.mag, send_mag) {
        msg.xmag = m.x as f32;
        msg.ymag = m.y as f32;
        msg.zmag = m.z as f32;
        fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YMAG
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZMAG;
    }
    if let (Some(b), true) = (imu.baro, send_baro) {
        msg.abs_pressure = b.pressure as f32;
        msg.pressure_alt = b.pressure_altitude as f32;
        msg.temperature = b.temperature as f32;
        fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ABS_PRESSURE
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_PRESSURE_ALT
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_TEMPERATURE;
    }
    msg.fields_updated = fields;
    MavMessage::HIL_SENSOR(msg)
}

fn saturate_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

fn saturate_u16(x: f64) -> u16 {
    x.round().clamp(0.0, u16::MAX as f64) as u16
}

/// HIL_GPS for one fix: degE7, mm MSL, cm/s, eph/epv in cm, 3D fix.
pub fn hil_gps(gps: &GpsSample, time_us: u64) -> MavMessage {
    let v = gps.velocity;
    let ground_speed = (v.x * v.x + v.y * v.y).sqrt();
    let cog = if ground_speed > 0.1 {
        let deg = v.y.atan2(v.x).to_degrees().rem_euclid(360.0);
        saturate_u16(deg * 100.0) % 36000
    } else {
        u16::MAX
    };
    MavMessage::HIL_GPS(HIL_GPS_DATA {
        time_usec: time_us,
        lat: (gps.position.latitude * 1e7).round() as i32,
        lon: (gps.position.longitude * 1e7).round() as i32,
        alt: (gps.position.altitude * 1000.0).round() as i32,
        eph: saturate_u16(gps.eph * 100.0),
        epv: saturate_u16(gps.epv * 100.0),
        vel: saturate_u16(ground_speed * 100.0),
        vn: saturate_i16(v.x * 100.0),
        ve: saturate_i16(v.y * 100.0),
        vd: saturate_i16(v.z * 100.0),
        cog,
        fix_type: 3,
        satellites_visible: gps.satellites,
        id: 0,
        yaw: 0,
    })
}

/// HIL_STATE_QUATERNION of the true state; accelerations are the body specific force in mG.
pub fn hil_state_quaternion(truth: &TruthRecord, home: &GeoPoint, gravity: f64) -> MavMessage {
    let q = truth.attitude.quaternion();
    let geo = home.offset(&truth.position);
    let g = nalgebra::Vector3::new(0.0, 0.0, gravity);
    let specific_force = truth.attitude.inverse() * (truth.acceleration - g);
    let air = (truth.velocity - truth.wind).norm();
    let mg = |a: f64| saturate_i16(a / gravity * 1000.0);
    MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec: truth.time_us,
        attitude_quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        rollspeed: truth.body_rates.x as f32,
        pitchspeed: truth.body_rates.y as f32,
        yawspeed: truth.body_rates.z as f32,
        lat: (geo.latitude * 1e7).round() as i32,
        lon: (geo.longitude * 1e7).round() as i32,
        alt: (geo.altitude * 1000.0).round() as i32,
        vx: saturate_i16(truth.velocity.x * 100.0),
        vy: saturate_i16(truth.velocity.y * 100.0),
        vz: saturate_i16(truth.velocity.z * 100.0),
        ind_airspeed: saturate_u16(air * 100.0),
        true_airspeed: saturate_u16(air * 100.0),
        xacc: mg(specific_force.x),
        yacc: mg(specific_force.y),
        zacc: mg(specific_force.z),
    })
}

/// ODOMETRY (331) of the true state, in float: position in the plant's local NED (origin at
/// home, on the ground; `frame_id` MAV_FRAME_LOCAL_NED), attitude, velocity and body rates in
/// body FRD (`child_frame_id` MAV_FRAME_BODY_FRD, as the message defines its twist). No
/// covariance (the first element NaN: unknown). What HIL_STATE_QUATERNION carries in lat/lon
/// degE7 (1.1 cm) and cm/s, without the quantisation; only sent to a peer that asks for it.
pub fn odometry(truth: &TruthRecord) -> MavMessage {
    let q = truth.attitude.quaternion();
    let v = truth.attitude.inverse() * truth.velocity;
    let mut unknown = [0.0f32; 21];
    unknown[0] = f32::NAN;
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: truth.time_us,
        x: truth.position.x as f32,
        y: truth.position.y as f32,
        z: truth.position.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
        rollspeed: truth.body_rates.x as f32,
        pitchspeed: truth.body_rates.y as f32,
        yawspeed: truth.body_rates.z as f32,
        pose_covariance: unknown,
        velocity_covariance: unknown,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: 0,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_UNKNOWN,
        quality: 100,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_updated_follow_px4_groups() {
        let imu = ImuSample {
            time: 0.0,
            accel: nalgebra::Vector3::zeros(),
            gyro: nalgebra::Vector3::zeros(),
            mag: Some(nalgebra::Vector3::new(0.2, 0.0, 0.4)),
            baro: Some(crate::sensors::BaroSample {
                pressure: 950.0,
                pressure_altitude: 500.0,
                temperature: 15.0,
            }),
        };
        let bits = |m: MavMessage| match m {
            MavMessage::HIL_SENSOR(s) => s.fields_updated.bits(),
            _ => unreachable!(),
        };
        assert_eq!(
            bits(hil_sensor(&imu, 1, true, true)),
            0x7 | 0x38 | 0x1C0 | 0x1A00
        );
        assert_eq!(bits(hil_sensor(&imu, 1, false, true)), 0x7 | 0x38 | 0x1A00);
        let imu_only = ImuSample {
            mag: None,
            baro: None,
            ..imu
        };
        assert_eq!(bits(hil_sensor(&imu_only, 1, true, true)), 0x3F);
    }
}
