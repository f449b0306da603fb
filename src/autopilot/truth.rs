//! Ground truth in float: the plant's ODOMETRY (local NED metres, m/s) anchored to the
//! geodetic frame HIL_STATE_QUATERNION gives (lat/lon in 1e-7°, about 1.1 cm, and cm/s).
//!
//! Flying on HIL_STATE_QUATERNION alone, the position loops chase its 1 cm steps. ODOMETRY
//! carries the same state without the quantisation, but in the plant's own local frame, whose
//! geodetic origin the autopilot does not know. [`TruthAnchor`] ties the two once: at the first
//! HIL_STATE_QUATERNION and ODOMETRY with the same stamp (the same instant), the ODOMETRY
//! frame's origin is that fix less that position. From then on every ODOMETRY is a geodetic
//! position in float, so the truth origin (the first HIL_STATE_QUATERNION's position, as
//! before), `Autopilot::state()` and the home and global positions stay in one frame; the anchor
//! is off by at most the fix's quantisation (half a step: 0.56 cm north, 0.38 cm east, 0.5 mm
//! up), a constant offset of the whole frame, not a step in it.

use nalgebra::{UnitQuaternion, Vector3};

use crate::model::geodesy::GeoPoint;

/// One ODOMETRY in SI units, velocity already in world NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometrySample {
    pub time_us: u64,
    /// The plant's local NED, m.
    pub position: Vector3<f64>,
    /// World NED, m/s.
    pub velocity: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    /// Body FRD, rad/s.
    pub body_rates: Vector3<f64>,
}

/// Where the ODOMETRY frame sits on the earth, found from the first HIL_STATE_QUATERNION and
/// ODOMETRY of the same instant (in either order).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TruthAnchor {
    last_fix: Option<(u64, GeoPoint)>,
    last_local: Option<(u64, Vector3<f64>)>,
    frame_origin: Option<GeoPoint>,
}

impl TruthAnchor {
    /// The geodetic point of the ODOMETRY frame's origin, once anchored.
    pub fn frame_origin(&self) -> Option<GeoPoint> {
        self.frame_origin
    }

    pub fn anchored(&self) -> bool {
        self.frame_origin.is_some()
    }

    /// A HIL_STATE_QUATERNION's stamp and position.
    pub fn fix(&mut self, time_us: u64, position: GeoPoint) {
        if self.frame_origin.is_none() {
            self.last_fix = Some((time_us, position));
            self.try_anchor();
        }
    }

    /// An ODOMETRY position as a geodetic point; None until anchored.
    pub fn locate(&mut self, time_us: u64, local: &Vector3<f64>) -> Option<GeoPoint> {
        if self.frame_origin.is_none() {
            self.last_local = Some((time_us, *local));
            self.try_anchor();
        }
        self.frame_origin.map(|o| o.offset(local))
    }

    fn try_anchor(&mut self) {
        if let (Some((tf, fix)), Some((tl, local))) = (self.last_fix, self.last_local) {
            if tf == tl {
                self.frame_origin = Some(fix.offset(&-local));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_at_the_same_instant_in_either_order_and_then_stays() {
        let home = GeoPoint::default();
        let p = Vector3::new(1.234_567, -2.345_678, -8.765_432);
        // quantised as HIL_STATE_QUATERNION carries it
        let exact = home.offset(&p);
        let fix = GeoPoint {
            latitude: (exact.latitude * 1e7).round() * 1e-7,
            longitude: (exact.longitude * 1e7).round() * 1e-7,
            altitude: (exact.altitude * 1e3).round() * 1e-3,
        };
        for fix_first in [true, false] {
            let mut a = TruthAnchor::default();
            // a fix and a position of different instants do not anchor
            a.fix(4000, fix);
            assert_eq!(a.locate(8000, &p), None);
            if fix_first {
                a.fix(12_000, fix);
                assert!(a.locate(12_000, &p).is_some());
            } else {
                assert_eq!(a.locate(12_000, &p), None);
                a.fix(12_000, fix);
            }
            assert!(a.anchored());
            // off by the fix's quantisation at most, as a constant
            let origin = a.frame_origin().unwrap();
            let off = home.ned_to(&origin);
            assert!(
                off.x.abs() < 0.006 && off.y.abs() < 0.004 && off.z.abs() < 0.0006,
                "{off}"
            );
            // float from then on: a 1 mm move shows as 1 mm, in a later fix's frame too
            let q = p + Vector3::new(0.001, 0.0005, -0.0002);
            let moved = a.locate(16_000, &q).unwrap();
            let d = a.locate(16_000, &p).unwrap().ned_to(&moved);
            assert!(
                (d - Vector3::new(0.001, 0.0005, -0.0002)).norm() < 1e-8,
                "{d}"
            );
            a.fix(16_000, home);
            assert_eq!(a.frame_origin(), Some(origin));
        }
    }
}
