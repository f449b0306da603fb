//! What the control loop tells the ground-station links, and the MAVLink messages made of it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};

use mavlink::dialects::common::*;
use nalgebra::Vector3;

use crate::autopilot::battery::BatteryWarning;
use crate::commander::LandedState;
use crate::control::VehicleState;
use crate::estimation::{EstimatorStatus, GpsInput};
use crate::model::geodesy::GeoPoint;
use crate::model::Euler;

/// When the links next need a snapshot, in simulated time: each link keeps a slot set to when
/// its next stream falls due. The control loop wakes the links with a snapshot only then or when
/// the vehicle's state changed; otherwise it replaces the snapshot without waking them (a link
/// woken by anything else reads the latest). It travels in the snapshot, the one thing the
/// control loop and the links share from the start.
#[derive(Clone, Debug, Default)]
pub struct StreamDemand(Arc<Mutex<Vec<Weak<AtomicU64>>>>);

/// One link's due time in a [`StreamDemand`], µs (u64::MAX: no stream on).
#[derive(Debug)]
pub struct DemandSlot(Arc<AtomicU64>);

impl StreamDemand {
    /// A new link's slot, due at once (its streams start with the first snapshot).
    pub fn slot(&self) -> DemandSlot {
        let slot = Arc::new(AtomicU64::new(0));
        let mut slots = self.0.lock().unwrap_or_else(|e| e.into_inner());
        slots.retain(|w| w.strong_count() > 0);
        slots.push(Arc::downgrade(&slot));
        DemandSlot(slot)
    }

    /// The earliest due time of the links' slots, µs; None when no link has one (then every
    /// snapshot wakes, as nobody said what it needs).
    pub fn earliest(&self) -> Option<u64> {
        let slots = self.0.lock().unwrap_or_else(|e| e.into_inner());
        slots
            .iter()
            .filter_map(|w| w.upgrade())
            .map(|s| s.load(Ordering::Relaxed))
            .min()
    }
}

impl DemandSlot {
    pub fn set(&self, due_us: u64) {
        self.0.store(due_us, Ordering::Relaxed);
    }
}

/// A channel, not state: two snapshots are alike whatever demand they carry.
impl PartialEq for StreamDemand {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// A copy of the vehicle's state for the links, taken by the control loop.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Simulated time (the sensor clock), µs.
    pub time_us: u64,
    pub armed: bool,
    pub custom_mode: u32,
    pub landed_state: LandedState,
    pub state: VehicleState,
    pub origin: Option<GeoPoint>,
    /// Home in local NED and geographic.
    pub home: Option<(Vector3<f64>, GeoPoint)>,
    pub status: EstimatorStatus,
    /// The plant stopped sending sensors (wall clock).
    pub sensor_timeout: bool,
    pub last_gps: Option<GpsInput>,
    /// Collective thrust over hover thrust.
    pub thrust_ratio: f64,
    /// The failure detector stopped the motors (until the next arming).
    pub terminated: bool,
    pub battery: crate::autopilot::battery::BatteryState,
    /// MISSION_CURRENT's numbers.
    pub mission: crate::commander::mission::MissionStatus,
    /// When the links want the next one.
    pub demand: StreamDemand,
}

impl Default for Snapshot {
    fn default() -> Self {
        Self {
            time_us: 0,
            armed: false,
            custom_mode: crate::commander::FlightMode::Hold.custom_mode(),
            landed_state: LandedState::OnGround,
            state: VehicleState::default(),
            origin: None,
            home: None,
            status: EstimatorStatus::default(),
            sensor_timeout: false,
            last_gps: None,
            thrust_ratio: 0.0,
            terminated: false,
            battery: Default::default(),
            mission: Default::default(),
            demand: StreamDemand::default(),
        }
    }
}

pub fn heartbeat(s: &Snapshot) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if s.armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    // PX4 adds these for the auto modes; MAVSDK and QGC read them
    if (s.custom_mode >> 16) & 0xff == crate::commander::px4_mode::MAIN_AUTO {
        base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
    }
    let system_status = if s.terminated && !s.armed {
        MavState::MAV_STATE_FLIGHT_TERMINATION
    } else if s.sensor_timeout {
        MavState::MAV_STATE_CRITICAL
    } else if s.armed {
        MavState::MAV_STATE_ACTIVE
    } else {
        MavState::MAV_STATE_STANDBY
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: s.custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status,
        mavlink_version: 3,
    })
}

pub fn attitude(s: &Snapshot) -> MavMessage {
    let e = Euler::from_quaternion(&s.state.attitude);
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: (s.time_us / 1000) as u32,
        roll: e.roll as f32,
        pitch: e.pitch as f32,
        yaw: e.yaw as f32,
        rollspeed: s.state.body_rates.x as f32,
        pitchspeed: s.state.body_rates.y as f32,
        yawspeed: s.state.body_rates.z as f32,
    })
}

pub fn attitude_quaternion(s: &Snapshot) -> MavMessage {
    let q = s.state.attitude.quaternion();
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: (s.time_us / 1000) as u32,
        q1: q.w as f32,
        q2: q.i as f32,
        q3: q.j as f32,
        q4: q.k as f32,
        rollspeed: s.state.body_rates.x as f32,
        pitchspeed: s.state.body_rates.y as f32,
        yawspeed: s.state.body_rates.z as f32,
        repr_offset_q: [0.0; 4],
    })
}

pub fn local_position(s: &Snapshot) -> MavMessage {
    let (p, v) = (s.state.position, s.state.velocity);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: (s.time_us / 1000) as u32,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
    })
}

fn cm(x: f64) -> i16 {
    (x * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

pub fn global_position(s: &Snapshot) -> Option<MavMessage> {
    let origin = s.origin?;
    let geo = origin.offset(&s.state.position);
    let home_alt = s.home.map(|(_, g)| g.altitude).unwrap_or(origin.altitude);
    let yaw = Euler::from_quaternion(&s.state.attitude)
        .yaw
        .to_degrees()
        .rem_euclid(360.0);
    Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: (s.time_us / 1000) as u32,
        lat: (geo.latitude * 1e7).round() as i32,
        lon: (geo.longitude * 1e7).round() as i32,
        alt: (geo.altitude * 1000.0).round() as i32,
        relative_alt: ((geo.altitude - home_alt) * 1000.0).round() as i32,
        vx: cm(s.state.velocity.x),
        vy: cm(s.state.velocity.y),
        vz: cm(s.state.velocity.z),
        hdg: ((yaw * 100.0).round() as u16) % 36000,
    }))
}

pub fn home_position(s: &Snapshot) -> Option<MavMessage> {
    let (local, geo) = s.home?;
    Some(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: (geo.latitude * 1e7).round() as i32,
        longitude: (geo.longitude * 1e7).round() as i32,
        altitude: (geo.altitude * 1000.0).round() as i32,
        x: local.x as f32,
        y: local.y as f32,
        z: local.z as f32,
        q: [1.0, 0.0, 0.0, 0.0],
        approach_x: 0.0,
        approach_y: 0.0,
        approach_z: 0.0,
        time_usec: s.time_us,
    }))
}

pub fn gps_raw(s: &Snapshot) -> Option<MavMessage> {
    let g = s.last_gps?;
    let v = g.velocity;
    Some(MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec: g.time_us,
        lat: (g.position.latitude * 1e7).round() as i32,
        lon: (g.position.longitude * 1e7).round() as i32,
        alt: (g.position.altitude * 1000.0).round() as i32,
        eph: (g.eph * 100.0) as u16,
        epv: (g.epv * 100.0) as u16,
        vel: (v.xy().norm() * 100.0) as u16,
        cog: ((v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0) as u16) % 36000,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: g.satellites,
        alt_ellipsoid: 0,
        h_acc: (g.eph * 1000.0) as u32,
        v_acc: (g.epv * 1000.0) as u32,
        vel_acc: 0,
        hdg_acc: 0,
        yaw: 0,
    }))
}

pub fn extended_sys_state(s: &Snapshot) -> MavMessage {
    let landed_state = match s.landed_state {
        LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
        LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
        LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
    };
    MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
        landed_state,
    })
}

pub fn sys_status(s: &Snapshot) -> MavMessage {
    use MavSysStatusSensor as S;
    let st = &s.status;
    let present = S::MAV_SYS_STATUS_SENSOR_BATTERY
        | S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_3D_MAG
        | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | S::MAV_SYS_STATUS_SENSOR_GPS
        | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_AHRS
        | S::MAV_SYS_STATUS_PREARM_CHECK;
    let mut health = S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    let live = !s.sensor_timeout;
    for (ok, bit) in [
        (
            st.imu_ok && live,
            S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL,
        ),
        (st.mag_ok && live, S::MAV_SYS_STATUS_SENSOR_3D_MAG),
        (
            st.baro_ok && live,
            S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
        ),
        (st.gps_ok && live, S::MAV_SYS_STATUS_SENSOR_GPS),
        (
            st.attitude_ok && st.position_ok && live,
            S::MAV_SYS_STATUS_AHRS,
        ),
        (
            st.ready() && live && !s.armed,
            S::MAV_SYS_STATUS_PREARM_CHECK,
        ),
        (
            s.battery.warning < BatteryWarning::Critical,
            S::MAV_SYS_STATUS_SENSOR_BATTERY,
        ),
    ] {
        if ok {
            health |= bit;
        }
    }
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: (s.battery.voltage * 1000.0).round().clamp(0.0, 65534.0) as u16,
        current_battery: (s.battery.current * 100.0).round().clamp(-1.0, 32767.0) as i16,
        battery_remaining: (s.battery.remaining * 100.0).round().clamp(0.0, 100.0) as i8,
        drop_rate_comm: 0,
        errors_comm: 0,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
    })
}

pub fn vfr_hud(s: &Snapshot) -> MavMessage {
    let v = s.state.velocity;
    let yaw = Euler::from_quaternion(&s.state.attitude)
        .yaw
        .to_degrees()
        .rem_euclid(360.0);
    let alt = s
        .origin
        .map(|o| o.altitude - s.state.position.z)
        .unwrap_or(-s.state.position.z);
    MavMessage::VFR_HUD(VFR_HUD_DATA {
        airspeed: v.norm() as f32,
        groundspeed: v.xy().norm() as f32,
        alt: alt as f32,
        climb: -v.z as f32,
        heading: yaw as i16,
        throttle: (s.thrust_ratio * 50.0).clamp(0.0, 100.0) as u16,
    })
}

pub fn system_time(s: &Snapshot) -> MavMessage {
    let unix_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
        time_unix_usec: unix_us,
        time_boot_ms: (s.time_us / 1000) as u32,
    })
}

/// BATTERY_STATUS of the simulated pack (PX4 SITL's: one LiPo).
pub fn battery_status(s: &Snapshot) -> MavMessage {
    let b = &s.battery;
    // as PX4 reports a pack without cell monitoring: the pack's voltage in the first cell
    // field, the other cells unknown
    let mut voltages = [u16::MAX; 10];
    voltages[0] = (b.voltage * 1000.0).round().clamp(0.0, 65534.0) as u16;
    let charge_state = match b.warning {
        BatteryWarning::None => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
        BatteryWarning::Low => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
        BatteryWarning::Critical => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
        BatteryWarning::Emergency => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
    };
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: b.consumed_mah.round().clamp(0.0, i32::MAX as f64) as i32,
        energy_consumed: -1,
        temperature: i16::MAX,
        voltages,
        current_battery: (b.current * 100.0).round().clamp(-1.0, 32767.0) as i16,
        id: 0,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining: (b.remaining * 100.0).round().clamp(0.0, 100.0) as i8,
        time_remaining: 0,
        charge_state,
        voltages_ext: [0; 4],
        mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask: MavBatteryFault::empty(),
    })
}

/// GPS_GLOBAL_ORIGIN: the local frame's origin, once set.
pub fn gps_global_origin(s: &Snapshot) -> Option<MavMessage> {
    let o = s.origin?;
    Some(MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: (o.latitude * 1e7).round() as i32,
        longitude: (o.longitude * 1e7).round() as i32,
        altitude: (o.altitude * 1000.0).round() as i32,
        time_usec: s.time_us,
    }))
}

/// ALTITUDE: AMSL and above home, from the estimate (NaN where not known yet).
pub fn altitude(s: &Snapshot) -> MavMessage {
    let amsl = s
        .origin
        .map_or(f64::NAN, |o| o.altitude - s.state.position.z);
    let home = s.home.map_or(f64::NAN, |(_, g)| g.altitude);
    MavMessage::ALTITUDE(ALTITUDE_DATA {
        time_usec: s.time_us,
        altitude_monotonic: amsl as f32,
        altitude_amsl: amsl as f32,
        altitude_local: -s.state.position.z as f32,
        altitude_relative: (amsl - home) as f32,
        altitude_terrain: f32::NAN,
        bottom_clearance: f32::NAN,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demand_is_the_earliest_slot_of_the_links_still_there() {
        let d = StreamDemand::default();
        assert_eq!(d.earliest(), None);
        let (a, b) = (d.slot(), d.clone().slot());
        assert_eq!(d.earliest(), Some(0));
        a.set(60_000);
        b.set(40_000);
        assert_eq!(d.earliest(), Some(40_000));
        drop(b);
        assert_eq!(d.earliest(), Some(60_000));
        a.set(u64::MAX);
        assert_eq!(d.earliest(), Some(u64::MAX));
        drop(a);
        assert_eq!(d.earliest(), None);
    }
}
