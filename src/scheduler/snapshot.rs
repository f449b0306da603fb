//! The state the links show: a snapshot every 20 ms of simulated time, which wakes the links
//! only when what they show at once changed or a stream of theirs is due.

use std::time::{Duration, Instant};

use super::ControlLoop;
use crate::commander::LandedState;
use crate::link::telemetry::Snapshot;
use crate::link::transport::Transport;

/// Snapshots for the links, in simulated time, µs.
const SNAPSHOT_INTERVAL_US: u64 = 20_000;
/// ...and at most one per this much wall time unless the vehicle's state changed: at
/// `--speed max` 20 ms simulated is ~0.1 ms of wall time, and each snapshot wakes the links
/// thread, whose streams send at most a few hundred messages a wall second anyway.
const SNAPSHOT_MIN_WALL: Duration = Duration::from_millis(2);

/// Armed, mode, landed state, terminated, mission status, ready to arm.
pub(super) type SnapshotKey = (
    bool,
    u32,
    LandedState,
    bool,
    crate::commander::mission::MissionStatus,
    bool,
);

/// Home, the battery warning and the sensor timeout: the links show a change of these at once
/// (beside the key's), so a snapshot that changes one wakes them.
pub(super) type WokenWith = (
    Option<(nalgebra::Vector3<f64>, crate::model::geodesy::GeoPoint)>,
    crate::autopilot::battery::BatteryWarning,
    bool,
);

impl<T: Transport> ControlLoop<T> {
    /// What the links show of the loop at the sample stamped `time_us`.
    pub(super) fn snapshot(&self, time_us: u64) -> Snapshot {
        let ap = &self.autopilot;
        let c = &ap.commander;
        Snapshot {
            time_us,
            armed: c.armed,
            custom_mode: c.mode.custom_mode(),
            landed_state: c.landed_state(),
            state: ap.state(),
            origin: ap.origin(),
            home: c.home.zip(c.home_geo),
            status: ap.status(),
            sensor_timeout: self.sensor_timeout,
            last_gps: self.last_gps,
            thrust_ratio: ap.thrust_ratio(),
            terminated: c.termination.is_some(),
            battery: ap.battery(),
            mission: c.mission_status(),
            demand: self.demand.clone(),
        }
    }

    /// After the step on the sample stamped `time_us`: the next snapshot, when one is due (every
    /// SNAPSHOT_INTERVAL_US of simulated time, at most one per SNAPSHOT_MIN_WALL of wall time
    /// unless the state changed).
    pub(super) fn snapshot_if_due(&mut self, time_us: u64, ready: bool) {
        if time_us >= self.next_snapshot_us {
            let key = self.snapshot_key(ready);
            let now = Instant::now();
            let changed = self.last_snapshot.is_none_or(|(_, k)| k != key);
            let due = changed
                || self
                    .last_snapshot
                    .is_some_and(|(t, _)| now.duration_since(t) >= SNAPSHOT_MIN_WALL);
            if due {
                self.next_snapshot_us = time_us.saturating_add(SNAPSHOT_INTERVAL_US);
                self.last_snapshot = Some((now, key));
                let snap = self.snapshot(time_us);
                self.publish(snap, changed);
            }
        }
    }

    /// The new snapshot for the links: it wakes them when the state they show changed or a
    /// stream of theirs is due; otherwise it only replaces the one they read when they wake.
    fn publish(&mut self, snap: Snapshot, changed: bool) {
        let with = (snap.home, snap.battery.warning, snap.sensor_timeout);
        let wake = changed
            || self.woken_with != Some(with)
            || self.demand.earliest().is_none_or(|t| snap.time_us >= t);
        if wake {
            self.woken_with = Some(with);
        }
        self.telemetry.send_if_modified(|v| {
            *v = snap;
            wake
        });
    }

    /// What a ground station must see change at once, however fast the simulation runs.
    fn snapshot_key(&self, ready: bool) -> SnapshotKey {
        let c = &self.autopilot.commander;
        (
            c.armed,
            c.mode.custom_mode(),
            c.landed_state(),
            c.termination.is_some(),
            c.mission_status(),
            ready,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autopilot::Autopilot;
    use crate::scheduler::test_plant::{sample, Recorder};
    use crate::scheduler::LoopLinks;
    use tokio::sync::watch;

    #[test]
    fn snapshots_wake_the_links_only_when_a_stream_is_due_or_the_state_changed() {
        let (_to_control, from_links) = std::sync::mpsc::sync_channel(16);
        let (telemetry, mut snapshots) = watch::channel(Snapshot::default());
        let slot = snapshots.borrow().demand.slot();
        let links = LoopLinks {
            from_links,
            to_links: vec![],
            telemetry,
        };
        let vehicle = crate::model::Vehicle::draganflyer();
        let ap = Autopilot::new(vehicle, crate::params::Params::default(), 0.004).unwrap();
        let plant = "127.0.0.1:4560".parse().unwrap();
        let mut l = ControlLoop::new(ap, Recorder::default(), plant, 1, links, 0.004);
        let mut woken = vec![];
        // the link's streams: due at 100 ms, then at 300 ms, then none
        let mut dues = [100_000, 300_000, u64::MAX].into_iter();
        let mut due = dues.next().unwrap();
        slot.set(due);
        for k in 1..=100u64 {
            // as at real time: the wall clock does not hold a snapshot back
            std::thread::sleep(SNAPSHOT_MIN_WALL);
            l.on_plant_message(sample(k * 4000));
            if snapshots.has_changed().unwrap() {
                let t = snapshots.borrow_and_update().time_us;
                woken.push(t);
                // woken, the link sends what is due and says when it next needs a snapshot
                if t >= due {
                    due = dues.next().unwrap();
                    slot.set(due);
                }
            }
            // woken or not, the links read the latest snapshot (every 20 ms of simulated time)
            assert_eq!(
                snapshots.borrow().time_us,
                (k * 4000 - 4000) / 20_000 * 20_000 + 4000
            );
        }
        // the first snapshot, the one that shows readiness, then the streams' due times
        assert_eq!(woken.first(), Some(&4000));
        assert!(
            woken.contains(&104_000) && woken.contains(&304_000),
            "{woken:?}"
        );
        let others: Vec<_> = woken
            .iter()
            .filter(|t| ![4000, 104_000, 304_000].contains(*t))
            .collect();
        assert!(others.len() <= 2, "{woken:?}");
        // with no link to say what it needs, every snapshot wakes
        drop(slot);
        l.on_plant_message(sample(404_000));
        assert!(snapshots.has_changed().unwrap());
    }
}
