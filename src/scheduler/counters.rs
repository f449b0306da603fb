//! What the control loop counted: the summary `kestrel` prints when it stops.

#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopCounters {
    pub sensor_messages: u64,
    pub iterations: u64,
    pub duplicate_samples: u64,
    pub out_of_order_samples: u64,
    pub refused_samples: u64,
    pub gps_messages: u64,
    pub truth_messages: u64,
    pub odometry_messages: u64,
    pub garbage: u64,
    pub mavlink1_refused: u64,
    pub foreign_plant: u64,
    pub wrong_system: u64,
    /// Replies for a link that had already stopped.
    pub links_gone: u64,
    /// New simulations seen: the plant's clock went back, or a new plant took over.
    pub plant_restarts: u64,
    /// Iterations that took longer than one sensor period of wall time.
    pub overruns: u64,
    pub sensor_timeouts: u64,
    /// KES_CMD_SIM_HOLD: holds reached; the plant's resends of a held sample (not answered);
    /// its other messages kept for after the held sample (resent ones dropped, and beyond
    /// the bound).
    pub holds: u64,
    pub held_resends: u64,
    pub deferred: u64,
    pub deferred_dropped: u64,
    /// KES_CMD_SIM_HOLD refused: the simulation was not started to be held by scripts.
    pub holds_denied: u64,
    /// HIL_GPS, HIL_STATE_QUATERNION or ODOMETRY stamped as the last one of its kind: a resend
    /// (the plant resends a sample's messages together), not handled twice.
    pub resent_messages: u64,
}

impl std::fmt::Display for LoopCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "  iterations         {} of {} HIL_SENSOR (duplicates {}, out of order {}, refused {}), overruns {}",
            self.iterations, self.sensor_messages, self.duplicate_samples, self.out_of_order_samples, self.refused_samples, self.overruns)?;
        writeln!(
            f,
            "  also received      HIL_GPS {}, HIL_STATE_QUATERNION {}, ODOMETRY {}",
            self.gps_messages, self.truth_messages, self.odometry_messages
        )?;
        writeln!(
            f,
            "  refused            garbage {}, MAVLink 1 {}, second plant {}, wrong system id {}",
            self.garbage, self.mavlink1_refused, self.foreign_plant, self.wrong_system
        )?;
        writeln!(f, "  events             sensor timeouts {}, plant restarts {}; replies to stopped links {}",
            self.sensor_timeouts, self.plant_restarts, self.links_gone)?;
        write!(f, "  simulation holds   {} (resends of a held sample {}; messages kept for after it {}, dropped {}), denied {}; resent messages not handled twice {}",
            self.holds, self.held_resends, self.deferred, self.deferred_dropped, self.holds_denied, self.resent_messages)
    }
}
