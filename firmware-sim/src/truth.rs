//! The truth log: one CSV row per sensor period of the true state, for plots and comparisons.
//!
//! # Format and size
//!
//! Every number is written with a fixed number of decimals chosen per column for what the
//! physics needs, so a row has a known maximum length whatever the state (a vehicle resting on
//! the ground no longer writes its 1e-300 residues in full, 325 characters a field):
//!
//! | columns | decimals | resolution |
//! |---|---|---|
//! | `time_s` | 6 | 1 µs, exact (written from the integer µs clock) |
//! | `x_m y_m z_m` | 4 | 0.1 mm |
//! | `vn_mps ve_mps vd_mps` | 4 | 0.1 mm/s |
//! | `qw qx qy qz` | 7 | 1e-7 |
//! | `roll_rad pitch_rad yaw_rad` | 6 | 1 µrad |
//! | `p_radps q_radps r_radps` | 5 | 1e-5 rad/s |
//! | `rotor1_radps` … `rotor4_radps` | 2 | 0.01 rad/s |
//! | `wind_n_mps wind_e_mps wind_d_mps` | 3 | 1 mm/s |
//! | `landed` | 0 | 0 or 1 |
//!
//! A value is written in fixed notation (`-12.3456`) while its magnitude is below the column's
//! range (less one unit of its last decimal) (10⁷ m for positions, 10⁵ m/s for velocities, 10 for quaternions and angles, 10⁴ rad/s
//! for rates and rotors, 10³ m/s for wind); outside it (a diverged simulation) it is written
//! in scientific notation with 7 significant digits (`-1.234568e12`, at most 13 characters).
//! Trailing zeros after the point are left out (`1.0000000` is written `1`, a vehicle at rest
//! writes mostly `0`); a value that rounds to zero is written `0`, never `-0`. `NaN`, `inf` and
//! `-inf` are written as such.
//!
//! So a row is at most [`MAX_ROW_BYTES`] = 346 bytes (newline included), and at the default
//! sensor rate of 250 Hz the log grows by at most [`max_bytes_per_second`]`(250.0)` = 86 500
//! bytes (under 100 kB) per simulated second, plus the header once. Typical rows are about
//! 145 bytes in flight and 70-110 at rest (36 kB and 18-28 kB per simulated second;
//! `firmware-sim/tests/truth_log.rs` measures a flight between two 30 s rests at 24 kB).

use std::io::Write;

use crate::sim::TruthRecord;

/// The header of the truth log; units in brackets, frames NED (world) and FRD (body).
pub const HEADER: &str = "time_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,qw,qx,qy,qz,roll_rad,pitch_rad,yaw_rad,\
p_radps,q_radps,r_radps,rotor1_radps,rotor2_radps,rotor3_radps,rotor4_radps,wind_n_mps,wind_e_mps,wind_d_mps,landed";

/// How one column of floats is written: `decimals` after the point while the magnitude is
/// below 10^`int_digits`, scientific notation beyond.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Column {
    pub decimals: usize,
    pub int_digits: i32,
}

impl Column {
    const fn new(decimals: usize, int_digits: i32) -> Self {
        Self {
            decimals,
            int_digits,
        }
    }

    /// The longest field this column writes: a sign, the integer digits, the point and the
    /// decimals, or the scientific form (`-1.234568e308`, 13 characters).
    pub const fn max_len(&self) -> usize {
        let fixed = 1 + self.int_digits as usize + 1 + self.decimals;
        if fixed > SCIENTIFIC_MAX_LEN {
            fixed
        } else {
            SCIENTIFIC_MAX_LEN
        }
    }

    /// Half a unit of the last written digit: what a value read back may differ by, in fixed
    /// notation (relative [`SCIENTIFIC_REL_ERROR`] in scientific notation).
    pub fn resolution(&self) -> f64 {
        0.5 * 10f64.powi(-(self.decimals as i32))
    }
}

/// The longest scientific-notation field: `-d.dddddde308`.
pub const SCIENTIFIC_MAX_LEN: usize = 13;
/// The relative error of a value written in scientific notation (7 significant digits).
pub const SCIENTIFIC_REL_ERROR: f64 = 5e-7;
/// The longest `time_s` field: the seconds of a `u64` µs clock (14 digits), point, 6 decimals.
pub const TIME_MAX_LEN: usize = 14 + 1 + 6;

pub const POSITION: Column = Column::new(4, 7);
pub const VELOCITY: Column = Column::new(4, 5);
pub const QUATERNION: Column = Column::new(7, 1);
pub const ANGLE: Column = Column::new(6, 1);
pub const RATE: Column = Column::new(5, 4);
pub const ROTOR: Column = Column::new(2, 4);
pub const WIND: Column = Column::new(3, 3);

/// The float columns after `time_s`, in header order (`landed` follows, one character).
pub const COLUMNS: [Column; 23] = [
    POSITION, POSITION, POSITION, VELOCITY, VELOCITY, VELOCITY, QUATERNION, QUATERNION, QUATERNION,
    QUATERNION, ANGLE, ANGLE, ANGLE, RATE, RATE, RATE, ROTOR, ROTOR, ROTOR, ROTOR, WIND, WIND,
    WIND,
];

const fn max_row_bytes() -> usize {
    let mut n = TIME_MAX_LEN + 1; // time, then `landed`
    let mut i = 0;
    while i < COLUMNS.len() {
        n += COLUMNS[i].max_len();
        i += 1;
    }
    // 24 commas between 25 fields, and the newline
    n + (COLUMNS.len() + 1) + 1
}

/// The longest row, newline included: 346 bytes.
pub const MAX_ROW_BYTES: usize = max_row_bytes();

/// The most the log grows per simulated second at `sensor_rate_hz` rows a second (the
/// header aside): 86 500 bytes at the default 250 Hz.
pub fn max_bytes_per_second(sensor_rate_hz: f64) -> f64 {
    MAX_ROW_BYTES as f64 * sensor_rate_hz
}

/// Appends `x` to `out` as `column` says (see the module docs).
fn write_field(out: &mut Vec<u8>, x: f64, column: Column) -> std::io::Result<()> {
    let d = column.decimals;
    if !x.is_finite() {
        // "NaN", "inf", "-inf"
        write!(out, "{x}")
    } else if x.abs() < 10f64.powi(column.int_digits) - 10f64.powi(-(d as i32)) {
        // (the margin keeps a value that rounds up, 9999.996 to 10000.00, out of fixed form)
        // no "-0" for a tiny negative value
        let x = if (x * 10f64.powi(d as i32)).round() == 0.0 {
            0.0
        } else {
            x
        };
        let start = out.len();
        write!(out, "{x:.d$}")?;
        // trailing zeros carry nothing: "1.0000000" is "1", "0.0000" is "0"
        if out[start..].contains(&b'.') {
            while out.last() == Some(&b'0') {
                out.pop();
            }
            if out.last() == Some(&b'.') {
                out.pop();
            }
        }
        Ok(())
    } else {
        write!(out, "{x:.6e}")
    }
}

/// Writes a µs clock as seconds with 6 decimals, exactly.
fn write_time(out: &mut impl Write, time_us: u64) -> std::io::Result<()> {
    write!(out, "{}.{:06}", time_us / 1_000_000, time_us % 1_000_000)
}

/// Writes truth records as CSV.
pub struct TruthLog<W: Write> {
    out: W,
}

impl<W: Write> TruthLog<W> {
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{HEADER}")?;
        Ok(Self { out })
    }

    /// The float fields of a row after `time_s`, in header order, as [`COLUMNS`] writes them.
    pub fn fields(r: &TruthRecord) -> [f64; 23] {
        let q = r.attitude.quaternion();
        let (roll, pitch, yaw) = r.attitude.euler_angles();
        [
            r.position.x,
            r.position.y,
            r.position.z,
            r.velocity.x,
            r.velocity.y,
            r.velocity.z,
            q.w,
            q.i,
            q.j,
            q.k,
            roll,
            pitch,
            yaw,
            r.body_rates.x,
            r.body_rates.y,
            r.body_rates.z,
            r.rotor_speed[0],
            r.rotor_speed[1],
            r.rotor_speed[2],
            r.rotor_speed[3],
            r.wind.x,
            r.wind.y,
            r.wind.z,
        ]
    }

    pub fn record(&mut self, r: &TruthRecord) -> std::io::Result<()> {
        let values = Self::fields(r);
        // one row at a time, so a row is never split between two writes of a buffered writer
        let mut row = Vec::with_capacity(MAX_ROW_BYTES);
        write_time(&mut row, r.time_us)?;
        for (x, column) in values.into_iter().zip(COLUMNS) {
            row.push(b',');
            write_field(&mut row, x, column)?;
        }
        writeln!(row, ",{}", r.landed as u8)?;
        debug_assert!(
            row.len() <= MAX_ROW_BYTES,
            "{}",
            String::from_utf8_lossy(&row)
        );
        self.out.write_all(&row)
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(x: f64, c: Column) -> String {
        let mut v = Vec::new();
        write_field(&mut v, x, c).unwrap();
        String::from_utf8(v).unwrap()
    }

    #[test]
    fn bounds_are_the_documented_ones() {
        assert_eq!(MAX_ROW_BYTES, 346);
        assert_eq!(max_bytes_per_second(250.0), 86_500.0);
    }

    #[test]
    fn fields_fixed_scientific_and_special() {
        assert_eq!(field(1e-300, POSITION), "0");
        assert_eq!(field(-1e-300, POSITION), "0");
        assert_eq!(field(-0.00004, POSITION), "0");
        assert_eq!(field(-0.00006, POSITION), "-0.0001");
        assert_eq!(field(-8.0, POSITION), "-8");
        assert_eq!(field(-8.25, POSITION), "-8.25");
        assert_eq!(field(1200.0, ROTOR), "1200");
        assert_eq!(field(0.99999999, QUATERNION), "1");
        assert_eq!(
            field(std::f64::consts::FRAC_1_SQRT_2, QUATERNION),
            "0.7071068"
        );
        assert_eq!(field(197.944, ROTOR), "197.94");
        assert_eq!(field(-1.7976931348623157e308, POSITION), "-1.797693e308");
        assert_eq!(field(12.0, QUATERNION), "1.200000e1");
        assert_eq!(field(f64::NAN, RATE), "NaN");
        assert_eq!(field(f64::NEG_INFINITY, RATE), "-inf");
        for c in COLUMNS {
            let most = -(10f64.powi(c.int_digits)) * (1.0 - 1e-15);
            assert!(
                field(most, c).len() <= c.max_len(),
                "{c:?} {}",
                field(most, c)
            );
            assert!(field(-f64::MAX, c).len() <= c.max_len());
        }
        let mut t = Vec::new();
        write_time(&mut t, u64::MAX).unwrap();
        assert_eq!(t.len(), TIME_MAX_LEN);
        t.clear();
        write_time(&mut t, 4000).unwrap();
        assert_eq!(t, b"0.004000");
    }
}
