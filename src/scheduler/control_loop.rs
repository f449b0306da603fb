//! The loop itself: HIL messages from the plant, one autopilot iteration per HIL_SENSOR
//! answered with HIL_ACTUATOR_CONTROLS, the heartbeat and truth requests to the plant.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc::UnboundedSender, watch};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion};

use super::hold::SimHold;
use super::snapshot::{SnapshotKey, WokenWith};
use super::{DataLinkClock, LoopCounters};
use crate::autopilot::Autopilot;
use crate::commander::{FlightMode, LandedState};
use crate::link::codec::frame_v2;
use crate::link::gcs::{Reply, ToControl, ToLink};
use crate::link::hil::{
    actuator_message, gps_from_hil_gps, imu_from_hil_sensor, truth_from_hil_state,
    truth_from_odometry,
};
use crate::link::telemetry::{Snapshot, StreamDemand};
use crate::link::transport::Transport;

/// Wall-clock silence of the plant after which the sensors count as lost.
const SENSOR_TIMEOUT: Duration = Duration::from_secs(1);

/// The control loop's ends of the channels to the ground-station links.
pub struct LoopLinks {
    /// Requests from every link (bounded).
    pub from_links: Receiver<ToControl>,
    /// Replies to each link (lossless).
    pub to_links: Vec<UnboundedSender<ToLink>>,
    /// The latest state, for all links.
    pub telemetry: watch::Sender<Snapshot>,
}

/// The control loop over the simulator link `T`: the autopilot, the plant it flies, its ends
/// of the links' channels and what it remembers between samples.
pub struct ControlLoop<T: Transport> {
    pub autopilot: Autopilot,
    pub transport: T,
    /// Where the plant is (UDP: the address we send to first; replies come from it).
    pub plant: SocketAddr,
    pub(super) plant_identity: Option<(SocketAddr, u32)>,
    pub(super) from_links: Receiver<ToControl>,
    pub(super) to_links: Vec<UnboundedSender<ToLink>>,
    pub(super) telemetry: watch::Sender<Snapshot>,
    /// The loop period the autopilot is designed for, s (kept for a new simulation).
    pub(super) loop_dt: f64,
    pub counters: LoopCounters,
    pub(super) system_id: u8,
    pub(super) sequence: u8,
    pub(super) last_sensor_us: Option<u64>,
    pub(super) last_sensor_wall: Option<Instant>,
    pub(super) last_heartbeat: Option<Instant>,
    pub(super) next_snapshot_us: u64,
    /// When the last snapshot went out, and the state it showed.
    pub(super) last_snapshot: Option<(Instant, SnapshotKey)>,
    /// When the links' streams are next due (they are woken only then or for a change).
    pub(super) demand: StreamDemand,
    /// What else the links show at once that the last snapshot that woke them had.
    pub(super) woken_with: Option<WokenWith>,
    pub(super) sensor_timeout: bool,
    pub(super) truth_requested: bool,
    pub(super) last_gps: Option<crate::estimation::GpsInput>,
    pub(super) ready_announced: bool,
    pub(super) last_ready_us: u64,
    pub(super) backwards_run: u32,
    /// What the log last said of the vehicle: its mode and landed state (arming is the
    /// commander's own event).
    pub(super) logged_state: Option<(FlightMode, LandedState)>,
    pub(super) datalink: DataLinkClock,
    /// Hold the simulation after the first answered sample until KES_CMD_SIM_HOLD releases it.
    pub start_held: bool,
    /// KES_CMD_SIM_HOLD is obeyed (--start-held or --allow-sim-hold); otherwise DENIED: any
    /// process on the host could freeze the simulation.
    pub may_hold: bool,
    /// When a denied hold was last said (a flood of them says it once in a while).
    pub(super) hold_denied_said: Option<Instant>,
    pub(super) hold: SimHold<Reply>,
    /// The held sample, run on release.
    pub(super) held: Option<HIL_SENSOR_DATA>,
    /// The plant's messages after the held sample, handled after it on release (in order).
    pub(super) deferred: Vec<MavMessage>,
    /// The stamps of the last HIL_GPS, HIL_STATE_QUATERNION and ODOMETRY handled.
    pub(super) last_stamps: [Option<u64>; 3],
}

/// Plant messages kept while held at most (a lockstep plant sends one period's: 2-4).
const DEFERRED_LIMIT: usize = 64;
/// How often the loop looks at the links' requests while held.
const HELD_POLL: Duration = Duration::from_millis(2);

impl<T: Transport> ControlLoop<T> {
    pub fn new(
        autopilot: Autopilot,
        transport: T,
        plant: SocketAddr,
        system_id: u8,
        links: LoopLinks,
        loop_dt: f64,
    ) -> Self {
        let LoopLinks {
            from_links,
            to_links,
            telemetry,
        } = links;
        let demand = telemetry.borrow().demand.clone();
        Self {
            autopilot,
            transport,
            plant,
            plant_identity: None,
            from_links,
            to_links,
            telemetry,
            loop_dt,
            counters: LoopCounters::default(),
            system_id,
            sequence: 0,
            last_sensor_us: None,
            last_sensor_wall: None,
            last_heartbeat: None,
            next_snapshot_us: 0,
            last_snapshot: None,
            demand,
            woken_with: None,
            sensor_timeout: false,
            truth_requested: false,
            last_gps: None,
            ready_announced: false,
            last_ready_us: 0,
            backwards_run: 0,
            logged_state: None,
            datalink: DataLinkClock::default(),
            start_held: false,
            may_hold: false,
            hold_denied_said: None,
            hold: SimHold::default(),
            held: None,
            deferred: Vec::new(),
            last_stamps: [None; 3],
        }
    }

    pub(super) fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: 1,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let frame = frame_v2(header, msg);
        let to = self.plant_identity.map(|(a, _)| a).unwrap_or(self.plant);
        self.transport.send_to(to, frame.raw_bytes());
    }

    pub(super) fn send_to_links(&mut self, m: ToLink) {
        for tx in &self.to_links {
            if tx.send(m.clone()).is_err() {
                self.counters.links_gone += 1;
            }
        }
    }

    /// Simulated time of the last sample, s.
    pub(super) fn sim_s(&self) -> f64 {
        self.last_sensor_us.unwrap_or(0) as f64 * 1e-6
    }

    /// Asks the plant for ground truth at the loop rate (as PX4 asks its simulator): the
    /// HIL_STATE_QUATERNION it anchors on (and falls back to), and the float ODOMETRY it flies on.
    pub(super) fn request_truth(&mut self) {
        for id in [115.0, 331.0] {
            let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system: 0,
                target_component: 0,
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                confirmation: 0,
                param1: id,
                // -1 stops the stream (0 would mean "the default rate")
                param2: if self.autopilot.uses_truth() {
                    4000.0
                } else {
                    -1.0
                },
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
            });
            self.send(&msg);
        }
    }

    pub(super) fn on_sensor(&mut self, s: &HIL_SENSOR_DATA) {
        self.counters.sensor_messages += 1;
        self.detect_clock_restart(s.time_usec);
        self.last_sensor_wall = Some(Instant::now());
        if self.sensor_timeout {
            self.sensor_timeout = false;
            self.say("Sensors back".into());
        }
        match self.last_sensor_us {
            // the plant resent the pending sample: answer it again, do not run twice
            Some(last) if s.time_usec == last => {
                self.counters.duplicate_samples += 1;
                if self.held.is_some() {
                    // held: the plant is to wait for it
                    self.counters.held_resends += 1;
                    return;
                }
                let out = self.autopilot.last_output;
                self.send(&actuator_message(s.time_usec, &out));
                return;
            }
            Some(last) if s.time_usec < last => {
                self.counters.out_of_order_samples += 1;
                log::debug!("HIL_SENSOR at {} µs after {last} µs: refused", s.time_usec);
                return;
            }
            _ => {}
        }
        let Some(imu) = imu_from_hil_sensor(s) else {
            self.counters.refused_samples += 1;
            return;
        };
        self.last_sensor_us = Some(s.time_usec);
        if std::mem::take(&mut self.start_held) {
            self.hold.hold_next();
        }
        let c = &self.autopilot.commander;
        let (disarmed, complete) = (!c.armed, c.mission_status().state == 5);
        if let Some(waiters) = self.hold.hold_here(s.time_usec, disarmed, complete) {
            self.held = Some(s.clone());
            self.counters.holds += 1;
            log::info!("[{:9.3} s] simulation held", self.sim_s());
            let snap = self.snapshot(s.time_usec);
            self.telemetry.send_replace(snap);
            for w in waiters {
                self.hold_ack(w, MavResult::MAV_RESULT_ACCEPTED, Some(s.time_usec));
            }
            return;
        }
        self.step(s, &imu);
    }

    /// A message stamped as the last one of its kind: a resend, not to be handled again.
    fn resent(&mut self, kind: usize, time_us: u64) -> bool {
        if self.last_stamps[kind] == Some(time_us) {
            self.counters.resent_messages += 1;
            return true;
        }
        self.last_stamps[kind] = Some(time_us);
        false
    }

    /// A message from our plant. While a sample is held, what follows it waits for it: kept in
    /// order (each once: the plant resends a sample's messages together) and handled on release.
    pub(super) fn on_plant_message(&mut self, m: MavMessage) {
        if let Some(p) = self.held.as_ref().map(|h| h.time_usec) {
            match &m {
                // its resend, an older sample (refused) or a new simulation
                MavMessage::HIL_SENSOR(s) if s.time_usec <= p => {
                    self.on_sensor(s);
                    return;
                }
                _ if self.deferred.contains(&m) || self.deferred.len() >= DEFERRED_LIMIT => {
                    self.counters.deferred_dropped += 1;
                    return;
                }
                _ => {
                    self.counters.deferred += 1;
                    self.deferred.push(m);
                    return;
                }
            }
        }
        match m {
            MavMessage::HIL_SENSOR(s) => self.on_sensor(&s),
            MavMessage::HIL_GPS(g) => {
                self.counters.gps_messages += 1;
                if self.resent(0, g.time_usec) {
                    return;
                }
                let gps = gps_from_hil_gps(&g);
                self.last_gps = Some(gps);
                self.autopilot.on_gps(&gps);
            }
            MavMessage::HIL_STATE_QUATERNION(s) => {
                self.counters.truth_messages += 1;
                if self.resent(1, s.time_usec) {
                    return;
                }
                if let Some(t) = truth_from_hil_state(&s) {
                    self.autopilot.on_hil_state(s.time_usec, &t);
                }
            }
            MavMessage::ODOMETRY(o) => {
                self.counters.odometry_messages += 1;
                if self.resent(2, o.time_usec) {
                    return;
                }
                if let Some(t) = truth_from_odometry(&o) {
                    self.autopilot.on_odometry(&t);
                }
            }
            _ => {}
        }
    }

    /// One iteration on sample `s`: the links' requests, the autopilot, the answer, the events.
    pub(super) fn step(&mut self, s: &HIL_SENSOR_DATA, imu: &crate::estimation::ImuInput) {
        self.handle_link_requests();
        let started = Instant::now();
        let out = self.autopilot.on_imu(imu);
        self.counters.iterations += 1;
        self.send(&actuator_message(s.time_usec, &out));
        if started.elapsed() > Duration::from_micros(4000) {
            self.counters.overruns += 1;
        }
        for text in std::mem::take(&mut self.autopilot.commander.messages) {
            self.say(text);
        }
        for seq in std::mem::take(&mut self.autopilot.commander.mission.reached) {
            self.send_to_links(ToLink::MissionReached { seq });
        }
        self.log_state_changes();
        let ready = self.announce_readiness(s.time_usec);
        self.snapshot_if_due(s.time_usec, ready);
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
                    || self.autopilot.uses_truth()
                        && (self.counters.truth_messages == 0
                            || self.counters.odometry_messages == 0)
                {
                    self.truth_requested = true;
                    self.request_truth();
                }
                if let Some(t) = self.last_sensor_wall.filter(|_| self.held.is_none()) {
                    if t.elapsed() > SENSOR_TIMEOUT && !self.sensor_timeout {
                        self.sensor_timeout = true;
                        self.counters.sensor_timeouts += 1;
                        self.say("Sensor timeout: no HIL_SENSOR from the simulator".into());
                        let snap = self.snapshot(self.last_sensor_us.unwrap_or(0));
                        self.telemetry.send_replace(snap);
                    }
                }
            }
            // held: the links' requests at once (they are what the hold waits for)
            let wait = if self.held.is_some() {
                HELD_POLL
            } else {
                Duration::from_millis(100)
            };
            let Some((from, mut batch)) = self.transport.recv(wait) else {
                self.handle_link_requests();
                self.resume_if_released();
                continue;
            };
            if batch.garbage {
                self.counters.garbage += 1;
            }
            let mut messages = std::mem::take(&mut batch.messages);
            for d in messages.drain(..) {
                if d.version == MavlinkVersion::V1 {
                    self.counters.mavlink1_refused += 1;
                    continue;
                }
                let is_sensor = matches!(d.message, MavMessage::HIL_SENSOR(_));
                if !self.sent_by_our_plant(from, d.header.system_id, is_sensor) {
                    continue;
                }
                self.on_plant_message(d.message);
            }
            // its buffer serves the next datagram
            crate::link::codec::recycle(messages);
            if self.held.is_some() {
                self.handle_link_requests();
            }
            self.resume_if_released();
        }
    }
}
