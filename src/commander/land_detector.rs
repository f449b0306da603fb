//! The land detector: on the ground when the vehicle has not moved vertically and the
//! controller asks for clearly less thrust than hovering needs, for long enough.

#[derive(Clone, Debug)]
pub struct LandDetector {
    /// How long the conditions must hold, s.
    pub hold_time: f64,
    elapsed: f64,
    pub landed: bool,
}

impl Default for LandDetector {
    fn default() -> Self {
        Self {
            hold_time: 0.5,
            elapsed: 0.0,
            landed: true,
        }
    }
}

impl LandDetector {
    /// `vertical_speed` m/s (NED), `horizontal_speed` m/s, `thrust_ratio` = commanded collective
    /// over the hover thrust.
    pub fn update(
        &mut self,
        vertical_speed: f64,
        horizontal_speed: f64,
        thrust_ratio: f64,
        dt: f64,
    ) -> bool {
        let still = vertical_speed.abs() < 0.25 && horizontal_speed < 0.5;
        if still && thrust_ratio < 0.7 {
            self.elapsed += dt;
            if self.elapsed >= self.hold_time {
                self.landed = true;
            }
        } else {
            self.elapsed = 0.0;
            // airborne as soon as the thrust carries the weight and it moves
            if thrust_ratio > 0.9 && !still {
                self.landed = false;
            }
        }
        self.landed
    }

    pub fn set_landed(&mut self, landed: bool) {
        self.landed = landed;
        self.elapsed = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_touchdown_after_the_hold_time_and_liftoff_at_once() {
        let mut d = LandDetector::default();
        d.set_landed(false);
        // descending: not landed
        for _ in 0..250 {
            assert!(!d.update(0.5, 0.0, 0.95, 0.004));
        }
        // touched down, thrust falling: landed only after 0.5 s
        for k in 0..250 {
            let landed = d.update(0.0, 0.0, 0.5, 0.004);
            assert_eq!(landed, k >= 124, "step {k}");
        }
        // climbing with thrust: airborne
        assert!(!d.update(-0.5, 0.0, 1.2, 0.004));
    }
}
