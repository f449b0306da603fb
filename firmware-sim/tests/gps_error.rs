//! The GPS error model: by default a receiver's (a Gauss-Markov bias of 60 s plus a small white
//! part), strongly correlated from fix to fix, of the documented σ; the white model by option.

use firmware_sim::sensors::{SensorConfig, SensorSuite, Truth};
use nalgebra::{UnitQuaternion, Vector3};

/// Position errors (world NED, m) and velocity errors of `n` fixes at 10 Hz, at rest.
fn errors(config: SensorConfig, seed: u64, n: usize) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let home = config.home;
    let mut s = SensorSuite::new(config, seed);
    let position = Vector3::new(3.0, -4.0, -10.0);
    let mut pos = Vec::with_capacity(n);
    let mut vel = Vec::with_capacity(n);
    for k in 0..n {
        let truth = Truth {
            time: k as f64 * 0.1,
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
            specific_force: Vector3::new(0.0, 0.0, -9.81),
        };
        let g = s.sample_gps(&truth, 0.1).expect("a fix every 0.1 s");
        assert_eq!(g.eph, 0.3);
        assert_eq!(g.epv, 0.5);
        pos.push(home.ned_to(&g.position) - position);
        vel.push(g.velocity);
    }
    (pos, vel)
}

fn sigma(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Sample autocorrelation at `lag` fixes.
fn autocorrelation(x: &[f64], lag: usize) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let var: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
    let cov: f64 = x.windows(lag + 1).map(|w| (w[0] - m) * (w[lag] - m)).sum();
    cov / var
}

fn axis(v: &[Vector3<f64>], i: usize) -> Vec<f64> {
    v.iter().map(|e| e[i]).collect()
}

#[test]
fn the_default_error_is_correlated_with_the_documented_sigma() {
    let c = SensorConfig::default();
    assert_eq!(c.gps_correlation_time, 60.0);
    // 30 000 s of fixes (500 correlation times) over four seeds
    let (mut rho, mut sig) = (Vec::new(), Vec::new());
    let mut step = Vec::new();
    for seed in 1..=4 {
        let (pos, vel) = errors(c.clone(), seed, 75_000);
        for i in 0..3 {
            let x = axis(&pos, i);
            rho.push(autocorrelation(&x, 10));
            sig.push(sigma(&x));
            step.push(sigma(
                &x.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>(),
            ));
            assert!((sigma(&axis(&vel, i)) - 0.1).abs() < 0.003);
        }
    }
    let mean = |v: &[f64], idx: &[usize]| idx.iter().map(|&i| v[i]).sum::<f64>() / idx.len() as f64;
    let horizontal: Vec<usize> = (0..12).filter(|i| i % 3 != 2).collect();
    let vertical: Vec<usize> = (0..12).filter(|i| i % 3 == 2).collect();
    let (sh, sv) = (mean(&sig, &horizontal), mean(&sig, &vertical));
    let (rh, rv) = (mean(&rho, &horizontal), mean(&rho, &vertical));
    eprintln!(
        "GPS error: σ {sh:.3} m horizontal (per axis) / {sv:.3} m vertical; autocorrelation at 1 s {rh:.3} / {rv:.3}; \
         fix-to-fix change σ {:.4} / {:.4} m",
        mean(&step, &horizontal),
        mean(&step, &vertical)
    );
    assert!(rho.iter().all(|&r| r > 0.9), "{rho:?}");
    assert!((sh - 0.3).abs() < 0.03, "{sh}");
    assert!((sv - 0.5).abs() < 0.05, "{sv}");
    // fix to fix it moves by about 2 cm (a fraction of the 0.1 m/s velocity noise × 0.1 s × √2
    // plus the bias's own drift), not by the 0.4 m of 0.3 m of white noise
    assert!(mean(&step, &horizontal) < 0.03);
}

#[test]
fn the_white_model_is_white_with_the_same_sigma() {
    let c = SensorConfig::default().white_gps();
    let (pos, _) = errors(c, 5, 20_000);
    for i in 0..3 {
        let x = axis(&pos, i);
        let expected = if i == 2 { 0.5 } else { 0.3 };
        assert!(
            (sigma(&x) - expected).abs() < 0.03 * expected,
            "{}",
            sigma(&x)
        );
        assert!(autocorrelation(&x, 10).abs() < 0.05);
        assert!(autocorrelation(&x, 1).abs() < 0.05);
    }
}

#[test]
fn the_white_part_cannot_exceed_the_whole() {
    let c = SensorConfig {
        gps_horizontal_white: 0.5,
        ..SensorConfig::default()
    };
    assert!(c.validate().is_err());
    assert_eq!(
        SensorConfig::default().gps_bias_sigma().0,
        (0.3f64 * 0.3 - 0.01 * 0.01).sqrt()
    );
}
