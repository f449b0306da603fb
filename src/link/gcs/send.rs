//! Everything a link sends passes here: our header and sequence, the peer's send budget, the
//! tlog, and the COMMAND_ACK. What goes to one peer and what to all of them.

use std::net::SocketAddr;
use std::time::Instant;

use mavlink::dialects::common::*;
use mavlink::MavHeader;

use super::statustext::{self, Cause};
use super::{GcsLink, Reply};
use crate::link::codec::{frame_v2, raw_v2};

impl GcsLink {
    /// Our header for the next frame this link sends.
    pub(super) fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: self.config.system_id as u32,
            component_id: 1,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    /// One frame of `msg` from `header`: signed when this link signs.
    pub(super) fn encode(&self, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
        let mut raw = frame_v2(header, msg);
        if let Some(s) = &self.signing {
            s.sign(&mut raw);
        }
        raw.raw_bytes().to_vec()
    }

    /// A frame built elsewhere (unsigned, MAVLink 2), signed when this link signs.
    pub(super) fn signed(&self, frame: Vec<u8>) -> Vec<u8> {
        match &self.signing {
            Some(s) => {
                let mut raw = raw_v2(&frame);
                s.sign(&mut raw);
                raw.raw_bytes().to_vec()
            }
            None => frame,
        }
    }

    fn log_frame(&self, frame: &[u8]) {
        if let Some(t) = &self.tlog {
            t.frame(frame);
        }
    }

    /// A frame to `addr`, within its budget.
    pub(super) fn send_frame(&mut self, addr: SocketAddr, frame: Vec<u8>, now: Instant) {
        if self.peers.spend(addr, now) {
            self.log_frame(&frame);
            self.out.push((addr, frame));
        } else {
            self.counters.over_budget += 1;
        }
    }

    pub(super) fn send_to(&mut self, addr: SocketAddr, msg: &MavMessage, now: Instant) {
        let header = self.next_header();
        let frame = self.encode(header, msg);
        self.send_frame(addr, frame, now);
    }

    /// To the default peer and everyone heard recently (TCP: every client), logged once. For
    /// what bounds itself (streams, heartbeats, rate-limited texts, state changes): no budget,
    /// so a stream burst (before the decimation has measured the speed) cannot starve a text.
    pub(super) fn broadcast(&mut self, msg: &MavMessage, now: Instant) {
        self.broadcast_within(msg, now, false);
    }

    /// A broadcast a client's input causes (PARAM_VALUE after a set): within each budget.
    pub(super) fn broadcast_budgeted(&mut self, msg: &MavMessage, now: Instant) {
        self.broadcast_within(msg, now, true);
    }

    fn broadcast_within(&mut self, msg: &MavMessage, now: Instant, budgeted: bool) {
        let header = self.next_header();
        let frame = self.encode(header, msg);
        let mut logged = false;
        for t in self.peers.targets(now) {
            if !budgeted || self.peers.spend(t, now) {
                if !logged {
                    self.log_frame(&frame);
                    logged = true;
                }
                self.out.push((t, frame.clone()));
            } else {
                self.counters.over_budget += 1;
            }
        }
    }

    pub(super) fn ack(
        &mut self,
        addr: SocketAddr,
        command: MavCmd,
        result: MavResult,
        sys: u8,
        comp: u8,
        now: Instant,
    ) {
        let reply = Reply {
            link: self.index,
            addr,
            command,
            system_id: sys,
            component_id: comp,
            token: 0,
        };
        self.ack_with(&reply, result, 0, now);
    }

    pub(super) fn ack_with(
        &mut self,
        r: &Reply,
        result: MavResult,
        result_param2: i32,
        now: Instant,
    ) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: r.command,
            result,
            progress: 0,
            result_param2,
            target_system: r.system_id,
            target_component: r.component_id,
        });
        self.send_to(r.addr, &msg, now);
    }

    /// STATUSTEXT to everyone, printable only, within the rate of its cause.
    pub(super) fn status_text(
        &mut self,
        severity: MavSeverity,
        text: &str,
        cause: Cause,
        now: Instant,
    ) {
        if !self.texts.allow(cause, now) {
            return;
        }
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for m in statustext::messages(severity, &statustext::printable(text), self.text_id) {
            self.broadcast(&m, now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;

    #[test]
    fn a_burst_of_streams_starves_neither_texts_nor_answers() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        // the simulation racing ahead before the decimation has measured its speed
        for k in 1..2000u64 {
            let s = Snapshot {
                time_us: k * 20_000,
                ..Snapshot::default()
            };
            l.on_snapshot(s, now);
        }
        l.out.clear();
        l.on_reply(
            ToLink::StatusText {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: "Ready to arm".into(),
            },
            now,
        );
        let request = command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        l.on_bytes(&frame(&request), "127.0.0.1:14550".parse().unwrap(), now);
        let out = sent(&mut l);
        assert!(out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(_))));
    }
}
