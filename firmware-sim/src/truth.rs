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

/// A column's bounds, as [`write_field`] computes them (`powi` is a library call: the log
/// computes them once, not three times a field).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Bounds {
    /// The largest magnitude written in fixed notation (exclusive).
    fixed_below: f64,
    /// 10^decimals.
    scale: f64,
}

impl Bounds {
    fn of(column: Column) -> Self {
        let d = column.decimals;
        Self {
            fixed_below: 10f64.powi(column.int_digits) - 10f64.powi(-(d as i32)),
            scale: 10f64.powi(d as i32),
        }
    }
}

/// Appends `x` to `out` as `column` says (see the module docs).
#[cfg(test)]
fn write_field(out: &mut Vec<u8>, x: f64, column: Column) -> std::io::Result<()> {
    write_field_within(out, x, column, Bounds::of(column))
}

/// [`write_field`] with the column's bounds computed beforehand.
fn write_field_within(
    out: &mut Vec<u8>,
    x: f64,
    column: Column,
    bounds: Bounds,
) -> std::io::Result<()> {
    let d = column.decimals;
    if !x.is_finite() {
        // "NaN", "inf", "-inf"
        write!(out, "{x}")
    } else if x.abs() < bounds.fixed_below {
        // (the margin keeps a value that rounds up, 9999.996 to 10000.00, out of fixed form)
        // no "-0" for a tiny negative value
        let x = if (x * bounds.scale).round() == 0.0 {
            0.0
        } else {
            x
        };
        let start = out.len();
        if write_fixed(out, x, d).is_none() {
            write!(out, "{x:.d$}")?;
        }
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

/// Appends `x` (finite) with `decimals` digits after the point, as `write!(out, "{x:.decimals$}")`
/// writes it (the exact binary value rounded half to even, the sign kept), without going through
/// the formatter's general algorithm: the value times 10^decimals is formed exactly in 128-bit
/// integers. `None` (nothing written) outside what that covers: |x| ≥ 10^11 or more than 7
/// decimals. (The formatter took about 1 400 instructions a field, this about 150.)
fn write_fixed(out: &mut Vec<u8>, x: f64, decimals: usize) -> Option<()> {
    const POW10: [u64; 8] = [1, 10, 100, 1_000, 10_000, 100_000, 1_000_000, 10_000_000];
    if decimals > 7 || !x.is_finite() || x.abs() >= 1e11 {
        return None;
    }
    let bits = x.to_bits();
    let negative = bits >> 63 != 0;
    let exponent = ((bits >> 52) & 0x7FF) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    // |x| = mantissa · 2^-shift
    let (mantissa, shift) = if exponent == 0 {
        (fraction, 1074)
    } else {
        (fraction | (1u64 << 52), 1075 - exponent)
    };
    let scaled = mantissa as u128 * POW10[decimals] as u128;
    let n: u128 = if shift <= 0 {
        scaled << (-shift) as u32
    } else if shift >= 100 {
        // below 2^77 · 2^-100: far under one half, never a tie
        0
    } else {
        let s = shift as u32;
        let q = scaled >> s;
        let r = scaled & ((1u128 << s) - 1);
        let half = 1u128 << (s - 1);
        if r > half || (r == half && q & 1 == 1) {
            q + 1
        } else {
            q
        }
    };
    if negative {
        out.push(b'-');
    }
    // under 10^11 · 10^7
    let n = n as u64;
    let unit = POW10[decimals];
    let (int, frac) = (n / unit, n % unit);
    write_integer(out, int);
    if decimals > 0 {
        write_fraction(out, frac, decimals);
    }
    Some(())
}

/// Writes `.` and `v` in `digits` decimal digits, zeros leading (`v` < 10^digits ≤ 10^7).
fn write_fraction(out: &mut Vec<u8>, mut v: u64, digits: usize) {
    let mut f = *b".0000000";
    for i in (1..=digits).rev() {
        f[i] = b'0' + (v % 10) as u8;
        v /= 10;
    }
    out.extend_from_slice(&f[..=digits]);
}

/// Writes `v` in decimal, as `{}` would.
fn write_integer(out: &mut Vec<u8>, mut v: u64) {
    let mut digits = [0u8; 20];
    let mut k = digits.len();
    loop {
        k -= 1;
        digits[k] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    out.extend_from_slice(&digits[k..]);
}

/// Writes a µs clock as seconds with 6 decimals, exactly (`"{}.{:06}"` of its seconds and
/// microseconds, without the formatter).
fn write_time(out: &mut Vec<u8>, time_us: u64) -> std::io::Result<()> {
    write_integer(out, time_us / 1_000_000);
    write_fraction(out, time_us % 1_000_000, 6);
    Ok(())
}

/// Writes truth records as CSV.
pub struct TruthLog<W: Write> {
    out: W,
    /// The row being written, kept from row to row.
    row: Vec<u8>,
    bounds: [Bounds; 23],
}

impl<W: Write> TruthLog<W> {
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{HEADER}")?;
        Ok(Self {
            out,
            row: Vec::with_capacity(MAX_ROW_BYTES),
            bounds: COLUMNS.map(Bounds::of),
        })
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
        let row = &mut self.row;
        row.clear();
        write_time(row, r.time_us)?;
        for ((x, column), bounds) in values.into_iter().zip(COLUMNS).zip(self.bounds) {
            row.push(b',');
            write_field_within(row, x, column, bounds)?;
        }
        row.extend_from_slice(if r.landed { b",1\n" } else { b",0\n" });
        debug_assert!(
            row.len() <= MAX_ROW_BYTES,
            "{}",
            String::from_utf8_lossy(row)
        );
        self.out.write_all(row)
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

    /// `write_fixed` against the formatter it stands for, on the values where they could part:
    /// random bits, exact ties of every column's last digit (n + ½ units: rounded to even),
    /// the neighbours of ties and of decimal boundaries, tiny values, integers, both signs.
    #[test]
    fn the_fast_fixed_form_is_the_formatters_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let check = |x: f64, d: usize| {
            let mut fast = Vec::new();
            if write_fixed(&mut fast, x, d).is_some() {
                assert_eq!(
                    String::from_utf8(fast).unwrap(),
                    format!("{x:.d$}"),
                    "{x:e} ({:#x}) with {d} decimals",
                    x.to_bits()
                );
            } else {
                assert!(d > 7 || !x.is_finite() || x.abs() >= 1e11, "{x} {d}");
            }
        };
        for d in 0..=8 {
            for x in [
                0.0,
                -0.0,
                0.5,
                -0.5,
                1.5,
                2.5,
                1e-300,
                -1e-320,
                5e-324,
                9.9999999e10,
            ] {
                check(x, d);
            }
        }
        let mut n = 0;
        while n < 400_000 {
            let d = rng.random_range(0..=7);
            let unit = 10f64.powi(d as i32);
            let x = match n % 5 {
                // any magnitude the fixed form takes
                0 => f64::from_bits(rng.random::<u64>()),
                // a tie: (k + ½) / 10^d, where it is exact in binary (small k / 2^j)
                1 => {
                    (rng.random_range(0..2_000_000i64) as f64 + 0.5)
                        / 2f64.powi(rng.random_range(0..8))
                }
                // a value near a tie or a decimal boundary of its column, a few ulps off
                2 | 3 => {
                    let k = rng.random_range(-10_000_000_000i64..10_000_000_000);
                    let base = (k as f64 + if n % 5 == 2 { 0.5 } else { 0.0 }) / unit;
                    let ulps = rng.random_range(-3i64..=3);
                    f64::from_bits((base.to_bits() as i64 + ulps) as u64)
                }
                // small and tiny values
                _ => rng.random::<f64>() * 10f64.powi(rng.random_range(-330..4)),
            };
            if !x.is_finite() {
                continue;
            }
            let x = if rng.random::<bool>() { -x } else { x };
            check(x, d);
            n += 1;
        }
    }

    #[test]
    fn the_bounds_kept_are_the_ones_computed_for_each_field() {
        use std::hint::black_box;
        for c in COLUMNS {
            let b = Bounds::of(c);
            let d = black_box(c.decimals) as i32;
            let fixed_below = 10f64.powi(black_box(c.int_digits)) - 10f64.powi(-d);
            assert_eq!(b.fixed_below.to_bits(), fixed_below.to_bits(), "{c:?}");
            assert_eq!(b.scale.to_bits(), 10f64.powi(d).to_bits(), "{c:?}");
        }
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
        for time_us in [
            0,
            1,
            999_999,
            1_000_000,
            12_345_678,
            4_000_000_004,
            u64::MAX - 1,
        ] {
            t.clear();
            write_time(&mut t, time_us).unwrap();
            let want = format!("{}.{:06}", time_us / 1_000_000, time_us % 1_000_000);
            assert_eq!(String::from_utf8_lossy(&t), want);
        }
    }
}
