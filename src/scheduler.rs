//! The control loop's thread: takes HIL messages from the plant, runs one autopilot iteration per
//! HIL_SENSOR, answers it with HIL_ACTUATOR_CONTROLS, and trades bounded queues with the
//! ground-station links. Plumbing only: the math is in `autopilot`.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion};

use crate::autopilot::Autopilot;
use crate::commander::Outcome;
use crate::link::codec::encode_v2;
use crate::link::gcs::{ToControl, ToLink};
use crate::link::hil::{
    actuator_message, gps_from_hil_gps, imu_from_hil_sensor, truth_from_hil_state,
};
use crate::link::telemetry::Snapshot;
use crate::link::transport::Transport;

/// Wall-clock silence of the plant after which the sensors count as lost.
const SENSOR_TIMEOUT: Duration = Duration::from_secs(1);
/// Snapshots for the links, in simulated time, µs.
const SNAPSHOT_INTERVAL_US: u64 = 20_000;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopCounters {
    pub sensor_messages: u64,
    pub iterations: u64,
    pub duplicate_samples: u64,
    pub out_of_order_samples: u64,
    pub refused_samples: u64,
    pub gps_messages: u64,
    pub truth_messages: u64,
    pub garbage: u64,
    pub mavlink1_refused: u64,
    pub foreign_plant: u64,
    pub wrong_system: u64,
    pub dropped_to_links: u64,
    /// Iterations that took longer than one sensor period of wall time.
    pub overruns: u64,
    pub sensor_timeouts: u64,
}

impl std::fmt::Display for LoopCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "  iterations         {} of {} HIL_SENSOR (duplicates {}, out of order {}, refused {}), overruns {}",
            self.iterations, self.sensor_messages, self.duplicate_samples, self.out_of_order_samples, self.refused_samples, self.overruns)?;
        writeln!(
            f,
            "  also received      HIL_GPS {}, HIL_STATE_QUATERNION {}",
            self.gps_messages, self.truth_messages
        )?;
        write!(f, "  refused            garbage {}, MAVLink 1 {}, second plant {}, wrong system id {}; sensor timeouts {}; dropped to links {}",
            self.garbage, self.mavlink1_refused, self.foreign_plant, self.wrong_system, self.sensor_timeouts, self.dropped_to_links)
    }
}

pub struct ControlLoop<T: Transport> {
    pub autopilot: Autopilot,
    pub transport: T,
    /// Where the plant is (UDP: the address we send to first; replies come from it).
    pub plant: SocketAddr,
    plant_identity: Option<(SocketAddr, u32)>,
    from_links: Receiver<ToControl>,
    to_links: Vec<SyncSender<ToLink>>,
    pub counters: LoopCounters,
    system_id: u8,
    sequence: u8,
    last_sensor_us: Option<u64>,
    last_sensor_wall: Option<Instant>,
    last_heartbeat: Option<Instant>,
    next_snapshot_us: u64,
    sensor_timeout: bool,
    truth_requested: bool,
    last_gps: Option<crate::estimation::GpsInput>,
    reported_ready: bool,
}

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
    pub fn new(
        autopilot: Autopilot,
        transport: T,
        plant: SocketAddr,
        system_id: u8,
        from_links: Receiver<ToControl>,
        to_links: Vec<SyncSender<ToLink>>,
    ) -> Self {
        Self {
            autopilot,
            transport,
            plant,
            plant_identity: None,
            from_links,
            to_links,
            counters: LoopCounters::default(),
            system_id,
            sequence: 0,
            last_sensor_us: None,
            last_sensor_wall: None,
            last_heartbeat: None,
            next_snapshot_us: 0,
            sensor_timeout: false,
            truth_requested: false,
            last_gps: None,
            reported_ready: false,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: 1,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = encode_v2(header, msg);
        let to = self.plant_identity.map(|(a, _)| a).unwrap_or(self.plant);
        self.transport.send_to(to, &bytes);
    }

    fn send_to_links(&mut self, m: ToLink) {
        for tx in &self.to_links {
            if let Err(TrySendError::Full(_)) = tx.try_send(m.clone()) {
                self.counters.dropped_to_links += 1;
            }
        }
    }

    fn say(&mut self, text: String) {
        let severity = severity_of(&text);
        self.send_to_links(ToLink::StatusText { severity, text });
    }

    /// Asks the plant for ground truth at the loop rate (as PX4 asks its simulator).
    fn request_truth(&mut self) {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 0,
            target_component: 0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation: 0,
            param1: 115.0,
            param2: if self.autopilot.uses_truth() {
                4000.0
            } else {
                0.0
            },
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
        });
        self.send(&msg);
    }

    fn handle_link_requests(&mut self) {
        while let Ok(m) = self.from_links.try_recv() {
            match m {
                ToControl::Command { request, reply } => {
                    let result = match self.autopilot.request(request) {
                        Outcome::Accepted => MavResult::MAV_RESULT_ACCEPTED,
                        Outcome::Denied(_) => MavResult::MAV_RESULT_DENIED,
                        Outcome::TemporarilyRejected(_) => {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        }
                    };
                    self.send_to_links(ToLink::Ack { reply, result });
                }
                ToControl::SetParam { name, value } => {
                    let was_truth = self.autopilot.uses_truth();
                    let index = crate::params::Params::index_of(&name).unwrap_or(0);
                    if let Err(e) = self.autopilot.set_param(&name, value) {
                        self.say(e.to_string());
                    }
                    let stored = self.autopilot.params.get_index(index).unwrap_or(0.0);
                    self.send_to_links(ToLink::ParamValue {
                        index,
                        value: stored,
                    });
                    if was_truth != self.autopilot.uses_truth() {
                        self.request_truth();
                    }
                }
            }
        }
    }

    fn snapshot(&self, time_us: u64) -> Snapshot {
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
        }
    }

    fn on_sensor(&mut self, s: &HIL_SENSOR_DATA) {
        self.counters.sensor_messages += 1;
        self.last_sensor_wall = Some(Instant::now());
        if self.sensor_timeout {
            self.sensor_timeout = false;
            self.say("Sensors back".into());
        }
        match self.last_sensor_us {
            // the plant resent the pending sample: answer it again, do not run twice
            Some(last) if s.time_usec == last => {
                self.counters.duplicate_samples += 1;
                let out = self.autopilot.last_output;
                self.send(&actuator_message(s.time_usec, &out));
                return;
            }
            Some(last) if s.time_usec < last => {
                self.counters.out_of_order_samples += 1;
                return;
            }
            _ => {}
        }
        let Some(imu) = imu_from_hil_sensor(s) else {
            self.counters.refused_samples += 1;
            return;
        };
        self.last_sensor_us = Some(s.time_usec);
        self.handle_link_requests();
        let started = Instant::now();
        let out = self.autopilot.on_imu(&imu);
        self.counters.iterations += 1;
        self.send(&actuator_message(s.time_usec, &out));
        if started.elapsed() > Duration::from_micros(4000) {
            self.counters.overruns += 1;
        }
        for text in std::mem::take(&mut self.autopilot.commander.messages) {
            self.say(text);
        }
        let ready = self.autopilot.status().ready();
        if ready != self.reported_ready {
            self.reported_ready = ready;
            if ready {
                self.say("Ready to arm".into());
            }
        }
        if s.time_usec >= self.next_snapshot_us
            || s.time_usec.saturating_add(10_000_000) < self.next_snapshot_us
        {
            self.next_snapshot_us = s.time_usec.saturating_add(SNAPSHOT_INTERVAL_US);
            let snap = self.snapshot(s.time_usec);
            self.send_to_links(ToLink::Snapshot(Box::new(snap)));
        }
    }

    /// Runs until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            if self
                .last_heartbeat
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
            {
                // the plant learns where we are from it, also after it restarts
                self.last_heartbeat = Some(Instant::now());
                let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                });
                self.send(&hb);
                if !self.truth_requested
                    || self.autopilot.uses_truth() && self.counters.truth_messages == 0
                {
                    self.truth_requested = true;
                    self.request_truth();
                }
                if let Some(t) = self.last_sensor_wall {
                    if t.elapsed() > SENSOR_TIMEOUT && !self.sensor_timeout {
                        self.sensor_timeout = true;
                        self.counters.sensor_timeouts += 1;
                        self.say("Sensor timeout: no HIL_SENSOR from the simulator".into());
                        let snap = self.snapshot(self.last_sensor_us.unwrap_or(0));
                        self.send_to_links(ToLink::Snapshot(Box::new(snap)));
                    }
                }
            }
            let Some((from, batch)) = self.transport.recv(Duration::from_millis(100)) else {
                self.handle_link_requests();
                continue;
            };
            if batch.garbage {
                self.counters.garbage += 1;
            }
            for d in batch.messages {
                if d.version == MavlinkVersion::V1 {
                    self.counters.mavlink1_refused += 1;
                    continue;
                }
                // the first plant to send sensors is ours; a second one is refused
                match self.plant_identity {
                    Some((addr, _)) if addr != from => {
                        self.counters.foreign_plant += 1;
                        continue;
                    }
                    Some((_, sys)) if sys != d.header.system_id => {
                        self.counters.wrong_system += 1;
                        continue;
                    }
                    None if matches!(d.message, MavMessage::HIL_SENSOR(_)) => {
                        self.plant_identity = Some((from, d.header.system_id));
                    }
                    _ => {}
                }
                match d.message {
                    MavMessage::HIL_SENSOR(s) => self.on_sensor(&s),
                    MavMessage::HIL_GPS(g) => {
                        self.counters.gps_messages += 1;
                        let gps = gps_from_hil_gps(&g);
                        self.last_gps = Some(gps);
                        self.autopilot.on_gps(&gps);
                    }
                    MavMessage::HIL_STATE_QUATERNION(s) => {
                        self.counters.truth_messages += 1;
                        if let Some(t) = truth_from_hil_state(&s) {
                            self.autopilot.on_truth(&t);
                        }
                    }
                    _ => {}
                }
            }
        }
    }
}
