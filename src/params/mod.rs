//! Every parameter, declared once: name (PX4's where the meaning is the same), default, range,
//! unit and a one-line description. The MAVLink parameter protocol, the file the parameters
//! persist in and `docs/PARAMS.md` are all generated from this table.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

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
    /// May change while armed. A parameter that may not (the controller choice, the state
    /// source, the loop rate) is refused by `Autopilot::set_param` until the next disarm.
    pub in_flight: bool,
}

impl ParamDef {
    /// Marks a parameter that may change only while disarmed.
    pub const fn disarmed_only(self) -> Self {
        Self {
            in_flight: false,
            ..self
        }
    }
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
        in_flight: true,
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
        in_flight: true,
    }
}

/// The table.
#[rustfmt::skip]
pub const PARAMS: &[ParamDef] = &[
    int("KES_CTRL", 0.0, 0.0, 1.0, "Controller: 0 PID cascade, 1 LQ-servo (LQR)").disarmed_only(),
    int("KES_EST_SRC", 0.0, 0.0, 1.0, "State source: 0 estimator, 1 ground truth (HIL_STATE_QUATERNION)").disarmed_only(),
    float("KES_POS_RATE", 50.0, 10.0, 250.0, "Hz", "Rate of the position and velocity loops (a divider of the sensor rate)").disarmed_only(),
    float("KES_MAG_DECL", 3.0, -180.0, 180.0, "deg", "Magnetic declination used by the attitude filter").disarmed_only(),
    int("MAV_SYS_ID", 1.0, 1.0, 254.0, "MAVLink system id; read at start (--sysid, then this, then --instance + 1)"),
    int("MAV_SIGN_CFG", 0.0, 0.0, 2.0, "MAVLink 2 signing, read-only (set by --signing-key, --require-signing): 0 off, 1 frames signed and checked, unsigned accepted, 2 signing required on every link"),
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
    float("MC_YAWRATE_I", 20.0, 0.0, 40.0, "1/s²", "Yaw rate I gain"),
    float("MC_YAWRATE_D", 0.0, 0.0, 2.0, "", "Yaw rate D gain (on the measurement)"),
    float("MC_ROLLRATE_MAX", 220.0, 10.0, 1000.0, "deg/s", "Roll and pitch rate limit"),
    float("MC_YAWRATE_MAX", 200.0, 10.0, 1000.0, "deg/s", "Yaw rate limit"),
    float("KES_LQR_Q_POS", 165.0, 0.001, 1e4, "1/m²", "LQR weight on the position errors"),
    float("KES_LQR_Q_VEL", 0.30, 0.001, 1e4, "s²/m²", "LQR weight on the velocity errors"),
    float("KES_LQR_Q_ANG", 0.646, 0.001, 1e4, "1/rad²", "LQR weight on roll and pitch"),
    float("KES_LQR_Q_RATE", 0.37, 0.001, 1e4, "s²/rad²", "LQR weight on the roll and pitch rates"),
    float("KES_LQR_Q_YAW", 8.14, 0.001, 1e4, "1/rad²", "LQR weight on the yaw error"),
    float("KES_LQR_Q_YAWRT", 0.00395, 0.001, 1e4, "s²/rad²", "LQR weight on the yaw rate"),
    float("KES_LQR_Q_INT", 0.15, 0.0, 1e5, "1/(m²s²)", "LQR weight on the integrals of the x, y, z, yaw errors"),
    float("KES_LQR_R_THR", 0.1425, 1e-6, 1e4, "s⁴/m²", "LQR weight on the collective per unit of mass, δu1/m (m/s²): the same on any vehicle"),
    float("KES_LQR_R_TRQ", 0.00101, 1e-8, 1e4, "s⁴/rad²", "LQR weight on the roll and pitch torques per unit of inertia, τ/J (rad/s²)"),
    float("KES_LQR_R_YAW", 0.00149, 1e-8, 1e5, "s⁴/rad²", "LQR weight on the yaw torque per unit of inertia, τ/Izz (rad/s²)"),
    int("MPC_USE_HTE", 1.0, 0.0, 1.0, "Hover thrust from the hover-thrust estimator (1) or fixed at MPC_THR_HOVER (0)"),
    float("MPC_THR_HOVER", 0.0, 0.0, 0.9, "", "Hover thrust over the model's maximum thrust, where the estimator starts; 0: from the vehicle model (m·g over 4·b·Ω_max²)"),
    float("HTE_HT_NOISE", 0.0036, 0.0001, 1.0, "1/√s", "Hover-thrust estimator: random-walk noise of the hover thrust (normalised thrust)"),
    float("HTE_HT_ERR_INIT", 0.1, 0.0, 0.5, "", "Hover-thrust estimator: initial 1σ error of the hover thrust (normalised thrust)"),
    float("HTE_ACC_GATE", 3.0, 1.0, 20.0, "SD", "Hover-thrust estimator: innovation gate of the acceleration"),
    float("HTE_VXY_THR", 10.0, 1.0, 20.0, "m/s", "Hover-thrust estimator: no fusion above this horizontal speed"),
    float("HTE_VZ_THR", 2.0, 1.0, 10.0, "m/s", "Hover-thrust estimator: no fusion above this vertical speed"),
    float("LNDMC_Z_VEL_MAX", 0.25, 0.1, 10.0, "m/s", "Land detector: vertical speed below which the vehicle counts as not moving vertically"),
    float("LNDMC_XY_VEL_MAX", 0.5, 0.1, 10.0, "m/s", "Land detector: horizontal speed below which the vehicle counts as not moving horizontally"),
    float("LNDMC_ROT_MAX", 20.0, 5.0, 360.0, "deg/s", "Land detector: body rate below which the vehicle counts as not rotating"),
    float("LNDMC_LOW_T_THR", 0.7, 0.1, 0.95, "", "Land detector: collective below this fraction of the estimated hover thrust counts as low"),
    float("FD_FAIL_R", 60.0, 0.0, 180.0, "deg", "Failure detector: roll beyond this for FD_FAIL_R_TTRI terminates the flight (motors off); 0 disables"),
    float("FD_FAIL_P", 60.0, 0.0, 180.0, "deg", "Failure detector: pitch beyond this for FD_FAIL_P_TTRI terminates the flight (motors off); 0 disables"),
    float("FD_FAIL_R_TTRI", 0.3, 0.02, 5.0, "s", "Failure detector: how long roll must exceed FD_FAIL_R"),
    float("FD_FAIL_P_TTRI", 0.3, 0.02, 5.0, "s", "Failure detector: how long pitch must exceed FD_FAIL_P"),
    float("KES_FD_TKO_T", 1.0, 0.0, 5.0, "s", "ESC check: for this long after liftoff the attitude must respond to the commanded torque as the model predicts, or the motors stop; 0 disables"),
    float("COM_DISARM_LAND", 1.0, 0.0, 20.0, "s", "Disarm this long after a landing is detected"),
    float("COM_DISARM_PRFLT", 10.0, 0.0, 60.0, "s", "Disarm when armed on the ground without taking off this long"),
    float("GF_MAX_VER_DIST", 120.0, 0.0, 10000.0, "m", "Maximum vertical distance the vehicle can be from home: a target above it (takeoff, reposition, mission item, offboard position) is refused, and flying above it is a geofence breach (GF_ACTION); 0 disables"),
    float("GF_MAX_HOR_DIST", 0.0, 0.0, 1e6, "m", "Maximum horizontal distance the vehicle can be from home: a target beyond it is refused, and flying beyond it is a geofence breach (GF_ACTION); 0 disables"),
    float("KES_GND_MARGIN", 0.0, 0.0, 1000.0, "m", "How far below home's altitude a target may lie (ground lower than home); a target lower still is refused. A target at or below the ground lands there"),
    int("GF_ACTION", 2.0, 0.0, 5.0, "Geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land (PX4's values)"),
    // what a ground station reads to call the vehicle set up (QGroundControl's Setup view)
    int("SYS_AUTOSTART", 22100.0, 0.0, 9999999.0, "Airframe id: 22100 is Kestrel's SITL quadrotor (the vehicle itself comes from --vehicle)"),
    int("SYS_HAS_MAG", 1.0, 0.0, 1.0, "A magnetometer is fitted (1) and gives the heading; 0: its samples are ignored, there is no heading source and arming needs force"),
    int("CAL_GYRO0_ID", 1310988.0, 0.0, 16777215.0, "Device id of the calibrated gyroscope (the simulated IMU's)"),
    int("CAL_ACC0_ID", 1310988.0, 0.0, 16777215.0, "Device id of the calibrated accelerometer (the simulated IMU's)"),
    int("CAL_MAG0_ID", 197388.0, 0.0, 16777215.0, "Device id of the calibrated magnetometer (the simulated one)"),
    int("CAL_BARO0_ID", 6620172.0, 0.0, 16777215.0, "Device id of the barometer (the simulated one)"),
    int("COM_RC_IN_MODE", 1.0, 0.0, 4.0, "Manual input: 0 RC only (Kestrel has no RC: MANUAL_CONTROL ignored), 1 MAVLink MANUAL_CONTROL, 2 and 3 RC or MAVLink (MAVLink here), 4 none (MANUAL_CONTROL ignored)"),
    float("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "MANUAL_CONTROL silent this long in POSCTL or ALTCTL: manual input lost, Hold"),
    float("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "Horizontal speed of a reposition, a return and a mission leg"),
    float("MPC_VEL_MANUAL", 10.0, 0.5, 20.0, "m/s", "Horizontal speed at full stick in POSCTL"),
    float("MPC_ACC_HOR", 3.0, 0.5, 15.0, "m/s²", "Horizontal acceleration limit of auto modes"),
    float("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "m/s³", "Jerk limit of auto modes: how fast the reference's acceleration may change (S-curve starts, brakes and corners)"),
    float("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "Yaw rate at full stick in POSCTL and ALTCTL"),
    float("RTL_RETURN_ALT", 60.0, 0.0, 1000.0, "m", "Return to launch: climb to this height above home first if lower"),
    float("RTL_DESCEND_ALT", 30.0, 2.0, 500.0, "m", "Return to launch: descend to this height above home over home, then land"),
    float("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "Return to launch: hover this long at RTL_DESCEND_ALT before landing (-1: stay)"),
    float("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "s", "Ground-station heartbeat silent this long (simulated and wall time): data link lost"),
    int("NAV_DLL_ACT", 0.0, 0.0, 6.0, "Data-link-loss action: 0 off, 1 Hold, 2 Return, 3 Land, 6 disarm (PX4's values)"),
    float("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoints silent this long: offboard lost, Hold"),
    int("BAT1_N_CELLS", 4.0, 1.0, 16.0, "Battery cells in series"),
    float("BAT1_CAPACITY", 5000.0, 50.0, 100000.0, "mAh", "Battery capacity"),
    float("BAT1_V_CHARGED", 4.05, 3.0, 4.5, "V", "Cell voltage when full"),
    float("BAT1_V_EMPTY", 3.6, 2.5, 4.0, "V", "Cell voltage when empty (no load)"),
    float("BAT1_R_INTERNAL", 0.005, 0.0, 0.2, "Ω", "Internal resistance per cell: the voltage sags under load by it"),
    float("BAT_LOW_THR", 0.15, 0.12, 0.5, "", "Remaining charge below which the battery is low: a warning"),
    float("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "Remaining charge below which the battery is critical: COM_LOW_BAT_ACT"),
    float("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "", "Remaining charge below which the battery is dying: land"),
    int("COM_LOW_BAT_ACT", 3.0, 0.0, 3.0, "Low-battery action: 0 warn only, 2 land at critical, 3 return at critical and land at emergency (PX4's values)"),
    int("SIM_BAT_ENABLE", 1.0, 0.0, 1.0, "Simulate the battery (0: always full)"),
    float("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "The simulated battery drains to this charge and no lower"),
    float("KES_BAT_HOVER_A", 20.0, 0.0, 500.0, "A", "Simulated battery: current drawn at hover thrust (it scales with thrust^1.5, plus 0.5 A for the electronics)"),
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
    /// The parameter may change only while disarmed (`ParamDef::in_flight` is false). The text
    /// is the STATUSTEXT the client sees, and fits one (at most 50 characters).
    #[error("{0} refused while armed: disarm first")]
    NotWhileArmed(&'static str),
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

/// FNV-1a: parameter names are short and trusted to be few, so a simple hash beats SipHash.
#[derive(Default)]
struct NameHasher(u64);

impl std::hash::Hasher for NameHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        let mut h = if self.0 == 0 {
            0xcbf2_9ce4_8422_2325
        } else {
            self.0
        };
        for b in bytes {
            h = (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3);
        }
        self.0 = h;
    }
}

type NameIndex =
    std::collections::HashMap<&'static str, usize, std::hash::BuildHasherDefault<NameHasher>>;

/// The table's index by name, built once: `get` runs several times per control step.
fn name_index() -> &'static NameIndex {
    static INDEX: std::sync::OnceLock<NameIndex> = std::sync::OnceLock::new();
    INDEX.get_or_init(|| {
        let mut index = NameIndex::default();
        for (i, p) in PARAMS.iter().enumerate() {
            // the first of a repeated name, as a search in table order finds it
            index.entry(p.name).or_insert(i);
        }
        index
    })
}

impl Params {
    pub fn index_of(name: &str) -> Option<usize> {
        name_index().get(name).copied()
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

    /// What a save writes: a header (so a file kestrel wrote is never empty) and the values
    /// that differ from the defaults.
    pub fn file_text(&self) -> String {
        format!("{FILE_HEADER}{}", self.to_toml())
    }

    /// Loads a parameter file; every entry is checked as a PARAM_SET would be. An empty file
    /// (or one of comments only) means "no overrides": saves never leave one behind, so it was
    /// written so on purpose. Temporaries of interrupted saves beside it are not read.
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

    /// Saves atomically: writes a temporary beside `path` (never `path` itself, whatever its
    /// name), flushes it to disk, renames it over `path` and flushes the directory. A kill at
    /// any moment leaves either the old file or the new one, complete; at worst a temporary
    /// named `.<file name>.<pid>-<n>.tmp` stays behind, which loading ignores and later saves
    /// remove once its process is gone.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        save_atomically(path, self.file_text().as_bytes())
    }
}

/// Replaces `path` with `bytes` so that a kill or a power cut at any moment leaves either the
/// old file or the new one: a synced temporary beside it, renamed over it, the folder synced.
pub fn save_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    remove_stale_temps(path);
    let tmp = temp_path(path);
    let result = write_synced(&tmp, path, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .and_then(|()| sync_directory(path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

const FILE_HEADER: &str =
    "# Kestrel parameters that differ from their defaults (see docs/PARAMS.md)\n";

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "params".into())
}

fn directory_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// The temporary a save of `path` writes: `.<file name>.<pid>-<n>.tmp` in the same directory
/// (the rename must not cross file systems). It is longer than the file name, so it is never
/// the target, and it differs between processes and between saves of one process.
fn temp_path(path: &Path) -> PathBuf {
    static SAVES: AtomicU64 = AtomicU64::new(0);
    let n = SAVES.fetch_add(1, Ordering::Relaxed);
    directory_of(path).join(format!(
        ".{}.{}-{n}.tmp",
        file_name(path),
        std::process::id()
    ))
}

/// The process id in a temporary's name, when `candidate` is a temporary of a save of `path`.
fn temp_owner(path: &Path, candidate: &str) -> Option<u32> {
    let middle = candidate
        .strip_prefix(&format!(".{}.", file_name(path)))?
        .strip_suffix(".tmp")?;
    let (pid, n) = middle.split_once('-')?;
    if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = i32::try_from(pid) else {
            return false;
        };
        // signal 0: existence check only
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

/// Removes the temporaries that killed saves of `path` left behind (those of processes that no
/// longer run); returns how many.
fn remove_stale_temps(path: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(directory_of(path)) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = temp_owner(path, &name)
            .is_some_and(|pid| pid != std::process::id() && !process_alive(pid));
        if stale && std::fs::remove_file(entry.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Writes `bytes` to `tmp` (with the permissions `like` has, if it exists) and flushes it.
fn write_synced(tmp: &Path, like: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(tmp)?;
    if let Ok(m) = std::fs::metadata(like) {
        let _ = f.set_permissions(m.permissions());
    }
    f.write_all(bytes)?;
    f.sync_all()
}

/// Flushes the directory entry of `path` (the rename) to disk.
fn sync_directory(path: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        std::fs::File::open(directory_of(path))?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        Ok(())
    }
}

/// docs/PARAMS.md, generated from the table.
pub fn markdown() -> String {
    let mut s = String::from("# Kestrel parameters\n\nGenerated from `src/params/mod.rs` by `kestrel params`; do not edit by hand.\n\n\"In flight\": whether a PARAM_SET is applied while armed. A parameter marked \"no\" is refused while armed (STATUSTEXT \"NAME refused while armed: disarm first\", and a PARAM_VALUE with the value it keeps); disarm to change it.\n\n| name | type | default | min | max | unit | in flight | description |\n|---|---|---|---|---|---|---|---|\n");
    for p in PARAMS {
        let kind = match p.kind {
            ParamType::Float => "float",
            ParamType::Int => "int",
        };
        let in_flight = if p.in_flight { "yes" } else { "no" };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            p.name, kind, p.default, p.min, p.max, p.unit, in_flight, p.description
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
    fn every_name_is_found_at_its_place_in_the_table_and_no_other() {
        for (i, p) in PARAMS.iter().enumerate() {
            assert_eq!(Params::index_of(p.name), Some(i), "{}", p.name);
        }
        for name in ["", "MPC_XY_", "mpc_xy_p", "MPC_XY_P ", "KES_CTRLX"] {
            assert_eq!(Params::index_of(name), None, "{name:?}");
        }
        let params = Params::default();
        assert_eq!(
            params.get("MPC_XY_P"),
            PARAMS[Params::index_of("MPC_XY_P").unwrap()].default
        );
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

    /// A fresh directory under the system's temporary one, removed by the caller.
    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("kestrel-params-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_temporary_is_never_the_target() {
        for name in [
            "params.toml",
            "params.tmp",
            "params",
            ".params.tmp",
            "x.1-2.tmp",
        ] {
            for dir in ["", "/some/dir", "rel/dir"] {
                let target = Path::new(dir).join(name);
                let tmp = temp_path(&target);
                assert_ne!(tmp, target);
                assert_ne!(temp_path(&target), tmp, "two saves share a temporary");
                assert_eq!(
                    tmp.parent().unwrap(),
                    directory_of(&target),
                    "{}",
                    tmp.display()
                );
                let tmp_name = tmp.file_name().unwrap().to_str().unwrap();
                assert_eq!(temp_owner(&target, tmp_name), Some(std::process::id()));
                assert_eq!(
                    temp_owner(&target, name),
                    None,
                    "the target is not a temporary"
                );
            }
        }
        assert_eq!(directory_of(Path::new("params.tmp")), PathBuf::from("."));
    }

    #[test]
    fn saves_to_a_tmp_name_round_trip_and_leave_no_temporary() {
        let d = scratch("tmpname");
        let mut p = Params::default();
        for name in ["params.tmp", "params.toml"] {
            let path = d.join(name);
            for v in [1.0f32, 2.5, 0.75] {
                p.set("MPC_XY_P", v).unwrap();
                p.save(&path).unwrap();
                assert_eq!(Params::load(&path).unwrap(), p);
            }
        }
        let mut left: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, ["params.tmp", "params.toml"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_saved_file_is_never_empty_and_an_empty_one_means_no_overrides() {
        let d = scratch("empty");
        let path = d.join("params.toml");
        Params::default().save(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with('#'), "{text:?}");
        assert_eq!(Params::load(&path).unwrap(), Params::default());
        // written so by a user: no overrides
        std::fs::write(&path, "").unwrap();
        assert_eq!(Params::load(&path).unwrap(), Params::default());
        // cut short: an error naming the file
        std::fs::write(&path, "MPC_XY_P = ").unwrap();
        let e = Params::load(&path).unwrap_err();
        assert!(e.contains("params.toml"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn temporaries_of_killed_saves_are_ignored_and_removed_once_their_process_is_gone() {
        let d = scratch("stale");
        let path = d.join("params.tmp");
        let mut p = Params::default();
        p.set("MPC_Z_P", 1.5).unwrap();
        p.save(&path).unwrap();
        // a dead process's half-written temporary (pid beyond pid_max), and a live one's
        let dead = d.join(".params.tmp.4194999-7.tmp");
        let alive = d.join(format!(".params.tmp.{}-999999.tmp", std::process::id()));
        let other = d.join(".other.toml.4194999-1.tmp");
        for f in [&dead, &alive, &other] {
            std::fs::write(f, "MPC_Z_P = 4.").unwrap();
        }
        assert_eq!(Params::load(&path).unwrap(), p, "a temporary was read");
        p.set("MPC_Z_P", 2.0).unwrap();
        p.save(&path).unwrap();
        assert!(!dead.exists(), "a dead save's temporary stayed");
        assert!(alive.exists(), "a live process's temporary was removed");
        assert!(other.exists(), "another file's temporary was removed");
        assert_eq!(Params::load(&path).unwrap(), p);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn flight_locked_parameters_are_marked_and_their_refusal_fits_a_statustext() {
        let locked: Vec<_> = PARAMS
            .iter()
            .filter(|p| !p.in_flight)
            .map(|p| p.name)
            .collect();
        assert_eq!(
            locked,
            ["KES_CTRL", "KES_EST_SRC", "KES_POS_RATE", "KES_MAG_DECL"]
        );
        for p in PARAMS {
            let text = ParamError::NotWhileArmed(p.name).to_string();
            assert!(text.len() <= 50, "{text:?} needs two STATUSTEXTs");
            assert!(
                text.contains("refused"),
                "a warning for the control loop's severity"
            );
        }
        assert!(markdown().contains("| KES_CTRL | int | 0 | 0 | 1 |  | no |"));
        assert!(markdown().contains("| GF_MAX_VER_DIST | float | 120 | 0 | 10000 | m | yes |"));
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
