//! Scenarios: the initial state (the thesis's x0) and events at simulated times — wind steps and
//! gusts, velocity and rate kicks (the thesis's "wind disturbance"), force impulses (its "side
//! jerk"), motor failures and loss of efficiency. Read from TOML; refused with file, line and
//! field when wrong.

use nalgebra::Vector3;
use serde::Deserialize;
use std::path::Path;

/// How the rotors start.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InitialRotors {
    /// At hover speed when starting in the air, stopped on the ground.
    #[default]
    Auto,
    Hover,
    Off,
}

/// How the turbulence is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TurbulenceModel {
    /// First-order Gauss-Markov per world axis: σ `turbulence`, correlation time
    /// `turbulence_time_constant`.
    #[default]
    GaussMarkov,
    /// MIL-F-8785C's Dryden model at low altitude (below 1000 ft), frozen turbulence carried by
    /// the steady wind: `turbulence` is σ_w (the vertical intensity, 0.1 × the wind at 20 ft),
    /// `turbulence_altitude` the height its length scales and σ_u/σ_w are taken at; u along
    /// the steady wind (north without wind), v across it, w vertical.
    Dryden,
}

/// The state at t = 0.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Initial {
    /// World NED position, m (z = −10 is 10 m up).
    pub position: [f64; 3],
    /// World NED velocity, m/s.
    pub velocity: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub attitude: [f64; 3],
    /// Body rates p, q, r, rad/s.
    pub body_rates: [f64; 3],
    pub rotors: InitialRotors,
}

impl Default for Initial {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            velocity: [0.0; 3],
            attitude: [0.0; 3],
            body_rates: [0.0; 3],
            rotors: InitialRotors::Auto,
        }
    }
}

/// Something that happens at a simulated time.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EventKind {
    /// The steady wind becomes `wind` (world NED, m/s).
    WindStep { wind: [f64; 3] },
    /// A 1−cos gust peaking at `wind` (added to the steady wind) over `duration` s.
    Gust { wind: [f64; 3], duration: f64 },
    /// Adds `velocity` (world NED, m/s) to the vehicle's velocity at once.
    VelocityKick { velocity: [f64; 3] },
    /// Adds `body_rates` (rad/s) to the body rates at once.
    RateKick { body_rates: [f64; 3] },
    /// A constant `force` (world NED, N) for `duration` s.
    ForceImpulse { force: [f64; 3], duration: f64 },
    /// A constant `torque` (body FRD, N·m) for `duration` s.
    TorqueImpulse { torque: [f64; 3], duration: f64 },
    /// Rotor `motor` (1-based, the frame's order) stops producing thrust.
    MotorFailure { motor: usize },
    /// Rotor `motor` produces `efficiency` (0..1) of its thrust and drag torque.
    MotorEfficiency { motor: usize, efficiency: f64 },
    /// The vehicle is put in this state at once (rotors keep their speed): the thesis's
    /// initial condition posed to an autopilot already hovering, for studies that start in the
    /// air on the two-process SITL. No sensor sees the jump happen (the IMU measures the
    /// motion before and after it), so an estimator in the loop starts from a wrong state.
    SetState {
        /// World NED position, m.
        position: [f64; 3],
        /// Roll, pitch, yaw, rad.
        attitude: [f64; 3],
        /// World NED velocity, m/s.
        #[serde(default)]
        velocity: [f64; 3],
        /// Body rates p, q, r, rad/s.
        #[serde(default)]
        body_rates: [f64; 3],
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    /// Simulated time, s.
    pub time: f64,
    pub kind: EventKind,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    initial: Initial,
    #[serde(default)]
    wind: Option<[f64; 3]>,
    #[serde(default)]
    turbulence: Option<f64>,
    #[serde(default)]
    turbulence_time_constant: Option<f64>,
    #[serde(default)]
    turbulence_model: Option<TurbulenceModel>,
    #[serde(default)]
    turbulence_altitude: Option<f64>,
    #[serde(default)]
    event: Vec<toml::Spanned<toml::Value>>,
}

/// A scenario: initial state, steady wind, events in time order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Scenario {
    pub name: String,
    pub initial: Initial,
    /// Steady wind from t = 0, world NED, m/s.
    pub wind: [f64; 3],
    /// σ of the seeded turbulence added to the wind on each axis, m/s (0: none).
    pub turbulence: f64,
    /// Correlation time of the turbulence, s (Gauss-Markov).
    pub turbulence_time_constant: f64,
    pub turbulence_model: TurbulenceModel,
    /// Height for Dryden's length scales, m.
    pub turbulence_altitude: f64,
    pub events: Vec<Event>,
}

/// A refused scenario file, naming the file, the line and the field.
#[derive(Debug, thiserror::Error)]
#[error("{path}:{line}: {field}: {message}")]
pub struct ScenarioError {
    pub path: String,
    pub line: usize,
    pub field: String,
    pub message: String,
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The line of `key = ...` inside `span` of `text`, or the span's first line.
fn line_of_key(text: &str, span: std::ops::Range<usize>, key: &str) -> usize {
    let start = span.start.min(text.len());
    let end = span.end.min(text.len()).max(start);
    let mut offset = start;
    for line in text[start..end].split_inclusive('\n') {
        let t = line.trim_start();
        if t.strip_prefix(key)
            .is_some_and(|rest| rest.trim_start().starts_with('='))
        {
            return line_of(text, offset);
        }
        offset += line.len();
    }
    line_of(text, start)
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            path: path.display().to_string(),
            line: 0,
            field: "-".into(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, path: &str) -> Result<Self, ScenarioError> {
        let err = |line, field: &str, message: String| ScenarioError {
            path: path.to_string(),
            line,
            field: field.to_string(),
            message,
        };
        let raw: RawScenario = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of(text, s.start)).unwrap_or(0);
            // toml names the key in its message ("unknown field `x`", "missing field `y`")
            let message = e.message().to_string();
            let field = message.split('`').nth(1).unwrap_or("-").to_string();
            err(line, &field, message)
        })?;
        let initial = raw.initial;
        for (field, v) in [
            ("initial.position", initial.position),
            ("initial.velocity", initial.velocity),
            ("initial.attitude", initial.attitude),
            ("initial.body_rates", initial.body_rates),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(err(0, field, "must be finite".into()));
            }
        }
        if initial.attitude[1].abs() >= std::f64::consts::FRAC_PI_2 {
            return Err(err(
                0,
                "initial.attitude",
                "pitch must be within ±π/2".into(),
            ));
        }
        let mut events = Vec::new();
        for (i, spanned) in raw.event.iter().enumerate() {
            let span = spanned.span();
            let line = line_of(text, span.start);
            let key_line = |key: &str| line_of_key(text, span.clone(), key);
            let field_prefix = format!("event[{i}]");
            let mut table = match spanned.get_ref() {
                toml::Value::Table(t) => t.clone(),
                _ => return Err(err(line, &field_prefix, "must be a table".into())),
            };
            let time = match table.remove("time") {
                Some(toml::Value::Float(t)) => t,
                Some(toml::Value::Integer(t)) => t as f64,
                Some(_) => {
                    return Err(err(
                        line,
                        &format!("{field_prefix}.time"),
                        "must be a number of seconds".into(),
                    ))
                }
                None => return Err(err(line, &format!("{field_prefix}.time"), "missing".into())),
            };
            let kind: EventKind =
                toml::Value::Table(table)
                    .try_into()
                    .map_err(|e: toml::de::Error| {
                        let message = e.message().to_string();
                        let field = message.split('`').nth(1).unwrap_or("kind").to_string();
                        err(
                            key_line(&field),
                            &format!("{field_prefix}.{field}"),
                            message,
                        )
                    })?;
            let e = Event { time, kind };
            let err = |_line: usize, field: &str, message: String| {
                let key = field.rsplit('.').next().unwrap_or(field);
                err(key_line(key), field, message)
            };
            let field = |name: &str| format!("{field_prefix}.{name}");
            if !(e.time.is_finite() && e.time >= 0.0) {
                return Err(err(
                    line,
                    &field("time"),
                    "must be finite and not negative".into(),
                ));
            }
            let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
            match &e.kind {
                EventKind::WindStep { wind } | EventKind::Gust { wind, .. } if !finite(wind) => {
                    return Err(err(line, &field("wind"), "must be finite".into()))
                }
                EventKind::VelocityKick { velocity } if !finite(velocity) => {
                    return Err(err(line, &field("velocity"), "must be finite".into()))
                }
                EventKind::RateKick { body_rates } if !finite(body_rates) => {
                    return Err(err(line, &field("body_rates"), "must be finite".into()))
                }
                EventKind::ForceImpulse { force, .. } if !finite(force) => {
                    return Err(err(line, &field("force"), "must be finite".into()))
                }
                EventKind::TorqueImpulse { torque, .. } if !finite(torque) => {
                    return Err(err(line, &field("torque"), "must be finite".into()))
                }
                EventKind::SetState {
                    position,
                    attitude,
                    velocity,
                    body_rates,
                } => {
                    for (name, v) in [
                        ("position", position),
                        ("attitude", attitude),
                        ("velocity", velocity),
                        ("body_rates", body_rates),
                    ] {
                        if !finite(v) {
                            return Err(err(line, &field(name), "must be finite".into()));
                        }
                    }
                    if attitude[1].abs() >= std::f64::consts::FRAC_PI_2 {
                        return Err(err(
                            line,
                            &field("attitude"),
                            "pitch must be within ±π/2".into(),
                        ));
                    }
                }
                _ => {}
            }
            match &e.kind {
                EventKind::Gust { duration, .. }
                | EventKind::ForceImpulse { duration, .. }
                | EventKind::TorqueImpulse { duration, .. }
                    if !(duration.is_finite() && *duration > 0.0) =>
                {
                    return Err(err(line, &field("duration"), "must be positive".into()))
                }
                EventKind::MotorFailure { motor } | EventKind::MotorEfficiency { motor, .. }
                    if !(1..=4).contains(motor) =>
                {
                    return Err(err(
                        line,
                        &field("motor"),
                        format!("{motor} is not a motor (1..4)"),
                    ))
                }
                EventKind::MotorEfficiency { efficiency, .. }
                    if !(0.0..=1.0).contains(efficiency) =>
                {
                    return Err(err(
                        line,
                        &field("efficiency"),
                        format!("{efficiency} is not in [0, 1]"),
                    ))
                }
                _ => {}
            }
            events.push(e);
        }
        if let Some(w) = raw.wind {
            if w.iter().any(|x| !x.is_finite()) {
                return Err(err(0, "wind", "must be finite".into()));
            }
        }
        let turbulence = raw.turbulence.unwrap_or(0.0);
        if !(turbulence.is_finite() && turbulence >= 0.0) {
            return Err(err(
                0,
                "turbulence",
                "must be finite and not negative".into(),
            ));
        }
        let turbulence_time_constant = raw.turbulence_time_constant.unwrap_or(2.0);
        if !(turbulence_time_constant.is_finite() && turbulence_time_constant > 0.0) {
            return Err(err(
                0,
                "turbulence_time_constant",
                "must be positive".into(),
            ));
        }
        let turbulence_altitude = raw.turbulence_altitude.unwrap_or(10.0);
        if !(turbulence_altitude.is_finite() && (1.0..=300.0).contains(&turbulence_altitude)) {
            return Err(err(
                0,
                "turbulence_altitude",
                "must be in [1, 300] m (Dryden's low-altitude model)".into(),
            ));
        }
        // stable: events at the same time keep the file's order
        events.sort_by(|a, b| a.time.total_cmp(&b.time));
        Ok(Self {
            name: raw.name.unwrap_or_else(|| path.to_string()),
            initial,
            wind: raw.wind.unwrap_or([0.0; 3]),
            turbulence,
            turbulence_time_constant,
            turbulence_model: raw.turbulence_model.unwrap_or_default(),
            turbulence_altitude,
            events,
        })
    }
}

/// The continuous part of the world over time: wind and the forces still acting.
#[derive(Clone, Debug, Default)]
pub struct Environment {
    steady_wind: Vector3<f64>,
    /// Current turbulence velocity, world NED, m/s.
    pub turbulence: Vector3<f64>,
    gusts: Vec<(f64, f64, Vector3<f64>)>,
    forces: Vec<(f64, f64, Vector3<f64>)>,
    torques: Vec<(f64, f64, Vector3<f64>)>,
}

impl Environment {
    pub fn new(steady_wind: Vector3<f64>) -> Self {
        Self {
            steady_wind,
            ..Default::default()
        }
    }

    pub fn set_wind(&mut self, wind: Vector3<f64>) {
        self.steady_wind = wind;
    }

    /// The steady wind now (without turbulence and gusts), world NED, m/s.
    pub fn steady_wind(&self) -> Vector3<f64> {
        self.steady_wind
    }

    pub fn add_gust(&mut self, start: f64, duration: f64, peak: Vector3<f64>) {
        self.gusts.push((start, duration, peak));
    }

    pub fn add_force(&mut self, start: f64, duration: f64, force: Vector3<f64>) {
        self.forces.push((start, duration, force));
    }

    pub fn add_torque(&mut self, start: f64, duration: f64, torque: Vector3<f64>) {
        self.torques.push((start, duration, torque));
    }

    /// Wind at time `t`, world NED, m/s.
    pub fn wind(&self, t: f64) -> Vector3<f64> {
        let mut w = self.steady_wind + self.turbulence;
        for &(start, duration, peak) in &self.gusts {
            if t >= start && t < start + duration {
                let phase = (t - start) / duration;
                w += peak * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * phase).cos());
            }
        }
        w
    }

    fn active(list: &[(f64, f64, Vector3<f64>)], t: f64) -> Vector3<f64> {
        list.iter()
            .filter(|(start, duration, _)| t >= *start && t < start + duration)
            .map(|(_, _, v)| *v)
            .sum()
    }

    /// External force at `t`, world NED, N.
    pub fn force(&self, t: f64) -> Vector3<f64> {
        Self::active(&self.forces, t)
    }

    /// External torque at `t`, body FRD, N·m.
    pub fn torque(&self, t: f64) -> Vector3<f64> {
        Self::active(&self.torques, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "thesis 4.2.2"
wind = [1.0, 0.0, 0.0]

[initial]
position = [2.0, 3.0, -10.0]
attitude = [0.2, 0.4, 0.8]

[[event]]
time = 5.0
kind = "rate_kick"
body_rates = [0.4, 0.6, 0.8]

[[event]]
time = 1.0
kind = "motor_efficiency"
motor = 2
efficiency = 0.8
"#;

    #[test]
    fn parses_and_orders_events() {
        let s = Scenario::parse(GOOD, "s.toml").unwrap();
        assert_eq!(s.initial.position, [2.0, 3.0, -10.0]);
        assert_eq!(s.events.len(), 2);
        assert_eq!(s.events[0].time, 1.0);
        assert_eq!(s.wind, [1.0, 0.0, 0.0]);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let bad = GOOD.replace("efficiency = 0.8", "efficiency = 1.8");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert_eq!(
            (e.path.as_str(), e.line, e.field.as_str()),
            ("s.toml", 18, "event[1].efficiency")
        );

        let bad = GOOD.replace("body_rates = [0.4", "body_ratez = [0.4");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert_eq!(e.line, 12, "{e}");
        assert!(e.to_string().contains("body_ratez"), "{e}");

        let bad = GOOD.replace("attitude = [0.2, 0.4, 0.8]", "attitude = [0.2, \"x\", 0.8]");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert_eq!(e.line, 7, "{e}");

        let bad = GOOD.replace("kind = \"rate_kick\"", "kind = \"earthquake\"");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert!(e.to_string().contains("earthquake"), "{e}");

        let bad = GOOD.replace("motor = 2", "motor = 7");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert_eq!((e.line, e.field.as_str()), (17, "event[1].motor"));
    }

    #[test]
    fn set_state_parses_and_is_checked() {
        let text = "[[event]]\ntime = 40\nkind = \"set_state\"\nposition = [2.0, 3.0, -10.0]\nattitude = [0.2, 0.4, 0.8]\n";
        let s = Scenario::parse(text, "s.toml").unwrap();
        assert_eq!(
            s.events[0].kind,
            EventKind::SetState {
                position: [2.0, 3.0, -10.0],
                attitude: [0.2, 0.4, 0.8],
                velocity: [0.0; 3],
                body_rates: [0.0; 3],
            }
        );
        let bad = text.replace("0.4, 0.8", "1.6, 0.8");
        let e = Scenario::parse(&bad, "s.toml").unwrap_err();
        assert_eq!((e.line, e.field.as_str()), (5, "event[0].attitude"), "{e}");
    }

    #[test]
    fn gusts_rise_and_fall() {
        let mut env = Environment::new(Vector3::zeros());
        env.add_gust(1.0, 2.0, Vector3::new(4.0, 0.0, 0.0));
        assert_eq!(env.wind(0.5).x, 0.0);
        assert!((env.wind(2.0).x - 4.0).abs() < 1e-12);
        assert_eq!(env.wind(3.5).x, 0.0);
    }
}
