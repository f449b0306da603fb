//! What comes in: the peer chosen (and replaced when silent), its actuator messages sorted into
//! verdicts, and its SET_MESSAGE_INTERVAL requests answered.

use std::net::SocketAddr;
use std::time::Instant;

use kestrel::link::codec::{Decoded, DecodedDatagram};
use kestrel::link::transport::Transport;
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::{MavHeader, MavlinkVersion};

use super::controls::{motor_controls, ControlsVerdict};
use super::rate::Rate;
use super::report::console;
use super::session::{HilSession, Peer};

/// A SET_MESSAGE_INTERVAL's param2 as an interval in µs: −1 off (0), 0 `default`, else
/// 1 ms to 100 s; None when it is not a valid interval.
fn message_interval(param2: f32, default: u64) -> Option<u64> {
    if !(param2.is_finite() && param2 >= -1.0) {
        return None;
    }
    Some(if param2 < 0.0 {
        0
    } else if param2 == 0.0 {
        default
    } else {
        (param2 as u64).clamp(1000, 100_000_000)
    })
}

impl<T: Transport> HilSession<T> {
    /// Takes one batch from the transport and sorts it; its actuator messages, as
    /// (time_usec, verdict), are left in `self.actuators` (kept from batch to batch), and the
    /// batch's message list goes back to the decoder for the next one: nothing is allocated
    /// per step.
    pub(super) fn handle(&mut self, from: SocketAddr, batch: DecodedDatagram) {
        self.actuators.clear();
        if batch.garbage {
            self.counters.garbage_datagrams += 1;
        }
        self.counters.bad_frames += batch.bad_frames as u64;
        let mut messages = batch.messages;
        for Decoded {
            header,
            version,
            message,
        } in messages.drain(..)
        {
            if version == MavlinkVersion::V1 {
                self.counters.mavlink1_refused += 1;
                continue;
            }
            // any valid MAVLink 2 message makes its sender the peer (PX4 speaks first with
            // SET_MESSAGE_INTERVAL), and a silent peer is replaced by the next one who talks
            let now = Instant::now();
            match &mut self.peer {
                Some(p) if p.addr == from => p.last_heard = now,
                Some(p)
                    if self.config.peer.is_none()
                        && now.duration_since(p.last_heard) > self.config.peer_timeout =>
                {
                    console(format_args!("peer {} silent, now serving {from}", p.addr));
                    *p = Peer {
                        addr: from,
                        last_heard: now,
                    };
                    // the new peer gets the sample the plant waits on at once (over TCP it
                    // would not be resent)
                    self.send_pending();
                }
                None => {
                    console(format_args!("autopilot at {from}"));
                    self.peer = Some(Peer {
                        addr: from,
                        last_heard: now,
                    });
                }
                _ => {
                    self.counters.foreign_messages += 1;
                    continue;
                }
            }
            match message {
                MavMessage::HIL_ACTUATOR_CONTROLS(m) => {
                    self.counters.actuator_messages += 1;
                    let verdict = motor_controls(&m);
                    match verdict {
                        ControlsVerdict::Refused => self.counters.refused_controls += 1,
                        ControlsVerdict::Accepted { clamped: true, .. } => {
                            self.counters.clamped_controls += 1
                        }
                        _ => {}
                    }
                    self.actuators.push((m.time_usec, verdict));
                }
                MavMessage::HEARTBEAT(_) => {}
                MavMessage::COMMAND_LONG(c) => self.handle_command(from, header, &c),
                _ => self.counters.unhandled_messages += 1,
            }
        }
        kestrel::link::codec::recycle(messages);
    }

    /// PX4 asks its simulator for HIL_STATE_QUATERNION with SET_MESSAGE_INTERVAL; Kestrel's
    /// autopilot on ground truth also for ODOMETRY (331).
    fn handle_command(&mut self, from: SocketAddr, h: MavHeader, c: &COMMAND_LONG_DATA) {
        let result = match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL if c.param1 == 115.0 => {
                match message_interval(c.param2, self.truth.interval_us) {
                    Some(interval) => {
                        // the new rate from the next sample on
                        self.peer_truth = Rate::every(interval);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL if c.param1 == 331.0 => {
                match message_interval(c.param2, self.truth.interval_us) {
                    Some(interval) => {
                        self.peer_odometry = Rate::every(interval);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: h.system_id as u8,
            target_component: h.component_id,
        });
        let bytes = self.encode(&ack);
        self.transport.send_to(from, &bytes);
    }
}
