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
use crate::link::codec::frame_v2;
use crate::link::gcs::commands::{SimHoldRequest, HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE};
use crate::link::gcs::{Reply, ToControl, ToLink};
use crate::link::hil::{
    actuator_message, gps_from_hil_gps, imu_from_hil_sensor, truth_from_hil_state,
    truth_from_odometry,
};
use crate::link::telemetry::{Snapshot, StreamDemand};
use crate::link::transport::Transport;

/// Wall-clock silence of the plant after which the sensors count as lost.
const SENSOR_TIMEOUT: Duration = Duration::from_secs(1);
/// Snapshots for the links, in simulated time, µs.
const SNAPSHOT_INTERVAL_US: u64 = 20_000;
/// ...and at most one per this much wall time unless the vehicle's state changed: at
/// `--speed max` 20 ms simulated is ~0.1 ms of wall time, and each snapshot wakes the links
/// thread, whose streams send at most a few hundred messages a wall second anyway.
const SNAPSHOT_MIN_WALL: Duration = Duration::from_millis(2);
/// A sample this far before the last one is a new simulation, not a reordered datagram, µs.
const RESTART_JUMP_US: u64 = 500_000;
/// So many samples in a row before the last one are a new simulation too.
const RESTART_RUN: u32 = 3;
/// Not ready to arm this long (simulated) before "Ready to arm" may be said again, µs.
const READY_HYSTERESIS_US: u64 = 3_000_000;

/// Armed, mode, landed state, terminated, mission status, ready to arm.
type SnapshotKey = (
    bool,
    u32,
    LandedState,
    bool,
    crate::commander::mission::MissionStatus,
    bool,
);

/// Home, the battery warning and the sensor timeout: the links show a change of these at once
/// (beside the key's), so a snapshot that changes one wakes them.
type WokenWith = (
    Option<(nalgebra::Vector3<f64>, crate::model::geodesy::GeoPoint)>,
    crate::autopilot::battery::BatteryWarning,
    bool,
);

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

/// KES_CMD_SIM_HOLD's hold of the simulation, decided per sample. The loop holds a sample by
/// not answering it: a lockstep plant waits for the answer, so simulated time stops there, and
/// whatever a ground station does meanwhile applies at exactly that sample. Pure: the samples'
/// stamps and the vehicle's state come in; `W` is who waits for a hold to be reached.
#[derive(Clone, Debug, PartialEq)]
pub struct SimHold<W> {
    /// Hold at the first sample stamped at or after this, µs.
    target: Option<u64>,
    /// Or at the first sample at which one of these (`HOLD_ON_*`) holds.
    events: u32,
    /// Held at the sample with this stamp (it is pending, unanswered).
    held_at: Option<u64>,
    /// The request last reached: a retransmission of it is answered, not held again.
    reached: Option<SimHoldRequest>,
    /// Who waits for the hold in progress (ACCEPTED when it is reached).
    waiters: Vec<W>,
    /// The first sample of a simulation is never held: the plant leaves its boot on its answer.
    started: bool,
}

impl<W> Default for SimHold<W> {
    fn default() -> Self {
        Self {
            target: None,
            events: 0,
            held_at: None,
            reached: None,
            waiters: Vec::new(),
            started: false,
        }
    }
}

/// Waiters of one hold kept at most (each retry of a hold in progress is owed its ACK).
const HOLD_WAITERS: usize = 8;

/// What a KES_CMD_SIM_HOLD request was answered.
#[derive(Debug, PartialEq)]
pub struct HoldAnswer<W> {
    /// The ACK now: ACCEPTED (released, or held already), IN_PROGRESS (ACCEPTED follows when the
    /// hold is reached), DENIED (too many waiters).
    pub result: MavResult,
    /// Waiters of a hold this request replaced or released: answered CANCELLED.
    pub cancelled: Vec<W>,
    /// The held sample is to run now.
    pub resume: bool,
}

impl<W> SimHold<W> {
    /// The stamp of the held sample.
    pub fn held_at(&self) -> Option<u64> {
        self.held_at
    }

    /// --start-held: hold at the next sample (unless a request said otherwise already).
    pub fn hold_next(&mut self) {
        if self.target.is_none() && self.events == 0 {
            self.target = Some(0);
        }
    }

    pub fn request(&mut self, r: SimHoldRequest, retry: bool, who: W) -> HoldAnswer<W> {
        let mut answer = HoldAnswer {
            result: MavResult::MAV_RESULT_ACCEPTED,
            cancelled: Vec::new(),
            resume: false,
        };
        let SimHoldRequest::Hold { at_us, events } = r else {
            answer.cancelled = std::mem::take(&mut self.waiters);
            (self.target, self.events) = (None, 0);
            answer.resume = self.held_at.take().is_some();
            return answer;
        };
        if retry && self.reached == Some(r) {
            // its hold was reached (and may have been released since): not a second one
            return answer;
        }
        match self.held_at {
            // held there already
            Some(p) if at_us <= p => return answer,
            Some(_) => {
                self.held_at = None;
                answer.resume = true;
            }
            None => {}
        }
        if retry && self.target == Some(at_us) && self.events == events {
            // a retransmission while the hold is in progress
            if self.waiters.len() >= HOLD_WAITERS {
                answer.result = MavResult::MAV_RESULT_DENIED;
                return answer;
            }
        } else {
            answer.cancelled = std::mem::take(&mut self.waiters);
            (self.target, self.events) = (Some(at_us), events);
        }
        self.waiters.push(who);
        answer.result = MavResult::MAV_RESULT_IN_PROGRESS;
        answer
    }

    /// A new sample stamped `t_us`, with the vehicle as the last step left it: Some(the waiters
    /// to answer ACCEPTED) when the loop is to hold it.
    pub fn hold_here(
        &mut self,
        t_us: u64,
        disarmed: bool,
        mission_complete: bool,
    ) -> Option<Vec<W>> {
        if !std::mem::replace(&mut self.started, true) || self.held_at.is_some() {
            return None;
        }
        let due = self.target.is_some_and(|t| t_us >= t)
            || self.events & HOLD_ON_DISARMED != 0 && disarmed
            || self.events & HOLD_ON_MISSION_COMPLETE != 0 && mission_complete;
        if !due {
            return None;
        }
        self.held_at = Some(t_us);
        self.reached = self.target.map(|at_us| SimHoldRequest::Hold {
            at_us,
            events: self.events,
        });
        (self.target, self.events) = (None, 0);
        Some(std::mem::take(&mut self.waiters))
    }

    /// A new simulation: the held sample is void, and a hold in progress is cancelled (its
    /// time is the old simulation's); returns its waiters.
    pub fn restarted(&mut self) -> Vec<W> {
        let waiters = std::mem::take(&mut self.waiters);
        *self = Self::default();
        waiters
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
    /// KES_CMD_SIM_HOLD: holds reached; the plant's resends of a held sample (not answered);
    /// its other messages kept for after the held sample (resent ones dropped, and beyond
    /// the bound).
    pub holds: u64,
    pub held_resends: u64,
    pub deferred: u64,
    pub deferred_dropped: u64,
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
        write!(f, "  simulation holds   {} (resends of a held sample {}; messages kept for after it {}, dropped {}); resent messages not handled twice {}",
            self.holds, self.held_resends, self.deferred, self.deferred_dropped, self.resent_messages)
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
    /// When the last snapshot went out, and the state it showed.
    last_snapshot: Option<(Instant, SnapshotKey)>,
    /// When the links' streams are next due (they are woken only then or for a change).
    demand: StreamDemand,
    /// What else the links show at once that the last snapshot that woke them had.
    woken_with: Option<WokenWith>,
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
    hold: SimHold<Reply>,
    /// The held sample, run on release.
    held: Option<HIL_SENSOR_DATA>,
    /// The plant's messages after the held sample, handled after it on release (in order).
    deferred: Vec<MavMessage>,
    /// The stamps of the last HIL_GPS, HIL_STATE_QUATERNION and ODOMETRY handled.
    last_stamps: [Option<u64>; 3],
}

/// Plant messages kept while held at most (a lockstep plant sends one period's: 2-4).
const DEFERRED_LIMIT: usize = 64;
/// How often the loop looks at the links' requests while held.
const HELD_POLL: Duration = Duration::from_millis(2);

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
            hold: SimHold::default(),
            held: None,
            deferred: Vec::new(),
            last_stamps: [None; 3],
        }
    }

    fn send(&mut self, msg: &MavMessage) {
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
    /// Returns whether the checks pass.
    fn announce_readiness(&mut self, time_us: u64) -> bool {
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
        self.last_snapshot = None;
        // the links' due times are the old simulation's: wake them with the first snapshot
        self.woken_with = None;
        self.truth_requested = false;
        self.last_gps = None;
        self.ready_announced = false;
        self.last_ready_us = 0;
        self.backwards_run = 0;
        // the fresh autopilot has its link; the clock starts again with the next heartbeat
        self.datalink = DataLinkClock::default();
        self.last_stamps = [None; 3];
        if self.held.take().is_some() {
            log::info!("simulation hold ended: its sample belonged to the old simulation");
        }
        self.deferred.clear();
        for reply in self.hold.restarted() {
            self.hold_ack(reply, MavResult::MAV_RESULT_CANCELLED, None);
        }
    }

    /// A KES_CMD_SIM_HOLD answer; `at_us` the held sample's stamp (result_param2, in ms).
    fn hold_ack(&mut self, reply: Reply, result: MavResult, at_us: Option<u64>) {
        let result_param2 = at_us.map_or(0, |t| (t / 1000).min(i32::MAX as u64) as i32);
        self.send_to_links(ToLink::Ack {
            reply,
            result,
            result_param2,
        });
    }

    fn on_sim_hold(&mut self, request: SimHoldRequest, retry: bool, reply: Reply) {
        if request == SimHoldRequest::Release {
            // a release before the first sample cancels --start-held too
            self.start_held = false;
        }
        let answer = self.hold.request(request, retry, reply);
        for r in answer.cancelled {
            self.hold_ack(r, MavResult::MAV_RESULT_CANCELLED, None);
        }
        let at = self.hold.held_at();
        self.hold_ack(reply, answer.result, at);
        if answer.resume {
            log::info!("[{:9.3} s] simulation released", self.sim_s());
        }
    }

    /// Tells the autopilot when the ground stations' heartbeats stop or come back.
    fn check_datalink(&mut self) {
        let timeout = self.autopilot.datalink_timeout();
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
            demand: self.demand.clone(),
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

    /// Runs the held sample once the hold is released, then what the plant sent after it.
    fn resume_if_released(&mut self) {
        if self.hold.held_at().is_some() {
            return;
        }
        let Some(s) = self.held.take() else {
            return;
        };
        // the plant waited on us: its silence was ours
        self.last_sensor_wall = Some(Instant::now());
        if let Some(imu) = imu_from_hil_sensor(&s) {
            self.step(&s, &imu);
        }
        for m in std::mem::take(&mut self.deferred) {
            self.on_plant_message(m);
        }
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
    fn on_plant_message(&mut self, m: MavMessage) {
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
    fn step(&mut self, s: &HIL_SENSOR_DATA, imu: &crate::estimation::ImuInput) {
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
        if s.time_usec >= self.next_snapshot_us {
            let key = self.snapshot_key(ready);
            let now = Instant::now();
            let changed = self.last_snapshot.is_none_or(|(_, k)| k != key);
            let due = changed
                || self
                    .last_snapshot
                    .is_some_and(|(t, _)| now.duration_since(t) >= SNAPSHOT_MIN_WALL);
            if due {
                self.next_snapshot_us = s.time_usec.saturating_add(SNAPSHOT_INTERVAL_US);
                self.last_snapshot = Some((now, key));
                let snap = self.snapshot(s.time_usec);
                self.publish(snap, changed);
            }
        }
    }

    /// The new snapshot for the links: it wakes them when the state they show changed or a
    /// stream of theirs is due; otherwise it only replaces the one they read when they wake.
    fn publish(&mut self, snap: Snapshot, changed: bool) {
        let with = (snap.home, snap.battery.warning, snap.sensor_timeout);
        let wake = changed
            || self.woken_with != Some(with)
            || self.demand.earliest().is_none_or(|t| snap.time_us >= t);
        if wake {
            self.woken_with = Some(with);
        }
        self.telemetry.send_if_modified(|v| {
            *v = snap;
            wake
        });
    }

    /// What a ground station must see change at once, however fast the simulation runs.
    fn snapshot_key(&self, ready: bool) -> SnapshotKey {
        let c = &self.autopilot.commander;
        (
            c.armed,
            c.mode.custom_mode(),
            c.landed_state(),
            c.termination.is_some(),
            c.mission_status(),
            ready,
        )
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

#[cfg(test)]
mod tests {
    use super::*;

    const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;
    const IN_PROGRESS: MavResult = MavResult::MAV_RESULT_IN_PROGRESS;

    fn at(ms: u64) -> SimHoldRequest {
        SimHoldRequest::Hold {
            at_us: ms * 1000,
            events: 0,
        }
    }

    #[test]
    fn a_hold_is_reached_at_the_first_sample_at_or_after_its_time_and_released() {
        let mut h = SimHold::<u32>::default();
        // asked before the first sample, which is answered all the same (the plant's boot)
        let a = h.request(at(0), false, 1);
        assert_eq!((a.result, a.resume), (IN_PROGRESS, false));
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.hold_here(8000, true, false), Some(vec![1]));
        assert_eq!(h.held_at(), Some(8000));
        // held there: a hold at an earlier time is held already
        let a = h.request(at(5), false, 2);
        assert_eq!((a.result, a.resume), (ACCEPTED, false));
        // further: the held sample runs, the next hold is in progress
        let a = h.request(at(20), false, 3);
        assert_eq!((a.result, a.resume), (IN_PROGRESS, true));
        assert_eq!(h.held_at(), None);
        for t in [8000, 12000, 16000] {
            assert_eq!(h.hold_here(t, true, false), None);
        }
        assert_eq!(h.hold_here(20000, true, false), Some(vec![3]));
        // a time already past: the next sample
        let a = h.request(SimHoldRequest::Release, false, 4);
        assert_eq!((a.result, a.resume), (ACCEPTED, true));
        assert_eq!(h.hold_here(20000, true, false), None);
        assert_eq!(h.request(at(10), false, 5).result, IN_PROGRESS);
        assert_eq!(h.hold_here(24000, true, false), Some(vec![5]));
        // released, runs free
        assert!(h.request(SimHoldRequest::Release, false, 6).resume);
        for t in (28..1000).step_by(4) {
            assert_eq!(h.hold_here(t * 1000, true, false), None);
        }
    }

    #[test]
    fn a_retry_joins_or_is_answered_and_never_holds_twice() {
        let mut h = SimHold::<u32>::default();
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.request(at(100), false, 1).result, IN_PROGRESS);
        // a retransmission while in progress waits too; another request replaces it
        assert_eq!(h.request(at(100), true, 2).result, IN_PROGRESS);
        assert_eq!(h.hold_here(100_000, true, false), Some(vec![1, 2]));
        let a = h.request(SimHoldRequest::Release, false, 3);
        assert!(a.resume && a.cancelled.is_empty());
        // a late retry of the hold reached and released: answered, not held again
        let a = h.request(at(100), true, 4);
        assert_eq!((a.result, a.resume), (ACCEPTED, false));
        assert_eq!(h.hold_here(104_000, true, false), None);
        // a first transmission of the same is a new hold (at the next sample)
        assert_eq!(h.request(at(100), false, 5).result, IN_PROGRESS);
        let a = h.request(at(200), false, 6);
        assert_eq!((a.result, a.cancelled), (IN_PROGRESS, vec![5]));
        let a = h.request(SimHoldRequest::Release, false, 7);
        assert_eq!((a.cancelled, a.resume), (vec![6], false));
        assert_eq!(h.hold_here(108_000, true, false), None);
    }

    #[test]
    fn a_hold_on_disarming_or_the_mission_s_end_comes_at_the_next_sample() {
        let mut h = SimHold::<u32>::default();
        assert_eq!(h.hold_here(4000, true, false), None);
        let on_disarm = SimHoldRequest::Hold {
            at_us: u64::MAX,
            events: HOLD_ON_DISARMED,
        };
        assert_eq!(h.request(on_disarm, false, 1).result, IN_PROGRESS);
        assert_eq!(h.hold_here(8000, false, true), None);
        assert_eq!(h.hold_here(12000, true, false), Some(vec![1]));
        // its retry, held: answered; a time limit before the event holds at the time
        assert_eq!(h.request(on_disarm, true, 2).result, ACCEPTED);
        assert_eq!(h.held_at(), Some(12000));
        let either = SimHoldRequest::Hold {
            at_us: 40_000,
            events: HOLD_ON_MISSION_COMPLETE,
        };
        assert!(h.request(either, false, 3).resume);
        assert_eq!(h.hold_here(16000, true, false), None);
        assert_eq!(h.hold_here(40000, true, false), Some(vec![3]));
        // held at its time already; further on, the mission's end comes first
        assert_eq!(h.request(either, false, 4).result, ACCEPTED);
        let later = SimHoldRequest::Hold {
            at_us: 80_000,
            events: HOLD_ON_MISSION_COMPLETE,
        };
        assert!(h.request(later, false, 5).resume);
        assert_eq!(h.hold_here(44000, true, true), Some(vec![5]));
        // --start-held: the first sample of a new simulation runs, the next is held
        assert_eq!(h.restarted(), Vec::<u32>::new());
        h.hold_next();
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.hold_here(8000, true, false), Some(vec![]));
    }

    /// A plant that is only a record of what the loop sent it.
    #[derive(Default)]
    struct Recorder {
        sent: Vec<Vec<u8>>,
    }

    impl Transport for Recorder {
        fn recv(
            &mut self,
            _: Duration,
        ) -> Option<(SocketAddr, crate::link::codec::DecodedDatagram)> {
            None
        }
        fn send_to(&mut self, _: SocketAddr, bytes: &[u8]) {
            self.sent.push(bytes.to_vec());
        }
        fn local_addr(&self) -> SocketAddr {
            "127.0.0.1:0".parse().unwrap()
        }
    }

    /// The samples the loop answered since the last look.
    fn answered(l: &mut ControlLoop<Recorder>) -> Vec<u64> {
        l.transport
            .sent
            .drain(..)
            .flat_map(|b| crate::link::codec::decode_datagram(&b).messages)
            .filter_map(|d| match d.message {
                MavMessage::HIL_ACTUATOR_CONTROLS(a) => Some(a.time_usec),
                _ => None,
            })
            .collect()
    }

    fn sample(time_usec: u64) -> MavMessage {
        MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
            time_usec,
            zacc: -9.81,
            fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x3F),
            ..HIL_SENSOR_DATA::default()
        })
    }

    /// The ACKs the loop sent the links: (result, result_param2).
    fn hold_acks(
        replies: &mut tokio::sync::mpsc::UnboundedReceiver<ToLink>,
    ) -> Vec<(MavResult, i32)> {
        std::iter::from_fn(|| replies.try_recv().ok())
            .filter_map(|m| match m {
                ToLink::Ack {
                    result,
                    result_param2,
                    ..
                } => Some((result, result_param2)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn snapshots_wake_the_links_only_when_a_stream_is_due_or_the_state_changed() {
        let (_to_control, from_links) = std::sync::mpsc::sync_channel(16);
        let (telemetry, mut snapshots) = watch::channel(Snapshot::default());
        let slot = snapshots.borrow().demand.slot();
        let links = LoopLinks {
            from_links,
            to_links: vec![],
            telemetry,
        };
        let vehicle = crate::model::Vehicle::draganflyer();
        let ap = Autopilot::new(vehicle, crate::params::Params::default(), 0.004).unwrap();
        let plant = "127.0.0.1:4560".parse().unwrap();
        let mut l = ControlLoop::new(ap, Recorder::default(), plant, 1, links, 0.004);
        let mut woken = vec![];
        // the link's streams: due at 100 ms, then at 300 ms, then none
        let mut dues = [100_000, 300_000, u64::MAX].into_iter();
        let mut due = dues.next().unwrap();
        slot.set(due);
        for k in 1..=100u64 {
            // as at real time: the wall clock does not hold a snapshot back
            std::thread::sleep(SNAPSHOT_MIN_WALL);
            l.on_plant_message(sample(k * 4000));
            if snapshots.has_changed().unwrap() {
                let t = snapshots.borrow_and_update().time_us;
                woken.push(t);
                // woken, the link sends what is due and says when it next needs a snapshot
                if t >= due {
                    due = dues.next().unwrap();
                    slot.set(due);
                }
            }
            // woken or not, the links read the latest snapshot (every 20 ms of simulated time)
            assert_eq!(
                snapshots.borrow().time_us,
                (k * 4000 - 4000) / 20_000 * 20_000 + 4000
            );
        }
        // the first snapshot, the one that shows readiness, then the streams' due times
        assert_eq!(woken.first(), Some(&4000));
        assert!(
            woken.contains(&104_000) && woken.contains(&304_000),
            "{woken:?}"
        );
        let others: Vec<_> = woken
            .iter()
            .filter(|t| ![4000, 104_000, 304_000].contains(*t))
            .collect();
        assert!(others.len() <= 2, "{woken:?}");
        // with no link to say what it needs, every snapshot wakes
        drop(slot);
        l.on_plant_message(sample(404_000));
        assert!(snapshots.has_changed().unwrap());
    }

    #[test]
    fn a_held_sample_waits_unanswered_with_what_came_after_it_and_runs_on_release() {
        let (to_control, from_links) = std::sync::mpsc::sync_channel(16);
        let (to_link, mut replies) = tokio::sync::mpsc::unbounded_channel();
        let (telemetry, snapshots) = watch::channel(Snapshot::default());
        let links = LoopLinks {
            from_links,
            to_links: vec![to_link],
            telemetry,
        };
        let vehicle = crate::model::Vehicle::draganflyer();
        let ap = Autopilot::new(vehicle, crate::params::Params::default(), 0.004).unwrap();
        let plant = "127.0.0.1:4560".parse().unwrap();
        let mut l = ControlLoop::new(ap, Recorder::default(), plant, 1, links, 0.004);
        l.start_held = true;
        let reply = Reply {
            link: 0,
            addr: "127.0.0.1:40000".parse().unwrap(),
            command: crate::link::gcs::commands::KES_CMD_SIM_HOLD,
            system_id: 255,
            component_id: 190,
            token: 0,
        };
        let hold = |request| ToControl::SimHold {
            request,
            retry: false,
            reply,
        };
        // --start-held: the first sample is answered (the plant's boot ends), the second held
        l.on_plant_message(sample(4000));
        assert_eq!(answered(&mut l), vec![4000]);
        l.on_plant_message(sample(8000));
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        assert_eq!(snapshots.borrow().time_us, 8000);
        // its resend is not answered; the GPS after it and a newer sample wait, each once
        let gps = MavMessage::HIL_GPS(HIL_GPS_DATA {
            time_usec: 8000,
            fix_type: 3,
            ..HIL_GPS_DATA::default()
        });
        for m in [sample(8000), gps.clone(), gps, sample(12000)] {
            l.on_plant_message(m);
        }
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        let c = &l.counters;
        assert_eq!(
            (
                c.held_resends,
                c.deferred,
                c.deferred_dropped,
                c.gps_messages
            ),
            (1, 2, 1, 0)
        );
        // on to 20 ms: the held sample runs, then what came after it, in order
        to_control
            .send(hold(SimHoldRequest::Hold {
                at_us: 20_000,
                events: 0,
            }))
            .unwrap();
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), vec![8000, 12000]);
        assert_eq!(l.counters.gps_messages, 1);
        l.on_plant_message(sample(16000));
        l.on_plant_message(sample(20000));
        assert_eq!(answered(&mut l), vec![16000]);
        use MavResult::*;
        assert_eq!(
            hold_acks(&mut replies),
            vec![(MAV_RESULT_IN_PROGRESS, 0), (MAV_RESULT_ACCEPTED, 20)]
        );
        // a parameter set while held shows at once; a release runs the held sample
        to_control
            .send(ToControl::SetParam {
                name: "MPC_XY_CRUISE".into(),
                value: 7.0,
            })
            .unwrap();
        l.handle_link_requests();
        assert_eq!(l.autopilot.params.get("MPC_XY_CRUISE"), 7.0);
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        to_control.send(hold(SimHoldRequest::Release)).unwrap();
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), vec![20000]);
        assert_eq!(hold_acks(&mut replies), vec![(MAV_RESULT_ACCEPTED, 0)]);
        for t in [24000, 28000] {
            l.on_plant_message(sample(t));
        }
        assert_eq!(answered(&mut l), vec![24000, 28000]);
        assert_eq!(l.counters.holds, 2);
    }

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
