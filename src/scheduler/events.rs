//! What the loop says: each event once in the log with simulated time and once as a
//! STATUSTEXT (its severity from its words), and the log's lines for mode and landed-state
//! changes.

use mavlink::dialects::common::MavSeverity;

use super::ControlLoop;
use crate::link::gcs::ToLink;
use crate::link::transport::Transport;

/// Not ready to arm this long (simulated) before "Ready to arm" may be said again, µs.
const READY_HYSTERESIS_US: u64 = 3_000_000;

/// A STATUSTEXT's severity from its words: WARNING for a denial, a refusal, a loss or a
/// timeout, INFO otherwise.
fn severity_of(text: &str) -> MavSeverity {
    if text.contains("denied")
        || text.contains("refused")
        || text.contains("lost")
        || text.contains("timeout")
    {
        MavSeverity::MAV_SEVERITY_WARNING
    } else {
        MavSeverity::MAV_SEVERITY_INFO
    }
}

impl<T: Transport> ControlLoop<T> {
    /// An event: one line in the log with simulated time, one STATUSTEXT.
    pub(super) fn say(&mut self, text: String) {
        let severity = severity_of(&text);
        let t = self.sim_s();
        if severity == MavSeverity::MAV_SEVERITY_INFO {
            log::info!("[{t:9.3} s] {text}");
        } else {
            log::warn!("[{t:9.3} s] {text}");
        }
        self.send_to_links(ToLink::StatusText { severity, text });
    }

    /// Logs changes of mode and landed state (the heartbeat and EXTENDED_SYS_STATE tell the
    /// ground station; no STATUSTEXT).
    pub(super) fn log_state_changes(&mut self) {
        let c = &self.autopilot.commander;
        let (mode, landed) = (c.mode, c.landed_state());
        let Some((mode_before, landed_before)) = self.logged_state.replace((mode, landed)) else {
            return;
        };
        let t = self.sim_s();
        if mode != mode_before {
            log::info!("[{t:9.3} s] mode {}", mode.px4_name());
        }
        if landed != landed_before {
            log::info!("[{t:9.3} s] landed state {landed:?}");
        }
    }

    /// "Ready to arm" once when the checks pass while disarmed; again only after they failed
    /// for a while (the estimator's flags may flicker at their thresholds).
    /// Returns whether the checks pass.
    pub(super) fn announce_readiness(&mut self, time_us: u64) -> bool {
        let ready = self.autopilot.status().ready();
        if ready {
            self.last_ready_us = time_us;
            if !self.ready_announced && !self.autopilot.commander.armed {
                self.ready_announced = true;
                self.say("Ready to arm".into());
            }
        } else if time_us.saturating_sub(self.last_ready_us) > READY_HYSTERESIS_US {
            self.ready_announced = false;
        }
        ready
    }
}
