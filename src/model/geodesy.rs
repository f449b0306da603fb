//! Local NED positions to and from WGS-84 latitude, longitude and altitude around a home point.
//!
//! A tangent plane at home, with the ellipsoid's meridian and prime-vertical radii there: over
//! the few kilometres a SITL flight covers the error is far below GPS noise.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

const WGS84_A: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// Home: the origin of the local NED frame, on the ground.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoPoint {
    /// Latitude, degrees.
    pub latitude: f64,
    /// Longitude, degrees.
    pub longitude: f64,
    /// Altitude above mean sea level, m.
    pub altitude: f64,
}

impl Default for GeoPoint {
    /// PX4's default SITL home (Zurich, 488 m).
    fn default() -> Self {
        Self {
            latitude: 47.397_742,
            longitude: 8.545_594,
            altitude: 488.0,
        }
    }
}

impl GeoPoint {
    fn radii(&self) -> (f64, f64) {
        let s = self.latitude.to_radians().sin();
        let w = 1.0 - WGS84_E2 * s * s;
        let meridian = WGS84_A * (1.0 - WGS84_E2) / w.powf(1.5);
        let prime_vertical = WGS84_A / w.sqrt();
        (meridian, prime_vertical)
    }

    /// The point at `ned` metres from this one.
    pub fn offset(&self, ned: &Vector3<f64>) -> GeoPoint {
        let (rm, rn) = self.radii();
        let lat = self.latitude.to_radians();
        GeoPoint {
            latitude: self.latitude + (ned.x / rm).to_degrees(),
            longitude: self.longitude + (ned.y / (rn * lat.cos())).to_degrees(),
            altitude: self.altitude - ned.z,
        }
    }

    /// NED metres from this point to `other`.
    pub fn ned_to(&self, other: &GeoPoint) -> Vector3<f64> {
        let (rm, rn) = self.radii();
        let lat = self.latitude.to_radians();
        Vector3::new(
            (other.latitude - self.latitude).to_radians() * rm,
            (other.longitude - self.longitude).to_radians() * rn * lat.cos(),
            self.altitude - other.altitude,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_back() {
        let home = GeoPoint::default();
        let ned = Vector3::new(1234.5, -987.6, -45.0);
        let p = home.offset(&ned);
        assert!((home.ned_to(&p) - ned).norm() < 1e-6);
        assert!((p.altitude - 533.0).abs() < 1e-9);
    }

    #[test]
    fn a_degree_of_latitude_is_about_111_km() {
        let home = GeoPoint::default();
        let p = home.offset(&Vector3::new(111_200.0, 0.0, 0.0));
        assert!((p.latitude - home.latitude - 1.0).abs() < 0.01);
    }
}
