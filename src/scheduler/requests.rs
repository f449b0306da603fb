//! The ground-station links' requests, taken from their bounded queue between samples:
//! commands, parameters, missions, setpoints, heartbeats and simulation holds.

use std::time::Instant;

use mavlink::dialects::common::MavResult;

use super::ControlLoop;
use crate::commander::Outcome;
use crate::link::gcs::{ToControl, ToLink};
use crate::link::transport::Transport;

impl<T: Transport> ControlLoop<T> {
    pub(super) fn handle_link_requests(&mut self) {
        let mut handled = false;
        while let Ok(m) = self.from_links.try_recv() {
            handled = true;
            match m {
                ToControl::SimHold {
                    request,
                    retry,
                    reply,
                } => {
                    self.on_sim_hold(request, retry, reply);
                    if self.held.is_some() && self.hold.held_at().is_none() {
                        // released: the held sample runs now, and what came after the release
                        // with it (the same step either way)
                        break;
                    }
                }
                ToControl::Command { request, reply } => {
                    let result = match self.autopilot.request(request) {
                        Outcome::Accepted => MavResult::MAV_RESULT_ACCEPTED,
                        Outcome::Denied(_) => MavResult::MAV_RESULT_DENIED,
                        Outcome::TemporarilyRejected(_) => {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        }
                    };
                    self.send_to_links(ToLink::Ack {
                        reply,
                        result,
                        result_param2: 0,
                    });
                }
                ToControl::SetParam { name, value, from } => {
                    let was_truth = self.autopilot.uses_truth();
                    let index = crate::params::Params::index_of(&name).unwrap_or(0);
                    match self.autopilot.set_param(&name, value) {
                        Err(e) => self.say(e.to_string()),
                        // read once, at start: say so rather than seem to take it now
                        Ok(_) if name == "MAV_SYS_ID" => {
                            self.say(format!("MAV_SYS_ID {value} applies at the next start"))
                        }
                        Ok(_) => {}
                    }
                    let stored = self.autopilot.params.get_index(index).unwrap_or(0.0);
                    self.send_to_links(ToLink::ParamValue {
                        index,
                        value: stored,
                        to: from,
                    });
                    if was_truth != self.autopilot.uses_truth() {
                        self.request_truth();
                    }
                }
                ToControl::SetParams { values, reply } => {
                    // the link refuses storage while armed as its snapshot says; the snapshot may
                    // lag an arming just acknowledged, so the loop, which knows, refuses too
                    if self.autopilot.commander.armed {
                        self.say("Parameter storage refused while armed".into());
                        let result = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                        self.send_to_links(ToLink::Ack {
                            reply,
                            result,
                            result_param2: 0,
                        });
                        continue;
                    }
                    let was_truth = self.autopilot.uses_truth();
                    let mut result = MavResult::MAV_RESULT_ACCEPTED;
                    for (name, value) in values {
                        let Some(index) = crate::params::Params::index_of(&name) else {
                            continue;
                        };
                        if let Err(e) = self.autopilot.set_param(&name, value) {
                            result = MavResult::MAV_RESULT_FAILED;
                            self.say(e.to_string());
                        }
                        let stored = self.autopilot.params.get_index(index).unwrap_or(0.0);
                        self.send_to_links(ToLink::ParamValue {
                            index,
                            value: stored,
                            to: None,
                        });
                    }
                    self.send_to_links(ToLink::Ack {
                        reply,
                        result,
                        result_param2: 0,
                    });
                    if was_truth != self.autopilot.uses_truth() {
                        self.request_truth();
                    }
                }
                ToControl::Offboard(sp) => self.autopilot.offboard_setpoint(&sp),
                ToControl::Manual(m) => self.autopilot.manual_input(&m),
                ToControl::Mission { kind, items } => self.autopilot.set_mission(kind, items),
                ToControl::GcsHeartbeat { .. } => {
                    let sim_us = self.last_sensor_us.unwrap_or(0);
                    self.datalink.heard(sim_us, Instant::now());
                }
            }
        }
        if self.hold.held_at().is_some() {
            // the failsafes' clocks stand with the simulation's; what the requests changed is
            // shown and said at once (no step will)
            if handled {
                for text in std::mem::take(&mut self.autopilot.commander.messages) {
                    self.say(text);
                }
                let snap = self.snapshot(self.last_sensor_us.unwrap_or(0));
                self.telemetry.send_replace(snap);
            }
        } else {
            self.check_datalink();
        }
    }
}
