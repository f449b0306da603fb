//! The command microservice, the link's side: COMMAND_LONG and COMMAND_INT (and the legacy
//! SET_MODE) for this system, parsed (`commands`), then forwarded to the control loop once
//! (a retry is answered from memory) or answered here (message requests and intervals, the
//! preflight check); every one gets its COMMAND_ACK.

use std::net::SocketAddr;
use std::time::Instant;

use mavlink::dialects::common::*;

use super::commands::{self, Action, CommandIn, IntArgs, Seen};
use super::heartbeat::{self, Available};
use super::statustext::{self, Cause};
use super::{GcsLink, Reply, ToControl};
use crate::commander::{FlightMode, Request};
use crate::link::telemetry;

impl GcsLink {
    pub(super) fn on_command_long(
        &mut self,
        from: SocketAddr,
        sender: (u8, u8),
        c: &COMMAND_LONG_DATA,
        now: Instant,
    ) {
        if !self.for_us(c.target_system, c.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        let params = [
            c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
        ];
        let c = CommandIn {
            command: c.command,
            params,
            int: None,
            confirmation: Some(c.confirmation),
        };
        self.handle_command(from, sender, c, now);
    }

    pub(super) fn on_command_int(
        &mut self,
        from: SocketAddr,
        sender: (u8, u8),
        c: &COMMAND_INT_DATA,
        now: Instant,
    ) {
        if !self.for_us(c.target_system, c.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        let params = [
            c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
        ];
        let int = Some(IntArgs {
            frame: c.frame,
            x: c.x,
            y: c.y,
        });
        let c = CommandIn {
            command: c.command,
            params,
            int,
            confirmation: None,
        };
        self.handle_command(from, sender, c, now);
    }

    /// The legacy SET_MODE: PX4's custom mode, as QGroundControl changes modes.
    // SET_MODE is deprecated, yet QGroundControl changes PX4 modes with it
    #[allow(deprecated)]
    pub(super) fn on_set_mode(&mut self, from: SocketAddr, m: &SET_MODE_DATA, now: Instant) {
        if m.target_system != self.config.system_id {
            self.counters.not_for_us += 1;
            return;
        }
        let main = (m.custom_mode >> 16) & 0xff;
        let sub = (m.custom_mode >> 24) & 0xff;
        match FlightMode::from_px4(main, sub) {
            Some(mode) => {
                // legacy SET_MODE has no ACK: the heartbeat shows the result
                let reply = Reply {
                    link: usize::MAX,
                    addr: from,
                    command: MavCmd::MAV_CMD_DO_SET_MODE,
                    system_id: 0,
                    component_id: 0,
                    token: 0,
                };
                let request = Request::SetMode(mode);
                if self.forward(ToControl::Command { request, reply }).is_err() {
                    self.counters.busy += 1;
                }
            }
            None => {
                self.counters.unsupported_commands += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode {main}.{sub} is not supported"),
                    Cause::Mode,
                    now,
                );
            }
        }
    }

    fn handle_command(&mut self, from: SocketAddr, sender: (u8, u8), c: CommandIn, now: Instant) {
        let (sys, comp) = sender;
        log::debug!(
            "{} link: {:?} {:?} {:?} from {from} ({sys}/{comp})",
            self.config.name,
            c.command,
            c.params,
            c.int
        );
        let ctx = commands::Context {
            home_altitude: self.snapshot.home.map(|(_, g)| g.altitude),
        };
        let command = c.command;
        let reply = |token| Reply {
            link: self.index,
            addr: from,
            command,
            system_id: sys,
            component_id: comp,
            token,
        };
        match commands::parse(&c, &ctx) {
            Action::Forward(request) => {
                let token = commands::retry_key((from, sys, comp), &c);
                let sender = commands::sender_key((from, sys, comp));
                match self.retries.seen(token, c.may_be_retry(), now) {
                    // answered when the answer comes, with an ACK of its own
                    Seen::Pending => self.counters.retries += 1,
                    Seen::Answered(result) => {
                        self.counters.retries += 1;
                        self.ack(from, command, result, sys, comp, now);
                    }
                    Seen::New => {
                        let reply = reply(token);
                        match self.forward(ToControl::Command { request, reply }) {
                            Ok(()) => self.retries.forwarded(token, sender, now),
                            Err(()) => {
                                self.counters.busy += 1;
                                self.ack(
                                    from,
                                    command,
                                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                                    sys,
                                    comp,
                                    now,
                                );
                            }
                        }
                    }
                }
            }
            Action::RequestMessage(id) => {
                let (result, msg) =
                    match heartbeat::message(id, &self.snapshot, self.config.system_id) {
                        Available::Now(m) => (MavResult::MAV_RESULT_ACCEPTED, Some(m)),
                        Available::NotYet => (MavResult::MAV_RESULT_TEMPORARILY_REJECTED, None),
                        Available::Unknown => {
                            self.counters.unsupported_commands += 1;
                            (MavResult::MAV_RESULT_UNSUPPORTED, None)
                        }
                    };
                self.ack(from, command, result, sys, comp, now);
                if let Some(m) = msg {
                    self.send_to(from, &m, now);
                }
            }
            Action::SetMessageInterval { id, interval_us } => {
                let known = heartbeat::message(id, &self.snapshot, self.config.system_id)
                    != Available::Unknown;
                let result = if known {
                    // due at once when on, not due at all when off
                    self.streams.set_interval(id, interval_us);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    self.counters.unsupported_commands += 1;
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                self.ack(from, command, result, sys, comp, now);
            }
            Action::RunPrearmChecks => {
                self.ack(
                    from,
                    command,
                    MavResult::MAV_RESULT_ACCEPTED,
                    sys,
                    comp,
                    now,
                );
                let status = telemetry::sys_status(&self.snapshot);
                self.broadcast_budgeted(&status, now);
                let mut missing: Vec<&str> = self.snapshot.status.missing();
                if self.snapshot.sensor_timeout {
                    missing.insert(0, "no sensor data");
                }
                let (severity, text) = if missing.is_empty() {
                    (
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Preflight checks passed".to_string(),
                    )
                } else {
                    (
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!("Preflight checks failed: {}", missing.join(", ")),
                    )
                };
                self.status_text(severity, &text, statustext::event(&text), now);
            }
            Action::Storage(op) => {
                let result = self.storage(op, reply(0), now);
                if let Some(result) = result {
                    self.ack(from, command, result, sys, comp, now);
                }
            }
            Action::SimHold(request) => {
                // the loop answers each send: it tells a retry from a new hold by the hold's
                // state, which the link's memory (one second of wall time) cannot know
                let retry = c.may_be_retry();
                let reply = reply(0);
                if self
                    .forward(ToControl::SimHold {
                        request,
                        retry,
                        reply,
                    })
                    .is_err()
                {
                    self.counters.busy += 1;
                    let result = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                    self.ack(from, command, result, sys, comp, now);
                }
            }
            Action::Accept => self.ack(
                from,
                command,
                MavResult::MAV_RESULT_ACCEPTED,
                sys,
                comp,
                now,
            ),
            Action::Refuse(result) => {
                if result == MavResult::MAV_RESULT_UNSUPPORTED {
                    self.counters.unsupported_commands += 1;
                }
                self.ack(from, command, result, sys, comp, now);
            }
            // a field broke its rule: DENIED, and the STATUSTEXT names the field (at most one
            // a second however many come)
            Action::Denied(breach) => {
                self.ack(from, command, MavResult::MAV_RESULT_DENIED, sys, comp, now);
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &breach.to_string(),
                    Cause::RefusedCommand,
                    now,
                );
            }
        }
    }

    /// The control loop's answer to a command this link forwarded.
    pub(super) fn on_ack(
        &mut self,
        reply: &Reply,
        result: MavResult,
        result_param2: i32,
        now: Instant,
    ) {
        if reply.link == self.index {
            // one ACK for the send and one for each retry that came meanwhile
            let acks = if reply.token == 0 {
                1
            } else {
                self.retries.answered(reply.token, result, now)
            };
            for _ in 0..acks {
                self.ack_with(reply, result, result_param2, now);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::commands;
    use super::super::test_support::*;

    #[test]
    fn a_field_that_breaks_its_rule_is_denied_and_named_once_a_second() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let inf = f32::INFINITY;
        let takeoff = frame(&command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, inf, f32::NAN, f32::NAN, f32::NAN],
        ));
        for k in 0..100 {
            l.on_bytes(&takeoff, gcs, now + Duration::from_millis(k));
        }
        assert!(rx.try_recv().is_err(), "a refused command reached the loop");
        let out = sent(&mut l);
        let denied = out
            .iter()
            .filter(|m| {
                matches!(m, MavMessage::COMMAND_ACK(a)
                    if a.result == MavResult::MAV_RESULT_DENIED
                        && a.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
            })
            .count();
        assert_eq!(denied, 100);
        let texts: Vec<String> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap().to_string()),
                _ => None,
            })
            .collect();
        // one text, to each of the two peers (the default one and the sender)
        assert_eq!(texts, ["Takeoff denied: param4 Yaw inf not in ±360"; 2]);
        assert_eq!(l.texts.suppressed, 99);
        // a second on: said again
        l.on_bytes(&takeoff, gcs, now + Duration::from_millis(1100));
        assert_eq!(
            sent(&mut l)
                .iter()
                .filter(|m| matches!(m, MavMessage::STATUSTEXT(_)))
                .count(),
            2
        );
    }

    #[test]
    fn a_retried_command_is_acked_again_but_forwarded_once() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let land = frame(&command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]));
        // the resend of a ground station: confirmation counted up
        let mut again = command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        if let MavMessage::COMMAND_LONG(c) = &mut again {
            c.confirmation = 1;
        }
        let again = frame(&again);
        l.on_bytes(&land, gcs, now);
        let Ok(ToControl::Command { reply, .. }) = rx.try_recv() else {
            panic!("not forwarded")
        };
        // a retry before the answer: nothing more forwarded, but its own ACK when it comes
        l.on_bytes(&again, gcs, now);
        assert!(rx.try_recv().is_err());
        l.on_reply(
            ToLink::Ack {
                reply,
                result: MavResult::MAV_RESULT_ACCEPTED,
                result_param2: 0,
            },
            now,
        );
        l.on_bytes(&again, gcs, now + Duration::from_millis(500));
        assert!(rx.try_recv().is_err(), "executed twice");
        let acks: Vec<_> = sent(&mut l)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some(a.result),
                _ => None,
            })
            .collect();
        assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED; 3]);
        // after the window: a new command; and a first transmission (confirmation 0) is new
        // within it too
        l.on_bytes(&again, gcs, now + Duration::from_millis(1700));
        assert!(rx.try_recv().is_ok());
        l.on_bytes(&land, gcs, now + Duration::from_millis(1800));
        assert!(rx.try_recv().is_ok());
        assert_eq!(l.counters.retries, 2);
    }

    #[test]
    fn sim_hold_goes_to_the_control_loop_every_send_and_its_answers_carry_the_time() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let hold = command(
            commands::KES_CMD_SIM_HOLD,
            [2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        let mut again = hold.clone();
        if let MavMessage::COMMAND_LONG(c) = &mut again {
            c.confirmation = 1;
        }
        l.on_bytes(&frame(&hold), gcs, now);
        l.on_bytes(&frame(&again), gcs, now);
        // both sends reach the loop (it knows whether the hold was reached), the second as a retry
        let got: Vec<_> = rx
            .try_iter()
            .map(|m| match m {
                ToControl::SimHold {
                    request,
                    retry,
                    reply,
                } => (request, retry, reply.token),
                m => panic!("{m:?}"),
            })
            .collect();
        let request = commands::SimHoldRequest::Hold {
            at_us: 2_500_000,
            events: 0,
        };
        assert_eq!(got, vec![(request, false, 0), (request, true, 0)]);
        assert!(sent(&mut l).is_empty(), "the link answered itself");
        let reply = Reply {
            link: 0,
            addr: gcs,
            command: commands::KES_CMD_SIM_HOLD,
            system_id: 255,
            component_id: 190,
            token: 0,
        };
        for (result, result_param2) in [
            (MavResult::MAV_RESULT_IN_PROGRESS, 0),
            (MavResult::MAV_RESULT_ACCEPTED, 2500),
        ] {
            l.on_reply(
                ToLink::Ack {
                    reply,
                    result,
                    result_param2,
                },
                now,
            );
        }
        let acks: Vec<_> = sent(&mut l)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.result_param2, a.target_system)),
                _ => None,
            })
            .collect();
        assert_eq!(
            acks,
            vec![
                (MavResult::MAV_RESULT_IN_PROGRESS, 0, 255),
                (MavResult::MAV_RESULT_ACCEPTED, 2500, 255)
            ]
        );
    }

    #[test]
    #[allow(deprecated)]
    fn identity_protocol_version_and_the_empty_plan() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        for id in [148.0, 300.0, 397.0, 242.0] {
            let mut p = [0.0; 7];
            p[0] = id;
            l.on_bytes(
                &frame(&command(MavCmd::MAV_CMD_REQUEST_MESSAGE, p)),
                gcs,
                now,
            );
        }
        let req = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        });
        l.on_bytes(&frame(&req), gcs, now);
        let out = sent(&mut l);
        let results: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some(a.result),
                _ => None,
            })
            .collect();
        use MavResult::*;
        assert_eq!(
            results,
            vec![
                MAV_RESULT_ACCEPTED,
                MAV_RESULT_ACCEPTED,
                MAV_RESULT_UNSUPPORTED,
                MAV_RESULT_TEMPORARILY_REJECTED
            ]
        );
        assert!(out.iter().any(
            |m| matches!(m, MavMessage::AUTOPILOT_VERSION(v) if v.flight_sw_version == 0x0110_0000)
        ));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::PROTOCOL_VERSION(v) if v.max_version == 200)));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_COUNT(c) if c.count == 0
            && c.mission_type == MavMissionType::MAV_MISSION_TYPE_FENCE)));
    }
}
