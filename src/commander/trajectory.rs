//! A reference that flies a straight line to a 3-D target within speed and acceleration limits,
//! giving position, velocity and acceleration feed-forward each step. Retargeted in flight it
//! goes on from where it is at the velocity it has (no step), so reposition, return and mission
//! legs can chain it. Pure: no clock, the caller steps it.

use nalgebra::Vector3;

/// Within this of the target and slower than [`ARRIVAL_SPEED`] the reference is on it, m.
pub const ARRIVAL_DISTANCE: f64 = 1e-3;
/// m/s.
pub const ARRIVAL_SPEED: f64 = 1e-3;

/// Speed and acceleration limits, m/s and m/s² (all positive).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// MPC_XY_CRUISE (or a commanded ground speed).
    pub horizontal_speed: f64,
    /// MPC_ACC_HOR.
    pub horizontal_acceleration: f64,
    /// MPC_Z_VEL_MAX_UP.
    pub up_speed: f64,
    /// MPC_Z_VEL_MAX_DN.
    pub down_speed: f64,
    pub vertical_acceleration: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            horizontal_speed: 5.0,
            horizontal_acceleration: 3.0,
            up_speed: 3.0,
            down_speed: 1.5,
            vertical_acceleration: 3.0,
        }
    }
}

impl Limits {
    /// The highest speed along the unit `direction` that keeps each component in its limit.
    fn speed_along(&self, d: &Vector3<f64>) -> f64 {
        let xy = d.xy().norm();
        let vertical = if d.z < 0.0 {
            self.up_speed
        } else {
            self.down_speed
        };
        let mut v = f64::INFINITY;
        if xy > 1e-9 {
            v = v.min(self.horizontal_speed / xy);
        }
        if d.z.abs() > 1e-9 {
            v = v.min(vertical / d.z.abs());
        }
        v.max(0.0)
    }

    /// The highest acceleration along the unit `direction` within both limits.
    fn acceleration_along(&self, d: &Vector3<f64>) -> f64 {
        let xy = d.xy().norm();
        let mut a = f64::INFINITY;
        if xy > 1e-9 {
            a = a.min(self.horizontal_acceleration / xy);
        }
        if d.z.abs() > 1e-9 {
            a = a.min(self.vertical_acceleration / d.z.abs());
        }
        a.max(1e-3)
    }
}

/// One step of the reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trajectory {
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    acceleration: Vector3<f64>,
    target: Vector3<f64>,
    pub limits: Limits,
    /// The speed to pass the target at, m/s (0: stop on it; `set_target` resets it). A mission
    /// waypoint flown through sets it; the caller retargets before the reference reaches the
    /// target.
    pub exit_speed: f64,
}

impl Trajectory {
    /// A reference at `position` moving at `velocity`, heading for `target`.
    pub fn new(
        position: Vector3<f64>,
        velocity: Vector3<f64>,
        target: Vector3<f64>,
        limits: Limits,
    ) -> Self {
        Self {
            position,
            velocity,
            acceleration: Vector3::zeros(),
            target,
            limits,
            exit_speed: 0.0,
        }
    }

    /// A new target; the reference goes on from where it is at the velocity it has.
    pub fn set_target(&mut self, target: Vector3<f64>) {
        self.target = target;
        // a new target is stopped on unless its caller says otherwise (a mission's corner)
        self.exit_speed = 0.0;
    }

    pub fn target(&self) -> Vector3<f64> {
        self.target
    }

    pub fn sample(&self) -> Sample {
        Sample {
            position: self.position,
            velocity: self.velocity,
            acceleration: self.acceleration,
        }
    }

    /// On the target and at rest.
    pub fn arrived(&self) -> bool {
        (self.target - self.position).norm() < ARRIVAL_DISTANCE
            && self.velocity.norm() < ARRIVAL_SPEED
    }

    /// Where braking now at the limits would stop: the target for a smooth "stop here".
    pub fn stopping_point(&self) -> Vector3<f64> {
        stopping_point(&self.position, &self.velocity, &self.limits)
    }

    /// Advances the reference by `dt` s: toward the target at the highest speed from which it
    /// can still brake to a stop on it, the change in velocity limited per axis group.
    pub fn step(&mut self, dt: f64) -> Sample {
        if dt <= 0.0 {
            return self.sample();
        }
        let to_go = self.target - self.position;
        let distance = to_go.norm();
        let wanted = if distance > ARRIVAL_DISTANCE {
            let d = to_go / distance;
            let a = self.limits.acceleration_along(&d);
            // the speed from which braking at `a` stops on the target, counted from where this
            // step's (trapezoidal) motion ends, so that the discrete reference does not overshoot
            let along = self.velocity.dot(&d).max(0.0);
            let left = (distance - along * dt / 2.0).max(0.0);
            let exit = self.exit_speed.max(0.0);
            let brake =
                ((a * dt).powi(2) / 4.0 + 2.0 * a * left + exit * exit).sqrt() - a * dt / 2.0;
            d * self.limits.speed_along(&d).min(brake)
        } else {
            Vector3::zeros()
        };
        let mut dv = wanted - self.velocity;
        let h_max = self.limits.horizontal_acceleration * dt;
        let toward = to_go.xy();
        if distance > ARRIVAL_DISTANCE && toward.norm() > 1e-9 {
            // the velocity across the line to the target goes first, then what is left of the
            // limit speeds up or slows down along it: a retargeted reference (a waypoint flown
            // through) turns onto its new line instead of drifting wide of it
            let u = toward / toward.norm();
            let along = u * dv.xy().dot(&u);
            let mut across = dv.xy() - along;
            let mut along = along;
            let c = across.norm();
            if c >= h_max {
                across *= h_max / c;
                along *= 0.0;
            } else {
                let room = (h_max * h_max - c * c).sqrt();
                let a = along.norm();
                if a > room {
                    along *= room / a;
                }
            }
            dv.x = across.x + along.x;
            dv.y = across.y + along.y;
        } else {
            let h = dv.xy().norm();
            if h > h_max {
                dv.x *= h_max / h;
                dv.y *= h_max / h;
            }
        }
        let v_max = self.limits.vertical_acceleration * dt;
        dv.z = dv.z.clamp(-v_max, v_max);
        let previous = self.velocity;
        self.velocity += dv;
        self.acceleration = dv / dt;
        let moved = (previous + self.velocity) * 0.5 * dt;
        if distance <= ARRIVAL_DISTANCE.max(moved.norm()) && self.velocity.norm() <= h_max + v_max {
            // the last step lands on the target at rest
            self.position = self.target;
            self.velocity = Vector3::zeros();
            self.acceleration = Vector3::zeros();
        } else {
            self.position += moved;
        }
        self.sample()
    }
}

/// Where a reference at `position` moving at `velocity` stops braking at the limits.
pub fn stopping_point(
    position: &Vector3<f64>,
    velocity: &Vector3<f64>,
    limits: &Limits,
) -> Vector3<f64> {
    let h = velocity.xy();
    let mut stop = *position;
    let ah = limits.horizontal_acceleration.max(1e-3);
    let av = limits.vertical_acceleration.max(1e-3);
    let sh = h.norm() / (2.0 * ah);
    stop.x += h.x * sh;
    stop.y += h.y * sh;
    stop.z += velocity.z * velocity.z.abs() / (2.0 * av);
    stop
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.004;

    /// Steps until arrived (bounded); returns the samples.
    fn fly(t: &mut Trajectory, seconds: f64) -> Vec<Sample> {
        let mut out = Vec::new();
        for _ in 0..(seconds / DT) as usize {
            out.push(t.step(DT));
            if t.arrived() {
                break;
            }
        }
        out
    }

    fn check_limits(samples: &[Sample], l: &Limits) {
        for s in samples {
            assert!(s.velocity.xy().norm() <= l.horizontal_speed + 1e-9, "{s:?}");
            assert!(-s.velocity.z <= l.up_speed + 1e-9, "{s:?}");
            assert!(s.velocity.z <= l.down_speed + 1e-9, "{s:?}");
            assert!(
                s.acceleration.xy().norm() <= l.horizontal_acceleration + 1e-6,
                "{s:?}"
            );
            assert!(
                s.acceleration.z.abs() <= l.vertical_acceleration + 1e-6,
                "{s:?}"
            );
        }
    }

    #[test]
    fn a_long_leg_accelerates_cruises_and_brakes_onto_the_target_on_a_straight_line() {
        let l = Limits::default();
        let target = Vector3::new(60.0, 80.0, 0.0);
        let mut t = Trajectory::new(Vector3::zeros(), Vector3::zeros(), target, l);
        let samples = fly(&mut t, 60.0);
        assert!(t.arrived());
        assert_eq!(t.sample().position, target);
        check_limits(&samples, &l);
        // on the line from start to target
        let d = target.normalize();
        for s in &samples {
            let off = s.position - d * s.position.dot(&d);
            assert!(off.norm() < 1e-6, "{s:?}");
        }
        let peak = samples
            .iter()
            .map(|s| s.velocity.norm())
            .fold(0.0, f64::max);
        assert!((peak - 5.0).abs() < 1e-9, "cruise {peak}");
        // 100 m at 5 m/s with 3 m/s² ramps: 100/5 + 5/3 = 21.67 s
        let time = samples.len() as f64 * DT;
        assert!((time - 21.67).abs() < 0.05, "{time}");
        // no step in position or velocity anywhere
        // (the last step onto the target may drop a few steps' worth of speed)
        for w in samples.windows(2) {
            assert!((w[1].position - w[0].position).norm() <= 5.0 * DT + 1e-9);
            assert!((w[1].velocity - w[0].velocity).norm() <= 3.0 * 3.0 * DT + 1e-9);
        }
    }

    #[test]
    fn climbs_and_descents_keep_the_vertical_limits() {
        let l = Limits::default();
        for target in [
            Vector3::new(0.0, 0.0, -30.0),
            Vector3::new(0.0, 0.0, 30.0),
            Vector3::new(5.0, 0.0, -40.0),
        ] {
            let mut t = Trajectory::new(Vector3::zeros(), Vector3::zeros(), target, l);
            let samples = fly(&mut t, 60.0);
            assert!(t.arrived(), "{target}");
            check_limits(&samples, &l);
        }
        let mut t = Trajectory::new(
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, 30.0),
            l,
        );
        let peak = fly(&mut t, 60.0)
            .iter()
            .map(|s| s.velocity.z)
            .fold(0.0, f64::max);
        assert!(
            (peak - 1.5).abs() < 1e-9,
            "descends at MPC_Z_VEL_MAX_DN: {peak}"
        );
    }

    #[test]
    fn retargeting_in_flight_is_continuous_and_reaches_the_new_target() {
        let l = Limits::default();
        let mut t = Trajectory::new(
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::new(100.0, 0.0, 0.0),
            l,
        );
        let mut samples = fly(&mut t, 5.0);
        assert!(t.sample().velocity.x > 4.9);
        // turn back and to the side
        let target = Vector3::new(-20.0, 30.0, -5.0);
        t.set_target(target);
        samples.extend(fly(&mut t, 60.0));
        assert!(t.arrived());
        assert_eq!(t.sample().position, target);
        check_limits(&samples, &l);
        for w in samples.windows(2) {
            assert!((w[1].velocity - w[0].velocity).norm() <= 3.0 * 3.0 * DT + 1e-9);
        }
    }

    #[test]
    fn the_stopping_point_is_where_braking_ends() {
        let l = Limits::default();
        let mut t = Trajectory::new(
            Vector3::zeros(),
            Vector3::zeros(),
            Vector3::new(100.0, 0.0, 0.0),
            l,
        );
        fly(&mut t, 5.0);
        let stop = t.stopping_point();
        // 5 m/s at 3 m/s²: 25/6 m further
        assert!((stop.x - t.sample().position.x - 25.0 / 6.0).abs() < 1e-9);
        t.set_target(stop);
        let samples = fly(&mut t, 10.0);
        assert!(t.arrived());
        assert!(samples.iter().all(|s| s.velocity.x >= -1e-9), "no reversal");
        assert!(
            samples.iter().all(|s| s.position.x <= stop.x + 1e-9),
            "no overshoot"
        );
    }

    #[test]
    fn with_an_exit_speed_the_reference_arrives_at_that_speed_within_the_limits() {
        let l = Limits::default();
        let target = Vector3::new(20.0, 0.0, 0.0);
        let mut t = Trajectory::new(Vector3::zeros(), Vector3::zeros(), target, l);
        t.exit_speed = 1.5;
        let mut samples = vec![];
        while (t.target() - t.sample().position).norm() > 0.05 && samples.len() < 10_000 {
            samples.push(t.step(DT));
        }
        check_limits(&samples, &l);
        // braking at 3 m/s² toward 1.5 m/s on the target
        let left = (t.target() - t.sample().position).norm();
        let v = t.sample().velocity.norm();
        let expected = (1.5f64.powi(2) + 2.0 * 3.0 * left).sqrt();
        assert!(
            (v - expected).abs() < 0.03,
            "{v} m/s {left} m before, not {expected}"
        );
        // without it: at rest on the target; a new target (a reposition) is stopped on too
        let mut t = Trajectory::new(Vector3::zeros(), Vector3::zeros(), target, l);
        fly(&mut t, 30.0);
        assert!(t.arrived());
        t.exit_speed = 2.0;
        t.set_target(Vector3::new(0.0, 10.0, 0.0));
        fly(&mut t, 30.0);
        assert!(t.arrived());
    }

    #[test]
    fn a_target_where_it_is_is_already_reached() {
        let mut t = Trajectory::new(
            Vector3::new(1.0, 2.0, -3.0),
            Vector3::zeros(),
            Vector3::new(1.0, 2.0, -3.0),
            Limits::default(),
        );
        let s = t.step(DT);
        assert!(t.arrived());
        assert_eq!(s.velocity, Vector3::zeros());
        assert_eq!(s.position, Vector3::new(1.0, 2.0, -3.0));
    }
}
