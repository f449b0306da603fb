//! The ISA troposphere (ICAO standard atmosphere below 11 km), for the barometer.

/// Sea-level pressure, Pa.
pub const SEA_LEVEL_PRESSURE: f64 = 101_325.0;
/// Sea-level temperature, K.
pub const SEA_LEVEL_TEMPERATURE: f64 = 288.15;
/// Temperature lapse rate, K/m.
pub const LAPSE_RATE: f64 = 0.0065;
/// g·M/(R·L) for dry air, the exponent of the barometric formula.
const EXPONENT: f64 = 5.255_877;

/// Static pressure at `altitude_msl` metres, Pa.
pub fn pressure(altitude_msl: f64) -> f64 {
    SEA_LEVEL_PRESSURE * (1.0 - LAPSE_RATE * altitude_msl / SEA_LEVEL_TEMPERATURE).powf(EXPONENT)
}

/// Temperature at `altitude_msl` metres, K.
pub fn temperature(altitude_msl: f64) -> f64 {
    SEA_LEVEL_TEMPERATURE - LAPSE_RATE * altitude_msl
}

/// Pressure altitude of a static pressure `pressure_pa`, m (inverse of [`pressure`]).
pub fn pressure_altitude(pressure_pa: f64) -> f64 {
    SEA_LEVEL_TEMPERATURE / LAPSE_RATE
        * (1.0 - (pressure_pa / SEA_LEVEL_PRESSURE).powf(1.0 / EXPONENT))
}

/// Air density at `altitude_msl` metres, kg/m³.
pub fn density(altitude_msl: f64) -> f64 {
    pressure(altitude_msl) / (287.052_87 * temperature(altitude_msl))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isa_table_values() {
        assert!((pressure(0.0) - 101_325.0).abs() < 1e-6);
        // ICAO table: 1000 m -> 89 874.6 Pa, 488 m -> 95 611 Pa
        assert!((pressure(1000.0) - 89_874.6).abs() < 1.0);
        assert!((temperature(1000.0) - 281.65).abs() < 1e-9);
        assert!((density(0.0) - 1.225).abs() < 1e-3);
    }

    #[test]
    fn pressure_altitude_inverts_pressure() {
        for h in [-100.0, 0.0, 488.0, 3000.0, 10_000.0] {
            assert!((pressure_altitude(pressure(h)) - h).abs() < 1e-6);
        }
    }
}
