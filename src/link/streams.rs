//! Which telemetry streams are due: intervals in simulated time, decimated evenly when the
//! simulation runs faster than a link can carry in wall time. Pure: the clocks come in as
//! arguments, so it is tested without sockets.

use std::collections::BTreeMap;

/// The default streams: message id → interval in simulated time, µs (0 = off).
pub fn default_intervals() -> BTreeMap<u32, u64> {
    BTreeMap::from([
        (30, 50_000),     // ATTITUDE 20 Hz
        (31, 100_000),    // ATTITUDE_QUATERNION 10 Hz
        (32, 50_000),     // LOCAL_POSITION_NED 20 Hz
        (33, 100_000),    // GLOBAL_POSITION_INT 10 Hz
        (24, 200_000),    // GPS_RAW_INT 5 Hz
        (1, 500_000),     // SYS_STATUS 2 Hz
        (245, 500_000),   // EXTENDED_SYS_STATE 2 Hz
        (242, 2_000_000), // HOME_POSITION 0.5 Hz
        (74, 250_000),    // VFR_HUD 4 Hz
        (2, 1_000_000),   // SYSTEM_TIME 1 Hz
        // PX4's "normal" mode adds these at its own rates; QGC asks for no stream
        (147, 2_000_000), // BATTERY_STATUS 0.5 Hz
        (42, 1_000_000),  // MISSION_CURRENT 1 Hz
        (141, 1_000_000), // ALTITUDE 1 Hz
        (49, 1_000_000),  // GPS_GLOBAL_ORIGIN 1 Hz
    ])
}

/// Messages per wall-clock second one link sends at most in streams (about 20 kB/s): what a
/// Python client parses without falling behind on a loaded machine.
pub const LINK_BUDGET: f64 = 400.0;
/// Wall time over which the simulation's speed is measured, s.
const SPEED_WINDOW: f64 = 0.5;

/// One stream: its message id, interval (µs of simulated time, 0 = off) and next due time (None
/// until it has run).
#[derive(Clone, Copy, Debug)]
struct Stream {
    id: u32,
    interval: u64,
    next_due: Option<u64>,
}

/// The streams of one link and their schedule.
#[derive(Clone, Debug)]
pub struct Streams {
    /// In id order (a list searched by id: a map's lookups and inserts for every stream on every
    /// call were most of the schedule's cost).
    streams: Vec<Stream>,
    budget: f64,
    /// Simulated seconds per wall second, measured.
    speed: f64,
    window_start: Option<(u64, f64)>,
    /// Every stream's interval is multiplied by this (≥ 1).
    decimation: f64,
    announced: bool,
}

impl Default for Streams {
    fn default() -> Self {
        Self::new(LINK_BUDGET)
    }
}

impl Streams {
    pub fn new(budget: f64) -> Self {
        Self {
            streams: default_intervals()
                .into_iter()
                .map(|(id, interval)| Stream {
                    id,
                    interval,
                    next_due: None,
                })
                .collect(),
            budget,
            speed: 1.0,
            window_start: None,
            decimation: 1.0,
            announced: false,
        }
    }

    fn find(&self, id: u32) -> Result<usize, usize> {
        self.streams.binary_search_by_key(&id, |s| s.id)
    }

    #[cfg(test)] // (the tests read the schedule; the links ask `due` and `next_due`)
    pub fn interval(&self, id: u32) -> Option<u64> {
        self.find(id).ok().map(|k| self.streams[k].interval)
    }

    /// SET_MESSAGE_INTERVAL: `interval_us` < 0 stops the stream, 0 restores its default, else
    /// the interval (clamped to 1 ms – 100 s so an absurd value cannot overflow the schedule).
    pub fn set_interval(&mut self, id: u32, interval_us: f64) {
        let iv = if interval_us < 0.0 {
            0
        } else if interval_us == 0.0 {
            default_intervals().get(&id).copied().unwrap_or(0)
        } else {
            (interval_us as u64).clamp(1000, 100_000_000)
        };
        let stream = Stream {
            id,
            interval: iv,
            next_due: None,
        };
        match self.find(id) {
            Ok(k) => self.streams[k] = stream,
            Err(k) => self.streams.insert(k, stream),
        }
    }

    /// Messages per simulated second the streams ask for.
    fn demand(&self) -> f64 {
        self.streams
            .iter()
            .map(|s| s.interval)
            .filter(|iv| *iv > 0)
            .map(|iv| 1e6 / iv as f64)
            .sum()
    }

    #[cfg(test)]
    pub fn decimation(&self) -> f64 {
        self.decimation
    }

    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Measures the speed and updates the decimation; returns a notice the first time streams
    /// are decimated.
    fn measure(&mut self, sim_us: u64, wall_s: f64) -> Option<String> {
        let Some((sim0, wall0)) = self.window_start else {
            self.window_start = Some((sim_us, wall_s));
            return None;
        };
        if sim_us < sim0 {
            // the clock went back (a new simulation): measure afresh
            self.window_start = Some((sim_us, wall_s));
            return None;
        }
        let dt = wall_s - wall0;
        if dt < SPEED_WINDOW {
            return None;
        }
        self.speed = (sim_us - sim0) as f64 * 1e-6 / dt;
        self.window_start = Some((sim_us, wall_s));
        self.decimation = (self.speed * self.demand() / self.budget).max(1.0);
        if self.decimation > 1.05 && !self.announced {
            self.announced = true;
            return Some(format!(
                "Streams at 1/{:.0} rate: simulation {:.0}x real time",
                self.decimation.ceil(),
                self.speed
            ));
        }
        None
    }

    /// When the next stream is due, simulated µs: 0 when one is on and not sent yet, u64::MAX
    /// when none is on.
    pub fn next_due(&self) -> u64 {
        self.streams
            .iter()
            .filter(|s| s.interval > 0)
            .map(|s| s.next_due.unwrap_or(0))
            .min()
            .unwrap_or(u64::MAX)
    }

    /// The streams due at simulated time `sim_us` (wall clock `wall_s`, any origin), in id order,
    /// and a notice when decimation begins.
    pub fn due(&mut self, sim_us: u64, wall_s: f64) -> (Vec<u32>, Option<String>) {
        let notice = self.measure(sim_us, wall_s);
        let mut ids = Vec::new();
        let decimation = self.decimation;
        for s in &mut self.streams {
            let iv = s.interval;
            if iv == 0 {
                continue;
            }
            let effective = ((iv as f64 * decimation) as u64).max(1);
            let due = s.next_due;
            // none yet (just turned on), or further ahead than two intervals (what a fresh
            // stream waits at most): the clock went back (a new simulation). It goes out now,
            // and again a whole interval or more from now
            let fresh = due.is_none_or(|d| d > sim_us.saturating_add(2 * effective));
            if fresh || due.is_some_and(|d| sim_us >= d) {
                // then on the multiples of the interval: streams of one rate fall due together
                // on every link, so the links wake once for all of them rather than once each
                let ahead = if fresh { 2 * effective - 1 } else { effective };
                let next = sim_us.saturating_add(ahead) / effective;
                s.next_due = Some(next.saturating_mul(effective));
                ids.push(s.id);
            }
        }
        (ids, notice)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs the schedule for `wall_s` wall seconds at `speed`, polled every `poll_s`; returns
    /// the count per id.
    fn run(streams: &mut Streams, speed: f64, wall_s: f64, poll_s: f64) -> BTreeMap<u32, u32> {
        let mut counts = BTreeMap::new();
        let mut w = 0.0;
        while w < wall_s {
            let (ids, _) = streams.due((w * speed * 1e6) as u64, w);
            for id in ids {
                *counts.entry(id).or_insert(0) += 1;
            }
            w += poll_s;
        }
        counts
    }

    #[test]
    fn at_real_time_every_stream_runs_at_its_rate() {
        let mut s = Streams::default();
        let c = run(&mut s, 1.0, 10.0, 0.01);
        assert_eq!(s.decimation(), 1.0);
        assert!((199..=201).contains(&c[&30]), "{c:?}"); // 20 Hz
        assert!((19..=21).contains(&c[&1]), "{c:?}"); // 2 Hz
        assert!((5..=6).contains(&c[&242]), "{c:?}"); // 0.5 Hz
    }

    #[test]
    fn at_high_speed_streams_are_decimated_evenly_within_the_budget() {
        let mut s = Streams::new(400.0);
        // warm up the speed measurement, then count
        run(&mut s, 300.0, 2.0, 0.001);
        let c = run(&mut s, 300.0, 10.0, 0.001);
        let total: u32 = c.values().sum();
        assert!(
            total as f64 <= 400.0 * 10.0 * 1.1,
            "{total} messages in 10 s"
        );
        assert!(total as f64 >= 400.0 * 10.0 * 0.8, "{total}");
        // the same factor for every stream: the ratios stay those of the intervals
        let ratio = c[&30] as f64 / c[&1] as f64;
        assert!((ratio - 10.0).abs() < 1.0, "{c:?}");
        assert!((s.speed() - 300.0).abs() < 1.0);
    }

    #[test]
    fn links_started_apart_send_their_streams_at_the_same_instants() {
        // two links polled every 4 ms, the second from 36 ms on: after each one's first
        // message a stream falls due on the multiples of its interval on both
        let (mut a, mut b) = (Streams::default(), Streams::default());
        let (mut sent_a, mut sent_b) = (Vec::new(), Vec::new());
        for k in 0..500u64 {
            let t = k * 4000;
            if a.due(t, t as f64 * 1e-6).0.contains(&30) {
                sent_a.push(t);
            }
            if k >= 9 && b.due(t, t as f64 * 1e-6).0.contains(&30) {
                sent_b.push(t);
            }
        }
        // the first message at once, the next a whole interval or more later, on the grid
        assert_eq!(&sent_b[..3], &[36_000, 100_000, 152_000]);
        assert_eq!(&sent_a[..3], &[0, 52_000, 100_000]);
        assert!(sent_a[1..].iter().all(|t| t % 50_000 <= 4000), "{sent_a:?}");
        assert_eq!(sent_a[2..], sent_b[1..], "the 20 Hz ATTITUDE out of phase");
        // the next due time is what the link waits for
        assert_eq!(a.next_due(), 2_000_000);
        assert_eq!(Streams::default().next_due(), 0);
    }

    #[test]
    fn decimation_is_announced_once() {
        let mut s = Streams::new(400.0);
        let mut notices = 0;
        let mut w = 0.0;
        while w < 5.0 {
            if s.due((w * 200e6) as u64, w).1.is_some() {
                notices += 1;
            }
            w += 0.002;
        }
        assert_eq!(notices, 1);
    }

    #[test]
    fn a_clock_that_goes_back_restarts_the_schedule() {
        let mut s = Streams::default();
        assert!(s.due(100_000_000, 0.0).0.contains(&30));
        assert!(!s.due(100_010_000, 0.01).0.contains(&30));
        // new simulation at t = 1 s: streams resume at once
        assert!(s.due(1_000_000, 0.02).0.contains(&30));
        assert!(!s.due(1_010_000, 0.03).0.contains(&30));
    }

    #[test]
    fn intervals_are_clamped_stopped_and_restored() {
        let mut s = Streams::default();
        s.set_interval(30, 1e12);
        assert_eq!(s.interval(30), Some(100_000_000));
        s.set_interval(30, 1.0);
        assert_eq!(s.interval(30), Some(1000));
        s.set_interval(30, -1.0);
        assert_eq!(s.interval(30), Some(0));
        assert!(!s.due(0, 0.0).0.contains(&30));
        s.set_interval(30, 0.0);
        assert_eq!(s.interval(30), Some(50_000));
    }

    #[test]
    fn an_interval_above_ten_seconds_is_kept_not_run_fast() {
        let mut s = Streams::default();
        s.set_interval(245, 20e6);
        let mut sent = 0;
        let mut t = 0u64;
        while t < 60_000_000 {
            if s.due(t, t as f64 * 1e-6).0.contains(&245) {
                sent += 1;
            }
            t += 20_000;
        }
        assert_eq!(sent, 3);
    }
}
