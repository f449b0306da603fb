//! Every parameter, declared once: name (PX4's where the meaning is the same), default, range,
//! unit and a one-line description. The MAVLink parameter protocol, the file the parameters
//! persist in and `docs/PARAMS.md` are all generated from this table.

use std::collections::BTreeMap;
use std::path::Path;

/// How a parameter travels in PARAM_VALUE (MAV_PARAM_TYPE).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamType {
    /// MAV_PARAM_TYPE_REAL32 (9).
    Float,
    /// MAV_PARAM_TYPE_INT32 (6).
    Int,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamDef {
    pub name: &'static str,
    pub kind: ParamType,
    pub default: f32,
    pub min: f32,
    pub max: f32,
    pub unit: &'static str,
    pub description: &'static str,
}

const fn float(
    name: &'static str,
    default: f32,
    min: f32,
    max: f32,
    unit: &'static str,
    description: &'static str,
) -> ParamDef {
    ParamDef {
        name,
        kind: ParamType::Float,
        default,
        min,
        max,
        unit,
        description,
    }
}

const fn int(
    name: &'static str,
    default: f32,
    min: f32,
    max: f32,
    description: &'static str,
) -> ParamDef {
    ParamDef {
        name,
        kind: ParamType::Int,
        default,
        min,
        max,
        unit: "",
        description,
    }
}

/// The table.
#[rustfmt::skip]
pub const PARAMS: &[ParamDef] = &[
    int("KES_CTRL", 0.0, 0.0, 1.0, "Controller: 0 PID cascade, 1 LQ-servo (LQR)"),
    int("KES_EST_SRC", 0.0, 0.0, 1.0, "State source: 0 estimator, 1 ground truth (HIL_STATE_QUATERNION)"),
    float("KES_POS_RATE", 50.0, 10.0, 250.0, "Hz", "Rate of the position and velocity loops (a divider of the sensor rate)"),
    float("KES_MAG_DECL", 3.0, -180.0, 180.0, "deg", "Magnetic declination used by the attitude filter"),
    float("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "Takeoff altitude above home when NAV_TAKEOFF gives none"),
    float("MPC_TKO_SPEED", 3.0, 0.5, 5.0, "m/s", "Climb speed of a takeoff"),
    float("MPC_LAND_SPEED", 0.5, 0.2, 1.0, "m/s", "Descent speed near the ground when landing"),
    float("MPC_XY_P", 1.8, 0.0, 5.0, "1/s", "Horizontal position gain"),
    float("MPC_Z_P", 2.6, 0.0, 5.0, "1/s", "Vertical position gain"),
    float("MPC_XY_VEL_P_ACC", 4.6, 0.0, 10.0, "1/s", "Horizontal velocity P gain (m/s² per m/s)"),
    float("MPC_XY_VEL_I_ACC", 0.3, 0.0, 10.0, "1/s²", "Horizontal velocity I gain"),
    float("MPC_XY_VEL_D_ACC", 0.1, 0.0, 2.0, "", "Horizontal velocity D gain (on the measurement)"),
    float("MPC_Z_VEL_P_ACC", 8.0, 0.0, 15.0, "1/s", "Vertical velocity P gain"),
    float("MPC_Z_VEL_I_ACC", 1.0, 0.0, 10.0, "1/s²", "Vertical velocity I gain"),
    float("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "Vertical velocity D gain (on the measurement)"),
    float("MPC_XY_VEL_MAX", 12.0, 0.5, 20.0, "m/s", "Horizontal speed limit"),
    float("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Climb speed limit"),
    float("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Descent speed limit"),
    float("MPC_TILTMAX_AIR", 42.0, 20.0, 89.0, "deg", "Tilt limit in flight"),
    float("MC_ROLL_P", 9.0, 0.0, 20.0, "1/s", "Roll attitude gain"),
    float("MC_PITCH_P", 9.3, 0.0, 20.0, "1/s", "Pitch attitude gain"),
    float("MC_YAW_P", 3.9, 0.0, 10.0, "1/s", "Yaw attitude gain"),
    float("MC_ROLLRATE_P", 18.0, 0.0, 60.0, "1/s", "Roll rate P gain (rad/s² per rad/s)"),
    float("MC_ROLLRATE_I", 10.0, 0.0, 60.0, "1/s²", "Roll rate I gain"),
    float("MC_ROLLRATE_D", 0.3, 0.0, 2.0, "", "Roll rate D gain (on the measurement)"),
    float("MC_PITCHRATE_P", 18.0, 0.0, 60.0, "1/s", "Pitch rate P gain"),
    float("MC_PITCHRATE_I", 10.0, 0.0, 60.0, "1/s²", "Pitch rate I gain"),
    float("MC_PITCHRATE_D", 0.3, 0.0, 2.0, "", "Pitch rate D gain (on the measurement)"),
    float("MC_YAWRATE_P", 16.0, 0.0, 40.0, "1/s", "Yaw rate P gain"),
    float("MC_YAWRATE_I", 8.0, 0.0, 40.0, "1/s²", "Yaw rate I gain"),
    float("MC_YAWRATE_D", 0.0, 0.0, 2.0, "", "Yaw rate D gain (on the measurement)"),
    float("MC_ROLLRATE_MAX", 220.0, 10.0, 1000.0, "deg/s", "Roll and pitch rate limit"),
    float("MC_YAWRATE_MAX", 200.0, 10.0, 1000.0, "deg/s", "Yaw rate limit"),
    float("KES_LQR_Q_POS", 117.0, 0.001, 1e4, "1/m²", "LQR weight on the position errors"),
    float("KES_LQR_Q_VEL", 0.55, 0.001, 1e4, "s²/m²", "LQR weight on the velocity errors"),
    float("KES_LQR_Q_ANG", 5.0, 0.001, 1e4, "1/rad²", "LQR weight on roll, pitch and yaw"),
    float("KES_LQR_Q_RATE", 0.073, 0.001, 1e4, "s²/rad²", "LQR weight on the Euler rates"),
    float("KES_LQR_Q_INT", 0.15, 0.0, 1e5, "1/(m²s²)", "LQR weight on the integrals of the x, y, z, yaw errors"),
    float("KES_LQR_R_THR", 0.57, 1e-4, 1e4, "1/N²", "LQR weight on the collective thrust"),
    float("KES_LQR_R_TRQ", 40.8, 1e-4, 1e6, "1/(N·m)²", "LQR weight on the roll and pitch torques"),
    float("KES_LQR_R_YAW", 192.0, 1e-4, 1e7, "1/(N·m)²", "LQR weight on the yaw torque"),
    float("COM_DISARM_LAND", 1.0, 0.0, 20.0, "s", "Disarm this long after a landing is detected"),
    float("COM_DISARM_PRFLT", 10.0, 0.0, 60.0, "s", "Disarm when armed on the ground without taking off this long"),
];

/// Why a PARAM_SET was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter '{0}'")]
    Unknown(String),
    #[error("{name} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        name: &'static str,
        value: f32,
        min: f32,
        max: f32,
    },
    #[error("{0} is an integer parameter")]
    NotAnInteger(&'static str),
    #[error("{0}: not a finite number")]
    NotFinite(&'static str),
    #[error("{0}")]
    Rejected(String),
}

/// The live values, in table order.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    values: Vec<f32>,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            values: PARAMS.iter().map(|p| p.default).collect(),
        }
    }
}

impl Params {
    pub fn index_of(name: &str) -> Option<usize> {
        PARAMS.iter().position(|p| p.name == name)
    }

    pub fn def(index: usize) -> Option<&'static ParamDef> {
        PARAMS.get(index)
    }

    pub fn count() -> usize {
        PARAMS.len()
    }

    /// The value of a parameter the table declares; an unknown name is a programming error.
    pub fn get(&self, name: &str) -> f32 {
        let i =
            Self::index_of(name).unwrap_or_else(|| panic!("parameter {name} is not in the table"));
        self.values[i]
    }

    pub fn get_index(&self, index: usize) -> Option<f32> {
        self.values.get(index).copied()
    }

    /// Sets a value after checking it against the table; returns the stored value.
    pub fn set(&mut self, name: &str, value: f32) -> Result<f32, ParamError> {
        let i = Self::index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let d = &PARAMS[i];
        if !value.is_finite() {
            return Err(ParamError::NotFinite(d.name));
        }
        if d.kind == ParamType::Int && value.fract() != 0.0 {
            return Err(ParamError::NotAnInteger(d.name));
        }
        if value < d.min || value > d.max {
            return Err(ParamError::OutOfRange {
                name: d.name,
                value,
                min: d.min,
                max: d.max,
            });
        }
        self.values[i] = value;
        Ok(value)
    }

    /// The values that differ from the defaults, as TOML (`NAME = value` lines).
    pub fn to_toml(&self) -> String {
        let mut map = BTreeMap::new();
        for (d, v) in PARAMS.iter().zip(&self.values) {
            if *v != d.default {
                map.insert(d.name.to_string(), toml::Value::Float(*v as f64));
            }
        }
        toml::to_string(&map).unwrap_or_default()
    }

    /// Loads a parameter file; every entry is checked as a PARAM_SET would be.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let map: BTreeMap<String, toml::Value> =
            toml::from_str(&text).map_err(|e| format!("{}: {}", path.display(), e.message()))?;
        let mut params = Self::default();
        for (name, value) in map {
            let v = match value {
                toml::Value::Float(f) => f as f32,
                toml::Value::Integer(i) => i as f32,
                other => {
                    return Err(format!(
                        "{}: {name} = {other}: not a number",
                        path.display()
                    ))
                }
            };
            params
                .set(&name, v)
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
        Ok(params)
    }

    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_toml())?;
        std::fs::rename(tmp, path)
    }
}

/// docs/PARAMS.md, generated from the table.
pub fn markdown() -> String {
    let mut s = String::from("# Kestrel parameters\n\nGenerated from `src/params/mod.rs` by `kestrel params`; do not edit by hand.\n\n| name | type | default | min | max | unit | description |\n|---|---|---|---|---|---|---|\n");
    for p in PARAMS {
        let kind = match p.kind {
            ParamType::Float => "float",
            ParamType::Int => "int",
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            p.name, kind, p.default, p.min, p.max, p.unit, p.description
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sound() {
        let mut names = std::collections::HashSet::new();
        for p in PARAMS {
            assert!(
                p.name.len() <= 16,
                "{} is longer than PARAM_VALUE's 16 characters",
                p.name
            );
            assert!(names.insert(p.name), "{} declared twice", p.name);
            assert!(
                p.min <= p.default && p.default <= p.max,
                "{} default outside its range",
                p.name
            );
        }
    }

    #[test]
    fn set_checks_range_type_and_name() {
        let mut p = Params::default();
        assert_eq!(p.set("MIS_TAKEOFF_ALT", 10.0), Ok(10.0));
        assert!(matches!(
            p.set("MIS_TAKEOFF_ALT", 1000.0),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            p.set("KES_CTRL", 0.5),
            Err(ParamError::NotAnInteger(_))
        ));
        assert!(matches!(p.set("NO_SUCH", 1.0), Err(ParamError::Unknown(_))));
        assert!(matches!(
            p.set("MPC_XY_P", f32::NAN),
            Err(ParamError::NotFinite(_))
        ));
        assert_eq!(p.get("MIS_TAKEOFF_ALT"), 10.0);
    }

    #[test]
    fn persistence_round_trips() {
        let mut p = Params::default();
        p.set("KES_CTRL", 1.0).unwrap();
        p.set("MPC_XY_P", 0.75).unwrap();
        let path = std::env::temp_dir().join(format!("kestrel-params-{}.toml", std::process::id()));
        p.save(&path).unwrap();
        assert_eq!(Params::load(&path).unwrap(), p);
        std::fs::write(&path, "MPC_XY_P = 99.0\n").unwrap();
        assert!(Params::load(&path).unwrap_err().contains("MPC_XY_P"));
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn the_docs_are_generated_from_the_table() {
        let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/PARAMS.md"))
            .unwrap();
        assert_eq!(
            docs,
            markdown(),
            "docs/PARAMS.md is stale: run `kestrel params > docs/PARAMS.md`"
        );
    }
}
