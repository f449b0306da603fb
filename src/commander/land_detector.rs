//! The land detector, in PX4's stages: *ground contact* (a descent is commanded but the vehicle
//! does not move), *maybe landed* (no vertical or horizontal motion, no rotation, and a
//! collective clearly below the estimated hover thrust) and *landed* (maybe landed for the hold
//! time). The thrust is always compared with the hover-thrust estimate, never with the model's
//! weight, so it works for any vehicle and either controller; on ground contact the commander
//! winds the collective down, so that a controller whose descent-rate gain is small still
//! reaches a thrust the detector recognises.

/// LNDMC_* in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandDetectorConfig {
    /// LNDMC_Z_VEL_MAX, m/s.
    pub max_vertical_speed: f64,
    /// LNDMC_XY_VEL_MAX, m/s.
    pub max_horizontal_speed: f64,
    /// LNDMC_ROT_MAX, rad/s.
    pub max_rotation: f64,
    /// LNDMC_LOW_T_THR: low collective, over the estimated hover thrust.
    pub low_thrust: f64,
    /// How long maybe-landed must hold, s.
    pub hold_time: f64,
    /// How long a commanded descent must stall for ground contact, s.
    pub contact_time: f64,
}

impl Default for LandDetectorConfig {
    fn default() -> Self {
        Self {
            max_vertical_speed: 0.25,
            max_horizontal_speed: 0.5,
            max_rotation: 20f64.to_radians(),
            low_thrust: 0.7,
            hold_time: 0.5,
            contact_time: 0.25,
        }
    }
}

/// One sample of what the detector looks at.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct LandInput {
    /// NED, m/s (down positive).
    pub vertical_speed: f64,
    pub horizontal_speed: f64,
    /// |body rates|, rad/s.
    pub rotation: f64,
    /// Commanded collective over the estimated hover thrust.
    pub thrust_ratio: f64,
    /// A descent is commanded (LAND).
    pub descending: bool,
}

#[derive(Clone, Debug)]
pub struct LandDetector {
    pub config: LandDetectorConfig,
    /// How long the conditions must hold, s (the config's hold time).
    pub hold_time: f64,
    elapsed: f64,
    contact_for: f64,
    pub ground_contact: bool,
    pub maybe_landed: bool,
    pub landed: bool,
}

impl Default for LandDetector {
    fn default() -> Self {
        Self::new(LandDetectorConfig::default())
    }
}

impl LandDetector {
    pub fn new(config: LandDetectorConfig) -> Self {
        Self {
            config,
            hold_time: config.hold_time,
            elapsed: 0.0,
            contact_for: 0.0,
            ground_contact: false,
            maybe_landed: false,
            landed: true,
        }
    }

    /// `vertical_speed` m/s (NED), `horizontal_speed` m/s, `thrust_ratio` = commanded collective
    /// over the hover thrust; no rotation and no descent commanded.
    pub fn update(
        &mut self,
        vertical_speed: f64,
        horizontal_speed: f64,
        thrust_ratio: f64,
        dt: f64,
    ) -> bool {
        self.update_with(
            &LandInput {
                vertical_speed,
                horizontal_speed,
                rotation: 0.0,
                thrust_ratio,
                descending: false,
            },
            dt,
        )
    }

    /// One step of the detector; returns whether the vehicle is landed.
    pub fn update_with(&mut self, input: &LandInput, dt: f64) -> bool {
        let c = &self.config;
        let still_vertically = input.vertical_speed.abs() < c.max_vertical_speed;
        let still = still_vertically && input.horizontal_speed < c.max_horizontal_speed;
        // ground contact: told to go down, not going down, and not pushing up to hover
        if input.descending && still && input.thrust_ratio < 1.0 {
            self.contact_for += dt;
        } else {
            self.contact_for = 0.0;
        }
        self.ground_contact = self.contact_for >= c.contact_time || (self.landed && still);
        self.maybe_landed =
            still && input.rotation < c.max_rotation && input.thrust_ratio < c.low_thrust;
        if self.maybe_landed {
            self.elapsed += dt;
            if self.elapsed >= self.hold_time {
                self.landed = true;
            }
        } else {
            self.elapsed = 0.0;
            // airborne as soon as the thrust carries the weight and it moves
            if input.thrust_ratio > 0.9 && !still_vertically {
                self.landed = false;
                self.ground_contact = false;
            }
        }
        self.landed
    }

    pub fn set_landed(&mut self, landed: bool) {
        self.landed = landed;
        self.elapsed = 0.0;
        self.contact_for = 0.0;
        self.ground_contact = landed;
        self.maybe_landed = landed;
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

    #[test]
    fn a_stalled_descent_is_ground_contact_and_rotation_is_not_landed() {
        let mut d = LandDetector::default();
        d.set_landed(false);
        let on_ground = LandInput {
            descending: true,
            thrust_ratio: 0.72,
            ..LandInput::default()
        };
        // 0.72 of hover: ground contact after 0.25 s, but not landed (not low thrust)
        for _ in 0..100 {
            d.update_with(&on_ground, 0.004);
        }
        assert!(d.ground_contact && !d.maybe_landed && !d.landed);
        // the commander winds the thrust down: landed 0.5 s after it is low
        let low = LandInput {
            thrust_ratio: 0.4,
            ..on_ground
        };
        let mut t: f64 = 0.0;
        while !d.update_with(&low, 0.004) {
            t += 0.004;
            assert!(t < 1.0);
        }
        assert!((t - 0.5).abs() < 0.01, "{t}");
        // tumbling on the ground is not landed
        let mut d = LandDetector::default();
        d.set_landed(false);
        let spinning = LandInput {
            rotation: 1.0,
            ..low
        };
        for _ in 0..500 {
            assert!(!d.update_with(&spinning, 0.004));
        }
        // descending in the air at speed is no contact
        let mut d = LandDetector::default();
        d.set_landed(false);
        for _ in 0..500 {
            d.update_with(
                &LandInput {
                    vertical_speed: 0.5,
                    ..on_ground
                },
                0.004,
            );
            assert!(!d.ground_contact);
        }
    }
}
