//! Vehicle parameters: the seeds' DraganFlyer by default, other vehicles from a TOML file.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::allocation::Rotor;

/// How the four rotors are laid out on the body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum FrameGeometry {
    /// The thesis's "+" (§3.1): 1 front, 2 right, 3 back, 4 left; 1 and 3 spin clockwise seen
    /// from above, 2 and 4 counter-clockwise.
    #[default]
    Plus,
    /// PX4's quad_x order: 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW.
    X,
}

/// Physical parameters of a quadrotor, SI units throughout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Vehicle {
    /// A name for people and logs.
    pub name: String,
    /// m, kg.
    pub mass: f64,
    /// g, m/s².
    pub gravity: f64,
    /// l, distance from the centre of gravity to each rotor axis, m.
    pub arm_length: f64,
    /// b in F = bΩ² (thesis eq. 3-11), N·s².
    pub thrust_coefficient: f64,
    /// d in τ = dΩ² (thesis eq. 3-11), N·m·s².
    pub drag_coefficient: f64,
    /// diag(Ixx, Iyy, Izz), kg·m².
    pub inertia: [f64; 3],
    /// J_R, inertia of one rotor about its spin axis (slides eq. 23), kg·m².
    pub rotor_inertia: f64,
    /// First-order motor lag from commanded to actual rotor speed, s.
    pub motor_time_constant: f64,
    /// Rotor speed at `controls[i] = 1`, rad/s.
    pub max_rotor_speed: f64,
    /// Rotor layout.
    pub frame: FrameGeometry,
    /// Linear aerodynamic drag per body axis on the airspeed, N·s/m.
    pub linear_drag: [f64; 3],
    /// Quadratic aerodynamic drag per body axis on the airspeed, N·s²/m².
    pub quadratic_drag: [f64; 3],
    /// Rotational aerodynamic damping per body axis, N·m·s/rad.
    pub angular_drag: [f64; 3],
}

impl Default for Vehicle {
    fn default() -> Self {
        Self::draganflyer()
    }
}

/// Why a vehicle description was refused.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("cannot read vehicle file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("vehicle file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("vehicle {field} = {value} is invalid: {why}")]
    Invalid {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
}

impl Vehicle {
    /// The DraganFlyer IV of the thesis's appendix C. Rotor inertia, motor lag, maximum rotor
    /// speed and drag are not in the seeds: J_R is Bouabdallah's OS4 value, the motor lag a
    /// typical small brushless motor, Ω_max gives a thrust-to-weight ratio of about 3.
    pub fn draganflyer() -> Self {
        Self {
            name: "DraganFlyer IV (thesis app. C)".into(),
            mass: 0.5,
            gravity: 9.81,
            arm_length: 0.225,
            thrust_coefficient: 3.13e-5,
            drag_coefficient: 9e-7,
            inertia: [0.0086, 0.0086, 0.0172],
            rotor_inertia: 3.357e-5,
            motor_time_constant: 0.02,
            max_rotor_speed: 350.0,
            frame: FrameGeometry::Plus,
            linear_drag: [0.05, 0.05, 0.08],
            quadratic_drag: [0.02, 0.02, 0.04],
            angular_drag: [2e-4, 2e-4, 2e-4],
        }
    }

    /// The same vehicle with every aerodynamic term removed, as the seeds' equations assume.
    pub fn without_aerodynamics(mut self) -> Self {
        self.linear_drag = [0.0; 3];
        self.quadratic_drag = [0.0; 3];
        self.angular_drag = [0.0; 3];
        self
    }

    /// Reads a vehicle from TOML; fields left out keep the DraganFlyer's values.
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, VehicleError> {
        let vehicle: Vehicle = toml::from_str(text).map_err(|e| VehicleError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        vehicle.validate()?;
        Ok(vehicle)
    }

    /// Reads a vehicle TOML file.
    pub fn load(path: &Path) -> Result<Self, VehicleError> {
        let text = std::fs::read_to_string(path).map_err(|source| VehicleError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks that every parameter is physical.
    pub fn validate(&self) -> Result<(), VehicleError> {
        let positive = [
            ("mass", self.mass),
            ("gravity", self.gravity),
            ("arm_length", self.arm_length),
            ("thrust_coefficient", self.thrust_coefficient),
            ("drag_coefficient", self.drag_coefficient),
            ("inertia[0]", self.inertia[0]),
            ("inertia[1]", self.inertia[1]),
            ("inertia[2]", self.inertia[2]),
            ("motor_time_constant", self.motor_time_constant),
            ("max_rotor_speed", self.max_rotor_speed),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(VehicleError::Invalid {
                    field,
                    value,
                    why: "must be finite and positive",
                });
            }
        }
        let non_negative = [
            ("rotor_inertia", self.rotor_inertia),
            (
                "linear_drag",
                self.linear_drag.iter().cloned().fold(0.0, f64::min),
            ),
            (
                "quadratic_drag",
                self.quadratic_drag.iter().cloned().fold(0.0, f64::min),
            ),
            (
                "angular_drag",
                self.angular_drag.iter().cloned().fold(0.0, f64::min),
            ),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(VehicleError::Invalid {
                    field,
                    value,
                    why: "must be finite and not negative",
                });
            }
        }
        if self.max_rotor_speed <= self.hover_rotor_speed() {
            return Err(VehicleError::Invalid {
                field: "max_rotor_speed",
                value: self.max_rotor_speed,
                why: "must exceed the hover rotor speed sqrt(mg/4b)",
            });
        }
        Ok(())
    }

    /// ω_H = sqrt(mg / 4b), the rotor speed at which the four rotors carry the weight (eq. 3-19).
    pub fn hover_rotor_speed(&self) -> f64 {
        (self.mass * self.gravity / (4.0 * self.thrust_coefficient)).sqrt()
    }

    /// The rotors of this vehicle's frame.
    pub fn rotors(&self) -> [Rotor; 4] {
        Rotor::layout(self.frame, self.arm_length)
    }

    /// Total thrust at full rotor speed over weight.
    pub fn thrust_to_weight(&self) -> f64 {
        4.0 * self.thrust_coefficient * self.max_rotor_speed.powi(2) / (self.mass * self.gravity)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draganflyer_hover_speed_is_the_thesis_value() {
        let v = Vehicle::draganflyer();
        // sqrt(0.5 * 9.81 / (4 * 3.13e-5)) = 197.9 rad/s
        assert!((v.hover_rotor_speed() - 197.94).abs() < 0.01);
        v.validate().unwrap();
    }

    #[test]
    fn toml_overrides_only_what_it_names() {
        let v = Vehicle::from_toml_str("mass = 0.6\nframe = \"x\"\n", "t.toml").unwrap();
        assert_eq!(v.mass, 0.6);
        assert_eq!(v.frame, FrameGeometry::X);
        assert_eq!(v.arm_length, 0.225);
    }

    #[test]
    fn bad_vehicle_files_are_refused_with_the_field() {
        let e = Vehicle::from_toml_str("mass = -1.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("mass"), "{e}");
        let e = Vehicle::from_toml_str("masss = 1.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("masss"), "{e}");
        let e = Vehicle::from_toml_str("max_rotor_speed = 100.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("hover"), "{e}");
    }
}
