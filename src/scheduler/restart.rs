//! A new simulation: how the loop tells a restarted plant (its clock went back, or a new
//! plant took over after a timeout) from a reordered datagram, and starts afresh.

use std::net::SocketAddr;

use mavlink::dialects::common::MavResult;

use super::{ControlLoop, DataLinkClock};
use crate::autopilot::Autopilot;
use crate::link::transport::Transport;

/// A sample this far before the last one is a new simulation, not a reordered datagram, µs.
const RESTART_JUMP_US: u64 = 500_000;
/// So many samples in a row before the last one are a new simulation too.
const RESTART_RUN: u32 = 3;

impl<T: Transport> ControlLoop<T> {
    /// The plant restarted (its clock went back, or a new plant took over after a timeout): a
    /// new simulation. Disarmed, the autopilot starts afresh with its parameters; armed, the
    /// vehicle it was flying is gone and its sensor data is void — a sensor failure, for which
    /// the failsafe stops the motors — and then it starts afresh the same way.
    fn new_simulation(&mut self, why: String) {
        self.counters.plant_restarts += 1;
        if self.autopilot.commander.armed {
            self.say(format!(
                "Failsafe: simulator restarted in flight ({why}); sensor data invalid, motors stopped"
            ));
        } else {
            self.say(format!(
                "Simulator restarted ({why}): new simulation, estimator reset"
            ));
        }
        let a = &self.autopilot;
        let lists = a.commander.mission.clone();
        match Autopilot::new(a.vehicle.clone(), a.params.clone(), self.loop_dt) {
            Ok(fresh) => {
                self.autopilot = fresh;
                // the stored lists outlive the simulation (their progress does not)
                use crate::commander::mission_items::MissionKind;
                for (kind, items) in [
                    (MissionKind::Mission, lists.items),
                    (MissionKind::Fence, lists.fence),
                    (MissionKind::Rally, lists.rally),
                ] {
                    self.autopilot.set_mission(kind, items);
                }
            }
            Err(e) => log::error!("cannot restart the autopilot: {e}"),
        }
        self.last_sensor_us = None;
        self.next_snapshot_us = 0;
        self.last_snapshot = None;
        // the links' due times are the old simulation's: wake them with the first snapshot
        self.woken_with = None;
        self.truth_requested = false;
        self.last_gps = None;
        self.ready_announced = false;
        self.last_ready_us = 0;
        self.backwards_run = 0;
        // the fresh autopilot has its link; the clock starts again with the next heartbeat
        self.datalink = DataLinkClock::default();
        self.last_stamps = [None; 3];
        if self.held.take().is_some() {
            log::info!("simulation hold ended: its sample belonged to the old simulation");
        }
        self.deferred.clear();
        for reply in self.hold.restarted() {
            self.hold_ack(reply, MavResult::MAV_RESULT_CANCELLED, None);
        }
    }

    /// A sample stamped before the last one: a new simulation when it is more than
    /// RESTART_JUMP_US before it or the RESTART_RUN-th such in a row (else a reordered
    /// datagram, which `on_sensor` refuses).
    pub(super) fn detect_clock_restart(&mut self, time_us: u64) {
        if let Some(last) = self.last_sensor_us {
            if time_us < last {
                self.backwards_run += 1;
                if last - time_us > RESTART_JUMP_US || self.backwards_run >= RESTART_RUN {
                    self.new_simulation(format!(
                        "clock went back from {:.3} s to {:.3} s",
                        last as f64 * 1e-6,
                        time_us as f64 * 1e-6
                    ));
                }
            } else {
                self.backwards_run = 0;
            }
        }
    }

    /// Whether a message from `from`, of system `system_id`, is our plant's: the first plant to
    /// send sensors is ours; a second one is refused while ours talks, and taken as a new
    /// simulation once ours has fallen silent.
    pub(super) fn sent_by_our_plant(
        &mut self,
        from: SocketAddr,
        system_id: u32,
        is_sensor: bool,
    ) -> bool {
        match self.plant_identity {
            Some((addr, sys))
                if (addr != from || sys != system_id) && self.sensor_timeout && is_sensor =>
            {
                self.plant_identity = Some((from, system_id));
                self.new_simulation(format!("a new simulator at {from}"));
            }
            Some((addr, _)) if addr != from => {
                self.counters.foreign_plant += 1;
                log::debug!("HIL message from {from}, not our plant: refused");
                return false;
            }
            Some((_, sys)) if sys != system_id => {
                self.counters.wrong_system += 1;
                log::debug!("HIL message from system {}: refused", system_id);
                return false;
            }
            None if is_sensor => {
                self.plant_identity = Some((from, system_id));
            }
            _ => {}
        }
        true
    }
}
