//! What the ground stations feed the commander besides commands: offboard setpoints, the
//! virtual joystick, the data link's state. Already checked for NaN and range by the links and
//! in the commander's units (local NED, SI).

use nalgebra::{UnitQuaternion, Vector3};

use crate::model::geodesy::GeoPoint;

/// One offboard setpoint (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, SET_ATTITUDE_TARGET),
/// with the fields its type_mask ignores left out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OffboardSetpoint {
    /// Local NED. Position, velocity and acceleration each as a whole vector or not at all.
    Trajectory {
        /// m.
        position: Option<Vector3<f64>>,
        /// m/s.
        velocity: Option<Vector3<f64>>,
        /// m/s².
        acceleration: Option<Vector3<f64>>,
        /// rad.
        yaw: Option<f64>,
        /// rad/s.
        yaw_rate: Option<f64>,
    },
    /// SET_ATTITUDE_TARGET: attitude (body to NED) and/or body rates, collective thrust 0..1.
    Attitude {
        attitude: Option<UnitQuaternion<f64>>,
        body_rates: Option<Vector3<f64>>,
        thrust: f64,
    },
}

/// MANUAL_CONTROL normalised: `pitch` forward +, `roll` right +, `yaw` clockwise +, each −1..1;
/// `throttle` 0..1 with 0.5 holding the altitude (QGroundControl's virtual joystick).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ManualInput {
    pub pitch: f64,
    pub roll: f64,
    pub yaw: f64,
    pub throttle: f64,
}

/// MAV_CMD_DO_REPOSITION: fields not given keep the current value (QGC's "pause" gives none).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Reposition {
    /// deg.
    pub latitude: Option<f64>,
    pub longitude: Option<f64>,
    /// AMSL, m.
    pub altitude: Option<f64>,
    /// rad.
    pub yaw: Option<f64>,
    /// Ground speed, m/s.
    pub ground_speed: Option<f64>,
    /// MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: enter Hold to go there (else only honoured in Hold).
    pub change_mode: bool,
}

/// Where a new home is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HomeRequest {
    /// Where the vehicle is now.
    Current,
    At(GeoPoint),
}
