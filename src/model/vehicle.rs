//! Vehicle parameters: the seeds' DraganFlyer by default, other vehicles from a TOML file.

use serde::{Deserialize, Serialize};
use std::path::Path;

use nalgebra::{Vector3, Vector4};

use super::allocation::{Allocation, Collective, Rotor, MAX_ROTORS};

/// A preset rotor layout, expanded to four [`RotorSpec`]s by [`FrameGeometry::rotors`].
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

impl FrameGeometry {
    /// The preset's four rotors with arm length `l` (centre of gravity to rotor axis), in its
    /// motor order; thrust and drag coefficients are the vehicle's.
    pub fn rotors(self, l: f64) -> Vec<RotorSpec> {
        let a = l / std::f64::consts::SQRT_2;
        let positions = match self {
            FrameGeometry::Plus => [(l, 0.0), (0.0, l), (-l, 0.0), (0.0, -l)],
            FrameGeometry::X => [(a, a), (-a, -a), (a, -a), (-a, a)],
        };
        positions
            .iter()
            .zip(self.directions())
            .map(|(&(x, y), direction)| RotorSpec {
                x,
                y,
                direction,
                thrust_coefficient: None,
                drag_coefficient: None,
            })
            .collect()
    }

    /// The preset's spin directions in its motor order.
    pub fn directions(self) -> [SpinDirection; 4] {
        use SpinDirection::{Ccw, Cw};
        match self {
            FrameGeometry::Plus => [Cw, Ccw, Cw, Ccw],
            FrameGeometry::X => [Ccw, Ccw, Cw, Cw],
        }
    }
}

/// Which way a rotor turns, seen from above (looking down the body's +z axis, FRD, when level).
///
/// The drag torque the rotor puts on the body is the reaction to the torque that drives it: a
/// counter-clockwise rotor yaws the body clockwise seen from above, which is positive yaw in FRD
/// (`+dΩ²` about body z), as PX4's `CA_ROTORn_KM > 0`; a clockwise rotor gives `−dΩ²` (KM < 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SpinDirection {
    /// Clockwise seen from above: angular momentum along body +z (down); yaw moment −dΩ².
    #[serde(rename = "cw")]
    Cw,
    /// Counter-clockwise seen from above: angular momentum along body −z (up); yaw moment +dΩ².
    #[serde(rename = "ccw")]
    Ccw,
}

impl SpinDirection {
    /// +1 for clockwise, −1 for counter-clockwise: the sign of the rotor's angular momentum
    /// along body z ([`Rotor::spin`]). PX4's KM sign is the opposite.
    pub fn spin(self) -> f64 {
        match self {
            SpinDirection::Cw => 1.0,
            SpinDirection::Ccw => -1.0,
        }
    }
}

/// One `[[rotor]]` entry of a vehicle TOML, as PX4's CA_ROTORn_PX / PY / KM.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorSpec {
    /// Rotor axis position forward of the centre of gravity (body FRD x), m.
    pub x: f64,
    /// Rotor axis position right of the centre of gravity (body FRD y), m.
    pub y: f64,
    /// `"cw"` or `"ccw"`, seen from above.
    pub direction: SpinDirection,
    /// b of this rotor (F = bΩ²), N·s²; the vehicle's `thrust_coefficient` when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thrust_coefficient: Option<f64>,
    /// d of this rotor (τ = dΩ²), N·m·s²; the vehicle's `drag_coefficient` when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drag_coefficient: Option<f64>,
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
    /// l, distance from the centre of gravity to each rotor axis of the `frame` preset, m
    /// (unused when `rotor` lists the rotors).
    pub arm_length: f64,
    /// b in F = bΩ² (thesis eq. 3-11), N·s²; every rotor's unless its entry says otherwise.
    pub thrust_coefficient: f64,
    /// d in τ = dΩ² (thesis eq. 3-11), N·m·s²; every rotor's unless its entry says otherwise.
    pub drag_coefficient: f64,
    /// diag(Ixx, Iyy, Izz), kg·m².
    pub inertia: [f64; 3],
    /// J_R, inertia of one rotor about its spin axis (slides eq. 23), kg·m².
    pub rotor_inertia: f64,
    /// First-order motor lag from commanded to actual rotor speed, s.
    pub motor_time_constant: f64,
    /// Rotor speed at `controls[i] = 1`, rad/s.
    pub max_rotor_speed: f64,
    /// Rotor layout preset, used when `rotor` is empty.
    pub frame: FrameGeometry,
    /// Linear aerodynamic drag per body axis on the airspeed, N·s/m.
    pub linear_drag: [f64; 3],
    /// Quadratic aerodynamic drag per body axis on the airspeed, N·s²/m².
    pub quadratic_drag: [f64; 3],
    /// Rotational aerodynamic damping per body axis, N·m·s/rad.
    pub angular_drag: [f64; 3],
    /// The rotors, in motor order (`controls[i]` drives `rotor[i]`): the `[[rotor]]` array of
    /// the TOML. Empty: the `frame` preset with `arm_length`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rotor: Vec<RotorSpec>,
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
    /// The rotors cannot fly the vehicle: a singular allocation, or a hover out of reach.
    #[error("vehicle rotor geometry is invalid: {0}")]
    Geometry(String),
    /// A description read from `path` was refused.
    #[error("vehicle file {path}: {source}")]
    InFile {
        path: String,
        source: Box<VehicleError>,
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
            rotor: Vec::new(),
        }
    }

    /// The same vehicle with every aerodynamic term removed, as the seeds' equations assume.
    pub fn without_aerodynamics(mut self) -> Self {
        self.linear_drag = [0.0; 3];
        self.quadratic_drag = [0.0; 3];
        self.angular_drag = [0.0; 3];
        self
    }

    /// Reads a vehicle from TOML; fields left out keep the DraganFlyer's values. The vehicle
    /// must be flyable by this build: a quadrotor ([`Vehicle::validate`]).
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, VehicleError> {
        let vehicle = Self::parse_toml(text, path)?;
        vehicle.validate().map_err(|e| in_file(path, e))?;
        Ok(vehicle)
    }

    /// Reads a vehicle from TOML with any number of rotors from 4 to [`MAX_ROTORS`], checking
    /// its physics and geometry ([`Vehicle::validate_model`]) but not that this build can fly it.
    pub fn parse_toml(text: &str, path: &str) -> Result<Self, VehicleError> {
        let parse_error = |message: String| VehicleError::Parse {
            path: path.to_string(),
            message,
        };
        let vehicle: Vehicle = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        // a preset and a rotor list together would leave one of them silently unused
        let table: toml::Table = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        if table.contains_key("rotor") {
            if vehicle.rotor.is_empty() {
                return Err(parse_error(
                    "`rotor` lists no rotors: give [[rotor]] entries or leave it out for the \
                     `frame` preset"
                        .into(),
                ));
            }
            for key in ["frame", "arm_length"] {
                if table.contains_key(key) {
                    return Err(parse_error(format!(
                        "`{key}` describes a preset layout and [[rotor]] lists the rotors: \
                         give one or the other"
                    )));
                }
            }
        }
        vehicle.validate_model().map_err(|e| in_file(path, e))?;
        Ok(vehicle)
    }

    /// The vehicle as TOML that [`Vehicle::from_toml_str`] reads back: without `frame` and
    /// `arm_length` when the rotors are listed (the derived `Serialize` writes every field).
    pub fn to_toml_string(&self) -> String {
        let mut table = toml::Table::try_from(self).expect("a vehicle is a TOML table");
        if !self.rotor.is_empty() {
            table.remove("frame");
            table.remove("arm_length");
        }
        table.to_string()
    }

    /// Reads a vehicle TOML file.
    pub fn load(path: &Path) -> Result<Self, VehicleError> {
        let text = std::fs::read_to_string(path).map_err(|source| VehicleError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks that every parameter is physical, that the rotors give independent thrust, roll,
    /// pitch and yaw torques with the weight carried within `max_rotor_speed`, and that there
    /// are four of them: the autopilot's output, the HIL link and the plant carry four motors.
    pub fn validate(&self) -> Result<(), VehicleError> {
        self.validate_model()?;
        let n = self.rotor_count();
        if n != 4 {
            return Err(VehicleError::Geometry(format!(
                "{n} rotors: the model and the mixer handle up to {MAX_ROTORS}, but the \
                 autopilot's output, the HIL link and the plant drive exactly 4"
            )));
        }
        Ok(())
    }

    /// [`Vehicle::validate`] for any rotor count from 4 to [`MAX_ROTORS`].
    pub fn validate_model(&self) -> Result<(), VehicleError> {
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
        let allocation =
            Allocation::from_rotors(&self.rotors()).map_err(|e| VehicleError::Geometry(e.0))?;
        if self.rotor.is_empty() {
            if self.max_rotor_speed <= self.hover_rotor_speed() {
                return Err(VehicleError::Invalid {
                    field: "max_rotor_speed",
                    value: self.max_rotor_speed,
                    why: "must exceed the hover rotor speed sqrt(mg/4b)",
                });
            }
        } else {
            // level hover with no torque: every rotor below its maximum (all are pushing, as
            // the allocation checked)
            let weight = self.mass * self.gravity;
            let hover = allocation.rotor_speeds_squared(&Vector4::new(weight, 0.0, 0.0, 0.0));
            for (i, w2) in hover.iter().enumerate() {
                if w2.sqrt() >= self.max_rotor_speed {
                    return Err(VehicleError::Geometry(format!(
                        "rotor {} must spin at {:.1} rad/s to hover, which is not below \
                         max_rotor_speed = {}",
                        i + 1,
                        w2.sqrt(),
                        self.max_rotor_speed
                    )));
                }
            }
        }
        Ok(())
    }

    /// The number of rotors.
    pub fn rotor_count(&self) -> usize {
        if self.rotor.is_empty() {
            4
        } else {
            self.rotor.len()
        }
    }

    /// The rotors as the TOML gives them: the `[[rotor]]` list, or the `frame` preset.
    pub fn rotor_specs(&self) -> Vec<RotorSpec> {
        if self.rotor.is_empty() {
            self.frame.rotors(self.arm_length)
        } else {
            self.rotor.clone()
        }
    }

    /// [`Rotor::spin`] of rotor `i` (0-based), without building the rotor list (for the plant's
    /// inner loop).
    pub fn rotor_spin(&self, i: usize) -> f64 {
        if self.rotor.is_empty() {
            self.frame.directions()[i].spin()
        } else {
            self.rotor[i].direction.spin()
        }
    }

    /// The rotors in motor order, coefficients resolved.
    pub fn rotors(&self) -> Vec<Rotor> {
        self.rotor_specs()
            .iter()
            .map(|r| Rotor {
                position: Vector3::new(r.x, r.y, 0.0),
                spin: r.direction.spin(),
                thrust_coefficient: r.thrust_coefficient.unwrap_or(self.thrust_coefficient),
                drag_coefficient: r.drag_coefficient.unwrap_or(self.drag_coefficient),
            })
            .collect()
    }

    /// Σbᵢ, the collective thrust per Ω² when every rotor spins at the same Ω, N·s².
    fn total_thrust_coefficient(&self) -> f64 {
        let rotors = self.rotors();
        let b0 = rotors[0].thrust_coefficient;
        if rotors.iter().all(|r| r.thrust_coefficient == b0) {
            // exactly 4b for the presets, as the thesis writes it
            rotors.len() as f64 * b0
        } else {
            rotors.iter().map(|r| r.thrust_coefficient).sum()
        }
    }

    /// ω_H = sqrt(mg / Σbᵢ), the rotor speed at which the rotors, all at the same speed, carry
    /// the weight: sqrt(mg / 4b) for a quadrotor (eq. 3-19). A vehicle whose rotors are not
    /// balanced hovers at the speeds of [`Vehicle::hover_rotor_speeds`] instead.
    pub fn hover_rotor_speed(&self) -> f64 {
        (self.mass * self.gravity / self.total_thrust_coefficient()).sqrt()
    }

    /// Each rotor's speed in a level hover with no torque, rad/s (the inverse allocation of
    /// u = (mg, 0, 0, 0)); all equal to [`Vehicle::hover_rotor_speed`] on a balanced vehicle.
    pub fn hover_rotor_speeds(&self) -> Vec<f64> {
        let allocation = Allocation::new(self);
        if let Collective::Uniform(_) = allocation.collective {
            return vec![self.hover_rotor_speed(); allocation.rotor_count()];
        }
        let weight = self.mass * self.gravity;
        allocation
            .rotor_speeds_squared(&Vector4::new(weight, 0.0, 0.0, 0.0))
            .iter()
            .map(|w2| w2.max(0.0).sqrt())
            .collect()
    }

    /// The largest collective thrust with no torque, N: every rotor at full speed on a balanced
    /// vehicle (Σbᵢ·Ω_max²), less when the rotors must hover unequally (the first to reach full
    /// speed limits it).
    pub fn max_collective_thrust(&self) -> f64 {
        let range = self.max_rotor_speed.powi(2);
        match Allocation::new(self).collective {
            Collective::Uniform(total_b) => total_b * range,
            Collective::Shaped(per_newton) => range / per_newton.max(),
        }
    }

    /// Total thrust with every rotor at full speed over weight.
    pub fn thrust_to_weight(&self) -> f64 {
        self.total_thrust_coefficient() * self.max_rotor_speed.powi(2) / (self.mass * self.gravity)
    }
}

impl Allocation {
    /// The allocation of `vehicle`'s rotors. Panics on a geometry [`Vehicle::validate`] refuses.
    /// (Here, with the vehicle: the allocation itself knows rotors only.)
    pub fn new(vehicle: &Vehicle) -> Self {
        Self::from_rotors(&vehicle.rotors())
            .unwrap_or_else(|e| panic!("vehicle {}: {e}", vehicle.name))
    }
}

fn in_file(path: &str, e: VehicleError) -> VehicleError {
    VehicleError::InFile {
        path: path.to_string(),
        source: Box::new(e),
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

    fn example(file: &str) -> Vehicle {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("vehicles")
            .join(file);
        Vehicle::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn example_vehicles_load() {
        let x = example("quad_x_1kg.toml");
        assert_eq!(
            (x.mass, x.thrust_coefficient, x.drag_coefficient),
            (1.0, 5e-6, 1e-7)
        );
        assert_eq!(x.inertia, [0.025, 0.025, 0.030]);
        assert_eq!((x.max_rotor_speed, x.motor_time_constant), (1000.0, 0.05));
        assert_eq!(x.frame, FrameGeometry::X);
        assert!((x.hover_rotor_speed() - 700.357).abs() < 1e-3);
        let fl = example("quad_fl_cw.toml");
        assert_eq!(fl.mass, 0.5);
        let specs = fl.rotor_specs();
        let signs: Vec<(f64, f64, SpinDirection)> = specs
            .iter()
            .map(|r| (r.x.signum(), r.y.signum(), r.direction))
            .collect();
        use SpinDirection::{Ccw, Cw};
        // FL-CW, FR-CCW, BR-CW, BL-CCW
        assert_eq!(
            signs,
            vec![(1., -1., Cw), (1., 1., Ccw), (-1., 1., Cw), (-1., -1., Ccw)]
        );
        assert!(fl.rotors().iter().all(|r| r.thrust_coefficient == 3.13e-5));
    }

    #[test]
    fn a_listed_x_layout_is_the_x_preset() {
        let a = 0.225 / std::f64::consts::SQRT_2;
        let text = format!(
            "[[rotor]]\nx = {a}\ny = {a}\ndirection = \"ccw\"\n\
             [[rotor]]\nx = {m}\ny = {m}\ndirection = \"ccw\"\n\
             [[rotor]]\nx = {a}\ny = {m}\ndirection = \"cw\"\n\
             [[rotor]]\nx = {m}\ny = {a}\ndirection = \"cw\"\n",
            m = -a
        );
        let listed = Vehicle::from_toml_str(&text, "t.toml").unwrap();
        let preset = Vehicle::from_toml_str("frame = \"x\"\n", "t.toml").unwrap();
        assert_eq!(listed.rotors(), preset.rotors());
        assert_eq!(Allocation::new(&listed), Allocation::new(&preset));
        // and a vehicle written back out reads the same
        let again = Vehicle::from_toml_str(&listed.to_toml_string(), "t.toml").unwrap();
        assert_eq!(again, listed);
    }

    #[test]
    fn per_rotor_coefficients_default_to_the_vehicles() {
        let text = "thrust_coefficient = 3e-5\n\
            [[rotor]]\nx = 0.2\ny = 0.0\ndirection = \"cw\"\nthrust_coefficient = 3.3e-5\n\
            [[rotor]]\nx = 0.0\ny = 0.2\ndirection = \"ccw\"\ndrag_coefficient = 1e-6\n\
            [[rotor]]\nx = -0.2\ny = 0.0\ndirection = \"cw\"\n\
            [[rotor]]\nx = 0.0\ny = -0.2\ndirection = \"ccw\"\n";
        let v = Vehicle::from_toml_str(text, "t.toml").unwrap();
        let r = v.rotors();
        assert_eq!(r[0].thrust_coefficient, 3.3e-5);
        assert_eq!(r[1].thrust_coefficient, 3e-5);
        assert_eq!(r[1].drag_coefficient, 1e-6);
        assert_eq!(r[2].drag_coefficient, 9e-7);
        assert_eq!((r[0].spin, r[1].spin), (1.0, -1.0));
    }

    #[test]
    fn geometry_errors_name_the_file_and_the_reason() {
        // all four clockwise
        let text = "[[rotor]]\nx = 0.2\ny = 0.2\ndirection = \"cw\"\n\
            [[rotor]]\nx = -0.2\ny = -0.2\ndirection = \"cw\"\n\
            [[rotor]]\nx = 0.2\ny = -0.2\ndirection = \"cw\"\n\
            [[rotor]]\nx = -0.2\ny = 0.2\ndirection = \"cw\"\n";
        let e = Vehicle::from_toml_str(text, "vehicles/bad.toml")
            .unwrap_err()
            .to_string();
        eprintln!("{e}");
        assert!(
            e.contains("vehicles/bad.toml") && e.contains("singular"),
            "{e}"
        );
        assert!(e.contains("yaw") && e.contains("same way"), "{e}");
        // a preset and a list
        let text = format!("frame = \"x\"\n{}", text.replace("\"cw\"\n\\\n", ""));
        let e = Vehicle::from_toml_str(&text, "b.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.toml") && e.contains("frame") && e.contains("[[rotor]]"),
            "{e}"
        );
        let e = Vehicle::from_toml_str(
            "arm_length = 0.3\n[[rotor]]\nx = 0.2\ny = 0.2\ndirection = \"cw\"\n",
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("arm_length"), "{e}");
        let e = Vehicle::from_toml_str("rotor = []\n", "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.toml") && e.contains("no rotors"), "{e}");
        // a typo inside a rotor, a direction that is not one
        let e = Vehicle::from_toml_str(
            "[[rotor]]\nx = 0.2\nyy = 0.2\ndirection = \"cw\"\n",
            "d.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("yy"), "{e}");
        let e = Vehicle::from_toml_str(
            "[[rotor]]\nx = 0.2\ny = 0.2\ndirection = \"clockwise\"\n",
            "d.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("clockwise"), "{e}");
        // hover out of reach on one rotor of an uneven vehicle
        let text = "max_rotor_speed = 210.0\n\
            [[rotor]]\nx = 0.2\ny = 0.0\ndirection = \"cw\"\nthrust_coefficient = 2.5e-5\n\
            [[rotor]]\nx = 0.0\ny = 0.2\ndirection = \"ccw\"\n\
            [[rotor]]\nx = -0.2\ny = 0.0\ndirection = \"cw\"\n\
            [[rotor]]\nx = 0.0\ny = -0.2\ndirection = \"ccw\"\n";
        let e = Vehicle::from_toml_str(text, "e.toml")
            .unwrap_err()
            .to_string();
        eprintln!("{e}");
        assert!(
            e.contains("e.toml") && e.contains("rotor 1") && e.contains("hover"),
            "{e}"
        );
    }

    #[test]
    fn a_hexa_is_a_model_but_not_flyable_here() {
        let mut text = String::new();
        for k in 0..6 {
            let angle = (30.0 + 60.0 * k as f64).to_radians();
            let dir = if k % 2 == 0 { "cw" } else { "ccw" };
            text += &format!(
                "[[rotor]]\nx = {}\ny = {}\ndirection = \"{dir}\"\n",
                0.3 * angle.cos(),
                0.3 * angle.sin()
            );
        }
        let v = Vehicle::parse_toml(&text, "hexa.toml").unwrap();
        assert_eq!(v.rotor_count(), 6);
        assert!((v.thrust_to_weight() - 6.0 * 3.13e-5 * 350.0f64.powi(2) / 4.905).abs() < 1e-9);
        let e = Vehicle::from_toml_str(&text, "hexa.toml")
            .unwrap_err()
            .to_string();
        eprintln!("{e}");
        assert!(
            e.contains("hexa.toml") && e.contains("6 rotors") && e.contains("exactly 4"),
            "{e}"
        );
    }

    #[test]
    fn the_design_documents_example_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/DESIGN.md");
        let doc = std::fs::read_to_string(path).unwrap();
        let start = doc.find("```toml\n").expect("a TOML example") + 8;
        let end = start + doc[start..].find("```").unwrap();
        let v = Vehicle::from_toml_str(&doc[start..end], "DESIGN.md").unwrap();
        assert_eq!(v.rotors()[1].thrust_coefficient, 3.2e-5);
        // uneven: rotor 2 reaches full speed last, so the torque-free maximum is below Σbᵢ·Ω²
        let all_out = (3.0 * 3.13e-5 + 3.2e-5) * 350.0f64.powi(2);
        assert!(v.max_collective_thrust() < all_out);
        assert!(v.max_collective_thrust() > 0.97 * all_out);
        let x = Vehicle::from_toml_str("frame = \"x\"\n", "t.toml").unwrap();
        assert_eq!(x.max_collective_thrust(), 4.0 * 3.13e-5 * 350.0f64.powi(2));
    }
}
