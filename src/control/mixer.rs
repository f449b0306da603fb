//! The mixer: thrust and torques → rotor speeds squared by the inverse allocation → controls.
//!
//! When the rotors cannot do everything, roll and pitch keep priority over yaw, and yaw over the
//! collective thrust: roll/pitch are scaled only if they alone do not fit, yaw is scaled to the
//! room they leave, and the collective is shifted last. The controller is told what was cut.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, Dyn, OMatrix, OVector, Vector3, Vector4, U4};

use super::{Saturation, ThrustTorque};
use crate::model::{Allocation, Collective, Vehicle};

/// The allocation in the mixer's own types: `D` rotors, `Dyn` for any number, `U4` for a
/// quadrotor (on the stack: nothing is allocated per step).
#[derive(Clone, Debug)]
struct Maps<D: Dim>
where
    DefaultAllocator: Allocator<D> + Allocator<D, U4> + Allocator<U4, D>,
{
    /// M, 4×n.
    forward: OMatrix<f64, U4, D>,
    /// n×4.
    inverse: OMatrix<f64, D, U4>,
    /// None: every rotor the same Ω² (the collective per Ω² is `total_b`); else the Ω² per
    /// newton of each rotor.
    per_newton: Option<OVector<f64, D>>,
    total_b: f64,
}

impl<D: Dim> Maps<D>
where
    DefaultAllocator: Allocator<D> + Allocator<D, U4> + Allocator<U4, D>,
{
    fn new(a: &Allocation, d: D) -> Self {
        let n = a.rotor_count();
        let (per_newton, total_b) = match &a.collective {
            Collective::Uniform(total_b) => (None, *total_b),
            Collective::Shaped(p) => (
                Some(OVector::<f64, D>::from_iterator_generic(
                    d,
                    nalgebra::U1,
                    p.iter().cloned(),
                )),
                0.0,
            ),
        };
        assert_eq!(d.value(), n);
        Self {
            forward: OMatrix::<f64, U4, D>::from_iterator_generic(U4, d, a.forward.iter().cloned()),
            inverse: OMatrix::<f64, D, U4>::from_iterator_generic(d, U4, a.inverse.iter().cloned()),
            per_newton,
            total_b,
        }
    }

    /// The rotor speeds squared for `demand` within [0, `range`], what they achieve, and what
    /// was cut (see [`Mixer::mix_rotors`]).
    fn mix(
        &self,
        demand: &ThrustTorque,
        range: f64,
    ) -> (OVector<f64, D>, ThrustTorque, Saturation) {
        let inv = &self.inverse;
        let t = demand.torque;
        let mut rp = inv * Vector4::new(0.0, t.x, t.y, 0.0);
        let mut yaw = inv * Vector4::new(0.0, 0.0, 0.0, t.z);
        let mut sat = Saturation::default();
        let mut rp_scale = 1.0;
        let mut yaw_scale = 1.0;
        let w2 = match &self.per_newton {
            None => {
                // the collective adds the same Ω² to every rotor
                let per_rotor_thrust = demand.thrust.max(0.0) / self.total_b;
                if spread(&rp) > range {
                    rp_scale = range / spread(&rp);
                    rp *= rp_scale;
                }
                if spread(&(&rp + &yaw)) > range {
                    // spread(rp + k·yaw) is convex in k
                    yaw_scale = largest_fraction(|k| spread(&(&rp + &yaw * k)) <= range);
                    yaw *= yaw_scale;
                }
                let shape = rp + yaw;
                let (low, high) = (-shape.min(), range - shape.max());
                let base = per_rotor_thrust.clamp(low, high.max(low));
                sat.thrust_upper = per_rotor_thrust > high;
                sat.thrust_lower = per_rotor_thrust < low || demand.thrust < 0.0;
                (shape.add_scalar(base)).map(|x| x.clamp(0.0, range))
            }
            Some(per_newton) => {
                // the collective moves along the torque-free direction: a shape fits when some
                // thrust puts every rotor within [0, Ω_max²]
                let fits = |shape: &OVector<f64, D>| {
                    let (low, high) = thrust_bounds(shape, per_newton, range);
                    low <= high
                };
                if !fits(&rp) {
                    rp_scale = largest_fraction(|k| fits(&(&rp * k)));
                    rp *= rp_scale;
                }
                if !fits(&(&rp + &yaw)) {
                    yaw_scale = largest_fraction(|k| fits(&(&rp + &yaw * k)));
                    yaw *= yaw_scale;
                }
                let shape = rp + yaw;
                let (low, high) = thrust_bounds(&shape, per_newton, range);
                let thrust = demand.thrust.max(0.0);
                let k = thrust.clamp(low, high.max(low));
                sat.thrust_upper = thrust > high;
                sat.thrust_lower = thrust < low || demand.thrust < 0.0;
                (shape + per_newton * k).map(|x| x.clamp(0.0, range))
            }
        };
        let achieved_u = &self.forward * &w2;
        let achieved = ThrustTorque {
            thrust: achieved_u[0],
            torque: Vector3::new(achieved_u[1], achieved_u[2], achieved_u[3]),
        };
        for axis in 0..3 {
            let scale = if axis < 2 { rp_scale } else { yaw_scale };
            if scale < 1.0 {
                let want = demand.torque[axis];
                sat.positive[axis] |= want > 0.0;
                sat.negative[axis] |= want < 0.0;
            }
        }
        (w2, achieved, sat)
    }
}

#[derive(Clone, Debug)]
pub struct Mixer {
    maps: Maps<Dyn>,
    /// The same for a quadrotor, in 4×4 matrices: the same arithmetic in the same order (nalgebra
    /// multiplies both column by column), so the same bits, without the heap.
    quad: Option<Maps<U4>>,
    max_rotor_speed: f64,
}

/// What the mixer produced for a quadrotor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MixerOutput {
    /// Rotor speed fractions of the maximum, [0, 1], for HIL_ACTUATOR_CONTROLS.
    pub controls: [f64; 4],
    /// What the rotors will produce (at steady speed).
    pub achieved: ThrustTorque,
    pub saturation: Saturation,
}

/// What the mixer produced, for any number of rotors.
#[derive(Clone, Debug, PartialEq)]
pub struct RotorMix {
    /// Rotor speed fractions of the maximum, [0, 1], in motor order.
    pub controls: Vec<f64>,
    pub achieved: ThrustTorque,
    pub saturation: Saturation,
}

fn spread<D: Dim>(v: &OVector<f64, D>) -> f64
where
    DefaultAllocator: Allocator<D>,
{
    v.max() - v.min()
}

/// Largest k in [0, 1] with `fits(k)`, by bisection (`fits` holds on an interval from 0).
fn largest_fraction(fits: impl Fn(f64) -> bool) -> f64 {
    super::bisect_fitting(0.0, 1.0, 40, fits)
}

/// The collective thrusts k (N) for which `shape + k·per_newton` stays within [0, range].
fn thrust_bounds<D: Dim>(
    shape: &OVector<f64, D>,
    per_newton: &OVector<f64, D>,
    range: f64,
) -> (f64, f64)
where
    DefaultAllocator: Allocator<D>,
{
    let mut bounds = (f64::NEG_INFINITY, f64::INFINITY);
    for (s, c) in shape.iter().zip(per_newton.iter()) {
        bounds.0 = bounds.0.max(-s / c);
        bounds.1 = bounds.1.min((range - s) / c);
    }
    bounds
}

impl Mixer {
    pub fn new(vehicle: &Vehicle) -> Self {
        let allocation = Allocation::new(vehicle);
        let n = allocation.rotor_count();
        Self {
            maps: Maps::new(&allocation, Dyn(n)),
            quad: (n == 4).then(|| Maps::new(&allocation, U4)),
            max_rotor_speed: vehicle.max_rotor_speed,
        }
    }

    pub fn rotor_count(&self) -> usize {
        self.maps.forward.ncols()
    }

    /// [`Mixer::mix_rotors`] for a quadrotor, the only vehicle the autopilot's output carries.
    pub fn mix(&self, demand: &ThrustTorque) -> MixerOutput {
        let quad = self
            .quad
            .as_ref()
            .expect("the autopilot's output carries four motors");
        let (w2, achieved, saturation) = quad.mix(demand, self.max_rotor_speed.powi(2));
        MixerOutput {
            controls: w2.map(|x| x.sqrt() / self.max_rotor_speed).into(),
            achieved,
            saturation,
        }
    }

    pub fn mix_rotors(&self, demand: &ThrustTorque) -> RotorMix {
        let (w2, achieved, saturation) = self.maps.mix(demand, self.max_rotor_speed.powi(2));
        let controls = w2.iter().map(|x| x.sqrt() / self.max_rotor_speed).collect();
        RotorMix {
            controls,
            achieved,
            saturation,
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

    /// The mixer as it was before the geometry became data, on the hard-coded 4×4 matrices.
    fn old_mix(v: &Vehicle, demand: &ThrustTorque) -> ([f64; 4], Vector4<f64>) {
        let a = Allocation::new(v);
        let forward = nalgebra::Matrix4::from_iterator(a.forward.iter().cloned());
        let inv = forward.try_inverse().unwrap();
        let spread = |v: &Vector4<f64>| v.max() - v.min();
        let range = v.max_rotor_speed.powi(2);
        let t = demand.torque;
        let mut rp = inv * Vector4::new(0.0, t.x, t.y, 0.0);
        let mut yaw = inv * Vector4::new(0.0, 0.0, 0.0, t.z);
        let per_rotor_thrust = demand.thrust.max(0.0) / (4.0 * v.thrust_coefficient);
        if spread(&rp) > range {
            rp *= range / spread(&rp);
        }
        if spread(&(rp + yaw)) > range {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if spread(&(rp + yaw * mid)) <= range {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            yaw *= lo;
        }
        let shape = rp + yaw;
        let (low, high) = (-shape.min(), range - shape.max());
        let base = per_rotor_thrust.clamp(low, high.max(low));
        let w2 = (shape + Vector4::repeat(base)).map(|x| x.clamp(0.0, range));
        let c = w2.map(|x| x.sqrt() / v.max_rotor_speed);
        ([c[0], c[1], c[2], c[3]], forward * w2)
    }

    #[test]
    fn presets_mix_bit_for_bit_as_before() {
        for frame in [FrameGeometry::Plus, FrameGeometry::X] {
            let v = Vehicle {
                frame,
                ..Vehicle::draganflyer()
            };
            let m = Mixer::new(&v);
            for demand in [
                tt(4.9, 0.0, 0.0, 0.0),
                tt(6.0, 0.05, -0.03, 0.004),
                tt(4.9, 0.1, 0.0, 0.5),
                tt(4.9, 10.0, 5.0, 0.05),
                tt(15.3, -0.2, 0.01, -0.01),
                tt(0.3, 0.02, 0.02, 0.02),
                tt(-1.0, 0.0, 0.1, 0.0),
            ] {
                let out = m.mix(&demand);
                let (controls, u) = old_mix(&v, &demand);
                assert_eq!(out.controls, controls, "{demand:?}");
                // the 4×4 path and the general one: the same bits
                assert_eq!(
                    m.mix_rotors(&demand).controls,
                    controls.to_vec(),
                    "{demand:?}"
                );
                assert_eq!(out.achieved.thrust, u[0]);
                assert_eq!(out.achieved.torque, Vector3::new(u[1], u[2], u[3]));
            }
        }
    }

    /// A quad with a stronger rotor 3: the collective is not the same Ω² on every rotor.
    fn uneven() -> Vehicle {
        let mut v = crate::model::fixtures::fl_cw();
        v.rotor[2].thrust_coefficient = Some(4e-5);
        v
    }

    #[test]
    fn fl_cw_hexa_and_uneven_vehicles_mix_what_is_asked_when_feasible() {
        use crate::model::fixtures::{fl_cw, hexa};
        for v in [fl_cw(), hexa(), uneven()] {
            let m = Mixer::new(&v);
            let demand = tt(6.0, 0.05, -0.03, 0.004);
            let out = m.mix_rotors(&demand);
            assert_eq!(out.controls.len(), v.rotor_count());
            assert!((out.achieved.thrust - 6.0).abs() < 1e-9, "{out:?}");
            assert!((out.achieved.torque - demand.torque).norm() < 1e-9);
            assert_eq!(out.saturation, Saturation::default());
            // hover: the rotors' hover speeds
            let hover = m.mix_rotors(&tt(v.mass * v.gravity, 0.0, 0.0, 0.0));
            for (c, w) in hover.controls.iter().zip(v.hover_rotor_speeds()) {
                assert!((c - w / v.max_rotor_speed).abs() < 1e-9, "{c} vs {w}");
            }
        }
    }

    #[test]
    fn priority_holds_for_the_hexa_and_an_uneven_quad() {
        use crate::model::fixtures::hexa;
        for v in [hexa(), uneven()] {
            let m = Mixer::new(&v);
            let out = m.mix_rotors(&tt(4.9, 0.1, 0.0, 0.5));
            assert!(
                (out.achieved.torque.x - 0.1).abs() < 1e-6,
                "roll kept: {out:?}"
            );
            assert!(out.achieved.torque.z < 0.5 && out.achieved.torque.z > 0.0);
            assert!(out.saturation.positive[2] && !out.saturation.positive[0]);
            let out = m.mix_rotors(&tt(4.9, 10.0, 5.0, 0.05));
            assert!(out.saturation.positive[0] && out.saturation.positive[1]);
            let a = out.achieved.torque;
            assert!(a.x > 0.3 && (a.y / a.x - 0.5).abs() < 1e-6, "{a}");
            let full = v.thrust_to_weight() * v.mass * v.gravity;
            let out = m.mix_rotors(&tt(full, 0.0, 0.0, 0.01));
            assert!((out.achieved.torque.z - 0.01).abs() < 1e-6, "{out:?}");
            assert!(out.achieved.thrust < full && out.saturation.thrust_upper);
            for c in &out.controls {
                assert!((0.0..=1.0).contains(c));
            }
        }
    }
}
