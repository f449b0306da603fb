//! The control loop's thread: takes HIL messages from the plant, runs one autopilot iteration per
//! HIL_SENSOR, answers it with HIL_ACTUATOR_CONTROLS, and trades channels with the ground-station
//! links: their requests in a bounded queue, replies out on a lossless one, telemetry out as the
//! latest snapshot. Events (arming, modes, landings, failsafes, plant restarts) go to the log with
//! simulated time and once each as a STATUSTEXT. Plumbing only: the math is in `autopilot`.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc::UnboundedSender, watch};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion};

use crate::autopilot::Autopilot;
use crate::commander::{FlightMode, LandedState, Outcome};
use crate::link::codec::encode_v2;
use crate::link::gcs::{ToControl, ToLink};
use crate::link::hil::{
    actuator_message, gps_from_hil_gps, imu_from_hil_sensor, truth_from_hil_state,
    truth_from_odometry,
};
use crate::link::telemetry::Snapshot;
use crate::link::transport::Transport;

/// Wall-clock silence of the plant after which the sensors count as lost.
const SENSOR_TIMEOUT: Duration = Duration::from_secs(1);
/// Snapshots for the links, in simulated time, µs.
const SNAPSHOT_INTERVAL_US: u64 = 20_000;
/// A sample this far before the last one is a new simulation, not a reordered datagram, µs.
const RESTART_JUMP_US: u64 = 500_000;
/// So many samples in a row before the last one are a new simulation too.
const RESTART_RUN: u32 = 3;
/// Not ready to arm this long (simulated) before "Ready to arm" may be said again, µs.
const READY_HYSTERESIS_US: u64 = 3_000_000;

/// The data-link-loss clock: when a ground station's HEARTBEAT was last heard, in simulated
/// and wall time. Lost when both clocks say it has been silent for the timeout (a GCS beats on
/// the wall clock; at `--speed max` one second of wall time is many simulated seconds, and a
/// stopped simulation must not lose its link either), and only after a first one. Pure: the
/// clocks come in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DataLinkClock {
    heard: Option<(u64, Instant)>,
    pub lost: bool,
}

impl DataLinkClock {
    pub fn heard(&mut self, sim_us: u64, wall: Instant) {
        self.heard = Some((sim_us, wall));
    }

    /// The new state when it changed: Some(true) lost, Some(false) regained.
    pub fn check(&mut self, sim_us: u64, wall: Instant, timeout_s: f64) -> Option<bool> {
        let lost = match self.heard {
            None => false,
            Some((sim, w)) => {
                let sim_silent = sim_us.saturating_sub(sim) as f64 * 1e-6 >= timeout_s;
                let wall_silent = wall.saturating_duration_since(w).as_secs_f64() >= timeout_s;
                sim_silent && wall_silent
            }
        };
        (lost != self.lost).then(|| {
            self.lost = lost;
            lost
        })
    }
}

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
        write!(f, "  events             sensor timeouts {}, plant restarts {}; replies to stopped links {}",
            self.sensor_timeouts, self.plant_restarts, self.links_gone)
    }
}

/// The control loop's ends of the channels to the ground-station links.
pub struct LoopLinks {
    /// Requests from every link (bounded).
    pub from_links: Receiver<ToControl>,
    /// Replies to each link (lossless).
    pub to_links: Vec<UnboundedSender<ToLink>>,
    /// The latest state, for all links.
    pub telemetry: watch::Sender<Snapshot>,
}

pub struct ControlLoop<T: Transport> {
    pub autopilot: Autopilot,
    pub transport: T,
    /// Where the plant is (UDP: the address we send to first; replies come from it).
    pub plant: SocketAddr,
    plant_identity: Option<(SocketAddr, u32)>,
    from_links: Receiver<ToControl>,
    to_links: Vec<UnboundedSender<ToLink>>,
    telemetry: watch::Sender<Snapshot>,
    /// The loop period the autopilot is designed for, s (kept for a new simulation).
    loop_dt: f64,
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
    ready_announced: bool,
    last_ready_us: u64,
    backwards_run: u32,
    /// What the log last said of the vehicle: its mode and landed state (arming is the
    /// commander's own event).
    logged_state: Option<(FlightMode, LandedState)>,
    datalink: DataLinkClock,
    /// Hold the simulation after the first answered sample until KES_CMD_SIM_HOLD releases it.
    pub start_held: bool,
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
        links: LoopLinks,
        loop_dt: f64,
    ) -> Self {
        let LoopLinks {
            from_links,
            to_links,
            telemetry,
        } = links;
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
            sensor_timeout: false,
            truth_requested: false,
            last_gps: None,
            ready_announced: false,
            last_ready_us: 0,
            backwards_run: 0,
            logged_state: None,
            datalink: DataLinkClock::default(),
            start_held: false,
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
            if tx.send(m.clone()).is_err() {
                self.counters.links_gone += 1;
            }
        }
    }

    /// Simulated time of the last sample, s.
    fn sim_s(&self) -> f64 {
        self.last_sensor_us.unwrap_or(0) as f64 * 1e-6
    }

    /// An event: one line in the log with simulated time, one STATUSTEXT.
    fn say(&mut self, text: String) {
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
    fn log_state_changes(&mut self) {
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
    fn announce_readiness(&mut self, time_us: u64) {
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
    }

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
        self.truth_requested = false;
        self.last_gps = None;
        self.ready_announced = false;
        self.last_ready_us = 0;
        self.backwards_run = 0;
        // the fresh autopilot has its link; the clock starts again with the next heartbeat
        self.datalink = DataLinkClock::default();
    }

    /// Tells the autopilot when the ground stations' heartbeats stop or come back.
    fn check_datalink(&mut self) {
        let timeout = self.autopilot.params.get("COM_DL_LOSS_T") as f64;
        let sim_us = self.last_sensor_us.unwrap_or(0);
        if let Some(lost) = self.datalink.check(sim_us, Instant::now(), timeout) {
            log::info!(
                "[{:9.3} s] ground-station data link {}",
                self.sim_s(),
                if lost { "lost" } else { "regained" }
            );
            self.autopilot.set_datalink_lost(lost);
        }
    }

    /// Asks the plant for ground truth at the loop rate (as PX4 asks its simulator): the
    /// HIL_STATE_QUATERNION it anchors on (and falls back to), and the float ODOMETRY it flies on.
    fn request_truth(&mut self) {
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
                        self.send_to_links(ToLink::Ack { reply, result });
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
                        });
                    }
                    self.send_to_links(ToLink::Ack { reply, result });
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
        self.check_datalink();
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
            terminated: c.termination.is_some(),
            battery: ap.battery(),
            mission: c.mission_status(),
        }
    }

    fn on_sensor(&mut self, s: &HIL_SENSOR_DATA) {
        self.counters.sensor_messages += 1;
        if let Some(last) = self.last_sensor_us {
            if s.time_usec < last {
                self.backwards_run += 1;
                if last - s.time_usec > RESTART_JUMP_US || self.backwards_run >= RESTART_RUN {
                    self.new_simulation(format!(
                        "clock went back from {:.3} s to {:.3} s",
                        last as f64 * 1e-6,
                        s.time_usec as f64 * 1e-6
                    ));
                }
            } else {
                self.backwards_run = 0;
            }
        }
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
        for seq in std::mem::take(&mut self.autopilot.commander.mission.reached) {
            self.send_to_links(ToLink::MissionReached { seq });
        }
        self.log_state_changes();
        self.announce_readiness(s.time_usec);
        if s.time_usec >= self.next_snapshot_us {
            self.next_snapshot_us = s.time_usec.saturating_add(SNAPSHOT_INTERVAL_US);
            let snap = self.snapshot(s.time_usec);
            self.telemetry.send_replace(snap);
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
                    || self.autopilot.uses_truth()
                        && (self.counters.truth_messages == 0
                            || self.counters.odometry_messages == 0)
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
                        self.telemetry.send_replace(snap);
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
                // the first plant to send sensors is ours; a second one is refused while ours
                // talks, and taken as a new simulation once ours has fallen silent
                let is_sensor = matches!(d.message, MavMessage::HIL_SENSOR(_));
                match self.plant_identity {
                    Some((addr, sys))
                        if (addr != from || sys != d.header.system_id)
                            && self.sensor_timeout
                            && is_sensor =>
                    {
                        self.plant_identity = Some((from, d.header.system_id));
                        self.new_simulation(format!("a new simulator at {from}"));
                    }
                    Some((addr, _)) if addr != from => {
                        self.counters.foreign_plant += 1;
                        log::debug!("HIL message from {from}, not our plant: refused");
                        continue;
                    }
                    Some((_, sys)) if sys != d.header.system_id => {
                        self.counters.wrong_system += 1;
                        log::debug!("HIL message from system {}: refused", d.header.system_id);
                        continue;
                    }
                    None if is_sensor => {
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
                            self.autopilot.on_hil_state(s.time_usec, &t);
                        }
                    }
                    MavMessage::ODOMETRY(o) => {
                        self.counters.odometry_messages += 1;
                        if let Some(t) = truth_from_odometry(&o) {
                            self.autopilot.on_odometry(&t);
                        }
                    }
                    _ => {}
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_data_link_is_lost_only_when_both_clocks_say_so_and_after_a_first_heartbeat() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut c = DataLinkClock::default();
        // never heard: never lost
        assert_eq!(c.check(100_000_000, t0 + 100 * s, 10.0), None);
        c.heard(0, t0);
        // at --speed max: 60 simulated seconds in one wall second
        assert_eq!(c.check(60_000_000, t0 + s, 10.0), None);
        // a stopped simulation: 60 wall seconds, 5 simulated
        assert_eq!(c.check(5_000_000, t0 + 60 * s, 10.0), None);
        assert_eq!(c.check(15_000_000, t0 + 60 * s, 10.0), Some(true));
        assert!(c.lost);
        c.heard(15_000_000, t0 + 61 * s);
        assert_eq!(c.check(15_000_000, t0 + 61 * s, 10.0), Some(false));
        assert_eq!(c.check(24_000_000, t0 + 71 * s, 10.0), None);
        assert_eq!(c.check(25_000_000, t0 + 71 * s, 10.0), Some(true));
    }
}
