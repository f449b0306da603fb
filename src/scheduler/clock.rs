//! The data-link-loss clock: whether the ground stations' heartbeats stopped, on both the
//! simulated and the wall clock, and what the loop tells the autopilot when they do.

use std::time::Instant;

use super::ControlLoop;
use crate::link::transport::Transport;

/// The data-link-loss clock: when a ground station's HEARTBEAT was last heard, in simulated
/// and wall time. Lost when both clocks say it has been silent for the timeout (a GCS beats on
/// the wall clock; at `--speed max` one second of wall time is many simulated seconds, and a
/// stopped simulation must not lose its link either), and only after a first one. Pure: the
/// clocks come in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DataLinkClock {
    heard: Option<(u64, Instant)>,
    pub lost: bool,
}

impl DataLinkClock {
    pub fn heard(&mut self, sim_us: u64, wall: Instant) {
        self.heard = Some((sim_us, wall));
    }

    /// The new state when it changed: Some(true) lost, Some(false) regained.
    pub fn check(&mut self, sim_us: u64, wall: Instant, timeout_s: f64) -> Option<bool> {
        let lost = match self.heard {
            None => false,
            Some((sim, w)) => {
                let sim_silent = sim_us.saturating_sub(sim) as f64 * 1e-6 >= timeout_s;
                let wall_silent = wall.saturating_duration_since(w).as_secs_f64() >= timeout_s;
                sim_silent && wall_silent
            }
        };
        (lost != self.lost).then(|| {
            self.lost = lost;
            lost
        })
    }
}

impl<T: Transport> ControlLoop<T> {
    /// Tells the autopilot when the ground stations' heartbeats stop or come back.
    pub(super) fn check_datalink(&mut self) {
        let timeout = self.autopilot.datalink_timeout();
        let sim_us = self.last_sensor_us.unwrap_or(0);
        if let Some(lost) = self.datalink.check(sim_us, Instant::now(), timeout) {
            log::info!(
                "[{:9.3} s] ground-station data link {}",
                self.sim_s(),
                if lost { "lost" } else { "regained" }
            );
            self.autopilot.set_datalink_lost(lost);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_data_link_is_lost_only_when_both_clocks_say_so_and_after_a_first_heartbeat() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut c = DataLinkClock::default();
        // never heard: never lost
        assert_eq!(c.check(100_000_000, t0 + 100 * s, 10.0), None);
        c.heard(0, t0);
        // at --speed max: 60 simulated seconds in one wall second
        assert_eq!(c.check(60_000_000, t0 + s, 10.0), None);
        // a stopped simulation: 60 wall seconds, 5 simulated
        assert_eq!(c.check(5_000_000, t0 + 60 * s, 10.0), None);
        assert_eq!(c.check(15_000_000, t0 + 60 * s, 10.0), Some(true));
        assert!(c.lost);
        c.heard(15_000_000, t0 + 61 * s);
        assert_eq!(c.check(15_000_000, t0 + 61 * s, 10.0), Some(false));
        assert_eq!(c.check(24_000_000, t0 + 71 * s, 10.0), None);
        assert_eq!(c.check(25_000_000, t0 + 71 * s, 10.0), Some(true));
    }
}
