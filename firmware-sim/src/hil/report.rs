//! What the link tells people: its console lines, its counters, the wall-clock timing of the
//! answers, and the one-screen summary printed at exit.

use std::time::Duration;

use kestrel::link::transport::Transport;

use super::HilSession;

/// One console line in one write, so that it does not interleave with the autopilot's lines on
/// a shared terminal.
pub fn console(line: std::fmt::Arguments) {
    use std::io::Write;
    let text = format!("firmware-sim: {line}\n");
    let _ = std::io::stderr().write_all(text.as_bytes());
}

/// What the link saw; printed at exit.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Counters {
    /// HIL_SENSOR sent on the running clock before the first actuator message (the boot).
    pub boot_samples: u64,
    pub sensor_messages: u64,
    pub gps_messages: u64,
    pub truth_messages: u64,
    pub odometry_messages: u64,
    pub actuator_messages: u64,
    /// Actuator messages that answered the pending sample and stepped the plant.
    pub lockstep_answers: u64,
    /// Actuator messages for an earlier sample (duplicates, answers to resends).
    pub stale_actuators: u64,
    /// Free-running: actuator messages that arrived after the plant had moved on.
    pub late_actuators: u64,
    /// Free-running: sensor periods that passed without any actuator message.
    pub missed_periods: u64,
    pub resent_samples: u64,
    pub garbage_datagrams: u64,
    pub bad_frames: u64,
    pub mavlink1_refused: u64,
    pub foreign_messages: u64,
    pub unhandled_messages: u64,
    pub refused_controls: u64,
    pub clamped_controls: u64,
    pub refused_connections: u64,
}

/// A histogram of wall-clock durations in 1 µs bins up to [`Timing::BINS`] µs (longer ones in
/// the last bin; the maximum is kept exactly): quantiles without keeping every sample.
#[derive(Clone, Debug)]
pub struct Timing {
    bins: Vec<u32>,
    count: u64,
    max_us: u64,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            bins: vec![0; Self::BINS],
            count: 0,
            max_us: 0,
        }
    }
}

impl Timing {
    pub const BINS: usize = 100_000;

    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u64::MAX as u128) as u64;
        self.bins[(us as usize).min(Self::BINS - 1)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max_us(&self) -> u64 {
        self.max_us
    }

    /// The `q` quantile (0..=1), µs; None without samples.
    pub fn quantile_us(&self, q: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (us, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return Some(if us == Self::BINS - 1 {
                    self.max_us
                } else {
                    us as u64
                });
            }
        }
        Some(self.max_us)
    }

    /// "p50 X µs, p99 Y µs, max Z µs (n N)", or "-" without samples.
    pub fn describe(&self) -> String {
        match (self.quantile_us(0.5), self.quantile_us(0.99)) {
            (Some(p50), Some(p99)) => format!(
                "p50 {p50} µs, p99 {p99} µs, max {} µs (n {})",
                self.max_us, self.count
            ),
            _ => "-".into(),
        }
    }
}

impl<T: Transport> HilSession<T> {
    /// The one-screen summary printed at exit.
    pub fn summary(&self) -> String {
        let sim_time = self.sim.time();
        let wall = self
            .wall_started
            .map(|s| s.elapsed().as_secs_f64())
            .unwrap_or(0.0);
        let c = &self.counters;
        let mut s = String::new();
        use std::fmt::Write as _;
        let _ = writeln!(s, "firmware-sim summary");
        let _ = writeln!(
            s,
            "  simulated time     {sim_time:.3} s in {wall:.3} s wall ({:.1}x real time)",
            if wall > 0.0 { sim_time / wall } else { 0.0 }
        );
        let _ = writeln!(
            s,
            "  physics steps      {} (RK4), sensor periods {}",
            self.sim.physics_steps, c.lockstep_answers
        );
        let _ = writeln!(
            s,
            "  boot               {} samples on the running clock; lockstep from {}",
            c.boot_samples,
            self.lockstep_from_us
                .map(|t| format!("{:.3} s", t as f64 * 1e-6))
                .unwrap_or_else(|| "- (no actuator message)".into())
        );
        let _ = writeln!(
            s,
            "  sent               HIL_SENSOR {}, HIL_GPS {}, HIL_STATE_QUATERNION {}, ODOMETRY {}",
            c.sensor_messages, c.gps_messages, c.truth_messages, c.odometry_messages
        );
        let _ = writeln!(
            s,
            "  actuator messages  {} (stale {}, late {}, missed periods {}, resent samples {})",
            c.actuator_messages,
            c.stale_actuators,
            c.late_actuators,
            c.missed_periods,
            c.resent_samples
        );
        let _ = writeln!(s, "  refused            garbage {}, bad frames {}, MAVLink 1 {}, foreign {}, unhandled {}, NaN controls {}, clamped controls {}, connections {}, transport drops {}", c.garbage_datagrams, c.bad_frames, c.mavlink1_refused, c.foreign_messages, c.unhandled_messages, c.refused_controls, c.clamped_controls, self.transport.refused_connections(), self.transport.dropped_datagrams());
        let _ = writeln!(
            s,
            "  answer latency     {} (wall, sample sent to its answer)",
            self.answer_latency.describe()
        );
        let _ = writeln!(
            s,
            "  answer period      {} (wall, between answers)",
            self.answer_period.describe()
        );
        if let Some(stream) = &self.truth_stream {
            let _ = writeln!(s, "  truth stream       {}", stream.describe());
        }
        let p = &self.sim.plant;
        let _ = writeln!(
            s,
            "  vehicle            landed {}, hard landings {}, last touchdown {}",
            p.landed,
            p.hard_landings,
            p.last_touchdown_speed
                .map(|v| format!("{v:.2} m/s"))
                .unwrap_or_else(|| "-".into())
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_quantiles() {
        let mut t = Timing::default();
        assert_eq!(t.quantile_us(0.5), None);
        assert_eq!(t.describe(), "-");
        for us in 1..=100u64 {
            t.record(Duration::from_micros(us));
        }
        t.record(Duration::from_secs(1));
        assert_eq!(t.quantile_us(0.5), Some(51));
        assert_eq!(t.quantile_us(0.99), Some(100));
        assert_eq!(t.quantile_us(1.0), Some(1_000_000));
        assert_eq!(t.max_us(), 1_000_000);
        assert_eq!(t.count(), 101);
    }
}
