//! Test vehicles the model's, the mixer's and the dynamics' unit tests share: rotor layouts
//! that are not the DraganFlyer's "+" (test builds only).

use crate::model::vehicle::{RotorSpec, SpinDirection, Vehicle};

/// A rotor at (x, y) in body FRD, m, with the vehicle's coefficients.
pub(crate) fn spec(x: f64, y: f64, direction: SpinDirection) -> RotorSpec {
    RotorSpec {
        x,
        y,
        direction,
        thrust_coefficient: None,
        drag_coefficient: None,
    }
}

/// FL-CW, FR-CCW, BR-CW, BL-CCW (vehicles/quad_fl_cw.toml's numbering).
pub(crate) fn fl_cw() -> Vehicle {
    use SpinDirection::{Ccw, Cw};
    let a = 0.16;
    Vehicle {
        rotor: vec![
            spec(a, -a, Cw),
            spec(a, a, Ccw),
            spec(-a, a, Cw),
            spec(-a, -a, Ccw),
        ],
        ..Vehicle::draganflyer()
    }
}

/// PX4's hexa_x: six rotors at 60° steps from 30°, alternately CW and CCW.
pub(crate) fn hexa() -> Vehicle {
    let l = 0.3;
    let rotor = (0..6)
        .map(|k| {
            let angle = (30.0 + 60.0 * k as f64).to_radians();
            let direction = if k % 2 == 0 {
                SpinDirection::Cw
            } else {
                SpinDirection::Ccw
            };
            spec(l * angle.cos(), l * angle.sin(), direction)
        })
        .collect();
    Vehicle {
        rotor,
        ..Vehicle::draganflyer()
    }
}
