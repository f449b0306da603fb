//! The mixer: thrust and torques → rotor speeds squared by the inverse allocation → controls.
//!
//! When the rotors cannot do everything, roll and pitch keep priority over yaw, and yaw over the
//! collective thrust: roll/pitch are scaled only if they alone do not fit, yaw is scaled to the
//! room they leave, and the collective is shifted last. The controller is told what was cut.

use nalgebra::Vector4;

use super::{Saturation, ThrustTorque};
use crate::model::{Allocation, Vehicle};

#[derive(Clone, Debug)]
pub struct Mixer {
    allocation: Allocation,
    thrust_coefficient: f64,
    max_rotor_speed: f64,
}

/// What the mixer produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MixerOutput {
    /// Rotor speed fractions of the maximum, [0, 1], for HIL_ACTUATOR_CONTROLS.
    pub controls: [f64; 4],
    /// What the rotors will produce (at steady speed).
    pub achieved: ThrustTorque,
    pub saturation: Saturation,
}

fn spread(v: &Vector4<f64>) -> f64 {
    v.max() - v.min()
}

impl Mixer {
    pub fn new(vehicle: &Vehicle) -> Self {
        Self {
            allocation: Allocation::new(vehicle),
            thrust_coefficient: vehicle.thrust_coefficient,
            max_rotor_speed: vehicle.max_rotor_speed,
        }
    }

    pub fn mix(&self, demand: &ThrustTorque) -> MixerOutput {
        let range = self.max_rotor_speed.powi(2);
        let inv = &self.allocation.inverse;
        let t = demand.torque;
        let mut rp = inv * Vector4::new(0.0, t.x, t.y, 0.0);
        let mut yaw = inv * Vector4::new(0.0, 0.0, 0.0, t.z);
        // the collective adds the same Ω² to every rotor
        let per_rotor_thrust = demand.thrust.max(0.0) / (4.0 * self.thrust_coefficient);
        let mut sat = Saturation::default();
        let mut rp_scale = 1.0;
        if spread(&rp) > range {
            rp_scale = range / spread(&rp);
            rp *= rp_scale;
        }
        let mut yaw_scale = 1.0;
        if spread(&(rp + yaw)) > range {
            // largest k in [0, 1] with spread(rp + k·yaw) ≤ range, by bisection (spread is convex in k)
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if spread(&(rp + yaw * mid)) <= range {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            yaw_scale = lo;
            yaw *= lo;
        }
        let shape = rp + yaw;
        let (low, high) = (-shape.min(), range - shape.max());
        let base = per_rotor_thrust.clamp(low, high.max(low));
        sat.thrust_upper = per_rotor_thrust > high;
        sat.thrust_lower = per_rotor_thrust < low || demand.thrust < 0.0;
        let w2 = (shape + Vector4::repeat(base)).map(|x| x.clamp(0.0, range));
        let achieved_u = self.allocation.forward * w2;
        let achieved = ThrustTorque {
            thrust: achieved_u[0],
            torque: nalgebra::Vector3::new(achieved_u[1], achieved_u[2], achieved_u[3]),
        };
        for axis in 0..3 {
            let scale = if axis < 2 { rp_scale } else { yaw_scale };
            if scale < 1.0 {
                let want = demand.torque[axis];
                sat.positive[axis] |= want > 0.0;
                sat.negative[axis] |= want < 0.0;
            }
        }
        // a thrust cut also limits the axes when the whole shape hits a bound
        let controls = w2.map(|x| x.sqrt() / self.max_rotor_speed);
        MixerOutput {
            controls: [controls[0], controls[1], controls[2], controls[3]],
            achieved,
            saturation: sat,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::FrameGeometry;
    use nalgebra::Vector3;

    fn tt(thrust: f64, x: f64, y: f64, z: f64) -> ThrustTorque {
        ThrustTorque {
            thrust,
            torque: Vector3::new(x, y, z),
        }
    }

    #[test]
    fn round_trip_when_feasible_for_both_frames() {
        for frame in [FrameGeometry::Plus, FrameGeometry::X] {
            let v = Vehicle {
                frame,
                ..Vehicle::draganflyer()
            };
            let m = Mixer::new(&v);
            let demand = tt(6.0, 0.05, -0.03, 0.004);
            let out = m.mix(&demand);
            assert!((out.achieved.thrust - 6.0).abs() < 1e-9);
            assert!((out.achieved.torque - demand.torque).norm() < 1e-9);
            assert_eq!(out.saturation, Saturation::default());
            // hover: every rotor at ω_H / ω_max
            let hover = m.mix(&tt(v.mass * v.gravity, 0.0, 0.0, 0.0));
            for c in hover.controls {
                assert!((c - v.hover_rotor_speed() / v.max_rotor_speed).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn roll_and_pitch_keep_priority_over_yaw_and_yaw_over_thrust() {
        let v = Vehicle::draganflyer();
        let m = Mixer::new(&v);
        // a yaw demand far beyond what the rotors can do, with a modest roll
        let out = m.mix(&tt(4.9, 0.1, 0.0, 0.5));
        assert!(
            (out.achieved.torque.x - 0.1).abs() < 1e-9,
            "roll kept: {:?}",
            out.achieved
        );
        assert!(out.achieved.torque.z < 0.5 && out.achieved.torque.z > 0.0);
        assert!(out.saturation.positive[2] && !out.saturation.positive[0]);
        // roll and pitch beyond capacity: scaled together (direction kept), yaw only where it fits
        let out = m.mix(&tt(4.9, 10.0, 5.0, 0.05));
        assert!(out.saturation.positive[0] && out.saturation.positive[1]);
        let a = out.achieved.torque;
        assert!(a.x > 0.5 && (a.y / a.x - 0.5).abs() < 1e-9, "{a}");
        assert!(a.z < 0.05);
        // thrust at the top with a yaw demand: yaw is met by giving up collective thrust
        let max_thrust = 4.0 * v.thrust_coefficient * v.max_rotor_speed.powi(2);
        let out = m.mix(&tt(max_thrust, 0.0, 0.0, 0.01));
        assert!((out.achieved.torque.z - 0.01).abs() < 1e-9);
        assert!(out.achieved.thrust < max_thrust && out.saturation.thrust_upper);
        for c in out.controls {
            assert!((0.0..=1.0).contains(&c));
        }
    }

    #[test]
    fn zero_and_negative_thrust_stop_the_rotors() {
        let m = Mixer::new(&Vehicle::draganflyer());
        let out = m.mix(&tt(-3.0, 0.0, 0.0, 0.0));
        assert_eq!(out.controls, [0.0; 4]);
        assert!(out.saturation.thrust_lower);
    }
}
