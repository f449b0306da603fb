//! The thesis's open-loop verification (§3.6) on the nonlinear plant: no noise, no wind, no drag.

mod common;
use common::*;

#[test]
fn hover_at_omega_h_drifts_less_than_a_millimetre_in_ten_seconds() {
    let mut sim = ideal(EIGHT_METRES_UP);
    let wh = sim.plant.vehicle.hover_rotor_speed();
    run_open_loop(&mut sim, [wh; 4], 10.0);
    let t = sim.truth();
    let drift = (t.position - nalgebra::Vector3::new(0.0, 0.0, -8.0)).norm();
    assert!(drift < 1e-3, "drift {drift} m");
    assert!((sim.time() - 10.0).abs() < 1e-9);
}

#[test]
fn speed_factor_above_one_climbs_and_below_one_descends_at_the_analytic_rate() {
    for s_f in [1.1, 0.9] {
        let mut sim = ideal(EIGHT_METRES_UP);
        let wh = sim.plant.vehicle.hover_rotor_speed();
        let t = 1.0;
        run_open_loop(&mut sim, [s_f * wh; 4], t);
        // NED: z̈ = g − b·4(s_f ω_H)²/m = g(1 − s_f²)
        let a = 9.81 * (1.0 - s_f * s_f);
        let expected = -8.0 + 0.5 * a * t * t;
        let z = sim.truth().position.z;
        assert!(
            (z - expected).abs() < 1e-6,
            "s_f {s_f}: z {z}, expected {expected}"
        );
        assert!(if s_f > 1.0 { z < -8.0 } else { z > -8.0 });
    }
}

#[test]
fn roll_scenario_rolls_right_and_drifts_toward_positive_y() {
    // rotor 4 (left) up, rotor 2 (right) down: u2 = bl(ω4² − ω2²) = 4blω_HΔ
    let mut sim = ideal(EIGHT_METRES_UP);
    let v = sim.plant.vehicle.clone();
    let (wh, dw) = (v.hover_rotor_speed(), 1.0);
    let t = 0.5;
    run_open_loop(&mut sim, [wh, wh - dw, wh, wh + dw], t);
    let u2 = v.thrust_coefficient * v.arm_length * ((wh + dw).powi(2) - (wh - dw).powi(2));
    let roll_accel = u2 / v.inertia[0];
    let (roll, pitch, _) = sim.truth().attitude.euler_angles();
    let expected_roll = 0.5 * roll_accel * t * t;
    assert!(
        (roll - expected_roll).abs() < 1e-3 * expected_roll,
        "roll {roll} vs {expected_roll}"
    );
    // the small yaw torque 2dΔ² couples through ω×Jω: pitch stays tiny
    assert!(pitch.abs() < 1e-3 * roll.abs(), "pitch {pitch}");
    // ÿ = gφ with φ = ½φ̈t², so y = gφ̈t⁴/24 for small angles
    let y = sim.truth().position.y;
    let expected_y = 9.81 * roll_accel * t.powi(4) / 24.0;
    assert!(
        y > 0.0 && (y - expected_y).abs() < 0.02 * expected_y,
        "y {y} vs {expected_y}"
    );
    assert!(
        sim.truth().position.x.abs() < 1e-3 * y,
        "x {}",
        sim.truth().position.x
    );
}

#[test]
fn pitch_scenario_pitches_nose_down_and_drifts_toward_positive_x() {
    // front rotor 1 down, back rotor 3 up: u3 = bl(ω1² − ω3²) < 0, nose down, thrust tilts forward
    let mut sim = ideal(EIGHT_METRES_UP);
    let v = sim.plant.vehicle.clone();
    let (wh, dw) = (v.hover_rotor_speed(), 1.0);
    let t = 0.5;
    run_open_loop(&mut sim, [wh - dw, wh, wh + dw, wh], t);
    let u3 = v.thrust_coefficient * v.arm_length * ((wh - dw).powi(2) - (wh + dw).powi(2));
    let pitch_accel = u3 / v.inertia[1];
    let (roll, pitch, _) = sim.truth().attitude.euler_angles();
    let expected_pitch = 0.5 * pitch_accel * t * t;
    assert!(
        pitch < 0.0 && (pitch - expected_pitch).abs() < 1e-3 * expected_pitch.abs(),
        "{pitch} vs {expected_pitch}"
    );
    assert!(roll.abs() < 1e-3 * pitch.abs(), "roll {roll}");
    // ẍ = −gθ
    let x = sim.truth().position.x;
    let expected_x = -9.81 * pitch_accel * t.powi(4) / 24.0;
    assert!(
        x > 0.0 && (x - expected_x).abs() < 0.02 * expected_x,
        "x {x} vs {expected_x}"
    );
}

#[test]
fn yaw_scenario_yaws_without_changing_altitude() {
    // 1 and 3 slower, 2 and 4 faster, Σω² unchanged: u4 = d(−ω1² + ω2² − ω3² + ω4²) = 4dδ
    let mut sim = ideal(EIGHT_METRES_UP);
    let v = sim.plant.vehicle.clone();
    let wh = v.hover_rotor_speed();
    let delta = 2000.0; // rad²/s²
    let slow = (wh * wh - delta).sqrt();
    let fast = (wh * wh + delta).sqrt();
    let t = 2.0;
    run_open_loop(&mut sim, [slow, fast, slow, fast], t);
    let yaw_accel = 4.0 * v.drag_coefficient * delta / v.inertia[2];
    let (roll, pitch, yaw) = sim.truth().attitude.euler_angles();
    let expected = 0.5 * yaw_accel * t * t;
    assert!(
        yaw > 0.0 && (yaw - expected).abs() < 1e-6 * expected,
        "yaw {yaw} vs {expected}"
    );
    assert!(roll.abs() < 1e-9 && pitch.abs() < 1e-9);
    let z = sim.truth().position.z;
    assert!((z + 8.0).abs() < 1e-6, "altitude changed: z = {z}");
}
