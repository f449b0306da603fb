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

use firmware_sim::sensors::SensorConfig;
use kestrel::model::geodesy::GeoPoint;
use nalgebra::Vector3;

mod case;
mod flight;
mod generator;
mod invariants;

pub use case::*;
pub use flight::*;
pub use generator::*;
pub use invariants::*;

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
