//! The telemetry a link sends unasked: what changed in the control loop's snapshot said at
//! once, the streams due at its simulated time (`link::streams` schedules them, `heartbeat`
//! makes each message), and the HEARTBEAT every second of wall time with Kestrel's name after
//! the first.

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavSeverity;

use super::heartbeat::{self, Available};
use super::{identity, missions, statustext, GcsLink};
use crate::link::telemetry::{self, Snapshot};

impl GcsLink {
    /// When this link's next stream is due, simulated µs (u64::MAX: none is on).
    pub fn next_stream_due(&self) -> u64 {
        self.streams.next_due()
    }

    /// The simulated time of the snapshot this link has, µs.
    pub fn snapshot_time(&self) -> u64 {
        self.snapshot.time_us
    }

    /// The control loop's latest state: what changed is said at once, then the streams due.
    pub fn on_snapshot(&mut self, s: Snapshot, now: Instant) {
        let first = self.snapshot.time_us == 0 && s.time_us > 0;
        let home_changed = s.home != self.snapshot.home;
        let health_changed = s.sensor_timeout != self.snapshot.sensor_timeout;
        let mode_changed =
            s.armed != self.snapshot.armed || s.custom_mode != self.snapshot.custom_mode;
        let landed_changed = s.landed_state != self.snapshot.landed_state;
        let battery_changed = s.battery.warning != self.snapshot.battery.warning;
        let mission_changed = s.mission != self.snapshot.mission;
        self.snapshot = s;
        if mission_changed {
            let m = missions::mission_current(&self.snapshot.mission);
            self.broadcast(&m, now);
        }
        if health_changed {
            // the simulated clock may have stopped: say it now, not when a stream is due
            let status = telemetry::sys_status(&self.snapshot);
            self.broadcast(&status, now);
        }
        if health_changed || mode_changed {
            let hb = telemetry::heartbeat(&self.snapshot);
            self.broadcast(&hb, now);
        }
        if landed_changed {
            let m = telemetry::extended_sys_state(&self.snapshot);
            self.broadcast(&m, now);
        }
        if battery_changed {
            let m = telemetry::battery_status(&self.snapshot);
            self.broadcast(&m, now);
        }
        if home_changed && !first {
            if let Some(h) = telemetry::home_position(&self.snapshot) {
                self.broadcast(&h, now);
            }
        }
        self.stream(now);
    }

    /// Sends the streams due at the snapshot's simulated time.
    fn stream(&mut self, now: Instant) {
        let wall = now.saturating_duration_since(self.started).as_secs_f64();
        let (ids, notice) = self.streams.due(self.snapshot.time_us, wall);
        if let Some(text) = notice {
            log::info!("{} link: {text}", self.config.name);
            self.status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                &text,
                statustext::event(&text),
                now,
            );
        }
        for id in ids {
            if let Available::Now(m) = heartbeat::message(id, &self.snapshot, self.config.system_id)
            {
                self.broadcast(&m, now);
            }
        }
    }

    /// When [`tick`](Self::tick) has work next: the next heartbeat, the mission upload's
    /// retry, or the changed parameters' broadcast.
    pub fn next_tick(&self) -> Instant {
        let beat = self
            .last_heartbeat
            .map_or(self.started, |t| t + Duration::from_secs(1));
        let upload = self
            .missions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .deadline(self.index);
        let params = self.param_fanout.due_at();
        [upload, params]
            .into_iter()
            .flatten()
            .fold(beat, Instant::min)
    }

    /// The wall clock's work: the heartbeat every second (a GCS measures link loss in its own
    /// time), and Kestrel's name with the first one.
    pub fn tick(&mut self, now: Instant) {
        self.mission_tick(now);
        self.fan_out_params(now);
        let first = self.last_heartbeat.is_none();
        if self
            .last_heartbeat
            .is_none_or(|t| now.saturating_duration_since(t) >= Duration::from_secs(1))
        {
            // on a 1 s grid (a late tick must not push every later beat back: 1.1 s periods),
            // and back on it from now after a long stall
            self.last_heartbeat = Some(match self.last_heartbeat {
                Some(t) if now.saturating_duration_since(t) < Duration::from_secs(2) => {
                    t + Duration::from_secs(1)
                }
                _ => now,
            });
            let hb = telemetry::heartbeat(&self.snapshot);
            self.broadcast(&hb, now);
        }
        if first {
            let text = identity::startup_text();
            self.status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                &text,
                statustext::event(&text),
                now,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;

    #[test]
    fn the_link_says_when_its_next_stream_is_due_as_its_streams_schedule_them() {
        let (mut l, _rx) = link();
        let start = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:14550".parse().unwrap();
        let interval = |id: f32, us: f32| {
            frame(&command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id, us, 0.0, 0.0, 0.0, 0.0, 0.0],
            ))
        };
        assert_eq!(l.next_stream_due(), 0);
        let (mut streamed_at, mut decimated) = (0, false);
        for k in 1..4000u64 {
            let t = k * 4000;
            // real time, then 10x (decimated), then real time again
            let wall_us = match k {
                ..1500 => t,
                1500..3000 => 1500 * 4000 + (k - 1500) * 400,
                _ => 1500 * 4000 + 1500 * 400 + (k - 3000) * 4000,
            };
            let now = start + Duration::from_micros(wall_us);
            match k {
                700 => l.on_bytes(&interval(30.0, 10_000.0), gcs, now),
                900 => l.on_bytes(&interval(32.0, -1.0), gcs, now),
                1100 => l.on_bytes(&interval(32.0, 0.0), gcs, now),
                3500 => l.on_bytes(&interval(31.0, 3_000.0), gcs, now),
                _ => {}
            }
            sent(&mut l);
            let due = l.next_stream_due();
            let s = Snapshot {
                time_us: t,
                ..Snapshot::default()
            };
            // what the streams would send (some not yet available: no GPS, no home)
            let wall = now.saturating_duration_since(l.started).as_secs_f64();
            let mut streams = l.streams.clone();
            let streamed = !streams.due(t, wall).0.is_empty();
            // a lower decimation brings streams forward that were scheduled further apart: they
            // go out at the next snapshot that wakes the link (never later than scheduled)
            let sooner = streams.decimation() < l.streams.decimation();
            l.on_snapshot(s, now);
            assert!(
                streamed == (t >= due) || streamed && sooner,
                "at {t} µs, due {due}, streamed {streamed}"
            );
            streamed_at += streamed as u32;
            decimated |= l.streams.decimation() > 1.5;
        }
        assert!(decimated);
        assert!(streamed_at > 500, "{streamed_at}");
    }
}
