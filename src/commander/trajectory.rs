//! A reference that flies a straight line to a 3-D target within speed, acceleration and jerk
//! limits, giving position, velocity and acceleration feed-forward each step. Retargeted in
//! flight it goes on from where it is at the velocity and acceleration it has (no step), so
//! reposition, return and mission legs can chain it. Pure: no clock, the caller steps it.

use nalgebra::Vector3;

/// Within this of the target and slower than [`ARRIVAL_SPEED`] the reference is on it, m.
pub const ARRIVAL_DISTANCE: f64 = 1e-3;
/// m/s.
pub const ARRIVAL_SPEED: f64 = 1e-3;

/// Speed, acceleration and jerk limits, m/s, m/s² and m/s³ (all positive).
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
    /// MPC_JERK_AUTO: how fast the acceleration feed-forward may change, so that the attitude
    /// loop can follow it (a step in it leaves the vehicle behind and its catch-up overshoots).
    pub jerk: f64,
}

/// PX4's MPC_JERK_AUTO default, m/s³.
pub const JERK: f64 = 4.0;

impl Default for Limits {
    fn default() -> Self {
        Self {
            horizontal_speed: 5.0,
            horizontal_acceleration: 3.0,
            up_speed: 3.0,
            down_speed: 1.5,
            vertical_acceleration: 3.0,
            jerk: JERK,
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

    fn jerk(&self) -> f64 {
        self.jerk.max(1e-2)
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
    /// The leg's frame: the unit horizontal direction (north, east) of its line, which the
    /// frame's first axis points along (its second across, horizontally; its third down). The
    /// axes below run in it, so that a leg's shape does not depend on its heading.
    heading: (f64, f64),
    /// The leg's unit direction in its frame, from where the reference was when it got the
    /// target.
    line: Vector3<f64>,
    /// The unit direction the target is passed along at the exit speed, in the leg's frame: the
    /// leg's own (`set_target_along`'s), not the chord from where a turn began, so that the
    /// across axis stops on the leg's line.
    exit_line: Vector3<f64>,
    /// Each axis's share of the limits for the leg (unit norm): the line's, or the velocity's
    /// where that is more (a retargeted reference turning). Fixed for the leg, so that each
    /// axis brakes within limits that stay what it planned with.
    share: Vector3<f64>,
}

impl Trajectory {
    /// A reference at `position` moving at `velocity`, heading for `target`.
    pub fn new(
        position: Vector3<f64>,
        velocity: Vector3<f64>,
        target: Vector3<f64>,
        limits: Limits,
    ) -> Self {
        let mut t = Self {
            position,
            velocity,
            acceleration: Vector3::zeros(),
            target,
            limits,
            exit_speed: 0.0,
            heading: (1.0, 0.0),
            line: Vector3::zeros(),
            exit_line: Vector3::zeros(),
            share: Vector3::zeros(),
        };
        t.plan_axes(target - position);
        t
    }

    /// The leg's frame (along `direction`'s horizontal part; north for a vertical one), its
    /// line and the axes' shares of the limits, from here to the target.
    fn plan_axes(&mut self, direction: Vector3<f64>) {
        self.heading = heading_of(&direction);
        let to_go = to_frame(self.heading, &(self.target - self.position));
        let distance = to_go.norm();
        self.line = if distance > 1e-9 {
            to_go / distance
        } else {
            Vector3::zeros()
        };
        let along = to_frame(self.heading, &direction);
        self.exit_line = if along.norm() > 1e-9 {
            along / along.norm()
        } else {
            self.line
        };
        self.share = shares(&self.line, &to_frame(self.heading, &self.velocity));
    }

    /// A new target; the reference goes on from where it is at the velocity and acceleration it
    /// has, and brakes what it has across the line from here to the target onto that line.
    pub fn set_target(&mut self, target: Vector3<f64>) {
        self.set_target_along(target, target - self.position);
    }

    /// A new target on the line through it along `direction` (a mission's next leg, begun
    /// before its waypoint): the reference brakes what it has across that line onto the line
    /// itself, not onto the chord from where it is.
    pub fn set_target_along(&mut self, target: Vector3<f64>, direction: Vector3<f64>) {
        self.target = target;
        // a new target is stopped on unless its caller says otherwise (a mission's corner)
        self.exit_speed = 0.0;
        self.plan_axes(direction);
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

    /// Advances the reference by `dt` s, jerk-limited like PX4's auto setpoints
    /// (PositionSmoothing/VelocitySmoothing, MPC_JERK_AUTO): each axis takes the most jerk from
    /// which a jerk-limited brake still stops on the target (or passes it at the exit speed),
    /// up to its share of the speed limit.
    pub fn step(&mut self, dt: f64) -> Sample {
        if dt <= 0.0 {
            return self.sample();
        }
        let l = self.limits;
        let j = l.jerk();
        // in the leg's frame (the limits are the horizontal norm's, the same in any frame)
        let frame = self.heading;
        let to_go = to_frame(frame, &(self.target - self.position));
        let velocity = to_frame(frame, &self.velocity);
        let acceleration = to_frame(frame, &self.acceleration);
        let distance = to_go.norm();
        // each axis brakes onto its own coordinate (as PX4's VelocitySmoothing runs per
        // axis) within its share of the limits: a leg from rest stays on its line, at the speed
        // limit along it, and the across axis brakes onto the line
        let along_dir = (distance > 1e-6).then(|| to_go / distance);
        let mut a_new = Vector3::zeros();
        let mut cruising = [None; 3];
        let share = self.share;
        if share.norm() > 1e-12 {
            let cruise = l.speed_along(&self.line) * self.line.abs();
            let turn = l.speed_along(&share) * share;
            let a_max = l.acceleration_along(&share);
            let exit =
                self.exit_speed.max(0.0).min(l.speed_along(&self.exit_line)) * self.exit_line;
            for i in 0..3 {
                if share[i] < 1e-9 {
                    continue;
                }
                // the axis's motion toward its target coordinate
                let sign = if to_go[i] < 0.0 { -1.0 } else { 1.0 };
                let (a1, at) = along_acceleration(
                    to_go[i].abs(),
                    velocity[i] * sign,
                    acceleration[i] * sign,
                    cruise[i].max(turn[i]),
                    (exit[i] * sign).max(0.0),
                    a_max * share[i],
                    j * share[i],
                    dt,
                );
                a_new[i] = a1 * sign;
                cruising[i] = at.map(|v| v * sign);
            }
        }
        let a_new = clamp_acceleration(a_new, &l);
        // the acceleration changes linearly over the step (constant jerk): exact integration
        let mut v_new = velocity + (acceleration + a_new) * 0.5 * dt;
        let moved = velocity * dt + (acceleration * 2.0 + a_new) * dt * dt / 6.0;
        for (i, v) in cruising.iter().enumerate() {
            if let Some(v) = v {
                // on the speed limit to the last bit, so that the axes cruise on the line
                v_new[i] = *v;
            }
        }
        // the across and along shares of the speed limit are approximate while turning
        let h = v_new.xy().norm();
        if h > l.horizontal_speed {
            v_new.x *= l.horizontal_speed / h;
            v_new.y *= l.horizontal_speed / h;
        }
        v_new.z = v_new.z.clamp(-l.up_speed, l.down_speed);
        let slow = (l.horizontal_acceleration + l.vertical_acceleration) * dt;
        let past = along_dir.is_some_and(|d| moved.dot(&d) >= distance);
        let close = distance < ARRIVAL_DISTANCE && v_new.norm() < ARRIVAL_SPEED;
        if close || (distance <= 1e-6 || past || distance <= moved.norm()) && v_new.norm() <= slow {
            // the last step lands on the target at rest
            self.position = self.target;
            self.velocity = Vector3::zeros();
            self.acceleration = Vector3::zeros();
        } else {
            self.position += from_frame(frame, &moved);
            self.velocity = from_frame(frame, &v_new);
            self.acceleration = from_frame(frame, &a_new);
        }
        self.sample()
    }
}

/// The unit horizontal direction (cos, sin of its heading) of `direction`; north when it has
/// no horizontal part.
fn heading_of(direction: &Vector3<f64>) -> (f64, f64) {
    let h = direction.xy().norm();
    if h > 1e-9 {
        (direction.x / h, direction.y / h)
    } else {
        (1.0, 0.0)
    }
}

/// `v` (north, east, down) in the frame whose first axis points along `heading` (along,
/// across to the right, down); north's frame is the identity to the bit.
fn to_frame((c, s): (f64, f64), v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(c * v.x + s * v.y, c * v.y - s * v.x, v.z)
}

/// Back from [`to_frame`].
fn from_frame((c, s): (f64, f64), v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// Within the limits: the horizontal part by its norm, the vertical by its own.
fn clamp_acceleration(mut a: Vector3<f64>, l: &Limits) -> Vector3<f64> {
    let h = a.xy().norm();
    if h > l.horizontal_acceleration {
        a.x *= l.horizontal_acceleration / h;
        a.y *= l.horizontal_acceleration / h;
    }
    a.z = a.z.clamp(-l.vertical_acceleration, l.vertical_acceleration);
    a
}

/// The highest jerk in `lo..=hi` that `fits` (which holds for the lower jerks if any), found
/// by bisection; `lo` when none fits.
fn most_jerk(lo: f64, hi: f64, fits: impl Fn(f64) -> bool) -> f64 {
    if fits(hi) {
        return hi;
    }
    if !fits(lo) {
        return lo;
    }
    crate::control::bisect_fitting(lo, hi, 30, fits)
}

/// Moves a 1-D state (position, velocity, acceleration) on for `t` s at jerk `u`.
fn travel(x: f64, v: f64, a: f64, u: f64, t: f64) -> (f64, f64, f64) {
    let t = t.max(0.0);
    (
        x + v * t + a * t * t / 2.0 + u * t * t * t / 6.0,
        v + a * t + u * t * t / 2.0,
        a + u * t,
    )
}

/// How far a 1-D motion at speed `v` and acceleration `a` travels until it is at speed `exit`
/// with no acceleration, braking as fast as `a_max` and `j` allow (the time-optimal S-curve:
/// jerk -j, hold at most -a_max, jerk +j); braking harder than that, until its speed is down
/// to `exit` while the acceleration ramps out; 0 at or under `exit` and staying there.
fn braking_distance(v: f64, a: f64, exit: f64, a_max: f64, j: f64) -> f64 {
    let a = a.clamp(-a_max, a_max);
    if v + a * a.abs() / (2.0 * j) <= exit {
        if v <= exit {
            // ramping the acceleration out keeps it at or under `exit`
            return 0.0;
        }
        // braking harder than needed: the speed is down to `exit` before the ramp-out ends
        let t = (-a - (a * a - 2.0 * j * (v - exit)).max(0.0).sqrt()) / j;
        return travel(0.0, v, a, j, t).0;
    }
    // the deepest deceleration of the brake, from the speed it takes off
    let mut peak = -(a * a / 2.0 + j * (v - exit)).max(0.0).sqrt();
    let mut hold = 0.0;
    if peak < -a_max {
        peak = -a_max;
        hold = ((v - exit) + (a * a - 2.0 * a_max * a_max) / (2.0 * j)) / a_max;
    }
    let (x, v, _) = travel(0.0, v, a, -j, (a - peak) / j);
    let (x, v, _) = travel(x, v, peak, 0.0, hold);
    travel(x, v, peak, j, -peak / j).0
}

/// The acceleration along the line after one step of `dt` for a 1-D motion `distance` from the
/// target at speed `v` and acceleration `a`: the most jerk that, ramping the acceleration out
/// at `j` afterwards, stays at or under `v_max`, and leaves a jerk-limited brake onto the
/// target at `exit` possible (both grow with the jerk). With it, the speed to hold when it
/// cruises at `v_max`.
#[allow(clippy::too_many_arguments)]
fn along_acceleration(
    distance: f64,
    v: f64,
    a: f64,
    v_max: f64,
    exit: f64,
    a_max: f64,
    j: f64,
    dt: f64,
) -> (f64, Option<f64>) {
    let a = a.clamp(-a_max, a_max);
    let lo = ((-a_max - a) / dt).max(-j);
    let hi = ((a_max - a) / dt).min(j);
    let fits = |u: f64| {
        let (x, v1, a1) = travel(0.0, v, a, u, dt);
        // never faster than the limit (or than now, above a lowered one)
        v1 <= v_max.max(v) + 1e-12
            && v1 + a1 * a1.abs() / (2.0 * j) <= v_max + 1e-12
            && (distance.is_infinite() || braking_distance(v1, a1, exit, a_max, j) <= distance - x)
    };
    // at the speed limit: cruise, rather than dither about it
    let cruise = -a / dt;
    if (v - v_max).abs() < 1e-6 && (lo..=hi).contains(&cruise) && fits(cruise) {
        return (0.0, Some(v_max));
    }
    (a + most_jerk(lo, hi, fits) * dt, None)
}

/// Each axis's share of the limits (unit norm) for a leg along the unit `line` begun at
/// `velocity`: the line's, or the velocity's where that is more.
fn shares(line: &Vector3<f64>, velocity: &Vector3<f64>) -> Vector3<f64> {
    let speed = velocity.norm();
    let mut share = Vector3::zeros();
    for i in 0..3 {
        let moving = if speed > 1e-9 {
            velocity[i].abs() / speed
        } else {
            0.0
        };
        share[i] = line[i].abs().max(moving);
    }
    let n = share.norm();
    if n > 1e-12 {
        share /= n;
    }
    share
}

/// How far before `waypoint` a reference flying at `velocity` toward it (not accelerating)
/// must be retargeted onto `next` (along the next leg, [`Trajectory::set_target_along`]) so
/// that no axis of the next leg's frame runs past `next`'s coordinate: the velocity across the
/// next leg (all of the old leg's at a right angle) brakes onto the next leg's line, and the
/// climb of a leg that levels off onto its height, jerk-limited within the share of the limits
/// the next leg gives them, over this lead. An axis the next leg reverses (along it, a turn of
/// more than a right angle) has no coordinate to pass, and counts for nothing. 0 when no axis
/// needs a lead. It is the jerk-aware start of a turn, as PX4's trajectory turns inside the
/// acceptance radius rather than over the waypoint; the same at any heading.
pub fn turn_lead(
    waypoint: &Vector3<f64>,
    velocity: &Vector3<f64>,
    next: &Vector3<f64>,
    limits: &Limits,
) -> f64 {
    // in the next leg's frame, the waypoint at its origin
    let frame = heading_of(&(next - waypoint));
    let velocity = &to_frame(frame, velocity);
    let next = &to_frame(frame, &(next - waypoint));
    let waypoint = &Vector3::zeros();
    let speed = velocity.norm();
    if speed < 1e-9 {
        return 0.0;
    }
    let u = velocity / speed;
    let j = limits.jerk();
    let mut lead: f64 = 0.0;
    // the shares depend a little on where the turn begins: settle them
    for _ in 0..4 {
        let start = waypoint - u * lead;
        let to_next = next - start;
        if to_next.norm() < 1e-9 {
            return 0.0;
        }
        let share = shares(&(to_next / to_next.norm()), velocity);
        let a_max = limits.acceleration_along(&share);
        let mut need: f64 = 0.0;
        for i in 0..3 {
            if u[i].abs() < 1e-9 || share[i] < 1e-9 {
                continue;
            }
            // how far past the waypoint along this axis the next target's coordinate is
            let room = (next[i] - waypoint[i]) * u[i].signum();
            if room < -1e-6 {
                continue;
            }
            let brake =
                braking_distance(velocity[i].abs(), 0.0, 0.0, a_max * share[i], j * share[i]);
            need = need.max((brake - room) / u[i].abs());
        }
        lead = need.max(0.0);
    }
    lead
}

/// Where a reference at `position` moving at `velocity` (not accelerating) stops braking at
/// the limits, jerk included.
pub fn stopping_point(
    position: &Vector3<f64>,
    velocity: &Vector3<f64>,
    limits: &Limits,
) -> Vector3<f64> {
    let speed = velocity.norm();
    if speed < 1e-9 {
        return *position;
    }
    let d = velocity / speed;
    let a = limits.acceleration_along(&d);
    position + d * braking_distance(speed, 0.0, 0.0, a, limits.jerk())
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

    /// The acceleration changes by at most the jerk limit a step (the last step, which lands
    /// on the target, may drop what is left of it).
    fn check_jerk(samples: &[Sample], l: &Limits) {
        check_jerk_within(samples, l.jerk * 1.001);
    }

    fn check_jerk_within(samples: &[Sample], limit: f64) {
        let n = samples.len().saturating_sub(1);
        for w in samples[..n].windows(2) {
            let jerk = (w[1].acceleration - w[0].acceleration).norm() / DT;
            assert!(jerk <= limit, "{jerk} m/s³ at {:?}", w[1]);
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
        check_jerk(&samples, &l);
        // 100 m at 5 m/s, each S-curve ramp 5/3 + 3/4 s long at half the speed on average:
        // 100/5 + 5/3 + 3/4 = 22.42 s
        let time = samples.len() as f64 * DT;
        assert!((time - 22.42).abs() < 0.05, "{time}");
        // no step in position or velocity anywhere
        // (the last step onto the target may drop a few steps' worth of speed)
        for w in samples.windows(2) {
            let step = (w[1].position - w[0].position).norm();
            // (the step onto the cruise may be a micrometre a second faster)
            assert!(step <= 5.0 * DT + 1e-8, "{step} {:?}", w[1]);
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
            check_jerk(&samples, &l);
            assert!(
                samples
                    .iter()
                    .all(|s| (s.position - target).dot(&target) <= 1e-9),
                "no overshoot of {target}"
            );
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
        // the acceleration it has goes on into the new leg: no step in it either
        check_jerk(&samples, &l);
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
        // 5 m/s at 3 m/s² and 4 m/s³: v²/2a + v a/2j = 25/6 + 15/8 m further
        let further = stop.x - t.sample().position.x;
        assert!(
            (further - 25.0 / 6.0 - 15.0 / 8.0).abs() < 1e-5,
            "{further}"
        );
        t.set_target(stop);
        let samples = fly(&mut t, 10.0);
        assert!(t.arrived());
        check_jerk(&samples, &l);
        // braking starts at once: the acceleration ramps in at the jerk limit
        assert!(
            samples[0].acceleration.x < -0.5 * l.jerk * DT,
            "{:?}",
            samples[0]
        );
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
        check_jerk(&samples, &l);
        // the brake ends on the target at 1.5 m/s, its acceleration ramped out
        let left = (t.target() - t.sample().position).norm();
        let v = t.sample().velocity.norm();
        let a = t.sample().acceleration.norm();
        assert!((v - 1.5).abs() < 0.01, "{v} m/s {left} m before");
        assert!(a < 0.2, "{a} m/s² {left} m before");
        assert!(samples
            .iter()
            .all(|s| s.velocity.x >= 1.5 - 1e-6 || s.position.x < 10.0));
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
    fn past_its_target_at_speed_it_comes_back_and_stops_on_it() {
        // a mission's corner the vehicle lagged: the reference on the waypoint at its corner
        // speed is told to stop there instead
        let l = Limits::default();
        let target = Vector3::new(8.0, 0.0, -6.0);
        let mut t = Trajectory::new(Vector3::new(0.0, 0.0, -6.0), Vector3::zeros(), target, l);
        t.exit_speed = 0.87;
        let mut samples = vec![];
        while (t.target() - t.sample().position).norm() > 0.87 * DT + ARRIVAL_DISTANCE {
            samples.push(t.step(DT));
            assert!(samples.len() < 10_000);
        }
        t.exit_speed = 0.0;
        samples.extend(fly(&mut t, 30.0));
        assert!(t.arrived());
        check_limits(&samples, &l);
        check_jerk(&samples, &l);
        // once past: 0.87 m/s braked at 4 m/s³ (no time to reach 3 m/s²): v sqrt(v/j) = 0.41 m
        let far = samples.iter().map(|s| s.position.x).fold(0.0, f64::max) - 8.0;
        assert!(far < 0.42, "{far} m past");
    }

    #[test]
    fn turned_the_lead_before_a_right_angle_it_brakes_onto_the_next_line_not_past_it() {
        let l = Limits::default();
        let corner = Vector3::new(20.0, 0.0, -10.0);
        let next = Vector3::new(20.0, 20.0, -10.0);
        let v = 0.75f64.sqrt();
        let lead = turn_lead(&corner, &Vector3::new(v, 0.0, 0.0), &next, &l);
        // 0.87 m/s braked at the x axis's share of the jerk, 4/√2 m/s³ (no time to reach its
        // share of the acceleration): v sqrt(v/j) = 0.48 m
        let j = l.jerk / 2f64.sqrt();
        assert!((lead - v * (v / j).sqrt()).abs() < 2e-3, "{lead}");
        let start = corner - Vector3::new(lead, 0.0, 0.0);
        let mut t = Trajectory::new(start, Vector3::new(v, 0.0, 0.0), next, l);
        let samples = fly(&mut t, 30.0);
        assert!(t.arrived());
        check_limits(&samples, &l);
        check_jerk(&samples, &l);
        let past = samples.iter().map(|s| s.position.x).fold(0.0, f64::max) - corner.x;
        assert!(past < 1e-3, "{past} m past the next leg's line");
        // the legs need no lead where the next one goes on beyond the waypoint or straight
        // back; one that turns back at a slant brakes what it has across the next leg
        let straight = Vector3::new(40.0, 0.0, -10.0);
        assert_eq!(
            turn_lead(&corner, &Vector3::new(v, 0.0, 0.0), &straight, &l),
            0.0
        );
        let back = Vector3::new(0.0, 0.0, -10.0);
        assert_eq!(
            turn_lead(&corner, &Vector3::new(v, 0.0, 0.0), &back, &l),
            0.0
        );
        let slant = Vector3::new(0.0, 1.0, -10.0);
        let lead = turn_lead(&corner, &Vector3::new(v, 0.0, 0.0), &slant, &l);
        // (its 3° slant leaves 0.04 m/s across, braked within that axis's 5 % of the jerk)
        assert!(lead > 0.3 && lead < 0.45, "{lead}");
    }

    #[test]
    fn a_leg_begun_across_its_line_brakes_onto_that_line_at_any_heading() {
        // the right-angle turn above, turned 30° off north: the same lead, and the reference
        // brakes onto the next leg's line (not the chord from where it turns), then runs on it
        let l = Limits::default();
        let v = 0.75f64.sqrt();
        let (s, c) = 30f64.to_radians().sin_cos();
        let along = Vector3::new(c, s, 0.0);
        let across = Vector3::new(-s, c, 0.0);
        let corner = along * 20.0 + Vector3::new(0.0, 0.0, -10.0);
        let next = corner + across * 20.0;
        let lead = turn_lead(&corner, &(along * v), &next, &l);
        let j = l.jerk / 2f64.sqrt();
        assert!((lead - v * (v / j).sqrt()).abs() < 2e-3, "{lead}");
        let mut t = Trajectory::new(corner - along * lead, along * v, next, l);
        t.set_target_along(next, across);
        let samples = fly(&mut t, 30.0);
        assert!(t.arrived());
        check_limits(&samples, &l);
        check_jerk(&samples, &l);
        let past = samples
            .iter()
            .map(|p| (p.position - corner).dot(&along))
            .fold(f64::MIN, f64::max);
        assert!(past < 1e-3, "{past} m past the next leg's line");
        // 5 m on, it runs on that line
        let off = samples
            .iter()
            .filter(|p| (p.position - corner).dot(&across) > 5.0)
            .map(|p| (p.position - corner).dot(&along).abs())
            .fold(0.0, f64::max);
        assert!(off < 1e-3, "{off} m off the line");
    }

    #[test]
    fn a_leg_begun_across_its_line_with_a_corner_speed_at_its_end_still_brakes_onto_the_line() {
        // the turn above, on a short leg whose end is itself flown through: the exit velocity
        // runs along the leg, not along the chord from where the turn began (which would carry
        // the across axis over the line at the exit speed's share)
        let l = Limits::default();
        let v = 0.75f64.sqrt();
        let along = Vector3::new(1.0, 0.0, 0.0);
        let across = Vector3::new(0.0, 1.0, 0.0);
        let corner = along * 20.0 + Vector3::new(0.0, 0.0, -10.0);
        let next = corner + across * 3.0;
        let lead = turn_lead(&corner, &(along * v), &next, &l);
        let mut t = Trajectory::new(corner - along * lead, along * v, next, l);
        t.set_target_along(next, across);
        t.exit_speed = v;
        let mut past: f64 = 0.0;
        for _ in 0..(10.0 / DT) as usize {
            let p = t.step(DT).position;
            past = past.max((p - corner).dot(&along));
            if (p - corner).dot(&across) >= 3.0 - 1e-3 {
                break;
            }
        }
        assert!(
            (t.sample().velocity.norm() - v).abs() < 0.05,
            "{:?}",
            t.sample()
        );
        assert!(past < 1e-3, "{past} m past the leg's line");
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
