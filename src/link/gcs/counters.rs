//! The link's tally of what it refused or could not do, printed at exit: every refusal of
//! untrusted input counts here instead of panicking.

/// What the link refused or could not do; printed at exit.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkCounters {
    pub received: u64,
    pub garbage: u64,
    pub bad_frames: u64,
    pub not_for_us: u64,
    pub unsupported_commands: u64,
    pub refused_params: u64,
    pub busy: u64,
    pub unhandled: u64,
    /// Retries answered from memory, not executed again.
    pub retries: u64,
    pub refused_setpoints: u64,
    /// Messages over a peer's send budget, or that its socket or connection could not take.
    pub over_budget: u64,
    pub send_failures: u64,
    pub texts_suppressed: u64,
    pub peers_evicted: u64,
    pub connections: u64,
    pub connections_refused: u64,
    /// TCP clients dropped: their connection did not drain (`tcp_slots::STALL_LIMIT`); or
    /// evicted, idle longest, for a newcomer when every slot was taken.
    pub tcp_stalled: u64,
    pub tcp_evicted: u64,
    pub tlog_dropped: u64,
    /// Mission-protocol transfers refused or failed (each with its MISSION_ACK).
    pub refused_missions: u64,
    /// Frames that came in with a good signature (MAVLink 2 signing).
    pub signed: u64,
    /// Unsigned frames (MAVLink 1 among them) dropped where signing is required.
    pub unsigned_dropped: u64,
    /// Frames flagged as signed whose signature is not our key's (or that no key can check).
    pub bad_signature: u64,
    /// Signed frames not newer than their stream's last one (replays), or too old to start one.
    pub replayed: u64,
    /// SETUP_SIGNING refused: not signed with the current key, or no key to change.
    pub refused_key_changes: u64,
}

impl LinkCounters {
    /// The signing counts, as the summary and `-v` show them.
    pub fn signing(&self) -> String {
        format!(
            "signing: signed {}, unsigned dropped {}, bad signature {}, replayed {}, key changes refused {}",
            self.signed, self.unsigned_dropped, self.bad_signature, self.replayed, self.refused_key_changes
        )
    }

    fn any_signing(&self) -> bool {
        self.signed
            + self.unsigned_dropped
            + self.bad_signature
            + self.replayed
            + self.refused_key_changes
            > 0
    }
}

impl std::fmt::Display for LinkCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} datagrams; refused: garbage {}, bad frames {}, not for us {}, unsupported commands {}, parameters {}, busy {}, unhandled {}",
            self.received, self.garbage, self.bad_frames, self.not_for_us, self.unsupported_commands, self.refused_params, self.busy, self.unhandled)?;
        write!(f, ", setpoints {}; retries answered {}; not sent: over budget {}, send failures {}, texts suppressed {}; peers evicted {}",
            self.refused_setpoints, self.retries, self.over_budget, self.send_failures, self.texts_suppressed, self.peers_evicted)?;
        if self.connections > 0 || self.connections_refused > 0 {
            write!(
                f,
                "; TCP connections {} (refused {}, dropped not draining {}, evicted idle {})",
                self.connections, self.connections_refused, self.tcp_stalled, self.tcp_evicted
            )?;
        }
        if self.refused_missions > 0 {
            write!(f, "; mission transfers refused {}", self.refused_missions)?;
        }
        if self.any_signing() {
            write!(f, "; {}", self.signing())?;
        }
        if self.tlog_dropped > 0 {
            write!(f, "; tlog frames dropped {}", self.tlog_dropped)?;
        }
        Ok(())
    }
}
