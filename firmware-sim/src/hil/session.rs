//! The session: the simulator, the transport and the link's state between the loops, and the
//! pending sample built from the measured state, logged and sent to the peer.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use kestrel::link::codec::{encode_v2, header};
use kestrel::link::transport::Transport;
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::MavHeader;

use super::config::{HilConfig, Speed};
use super::controls::ControlsVerdict;
use super::messages::{
    hil_gps, hil_sensor, hil_state_quaternion, odometry, PLANT_COMPONENT_ID, PLANT_SYSTEM_ID,
};
use super::rate::Rate;
use super::report::{console, Counters, Timing};
use crate::sim::Simulator;
use crate::truth::TruthLog;
use crate::truth_stream::TruthStream;

/// The autopilot the plant serves: where it is, and when it was last heard from.
pub(super) struct Peer {
    pub(super) addr: SocketAddr,
    pub(super) last_heard: Instant,
}

pub struct HilSession<T: Transport> {
    pub sim: Simulator,
    pub transport: T,
    pub config: HilConfig,
    pub counters: Counters,
    pub(super) peer: Option<Peer>,
    pub(super) truth_stream: Option<TruthStream>,
    pub(super) truth_log: Option<TruthLog<Box<dyn Write + Send>>>,
    /// Interval the peer asked for HIL_STATE_QUATERNION, µs (0: off).
    pub(super) peer_truth: Rate,
    pub(super) truth: Rate,
    /// Interval the peer asked for ODOMETRY, µs (0: off, until it asks).
    pub(super) peer_odometry: Rate,
    pub(super) sequence: u8,
    /// The sample now pending an answer: its frames in one datagram (one send per period;
    /// PX4 and Kestrel both take every frame of a datagram), the buffer kept from sample to
    /// sample.
    pub(super) pending: Vec<u8>,
    /// The last batch's actuator messages, (time_usec, verdict) (see `handle`).
    pub(super) actuators: Vec<(u64, ControlsVerdict)>,
    /// When the clock started running (the peer's first message).
    pub wall_started: Option<Instant>,
    /// Wall instant and simulated time from which lockstep is paced.
    pub(super) pace_origin: Option<(Instant, u64)>,
    pub lockstep_started: bool,
    /// Simulated time at which lockstep started, µs.
    pub lockstep_from_us: Option<u64>,
    /// Lockstep, wall clock: from sending a sample to its answer (the autopilot's
    /// sensor-to-actuator latency with both transports), and between successive answers (its
    /// loop period as the plant sees it: at real time the sensor period plus jitter).
    pub answer_latency: Timing,
    pub answer_period: Timing,
}

impl<T: Transport> HilSession<T> {
    pub fn new(sim: Simulator, mut transport: T, config: HilConfig) -> Self {
        if config.speed == Speed::Max {
            transport.set_spin(config.spin);
        }
        let truth_stream = config
            .truth_addr
            .and_then(|addr| match TruthStream::connect(addr) {
                Ok(s) => Some(s),
                Err(e) => {
                    console(format_args!("no truth stream to {addr}: {e}"));
                    None
                }
            });
        let truth_interval_us = if config.truth_rate > 0.0 {
            (1e6 / config.truth_rate).round() as u64
        } else {
            0
        };
        let peer = config.peer.map(|addr| Peer {
            addr,
            last_heard: Instant::now(),
        });
        Self {
            sim,
            transport,
            counters: Counters::default(),
            peer,
            truth_stream,
            truth_log: None,
            peer_truth: Rate::every(truth_interval_us),
            truth: Rate::every(truth_interval_us),
            peer_odometry: Rate::every(0),
            sequence: 0,
            pending: Vec::with_capacity(512),
            actuators: Vec::with_capacity(4),
            wall_started: None,
            pace_origin: None,
            lockstep_started: false,
            lockstep_from_us: None,
            answer_latency: Timing::default(),
            answer_period: Timing::default(),
            config,
        }
    }

    /// Writes the truth log to `out` from now on (a row per sensor period).
    pub fn log_truth_to(&mut self, out: Box<dyn Write + Send>) -> std::io::Result<()> {
        let mut log = TruthLog::new(out)?;
        log.record(&self.sim.truth())?;
        self.truth_log = Some(log);
        Ok(())
    }

    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.peer.as_ref().map(|p| p.addr)
    }

    fn next_header(&mut self) -> MavHeader {
        let h = header(PLANT_SYSTEM_ID, PLANT_COMPONENT_ID, self.sequence);
        self.sequence = self.sequence.wrapping_add(1);
        h
    }

    pub(super) fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let h = self.next_header();
        encode_v2(h, msg)
    }

    /// Appends a MAVLink 2 frame of `msg` to the pending sample.
    fn push_frame(&mut self, msg: &MavMessage) {
        let h = self.next_header();
        self.pending
            .extend_from_slice(kestrel::link::codec::frame_v2(h, msg).raw_bytes());
    }

    /// Measures the current state and prepares its frames as the pending sample.
    pub(super) fn prepare_sample(&mut self) {
        let t_us = self.sim.time_us();
        let out = self.sim.sample();
        self.pending.clear();
        let truth = self.sim.truth();
        // ODOMETRY before the sample's HIL_SENSOR: an autopilot that iterates on HIL_SENSOR
        // flies on the state of that very instant (HIL_STATE_QUATERNION, PX4's, comes after)
        if self.peer_odometry.take(t_us) {
            self.push_frame(&odometry(&truth));
            self.counters.odometry_messages += 1;
        }
        let sensor = hil_sensor(&out.imu, t_us, self.config.send_mag, self.config.send_baro);
        self.push_frame(&sensor);
        self.counters.sensor_messages += 1;
        if let (Some(gps), true) = (out.gps, self.config.send_gps) {
            self.push_frame(&hil_gps(&gps, t_us));
            self.counters.gps_messages += 1;
        }
        let to_peer = self.peer_truth.take(t_us);
        // (without a truth stream, `--truth-addr none`, or with nobody listening to it between
        // its probes, no state is built for the tools)
        let to_tools = match &mut self.truth_stream {
            Some(stream) => self.truth.take(t_us) && stream.wants(t_us),
            None => false,
        };
        if !(to_peer || to_tools) {
            return;
        }
        let state = hil_state_quaternion(&truth, &self.config.home, self.sim.plant.vehicle.gravity);
        if to_peer {
            self.push_frame(&state);
            self.counters.truth_messages += 1;
        }
        if let (true, Some(stream)) = (to_tools, &mut self.truth_stream) {
            let bytes = encode_v2(header(PLANT_SYSTEM_ID, PLANT_COMPONENT_ID, 0), &state);
            stream.send(&bytes, t_us);
        }
    }

    pub(super) fn send_pending(&mut self) {
        if let Some(peer) = self.peer_addr() {
            self.transport.send_to(peer, &self.pending);
        }
    }

    pub(super) fn finished(&self, stop: &AtomicBool) -> bool {
        stop.load(Ordering::Relaxed)
            || self
                .config
                .duration
                .is_some_and(|d| self.sim.time() >= d - 1e-9)
    }

    /// Steps one period with the peer's latest command, logs, and prepares the next sample.
    pub(super) fn step(&mut self, verdict: ControlsVerdict) {
        if let ControlsVerdict::Accepted {
            controls, armed, ..
        } = verdict
        {
            self.sim.set_motors(&controls, armed);
        }
        self.sim.advance();
        self.log_truth();
        self.prepare_sample();
    }

    pub(super) fn log_truth(&mut self) {
        if let Some(log) = &mut self.truth_log {
            if log.record(&self.sim.truth()).is_err() {
                console(format_args!("truth log write failed; logging stopped"));
                self.truth_log = None;
            }
        }
    }

    pub(super) fn flush_truth_log(&mut self) {
        if let Some(log) = &mut self.truth_log {
            let _ = log.flush();
        }
    }
}
