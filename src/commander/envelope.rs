//! The flight envelope: every target a ground station, a script or a mission can set (a
//! reposition in any frame, a takeoff, a mission or rally item, an offboard position) is
//! resolved to metres above and from home here, once, and checked against the same limits: not
//! below the ground (home's altitude less KES_GND_MARGIN), not above GF_MAX_VER_DIST, not
//! beyond GF_MAX_HOR_DIST when set, finite. Pure.

use std::fmt;

use nalgebra::Vector3;

use crate::model::geodesy::GeoPoint;

/// A target this far below the margin still counts as on it, m (home's altitude comes back
/// through degrees and floats).
pub const GROUND_TOLERANCE: f64 = 0.01;

/// The limits, in metres from home.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// KES_GND_MARGIN: how far below home's altitude a target may lie (ground lower than home).
    pub ground_margin: f64,
    /// GF_MAX_VER_DIST: the highest a target may be above home; 0 disables.
    pub max_height: f64,
    /// GF_MAX_HOR_DIST: the farthest a target may be from home horizontally; 0 disables.
    pub max_distance: f64,
}

impl Default for Envelope {
    fn default() -> Self {
        Self {
            ground_margin: 0.0,
            max_height: 120.0,
            max_distance: 0.0,
        }
    }
}

/// A target inside the envelope, as home sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Resolved {
    /// Local NED, m.
    pub position: Vector3<f64>,
    /// Above home, m (negative: below).
    pub height: f64,
    /// From home, horizontally, m.
    pub distance: f64,
}

/// Why a target is outside the envelope. Its text names the limit and reads after
/// "Reposition denied: " (the first 50-byte STATUSTEXT chunk keeps the number).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Breach {
    NotFinite,
    /// Below home by more than KES_GND_MARGIN, m below home.
    BelowGround {
        below: f64,
    },
    AboveCeiling {
        height: f64,
        limit: f64,
    },
    BeyondFence {
        distance: f64,
        limit: f64,
    },
}

impl fmt::Display for Breach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Breach::NotFinite => write!(f, "not a position"),
            Breach::BelowGround { below } => write!(f, "{below:.1} m below home"),
            Breach::AboveCeiling { height, limit } => write!(
                f,
                "GF_MAX_VER_DIST {limit:.0} m exceeded: {height:.1} m above home"
            ),
            Breach::BeyondFence { distance, limit } => write!(
                f,
                "GF_MAX_HOR_DIST {limit:.0} m exceeded: {distance:.0} m from home"
            ),
        }
    }
}

impl Envelope {
    /// The one check: `target` and `home` in local NED, m.
    pub fn check(&self, target: &Vector3<f64>, home: &Vector3<f64>) -> Result<Resolved, Breach> {
        if !target.iter().chain(home.iter()).all(|x| x.is_finite()) {
            return Err(Breach::NotFinite);
        }
        let height = home.z - target.z;
        let distance = (target - home).xy().norm();
        if height < -self.ground_margin.max(0.0) - GROUND_TOLERANCE {
            return Err(Breach::BelowGround { below: -height });
        }
        if self.max_height > 0.0 && height > self.max_height {
            return Err(Breach::AboveCeiling {
                height,
                limit: self.max_height,
            });
        }
        if self.max_distance > 0.0 && distance > self.max_distance {
            return Err(Breach::BeyondFence {
                distance,
                limit: self.max_distance,
            });
        }
        Ok(Resolved {
            position: *target,
            height,
            distance,
        })
    }

    /// The same for a geographic target (degrees, AMSL m) against home's geographic point.
    pub fn check_geo(&self, target: &GeoPoint, home: &GeoPoint) -> Result<Resolved, Breach> {
        let ok = [target.latitude, target.longitude, target.altitude]
            .iter()
            .all(|x| x.is_finite())
            && target.latitude.abs() <= 90.0
            && target.longitude.abs() <= 180.0;
        if !ok {
            return Err(Breach::NotFinite);
        }
        self.check(&home.ned_to(target), &Vector3::zeros())
    }

    /// Where the vehicle itself breaches the envelope's ceiling or its distance (the ground
    /// is not a breach: the vehicle can stand on it).
    pub fn breach_of_vehicle(
        &self,
        position: &Vector3<f64>,
        home: &Vector3<f64>,
    ) -> Option<Breach> {
        let floor = Envelope {
            ground_margin: f64::INFINITY,
            ..*self
        };
        floor.check(position, home).err()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_limit_and_its_words() {
        let e = Envelope {
            ground_margin: 2.0,
            max_height: 120.0,
            max_distance: 500.0,
        };
        let home = Vector3::new(10.0, -5.0, 1.0);
        let at = |n: f64, east: f64, up: f64| home + Vector3::new(n, east, -up);
        let r = e.check(&at(30.0, 40.0, 10.0), &home).unwrap();
        assert!((r.height - 10.0).abs() < 1e-12 && (r.distance - 50.0).abs() < 1e-12);
        // the ground, less the margin: 2 m below home is in, 2.1 m is out
        assert!(e.check(&at(0.0, 0.0, -2.0), &home).is_ok());
        assert!(e.check(&at(0.0, 0.0, -2.1), &home).is_err());
        let b = e.check(&at(0.0, 0.0, -478.3), &home).unwrap_err();
        assert_eq!(b, Breach::BelowGround { below: 478.3 });
        assert_eq!(b.to_string(), "478.3 m below home");
        assert!(e.check(&at(0.0, 0.0, 120.0), &home).is_ok());
        let b = e.check(&at(0.0, 0.0, 120.5), &home).unwrap_err();
        assert_eq!(
            b.to_string(),
            "GF_MAX_VER_DIST 120 m exceeded: 120.5 m above home"
        );
        let b = e.check(&at(300.0, 400.1, 10.0), &home).unwrap_err();
        assert_eq!(
            b.to_string(),
            "GF_MAX_HOR_DIST 500 m exceeded: 500 m from home"
        );
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                e.check(&Vector3::new(0.0, bad, -5.0), &home),
                Err(Breach::NotFinite)
            );
        }
        // 0 disables the ceiling and the distance, never the ground
        let open = Envelope {
            ground_margin: 0.0,
            max_height: 0.0,
            max_distance: 0.0,
        };
        assert!(open.check(&at(1e6, 0.0, 9_000.0), &home).is_ok());
        assert!(open.check(&at(0.0, 0.0, -0.01), &home).is_err());
    }

    #[test]
    fn geographic_targets_resolve_around_home() {
        let e = Envelope::default();
        let home = GeoPoint::default();
        let p = home.offset(&Vector3::new(40.0, 30.0, -15.0));
        let r = e.check_geo(&p, &home).unwrap();
        assert!((r.height - 15.0).abs() < 1e-6 && (r.distance - 50.0).abs() < 1e-6);
        // the reposition: 10 m AMSL over a home at 488 m
        let low = GeoPoint {
            altitude: 10.0,
            ..home
        };
        assert!(matches!(
            e.check_geo(&low, &home),
            Err(Breach::BelowGround { below }) if (below - (home.altitude - 10.0)).abs() < 1e-9
        ));
        let nan = GeoPoint {
            latitude: f64::NAN,
            ..home
        };
        assert_eq!(e.check_geo(&nan, &home), Err(Breach::NotFinite));
        let off = GeoPoint {
            latitude: 91.0,
            ..home
        };
        assert_eq!(e.check_geo(&off, &home), Err(Breach::NotFinite));
    }

    #[test]
    fn the_vehicle_breaches_the_ceiling_and_the_distance_not_the_ground() {
        let e = Envelope {
            ground_margin: 0.0,
            max_height: 50.0,
            max_distance: 100.0,
        };
        let home = Vector3::zeros();
        assert_eq!(
            e.breach_of_vehicle(&Vector3::new(0.0, 0.0, 0.3), &home),
            None
        );
        assert!(matches!(
            e.breach_of_vehicle(&Vector3::new(0.0, 0.0, -51.0), &home),
            Some(Breach::AboveCeiling { .. })
        ));
        assert!(matches!(
            e.breach_of_vehicle(&Vector3::new(101.0, 0.0, -10.0), &home),
            Some(Breach::BeyondFence { .. })
        ));
    }
}
