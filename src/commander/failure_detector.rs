//! The failure detector, after PX4's `FailureDetector`: roll beyond FD_FAIL_R for
//! FD_FAIL_R_TTRI, or pitch beyond FD_FAIL_P for FD_FAIL_P_TTRI, is a failure; the commander
//! terminates the flight (motors off). A vehicle flipped by a wrong rotor layout, a failed
//! motor or an impact, or lying on its back, never keeps its motors running.
//!
//! The ESC check adds a test PX4 does with ESC telemetry: for KES_FD_TKO_T after liftoff the
//! body's angular acceleration must go the way the commanded torque asks (the model's
//! J⁻¹·τ, lagged by the motor time constant). Both are low-passed alike; with enough
//! excitation, a negative correlation (the rotors turn the body against the command: a wrong
//! layout, swapped motors or spin directions) or a tilt beyond half the attitude limits within
//! that first second stops the motors before the vehicle flips.

use nalgebra::{UnitQuaternion, Vector3};

/// FD_* in SI units (0 disables a limit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FailureConfig {
    /// FD_FAIL_R, FD_FAIL_P, rad.
    pub max_roll: f64,
    pub max_pitch: f64,
    /// FD_FAIL_R_TTRI, FD_FAIL_P_TTRI, s.
    pub roll_time: f64,
    pub pitch_time: f64,
    /// KES_FD_TKO_T, s.
    pub takeoff_check_time: f64,
}

impl Default for FailureConfig {
    fn default() -> Self {
        Self {
            max_roll: 60f64.to_radians(),
            max_pitch: 60f64.to_radians(),
            roll_time: 0.3,
            pitch_time: 0.3,
            takeoff_check_time: 1.0,
        }
    }
}

/// What was found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Failure {
    /// |roll| (rad) beyond FD_FAIL_R for FD_FAIL_R_TTRI.
    Roll(f64),
    Pitch(f64),
    /// A tumble: the tilt of the body's z axis (rad) beyond the smaller of the two limits,
    /// with roll and pitch each within its own (roll 50°, pitch 50°: a tilt of 66°).
    Tilt(f64),
    /// The ESC check after liftoff: the correlation of the angular acceleration with the
    /// command (−1..1), or the tilt (rad) that exceeded half the limits.
    AttitudeResponse(f64),
    TakeoffTilt(f64),
}

impl Failure {
    /// The STATUSTEXT (the cause first: it must fit the first 50-byte chunk): the value that
    /// exceeded the limit, and the limit, in degrees ("Flight termination: roll 61.0 >
    /// FD_FAIL_R 60"; at most 50 bytes for any angle and limit up to 180°).
    pub fn text(&self, config: &FailureConfig) -> String {
        let (what, value, name, limit) = match *self {
            Failure::Roll(r) => ("roll", r, "FD_FAIL_R", config.max_roll),
            Failure::Pitch(p) => ("pitch", p, "FD_FAIL_P", config.max_pitch),
            Failure::Tilt(t) => {
                let (name, limit) = tumble_limit(config);
                ("tilt", t, name, limit)
            }
            Failure::AttitudeResponse(c) => {
                return format!("ESC check failed: response {c:.2}, motors off")
            }
            Failure::TakeoffTilt(t) => {
                return format!(
                    "ESC check failed: tilt {:.0} deg, motors off",
                    t.to_degrees()
                )
            }
        };
        let limit = limit_deg(limit);
        format!(
            "Flight termination: {what} {} > {name} {limit}",
            beyond(value.to_degrees(), &limit)
        )
    }
}

/// A limit (rad) in degrees as the parameter holds it: "60", "45.5".
fn limit_deg(limit: f64) -> String {
    let deg = (limit.to_degrees() * 10.0).round() / 10.0;
    if deg == deg.round() {
        format!("{deg:.0}")
    } else {
        format!("{deg:.1}")
    }
}

/// An angle (deg) beyond `limit` as printed: one decimal, two when one would print it at the
/// limit (60.03 beyond 60: "60.03", not "60.0").
fn beyond(value: f64, limit: &str) -> String {
    let one = format!("{value:.1}");
    match (one.parse::<f64>(), limit.parse::<f64>()) {
        (Ok(shown), Ok(limit)) if shown <= limit => format!("{value:.2}"),
        _ => one,
    }
}

/// The limit a tumble's tilt is held to: the smaller of the enabled FD_FAIL_R and FD_FAIL_P
/// (with both enabled; else none), and its name.
fn tumble_limit(c: &FailureConfig) -> (&'static str, f64) {
    if c.max_roll > 0.0 && c.max_pitch > 0.0 {
        if c.max_roll <= c.max_pitch {
            ("FD_FAIL_R", c.max_roll)
        } else {
            ("FD_FAIL_P", c.max_pitch)
        }
    } else {
        ("FD_FAIL_R", f64::INFINITY)
    }
}

/// One sample for the detector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FailureInput {
    pub attitude: UnitQuaternion<f64>,
    /// Body rates, rad/s.
    pub body_rates: Vector3<f64>,
    /// The angular acceleration the model expects from the torque the mixer delivered (body,
    /// rad/s², before the motor lag: the detector applies it).
    pub commanded_angular_accel: Vector3<f64>,
}

/// Excitation below which the ESC check cannot judge: mean square of the expected angular
/// acceleration over the check, (rad/s²)².
const ESC_MIN_EXCITATION: f64 = 4.0;
/// Low-pass of both signals of the ESC check, Hz.
const ESC_FILTER_HZ: f64 = 8.0;

#[derive(Clone, Debug, Default)]
pub struct FailureDetector {
    pub config: FailureConfig,
    roll_for: f64,
    pitch_for: f64,
    either_for: f64,
    /// Time since liftoff while the ESC check runs (None: not running).
    check_elapsed: Option<f64>,
    lagged_command: Vector3<f64>,
    expected: Vector3<f64>,
    measured: Vector3<f64>,
    last_rates: Option<Vector3<f64>>,
    sum_em: f64,
    sum_ee: f64,
    sum_mm: f64,
    samples: u64,
}

impl FailureDetector {
    pub fn new(config: FailureConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Forgets the timers and any check under way (on disarm).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// The ESC check starts (at liftoff).
    pub fn start_takeoff_check(&mut self) {
        if self.config.takeoff_check_time > 0.0 {
            *self = Self {
                check_elapsed: Some(0.0),
                ..Self::new(self.config)
            };
        }
    }

    pub fn takeoff_check_running(&self) -> bool {
        self.check_elapsed.is_some()
    }

    /// The roll and pitch (ZYX Euler, as PX4's) of `attitude`.
    fn roll_pitch(attitude: &UnitQuaternion<f64>) -> (f64, f64) {
        let (r, p, _) = attitude.euler_angles();
        (r, p)
    }

    /// One step while armed and flying (`motor_time_constant` of the model, s).
    pub fn update(
        &mut self,
        input: &FailureInput,
        motor_time_constant: f64,
        dt: f64,
    ) -> Option<Failure> {
        let c = self.config;
        let (roll, pitch) = Self::roll_pitch(&input.attitude);
        let timer = |limit: f64, value: f64, t: &mut f64| {
            if limit > 0.0 && value.abs() > limit {
                *t += dt;
            } else {
                *t = 0.0;
            }
            *t
        };
        if timer(c.max_roll, roll, &mut self.roll_for) >= c.roll_time - 1e-9 && c.max_roll > 0.0 {
            return Some(Failure::Roll(roll.abs()));
        }
        if timer(c.max_pitch, pitch, &mut self.pitch_for) >= c.pitch_time - 1e-9
            && c.max_pitch > 0.0
        {
            return Some(Failure::Pitch(pitch.abs()));
        }
        // a tumble passes from roll to pitch and back (the Euler angles of a vehicle on its back
        // jump): beyond either limit counts as one excursion, for the longer trigger time (it may
        // pass through roll 50°, pitch 50°: a tilt of 66°), so the tilt of the body's z axis
        // beyond the smaller limit counts too
        let beyond_roll = c.max_roll > 0.0 && roll.abs() > c.max_roll;
        let beyond_pitch = c.max_pitch > 0.0 && pitch.abs() > c.max_pitch;
        // (with both limits enabled: disabling one leaves that axis free)
        let (_, smaller) = tumble_limit(&c);
        let tilt = (roll.cos() * pitch.cos()).clamp(-1.0, 1.0).acos();
        // and a tumble that swings back and forth across the limit (a controller righting a
        // flipped vehicle and overshooting) must not restart the clock on every swing: within
        // the limits this timer runs down at the rate it ran up, instead of resetting
        let excursion = beyond_roll || beyond_pitch || tilt > smaller;
        if excursion {
            self.either_for += dt;
        } else {
            self.either_for = (self.either_for - dt).max(0.0);
        }
        // what is beyond its limit on this step is what is reported (the larger excess when
        // both are); a tilt beyond the smaller limit with roll and pitch each within its own is
        // a tilt: it was reported as the larger of the two ("roll 52 deg > FD_FAIL_R 60")
        if excursion && self.either_for >= c.roll_time.max(c.pitch_time) - 1e-9 {
            return Some(match (beyond_roll, beyond_pitch) {
                (true, true) if pitch.abs() - c.max_pitch > roll.abs() - c.max_roll => {
                    Failure::Pitch(pitch.abs())
                }
                (true, _) => Failure::Roll(roll.abs()),
                (false, true) => Failure::Pitch(pitch.abs()),
                (false, false) => Failure::Tilt(tilt),
            });
        }
        self.takeoff_check(input, roll, pitch, motor_time_constant, dt)
    }

    fn takeoff_check(
        &mut self,
        input: &FailureInput,
        roll: f64,
        pitch: f64,
        motor_time_constant: f64,
        dt: f64,
    ) -> Option<Failure> {
        let elapsed = self.check_elapsed? + dt;
        let c = self.config;
        if elapsed > c.takeoff_check_time {
            self.check_elapsed = None;
            return None;
        }
        self.check_elapsed = Some(elapsed);
        // the tilt must stay within half the limits
        let tilt_limit = [c.max_roll, c.max_pitch]
            .into_iter()
            .filter(|l| *l > 0.0)
            .fold(f64::INFINITY, f64::min)
            * 0.5;
        let tilt = (roll.cos() * pitch.cos()).clamp(-1.0, 1.0).acos();
        if tilt > tilt_limit {
            return Some(Failure::TakeoffTilt(tilt));
        }
        // expected and measured angular acceleration (roll and pitch), filtered alike
        let lag = (dt / motor_time_constant.max(dt)).clamp(0.0, 1.0);
        self.lagged_command += (input.commanded_angular_accel - self.lagged_command) * lag;
        let measured = match self.last_rates {
            Some(last) if dt > 0.0 => (input.body_rates - last) / dt,
            _ => Vector3::zeros(),
        };
        self.last_rates = Some(input.body_rates);
        let alpha = (dt / (dt + 1.0 / (std::f64::consts::TAU * ESC_FILTER_HZ))).clamp(0.0, 1.0);
        self.expected += (self.lagged_command - self.expected) * alpha;
        self.measured += (measured - self.measured) * alpha;
        if self.samples > 0 {
            let (e, m) = (self.expected.xy(), self.measured.xy());
            self.sum_em += e.dot(&m) * dt;
            self.sum_ee += e.norm_squared() * dt;
            self.sum_mm += m.norm_squared() * dt;
        }
        self.samples += 1;
        let excited =
            self.sum_ee > ESC_MIN_EXCITATION * 0.1 && self.sum_mm > ESC_MIN_EXCITATION * 0.1;
        if excited {
            let correlation = self.sum_em / (self.sum_ee * self.sum_mm).sqrt();
            if correlation < 0.0 {
                return Some(Failure::AttitudeResponse(correlation));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level() -> FailureInput {
        FailureInput {
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
            commanded_angular_accel: Vector3::zeros(),
        }
    }

    #[test]
    fn roll_or_pitch_beyond_the_limit_for_the_trigger_time_is_a_failure() {
        let mut d = FailureDetector::new(FailureConfig::default());
        for _ in 0..1000 {
            assert_eq!(d.update(&level(), 0.02, 0.004), None);
        }
        let tilted = |r: f64, p: f64| FailureInput {
            attitude: UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), 0.0),
            ..level()
        };
        // 59° of roll or of pitch for ever: fine; 61° for 0.3 s: failure
        for _ in 0..1000 {
            assert_eq!(d.update(&tilted(59.0, 0.0), 0.02, 0.004), None);
            assert_eq!(d.update(&tilted(0.0, -59.0), 0.02, 0.004), None);
        }
        let mut t: f64 = 0.0;
        let failure = loop {
            t += 0.004;
            if let Some(f) = d.update(&tilted(61.0, 0.0), 0.02, 0.004) {
                break f;
            }
            assert!(t < 1.0);
        };
        assert!((t - 0.3).abs() < 0.005, "{t}");
        assert!(matches!(failure, Failure::Roll(r) if (r.to_degrees() - 61.0).abs() < 1e-6));
        let text = failure.text(&d.config);
        assert!(text.len() <= 50 && text.contains("FD_FAIL_R 60"), "{text}");
        // on its back: roll 180°
        let mut d = FailureDetector::new(FailureConfig::default());
        let back = FailureInput {
            attitude: UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            ..level()
        };
        assert!((0..100)
            .find_map(|_| d.update(&back, 0.02, 0.004))
            .is_some());
        // 50° of roll with 50° of pitch is a 66° tilt: a failure too, said as the tilt (it was
        // "roll 50 deg > FD_FAIL_R 60")
        let mut d = FailureDetector::new(FailureConfig::default());
        let failure = (0..100)
            .find_map(|_| d.update(&tilted(50.0, 50.0), 0.02, 0.004))
            .expect("a 66° tilt is a failure");
        assert!(
            matches!(failure, Failure::Tilt(t) if (t.to_degrees() - 65.6).abs() < 0.1),
            "{failure:?}"
        );
        assert_eq!(
            failure.text(&d.config),
            "Flight termination: tilt 65.6 > FD_FAIL_R 60"
        );
        // a swing back and forth across the limit (0.2 s beyond, 0.1 s within) adds up
        let mut d = FailureDetector::new(FailureConfig::default());
        let mut t = 0.0;
        let caught = (0..1000).find_map(|k| {
            t += 0.004;
            let roll = if k % 75 < 50 { 80.0 } else { 30.0 };
            d.update(&tilted(roll, 0.0), 0.02, 0.004)
        });
        assert!(caught.is_some() && t < 1.0, "{t}");
        // a single short excursion is forgiven; 0 disables the limit
        let mut d = FailureDetector::new(FailureConfig::default());
        for k in 0..1000 {
            let roll = if k < 50 { 80.0 } else { 0.0 };
            assert_eq!(d.update(&tilted(roll, 0.0), 0.02, 0.004), None);
        }
        let mut d = FailureDetector::new(FailureConfig {
            max_pitch: 0.0,
            ..FailureConfig::default()
        });
        for _ in 0..1000 {
            assert_eq!(d.update(&tilted(0.0, 80.0), 0.02, 0.004), None);
        }
    }

    /// The value and the limit a termination text names ("... roll 61.0 > FD_FAIL_R 60").
    fn value_and_limit(text: &str) -> (f64, f64) {
        let (left, right) = text.split_once(" > ").expect(text);
        let value = left.rsplit(' ').next().unwrap().parse().expect(text);
        let limit = right.rsplit(' ').next().unwrap().parse().expect(text);
        (value, limit)
    }

    #[test]
    fn a_termination_names_a_value_beyond_the_limit_it_names() {
        let tilted = |r: f64, p: f64| FailureInput {
            attitude: UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), 0.0),
            ..level()
        };
        let configs = [
            FailureConfig::default(),
            FailureConfig {
                max_roll: 45.5f64.to_radians(),
                max_pitch: 30f64.to_radians(),
                pitch_time: 0.5,
                ..FailureConfig::default()
            },
            FailureConfig {
                max_roll: 179.5f64.to_radians(),
                max_pitch: 179.5f64.to_radians(),
                ..FailureConfig::default()
            },
        ];
        let mut terminations = 0;
        for config in configs {
            for roll in (-180..=180).step_by(5) {
                for pitch in (-87..=87).step_by(3) {
                    let mut d = FailureDetector::new(config);
                    let Some(f) = (0..200)
                        .find_map(|_| d.update(&tilted(roll as f64, pitch as f64), 0.02, 0.004))
                    else {
                        continue;
                    };
                    terminations += 1;
                    let text = f.text(&config);
                    assert!(text.len() <= 50, "one STATUSTEXT chunk: {text}");
                    let (value, limit) = value_and_limit(&text);
                    let exact = match f {
                        Failure::Roll(a) | Failure::Pitch(a) | Failure::Tilt(a) => a.to_degrees(),
                        _ => panic!("{f:?}"),
                    };
                    assert!(
                        exact > limit && (value - exact).abs() <= 0.05,
                        "{text}: {exact}"
                    );
                    // (an angle on the limit, read back from the quaternion a hair beyond it,
                    // prints as "60.00")
                    assert!(
                        value > limit || exact - limit < 0.005,
                        "roll {roll}, pitch {pitch}: {text}"
                    );
                    let named = if text.contains("FD_FAIL_R") {
                        config.max_roll
                    } else {
                        config.max_pitch
                    };
                    assert!((limit - named.to_degrees()).abs() < 0.05, "{text}");
                }
            }
        }
        assert!(terminations > 2000, "{terminations}");
    }

    /// A body whose roll answers the commanded angular acceleration with `sign`, under a PD
    /// loop: a reversed one diverges.
    fn takeoff(sign: f64) -> Option<(f64, Failure)> {
        let mut d = FailureDetector::new(FailureConfig::default());
        d.start_takeoff_check();
        let (mut roll, mut rate, mut accel) = (0.01, 0.0, 0.0);
        let dt = 0.004;
        for k in 0..400 {
            let command = -40.0 * roll - 10.0 * rate;
            // first-order motor lag of 20 ms
            accel += (sign * command - accel) * dt / 0.02;
            rate += accel * dt;
            roll += rate * dt;
            let input = FailureInput {
                attitude: UnitQuaternion::from_euler_angles(roll, 0.0, 0.0),
                body_rates: Vector3::new(rate, 0.0, 0.0),
                commanded_angular_accel: Vector3::new(command, 0.0, 0.0),
            };
            if let Some(f) = d.update(&input, 0.02, dt) {
                return Some((k as f64 * dt, f));
            }
        }
        None
    }

    #[test]
    fn the_esc_check_stops_a_reversed_response_before_it_flips() {
        assert_eq!(takeoff(1.0), None, "a healthy response passes");
        let (t, f) = takeoff(-1.0).expect("a reversed response is caught");
        assert!(t < 1.0, "{t}");
        assert!(
            matches!(f, Failure::AttitudeResponse(_) | Failure::TakeoffTilt(_)),
            "{f:?}"
        );
        let text = f.text(&FailureConfig::default());
        assert!(
            text.starts_with("ESC check failed") && text.len() <= 50,
            "{text}"
        );
        for f in [
            Failure::AttitudeResponse(-0.999),
            Failure::TakeoffTilt(3.0),
            Failure::Pitch(3.1),
            Failure::Roll(std::f64::consts::PI),
            Failure::Tilt(std::f64::consts::PI),
        ] {
            assert!(
                f.text(&FailureConfig::default()).len() <= 50,
                "one STATUSTEXT chunk"
            );
        }
    }
}
