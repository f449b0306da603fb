//! How often a message goes out on the simulated clock, kept on its own grid.

/// A message sent every `interval_us` of simulated time (0: never), on the interval's grid, so
/// that the rate is kept when the interval is not a whole number of sensor periods (PX4 asks
/// 5000 µs of a 4000 µs sample clock: 200 Hz). Pure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rate {
    pub interval_us: u64,
    next_us: u64,
}

impl Rate {
    /// From the next sample on.
    pub fn every(interval_us: u64) -> Self {
        Self {
            interval_us,
            next_us: 0,
        }
    }

    /// Whether the message is due at `t_us`; if so, the next one is scheduled.
    pub fn take(&mut self, t_us: u64) -> bool {
        if self.interval_us == 0 || t_us < self.next_us {
            return false;
        }
        self.next_us = (t_us / self.interval_us + 1) * self.interval_us;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_keeps_its_grid_and_zero_is_never() {
        // 5000 µs on a 4000 µs clock over 4 s: 200 Hz (not 125), plus the first sample's
        let mut r = Rate::every(5000);
        let sent = (1..=1000u64).filter(|k| r.take(k * 4000)).count();
        assert_eq!(sent, 801);
        let mut never = Rate::every(0);
        assert!(!(1..=100u64).any(|k| never.take(k * 4000)));
        // every sample at an interval below the period
        let mut fast = Rate::every(1000);
        assert!((1..=100u64).all(|k| fast.take(k * 4000)));
    }
}
