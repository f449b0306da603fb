//! The truth log is bounded: every row within the documented maximum, the log within the
//! documented bytes per simulated second through long rests on the ground, a flight and extreme
//! values; it still parses as CSV with the same header, and values read back to the precision
//! its columns state.

mod common;

use firmware_sim::scenario::Scenario;
use firmware_sim::sim::{SimConfig, Simulator, TruthRecord};
use firmware_sim::truth::{self, TruthLog, COLUMNS, HEADER, MAX_ROW_BYTES};
use nalgebra::{UnitQuaternion, Vector3, Vector4};

/// Rests 30 s on the ground, climbs on a rotor command, cuts the rotors, falls back and
/// rests 30 s again; returns the records logged, one per sensor period.
fn rest_fly_rest(sim: &mut Simulator, log: &mut TruthLog<impl std::io::Write>) -> Vec<TruthRecord> {
    let hover = sim.plant.vehicle.hover_rotor_speed() / sim.plant.vehicle.max_rotor_speed;
    let mut records = vec![sim.truth()];
    log.record(&records[0]).unwrap();
    let periods = |s: f64| (s * 250.0) as usize;
    let phases: [(f64, f64, bool); 5] = [
        (30.0, 0.0, false),        // at rest, disarmed
        (3.0, 1.15 * hover, true), // climb
        (2.0, 0.97 * hover, true), // slow down
        (4.0, 0.0, true),          // rotors cut: fall, hit the ground
        (30.0, 0.0, false),        // rest again
    ];
    for (seconds, c, armed) in phases {
        for k in 0..periods(seconds) {
            // a little roll and pitch wobble so every column moves in flight
            let w = if armed {
                0.01 * (k as f64 * 0.05).sin()
            } else {
                0.0
            };
            sim.set_motors(&[c + w, c - w, c + w, c - w], armed);
            sim.advance();
            let r = sim.truth();
            log.record(&r).unwrap();
            records.push(r);
        }
    }
    records
}

fn default_sim() -> Simulator {
    Simulator::new(SimConfig {
        seed: 3,
        scenario: Scenario::parse("turbulence = 0.3\n", "t").unwrap(),
        ..SimConfig::default()
    })
    .unwrap()
}

/// The documented bounds, from the module docs and --help.
const DOCUMENTED_ROW_BYTES: usize = 346;
const DOCUMENTED_BYTES_PER_SIM_SECOND: f64 = 86_500.0;

#[test]
fn rests_and_a_flight_stay_within_the_documented_bounds() {
    assert_eq!(MAX_ROW_BYTES, DOCUMENTED_ROW_BYTES);
    assert_eq!(
        truth::max_bytes_per_second(250.0),
        DOCUMENTED_BYTES_PER_SIM_SECOND
    );
    let dir = common::TempDir::new("truth-bounds");
    let path = dir.path().join("truth.csv");
    let mut sim = default_sim();
    assert_eq!(sim.period_us(), 4000, "the default 250 Hz");
    let mut log = TruthLog::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    let records = rest_fly_rest(&mut sim, &mut log);
    log.flush().unwrap();
    drop(log);
    // it flew, and came back down
    let top = records
        .iter()
        .map(|r| -r.position.z)
        .fold(f64::MIN, f64::max);
    assert!(top > 2.0, "climbed only to {top} m");
    assert!(records.last().unwrap().landed);

    let text = std::fs::read_to_string(&path).unwrap();
    let body = &text[HEADER.len() + 1..];
    let longest = body.lines().map(|l| l.len() + 1).max().unwrap();
    assert!(longest <= MAX_ROW_BYTES, "a row of {longest} bytes");
    let seconds = sim.time();
    assert!((seconds - 69.0).abs() < 1e-9);
    let per_second = body.len() as f64 / seconds;
    assert!(
        per_second <= DOCUMENTED_BYTES_PER_SIM_SECOND,
        "{per_second:.0} bytes per simulated second"
    );
    // the rests cost less than the flight: no long near-zero residues, before or after it
    let rows: Vec<usize> = body.lines().map(|l| l.len() + 1).collect();
    let mean = |r: &[usize]| r.iter().sum::<usize>() as f64 / r.len() as f64;
    let (before, after) = (mean(&rows[..7000]), mean(&rows[rows.len() - 7000..]));
    let flight = mean(&rows[7500..9750]);
    eprintln!("last row: {}", body.lines().last().unwrap());
    assert!(
        before < 120.0 && after < 120.0,
        "{before:.0} and {after:.0} bytes a row at rest"
    );
    eprintln!(
        "truth log: {} rows, {per_second:.0} B per simulated s, longest row {longest} B, \
         mean row {before:.0} B at rest, {flight:.0} B in flight, {after:.0} B at rest after it",
        records.len()
    );
}

fn record(time_us: u64, big: f64) -> TruthRecord {
    TruthRecord {
        time_us,
        position: Vector3::new(big, -big, 1e-300),
        velocity: Vector3::new(-big, 5e-324, -1e-17),
        acceleration: Vector3::new(big, big, big),
        attitude: UnitQuaternion::from_euler_angles(-3.0, 1.5, 3.0),
        body_rates: Vector3::new(-big, big, -4e-310),
        rotor_speed: Vector4::new(big, -big, 1e-320, -0.004999),
        wind: Vector3::new(-big, -1e-200, big),
        landed: true,
    }
}

#[test]
fn extreme_values_stay_within_a_row() {
    let mut log = TruthLog::new(Vec::new()).unwrap();
    let values = [
        0.0,
        -1e-300,
        -9.99999,
        -9_999.996,
        -99_999.999_96,
        -9_999_999.999_96,
        -1e7,
        -123_456_789.0,
        -1e300,
        -f64::MAX,
    ];
    for (k, big) in values.into_iter().enumerate() {
        log.record(&record(u64::MAX - k as u64, big)).unwrap();
    }
    let text = String::from_utf8(log.into_inner()).unwrap();
    for line in text.lines().skip(1) {
        assert!(
            line.len() < MAX_ROW_BYTES,
            "{} bytes: {line}",
            line.len() + 1
        );
        assert_eq!(line.split(',').count(), 25, "{line}");
        for f in line.split(',') {
            assert!(f.parse::<f64>().is_ok_and(f64::is_finite), "{f} in {line}");
        }
    }
    // and the values read back
    let worst = text.lines().last().unwrap();
    let f: Vec<&str> = worst.split(',').collect();
    assert_eq!(f[0], "18446744073709.551606");
    check(f[1], -f64::MAX, 0.0, "x_m");
    check(f[3], 1e-300, 5e-5, "z_m");
    assert_eq!(f[3], "0");
    assert_eq!(f[20], "0", "rotor 4 at -0.004999 rad/s: no -0");
}

/// Reads `field` back and checks it against `x`: within `resolution` in fixed notation, within
/// the relative error of 7 significant digits in scientific notation.
fn check(field: &str, x: f64, resolution: f64, what: &str) {
    let y: f64 = field
        .parse()
        .unwrap_or_else(|_| panic!("{what}: '{field}' is not a number"));
    let tolerance = if field.contains('e') {
        x.abs() * truth::SCIENTIFIC_REL_ERROR
    } else {
        // and a hair for the binary value of the decimal read back
        resolution * (1.0 + 1e-6)
    };
    assert!(
        (x - y).abs() <= tolerance,
        "{what}: wrote {field} for {x} (±{tolerance})"
    );
}

#[test]
fn parses_as_csv_with_the_header_and_values_round_trip() {
    let dir = common::TempDir::new("truth-parse");
    let path = dir.path().join("truth.csv");
    let mut sim = default_sim();
    let mut log = TruthLog::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    let records = rest_fly_rest(&mut sim, &mut log);
    drop(log);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.join(","), HEADER);
    assert_eq!(header.len(), 25);
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), records.len());
    for (row, r) in rows.iter().zip(&records) {
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f.len(), 25, "{row}");
        // time: µs-exact
        let t: f64 = f[0].parse().unwrap();
        assert_eq!((t * 1e6).round() as u64, r.time_us, "{row}");
        assert_eq!(f[col("landed")], if r.landed { "1" } else { "0" });
        // every float column to its stated precision
        let values = TruthLog::<Vec<u8>>::fields(r);
        for (i, (x, c)) in values.iter().zip(COLUMNS).enumerate() {
            check(f[i + 1], *x, c.resolution(), header[i + 1]);
        }
        // and by name, independently of the column table
        check(f[col("z_m")], r.position.z, 5e-5, "z_m");
        check(f[col("vd_mps")], r.velocity.z, 5e-5, "vd_mps");
        check(f[col("qw")], r.attitude.quaternion().w, 5e-8, "qw");
        check(
            f[col("yaw_rad")],
            r.attitude.euler_angles().2,
            5e-7,
            "yaw_rad",
        );
        check(f[col("r_radps")], r.body_rates.z, 5e-6, "r_radps");
        check(
            f[col("rotor4_radps")],
            r.rotor_speed[3],
            5e-3,
            "rotor4_radps",
        );
        check(f[col("wind_n_mps")], r.wind.x, 5e-4, "wind_n_mps");
    }
}

#[test]
fn help_and_module_docs_state_the_bounds() {
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .arg("--help")
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("at most 346 bytes") && help.contains("at most 86.5 kB per simulated second"),
        "{help}"
    );
    let docs = include_str!("../src/truth.rs");
    assert!(docs.contains("= 346 bytes") && docs.contains("= 86 500"));
}
