//! The HIL link: PX4's simulator MAVLink API over UDP (default) or TCP, lockstep or free-running.
//!
//! The plant answers whoever first sends it a valid MAVLink 2 message (the peer), and handles
//! that message: PX4's simulator module speaks first with SET_MESSAGE_INTERVAL. Unpaced
//! (`--speed max`), the first sample (stamped one period, never 0) then waits up to
//! `first_answer_wait` for its answer: Kestrel answers at once, so its boot is that one sample.
//! Otherwise, until the peer's first actuator message, the simulated clock runs at real-time
//! pace (times the speed factor) from the first period, and HIL_SENSOR, HIL_GPS and ground
//! truth flow on it, while the vehicle is held where it starts (`Simulator::hold`): PX4's boot
//! sleeps on simulated time and sends no actuator message before it has booted, and a vehicle
//! that starts in the air waits for its autopilot. The first actuator message starts lockstep:
//! the plant sends the sample for t, waits for the HIL_ACTUATOR_CONTROLS answering t, steps one
//! period, and sends t + dt. Everything received is untrusted: refused input is counted, never
//! fatal.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kestrel::link::codec::{encode_v2, header, Decoded, DecodedDatagram};
pub use kestrel::link::transport::{TcpTransport, Transport, UdpTransport};
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::{MavHeader, MavlinkVersion};
use kestrel::model::geodesy::GeoPoint;

use crate::sensors::{GpsSample, ImuSample};
use crate::sim::{Simulator, TruthRecord};
use crate::truth::TruthLog;
use crate::truth_stream::TruthStream;

/// The plant's MAVLink identity (PX4 ignores it; tools can tell the plant apart by it).
pub const PLANT_SYSTEM_ID: u8 = 1;
pub const PLANT_COMPONENT_ID: u8 = 51;

/// At most this many datagrams already queued are taken in one go, so that a flood on the
/// HIL port cannot hold the plant's clock (the rest wait for the next period).
const MAX_QUEUED_TAKEN: usize = 256;

/// How fast simulated time runs against the wall clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Speed {
    /// Simulated seconds per wall second.
    Factor(f64),
    /// As fast as the two processes exchange messages.
    Max,
}

/// One console line in one write, so that it does not interleave with the autopilot's lines on
/// a shared terminal.
pub fn console(line: std::fmt::Arguments) {
    use std::io::Write;
    let text = format!("firmware-sim: {line}\n");
    let _ = std::io::stderr().write_all(text.as_bytes());
}

impl std::fmt::Display for Speed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Speed::Factor(x) if *x == 1.0 => write!(f, "real time"),
            Speed::Factor(x) => write!(f, "{x}x real time"),
            Speed::Max => write!(f, "as fast as the autopilot answers"),
        }
    }
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(Speed::Max);
        }
        match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 && f <= 10_000.0 => Ok(Speed::Factor(f)),
            _ => Err(format!(
                "'{s}' is not a speed: give a factor in (0, 10000] or 'max'"
            )),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TransportKind {
    Udp,
    Tcp,
    /// Shared memory with an autopilot on this host (`kestrel sitl --hil-transport shm`).
    Shm,
}

/// How the link runs.
#[derive(Clone, Debug)]
pub struct HilConfig {
    /// Where the plant listens (PX4: 4560).
    pub bind: SocketAddr,
    pub transport: TransportKind,
    pub lockstep: bool,
    pub speed: Speed,
    /// Where ground truth goes for tools (PX4's built-in simulator: 19410); None: nowhere.
    pub truth_addr: Option<SocketAddr>,
    /// HIL_STATE_QUATERNION rate, Hz, to the truth port and (until it asks otherwise) the peer.
    pub truth_rate: f64,
    /// Stop after this much simulated time, s.
    pub duration: Option<f64>,
    /// Resend the pending sample when no answer came for this long (UDP: datagrams get lost;
    /// over TCP the plant never resends).
    pub resend_after: Duration,
    /// A peer silent this long may be replaced by a new one.
    pub peer_timeout: Duration,
    /// Unpaced (`Speed::Max`): how long the first sample waits for its answer before the
    /// clock runs at real time for an autopilot that boots on simulated time and answers
    /// nothing until it has (PX4).
    pub first_answer_wait: Duration,
    /// Unpaced: how long a receive may busy-poll before it blocks (see
    /// `kestrel::link::transport::SpinBudget`); zero never.
    pub spin: Duration,
    pub home: GeoPoint,
    /// A peer known from the start (UDP): the plant speaks first, as PX4's UDP mode
    /// (`simulator_mavlink start -u 14560`) waits for, and only this address is served.
    pub peer: Option<SocketAddr>,
    /// Which sensor groups are sent.
    pub send_mag: bool,
    pub send_baro: bool,
    pub send_gps: bool,
}

impl Default for HilConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:4560".parse().unwrap(),
            transport: TransportKind::Udp,
            lockstep: true,
            speed: Speed::Factor(1.0),
            truth_addr: Some("127.0.0.1:19410".parse().unwrap()),
            truth_rate: 50.0,
            duration: None,
            resend_after: Duration::from_millis(500),
            peer_timeout: Duration::from_secs(5),
            first_answer_wait: Duration::from_secs(1),
            spin: Duration::ZERO,
            home: GeoPoint::default(),
            peer: None,
            send_mag: true,
            send_baro: true,
            send_gps: true,
        }
    }
}

/// What the link saw; printed at exit.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Counters {
    /// HIL_SENSOR sent on the running clock before the first actuator message (the boot).
    pub boot_samples: u64,
    pub sensor_messages: u64,
    pub gps_messages: u64,
    pub truth_messages: u64,
    pub odometry_messages: u64,
    pub actuator_messages: u64,
    /// Actuator messages that answered the pending sample and stepped the plant.
    pub lockstep_answers: u64,
    /// Actuator messages for an earlier sample (duplicates, answers to resends).
    pub stale_actuators: u64,
    /// Free-running: actuator messages that arrived after the plant had moved on.
    pub late_actuators: u64,
    /// Free-running: sensor periods that passed without any actuator message.
    pub missed_periods: u64,
    pub resent_samples: u64,
    pub garbage_datagrams: u64,
    pub bad_frames: u64,
    pub mavlink1_refused: u64,
    pub foreign_messages: u64,
    pub unhandled_messages: u64,
    pub refused_controls: u64,
    pub clamped_controls: u64,
    pub refused_connections: u64,
}

/// The motor part of a HIL_ACTUATOR_CONTROLS, checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ControlsVerdict {
    Accepted {
        controls: [f64; 4],
        armed: bool,
        clamped: bool,
    },
    /// NaN or infinite motor commands: the message is refused and the old command kept.
    Refused,
}

/// Checks the first four `controls` (motors, [0, 1]) and the armed flag of `mode`.
pub fn motor_controls(msg: &HIL_ACTUATOR_CONTROLS_DATA) -> ControlsVerdict {
    let mut controls = [0.0; 4];
    let mut clamped = false;
    for (i, c) in msg.controls.iter().take(4).enumerate() {
        if !c.is_finite() {
            return ControlsVerdict::Refused;
        }
        let c = *c as f64;
        clamped |= !(0.0..=1.0).contains(&c);
        controls[i] = c.clamp(0.0, 1.0);
    }
    ControlsVerdict::Accepted {
        controls,
        armed: msg.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        clamped,
    }
}

/// HIL_SENSOR for one IMU sample, `fields_updated` by PX4's groups.
pub fn hil_sensor(imu: &ImuSample, time_us: u64, send_mag: bool, send_baro: bool) -> MavMessage {
    let mut fields = HilSensorUpdatedFlags::empty();
    fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZACC
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XGYRO
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YGYRO
        | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZGYRO;
    let mut msg = HIL_SENSOR_DATA {
        time_usec: time_us,
        xacc: imu.accel.x as f32,
        yacc: imu.accel.y as f32,
        zacc: imu.accel.z as f32,
        xgyro: imu.gyro.x as f32,
        ygyro: imu.gyro.y as f32,
        zgyro: imu.gyro.z as f32,
        xmag: 0.0,
        ymag: 0.0,
        zmag: 0.0,
        abs_pressure: 0.0,
        diff_pressure: 0.0,
        pressure_alt: 0.0,
        temperature: 0.0,
        fields_updated: HilSensorUpdatedFlags::empty(),
        id: 0,
    };
    if let (Some(m), true) = (imu.mag, send_mag) {
        msg.xmag = m.x as f32;
        msg.ymag = m.y as f32;
        msg.zmag = m.z as f32;
        fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YMAG
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZMAG;
    }
    if let (Some(b), true) = (imu.baro, send_baro) {
        msg.abs_pressure = b.pressure as f32;
        msg.pressure_alt = b.pressure_altitude as f32;
        msg.temperature = b.temperature as f32;
        fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ABS_PRESSURE
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_PRESSURE_ALT
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_TEMPERATURE;
    }
    msg.fields_updated = fields;
    MavMessage::HIL_SENSOR(msg)
}

fn saturate_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

fn saturate_u16(x: f64) -> u16 {
    x.round().clamp(0.0, u16::MAX as f64) as u16
}

/// HIL_GPS for one fix: degE7, mm MSL, cm/s, eph/epv in cm, 3D fix.
pub fn hil_gps(gps: &GpsSample, time_us: u64) -> MavMessage {
    let v = gps.velocity;
    let ground_speed = (v.x * v.x + v.y * v.y).sqrt();
    let cog = if ground_speed > 0.1 {
        let deg = v.y.atan2(v.x).to_degrees().rem_euclid(360.0);
        saturate_u16(deg * 100.0) % 36000
    } else {
        u16::MAX
    };
    MavMessage::HIL_GPS(HIL_GPS_DATA {
        time_usec: time_us,
        lat: (gps.position.latitude * 1e7).round() as i32,
        lon: (gps.position.longitude * 1e7).round() as i32,
        alt: (gps.position.altitude * 1000.0).round() as i32,
        eph: saturate_u16(gps.eph * 100.0),
        epv: saturate_u16(gps.epv * 100.0),
        vel: saturate_u16(ground_speed * 100.0),
        vn: saturate_i16(v.x * 100.0),
        ve: saturate_i16(v.y * 100.0),
        vd: saturate_i16(v.z * 100.0),
        cog,
        fix_type: 3,
        satellites_visible: gps.satellites,
        id: 0,
        yaw: 0,
    })
}

/// HIL_STATE_QUATERNION of the true state; accelerations are the body specific force in mG.
pub fn hil_state_quaternion(truth: &TruthRecord, home: &GeoPoint, gravity: f64) -> MavMessage {
    let q = truth.attitude.quaternion();
    let geo = home.offset(&truth.position);
    let g = nalgebra::Vector3::new(0.0, 0.0, gravity);
    let specific_force = truth.attitude.inverse() * (truth.acceleration - g);
    let air = (truth.velocity - truth.wind).norm();
    let mg = |a: f64| saturate_i16(a / gravity * 1000.0);
    MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec: truth.time_us,
        attitude_quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        rollspeed: truth.body_rates.x as f32,
        pitchspeed: truth.body_rates.y as f32,
        yawspeed: truth.body_rates.z as f32,
        lat: (geo.latitude * 1e7).round() as i32,
        lon: (geo.longitude * 1e7).round() as i32,
        alt: (geo.altitude * 1000.0).round() as i32,
        vx: saturate_i16(truth.velocity.x * 100.0),
        vy: saturate_i16(truth.velocity.y * 100.0),
        vz: saturate_i16(truth.velocity.z * 100.0),
        ind_airspeed: saturate_u16(air * 100.0),
        true_airspeed: saturate_u16(air * 100.0),
        xacc: mg(specific_force.x),
        yacc: mg(specific_force.y),
        zacc: mg(specific_force.z),
    })
}

/// ODOMETRY (331) of the true state, in float: position in the plant's local NED (origin at
/// home, on the ground; `frame_id` MAV_FRAME_LOCAL_NED), attitude, velocity and body rates in
/// body FRD (`child_frame_id` MAV_FRAME_BODY_FRD, as the message defines its twist). No
/// covariance (the first element NaN: unknown). What HIL_STATE_QUATERNION carries in lat/lon
/// degE7 (1.1 cm) and cm/s, without the quantisation; only sent to a peer that asks for it.
pub fn odometry(truth: &TruthRecord) -> MavMessage {
    let q = truth.attitude.quaternion();
    let v = truth.attitude.inverse() * truth.velocity;
    let mut unknown = [0.0f32; 21];
    unknown[0] = f32::NAN;
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: truth.time_us,
        x: truth.position.x as f32,
        y: truth.position.y as f32,
        z: truth.position.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
        rollspeed: truth.body_rates.x as f32,
        pitchspeed: truth.body_rates.y as f32,
        yawspeed: truth.body_rates.z as f32,
        pose_covariance: unknown,
        velocity_covariance: unknown,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: 0,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_UNKNOWN,
        quality: 100,
    })
}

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

struct Peer {
    addr: SocketAddr,
    last_heard: Instant,
}

/// A histogram of wall-clock durations in 1 µs bins up to [`Timing::BINS`] µs (longer ones in
/// the last bin; the maximum is kept exactly): quantiles without keeping every sample.
#[derive(Clone, Debug)]
pub struct Timing {
    bins: Vec<u32>,
    count: u64,
    max_us: u64,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            bins: vec![0; Self::BINS],
            count: 0,
            max_us: 0,
        }
    }
}

impl Timing {
    pub const BINS: usize = 100_000;

    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u64::MAX as u128) as u64;
        self.bins[(us as usize).min(Self::BINS - 1)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max_us(&self) -> u64 {
        self.max_us
    }

    /// The `q` quantile (0..=1), µs; None without samples.
    pub fn quantile_us(&self, q: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (us, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return Some(if us == Self::BINS - 1 {
                    self.max_us
                } else {
                    us as u64
                });
            }
        }
        Some(self.max_us)
    }

    /// "p50 X µs, p99 Y µs, max Z µs (n N)", or "-" without samples.
    pub fn describe(&self) -> String {
        match (self.quantile_us(0.5), self.quantile_us(0.99)) {
            (Some(p50), Some(p99)) => format!(
                "p50 {p50} µs, p99 {p99} µs, max {} µs (n {})",
                self.max_us, self.count
            ),
            _ => "-".into(),
        }
    }
}

/// A message sent every `interval_us` of simulated time (0: never), on the interval's grid, so
/// that the rate is kept when the interval is not a whole number of sensor periods (PX4 asks
/// 5000 µs of a 4000 µs sample clock: 200 Hz). Pure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rate {
    pub interval_us: u64,
    next_us: u64,
}

impl Rate {
    /// From the next sample on.
    pub fn every(interval_us: u64) -> Self {
        Self {
            interval_us,
            next_us: 0,
        }
    }

    /// Whether the message is due at `t_us`; if so, the next one is scheduled.
    pub fn take(&mut self, t_us: u64) -> bool {
        if self.interval_us == 0 || t_us < self.next_us {
            return false;
        }
        self.next_us = (t_us / self.interval_us + 1) * self.interval_us;
        true
    }
}

pub struct HilSession<T: Transport> {
    pub sim: Simulator,
    pub transport: T,
    pub config: HilConfig,
    pub counters: Counters,
    peer: Option<Peer>,
    truth_stream: Option<TruthStream>,
    truth_log: Option<TruthLog<Box<dyn Write + Send>>>,
    /// Interval the peer asked for HIL_STATE_QUATERNION, µs (0: off).
    peer_truth: Rate,
    truth: Rate,
    /// Interval the peer asked for ODOMETRY, µs (0: off, until it asks).
    peer_odometry: Rate,
    sequence: u8,
    /// The sample now pending an answer: its frames in one datagram (one send per period;
    /// PX4 and Kestrel both take every frame of a datagram), the buffer kept from sample to
    /// sample.
    pending: Vec<u8>,
    /// The last batch's actuator messages, (time_usec, verdict) (see `handle`).
    actuators: Vec<(u64, ControlsVerdict)>,
    /// When the clock started running (the peer's first message).
    pub wall_started: Option<Instant>,
    /// Wall instant and simulated time from which lockstep is paced.
    pace_origin: Option<(Instant, u64)>,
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

    fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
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
    fn prepare_sample(&mut self) {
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

    fn send_pending(&mut self) {
        if let Some(peer) = self.peer_addr() {
            self.transport.send_to(peer, &self.pending);
        }
    }

    /// Takes one batch from the transport and sorts it; its actuator messages, as
    /// (time_usec, verdict), are left in `self.actuators` (kept from batch to batch), and the
    /// batch's message list goes back to the decoder for the next one: nothing is allocated
    /// per step.
    fn handle(&mut self, from: SocketAddr, batch: DecodedDatagram) {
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

    fn finished(&self, stop: &AtomicBool) -> bool {
        stop.load(Ordering::Relaxed)
            || self
                .config
                .duration
                .is_some_and(|d| self.sim.time() >= d - 1e-9)
    }

    /// Steps one period with the peer's latest command, logs, and prepares the next sample.
    fn step(&mut self, verdict: ControlsVerdict) {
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

    fn log_truth(&mut self) {
        if let Some(log) = &mut self.truth_log {
            if log.record(&self.sim.truth()).is_err() {
                console(format_args!("truth log write failed; logging stopped"));
                self.truth_log = None;
            }
        }
    }

    /// Wall-clock instant at which simulated time `t_us` is due in lockstep or free-running, or
    /// None when unpaced.
    fn due_at(&self, t_us: u64) -> Option<Instant> {
        match (self.config.speed, self.pace_origin) {
            (Speed::Factor(f), Some((start, origin))) => {
                Some(start + Duration::from_secs_f64(t_us.saturating_sub(origin) as f64 * 1e-6 / f))
            }
            _ => None,
        }
    }

    /// Sleeps until `due` (None: unpaced, no sleep).
    fn sleep_until(&self, due: Option<Instant>) {
        if let Some(due) = due {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    /// Takes what arrives until `until`; returns the first actuator message's verdict, if any.
    fn receive_until(&mut self, until: Instant) -> Option<ControlsVerdict> {
        loop {
            let now = Instant::now();
            if now >= until {
                return None;
            }
            if let Some((from, batch)) = self.transport.recv(until - now) {
                self.handle(from, batch);
                if let Some(&(_, v)) = self.actuators.first() {
                    return Some(v);
                }
            }
        }
    }

    /// Takes what already arrived, without waiting; returns the first actuator message's
    /// verdict, if any.
    fn take_queued(&mut self) -> Option<ControlsVerdict> {
        let mut first = None;
        for _ in 0..MAX_QUEUED_TAKEN {
            let Some((from, batch)) = self.transport.recv(Duration::ZERO) else {
                break;
            };
            self.handle(from, batch);
            if let Some(&(_, v)) = self.actuators.first() {
                first = first.or(Some(v));
            }
        }
        first
    }

    /// Holds the vehicle for one more boot period, logs it and sends its sample.
    fn boot_sample(&mut self) {
        self.sim.hold();
        self.log_truth();
        self.prepare_sample();
        self.send_pending();
        self.counters.boot_samples += 1;
    }

    /// Unpaced: the first sample waits for its answer up to `first_answer_wait`; returns the
    /// answer, or None to boot on the running clock. It is not resent: a client that took it
    /// without answering (a script, PX4 booting) gets the running clock's next sample after
    /// the wait, as it would have got it before.
    fn wait_first_answer(&mut self, stop: &AtomicBool) -> Option<ControlsVerdict> {
        self.boot_sample();
        let give_up = Instant::now() + self.config.first_answer_wait;
        while Instant::now() < give_up && !stop.load(Ordering::Relaxed) {
            // in slices, so that a stop is seen
            let slice = (Instant::now() + Duration::from_millis(100)).min(give_up);
            if let Some(v) = self.receive_until(slice) {
                return Some(v);
            }
        }
        None
    }

    /// Runs until `stop` is set or the duration has passed.
    pub fn run(&mut self, stop: &AtomicBool) {
        // nobody to talk to: nothing is sent and the clock stands at 0 (unless the peer was
        // given: then the plant speaks first)
        let mut first = None;
        while self.peer.is_none() {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            if let Some((from, batch)) = self.transport.recv(Duration::from_millis(100)) {
                self.handle(from, batch);
                first = self.actuators.first().map(|a| a.1);
            }
        }
        // what the peer sent with its first message (PX4, Kestrel: their truth requests right
        // after it) is taken before the first sample, so that it is the same on every run
        first = first.or(self.take_queued());
        self.wall_started = Some(Instant::now());
        // unpaced, an autopilot that answers at once (Kestrel) has its first sample wait for
        // it: the boot is that one sample on every run, and the start takes no wall time
        if first.is_none() && self.config.speed == Speed::Max {
            first = self.wait_first_answer(stop);
            if first.is_none() && !self.finished(stop) {
                console(format_args!(
                    "no answer to the first sample within {:.1} s: the clock runs at real time until the autopilot's first answer",
                    self.config.first_answer_wait.as_secs_f64()
                ));
            }
        }
        // the boot: the clock runs at real-time pace (times the speed factor; "max" boots at
        // real time, as there is nobody to keep pace with yet) with the vehicle held, until the
        // peer's first actuator message
        let boot_speed = match self.config.speed {
            Speed::Factor(f) => f,
            Speed::Max => 1.0,
        };
        let boot_start = Instant::now();
        let boot_origin = self.sim.time_us();
        while first.is_none() {
            if self.finished(stop) {
                self.flush_truth_log();
                return;
            }
            self.boot_sample();
            let elapsed = (self.sim.time_us() - boot_origin) as f64 * 1e-6 / boot_speed;
            first = self.receive_until(boot_start + Duration::from_secs_f64(elapsed));
        }
        let first = first.unwrap_or(ControlsVerdict::Refused);
        self.lockstep_started = true;
        self.lockstep_from_us = Some(self.sim.time_us());
        console(format_args!(
            "first answer at {:.3} s of simulated time: {}",
            self.sim.time_us() as f64 * 1e-6,
            if self.config.lockstep {
                "lockstep from here"
            } else {
                "free-running from here"
            }
        ));
        self.pace_origin = Some((Instant::now(), self.sim.time_us()));
        if self.config.lockstep {
            self.run_lockstep(first, stop);
        } else {
            self.run_free(first, stop);
        }
        self.flush_truth_log();
    }

    fn flush_truth_log(&mut self) {
        if let Some(log) = &mut self.truth_log {
            let _ = log.flush();
        }
    }

    fn run_lockstep(&mut self, first: ControlsVerdict, stop: &AtomicBool) {
        let mut answer = Some(first);
        let mut sent_at: Option<Instant> = None;
        // the transport's drops before the last send: over shared memory a sample is lost only
        // when it is dropped (a full ring), and only then resent
        let mut drops_before_send = 0;
        let mut last_answer: Option<Instant> = None;
        // paced, over a transport that stamps arrivals (shared memory; UDP with the kernel's
        // SO_TIMESTAMPNS), the plant wakes once per period: it sleeps to the next sample's time
        // and takes the answer that came meanwhile (each wake-up costs tens of µs of a core on
        // a VM); elsewhere (TCP, or unpaced) it wakes on the answer, whose arrival time its own
        // clock then gives
        let one_wake =
            matches!(self.config.speed, Speed::Factor(_)) && self.transport.stamp_arrivals();
        while !self.finished(stop) {
            if let Some(verdict) = answer.take() {
                let arrived = self.transport.last_arrival().unwrap_or_else(Instant::now);
                if let Some(t) = sent_at.take() {
                    self.answer_latency
                        .record(arrived.saturating_duration_since(t));
                }
                if let Some(t) = last_answer.replace(arrived) {
                    self.answer_period
                        .record(arrived.saturating_duration_since(t));
                }
                self.counters.lockstep_answers += 1;
                self.step(verdict);
                self.sleep_until(self.due_at(self.sim.time_us()));
                // before the send: the answer may come before the sample's last frame is out
                sent_at = Some(Instant::now());
                drops_before_send = self.transport.dropped_datagrams();
                self.send_pending();
            }
            let pending_t = self.sim.time_us();
            if one_wake && answer.is_none() {
                self.sleep_until(self.due_at(pending_t + self.sim.period_us()));
            }
            let deadline = Instant::now() + self.config.resend_after;
            while answer.is_none() && !stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                if now >= deadline {
                    // a datagram may have been lost over UDP, and over shared memory when the
                    // transport dropped or refused one since the send; over TCP nothing is, and a
                    // duplicate would only be refused (PX4's vehicle_imu rejects a repeated stamp)
                    let dropped = self.transport.dropped_datagrams() != drops_before_send;
                    if self.config.transport == TransportKind::Udp
                        || (self.config.transport == TransportKind::Shm && dropped)
                    {
                        self.counters.resent_samples += 1;
                        drops_before_send = self.transport.dropped_datagrams();
                        self.send_pending();
                    }
                    break;
                }
                let wait = (deadline - now).min(Duration::from_millis(100));
                if let Some((from, batch)) = self.transport.recv(wait) {
                    self.handle(from, batch);
                    for i in 0..self.actuators.len() {
                        let (t, verdict) = self.actuators[i];
                        // PX4 stamps its answer with the sample's time; 0 means unstamped
                        if (t == pending_t || t == 0) && answer.is_none() {
                            answer = Some(verdict);
                        } else {
                            self.counters.stale_actuators += 1;
                        }
                    }
                }
            }
        }
    }

    fn run_free(&mut self, first: ControlsVerdict, stop: &AtomicBool) {
        let mut latest = first;
        let mut fresh = true;
        while !self.finished(stop) {
            if !fresh {
                self.counters.missed_periods += 1;
            }
            fresh = false;
            self.step(latest);
            self.send_pending();
            let sent_t = self.sim.time_us();
            let due = self
                .due_at(sent_t + self.sim.period_us())
                .unwrap_or_else(Instant::now);
            // until the next period is due; unpaced (`--speed max`), at least what already came,
            // but no more than MAX_QUEUED_TAKEN past due: a flood must not stop the clock
            let mut past_due = 0;
            loop {
                let left = due.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    past_due += 1;
                    if past_due > MAX_QUEUED_TAKEN {
                        break;
                    }
                }
                let Some((from, batch)) = self.transport.recv(left) else {
                    break;
                };
                self.handle(from, batch);
                for i in 0..self.actuators.len() {
                    let (t, verdict) = self.actuators[i];
                    if t != 0 && t < sent_t {
                        self.counters.late_actuators += 1;
                    }
                    latest = verdict;
                    fresh = true;
                }
            }
        }
    }

    /// The one-screen summary printed at exit.
    pub fn summary(&self) -> String {
        let sim_time = self.sim.time();
        let wall = self
            .wall_started
            .map(|s| s.elapsed().as_secs_f64())
            .unwrap_or(0.0);
        let c = &self.counters;
        let mut s = String::new();
        use std::fmt::Write as _;
        let _ = writeln!(s, "firmware-sim summary");
        let _ = writeln!(
            s,
            "  simulated time     {sim_time:.3} s in {wall:.3} s wall ({:.1}x real time)",
            if wall > 0.0 { sim_time / wall } else { 0.0 }
        );
        let _ = writeln!(
            s,
            "  physics steps      {} (RK4), sensor periods {}",
            self.sim.physics_steps, c.lockstep_answers
        );
        let _ = writeln!(
            s,
            "  boot               {} samples on the running clock; lockstep from {}",
            c.boot_samples,
            self.lockstep_from_us
                .map(|t| format!("{:.3} s", t as f64 * 1e-6))
                .unwrap_or_else(|| "- (no actuator message)".into())
        );
        let _ = writeln!(
            s,
            "  sent               HIL_SENSOR {}, HIL_GPS {}, HIL_STATE_QUATERNION {}, ODOMETRY {}",
            c.sensor_messages, c.gps_messages, c.truth_messages, c.odometry_messages
        );
        let _ = writeln!(
            s,
            "  actuator messages  {} (stale {}, late {}, missed periods {}, resent samples {})",
            c.actuator_messages,
            c.stale_actuators,
            c.late_actuators,
            c.missed_periods,
            c.resent_samples
        );
        let _ = writeln!(s, "  refused            garbage {}, bad frames {}, MAVLink 1 {}, foreign {}, unhandled {}, NaN controls {}, clamped controls {}, connections {}, transport drops {}", c.garbage_datagrams, c.bad_frames, c.mavlink1_refused, c.foreign_messages, c.unhandled_messages, c.refused_controls, c.clamped_controls, self.transport.refused_connections(), self.transport.dropped_datagrams());
        let _ = writeln!(
            s,
            "  answer latency     {} (wall, sample sent to its answer)",
            self.answer_latency.describe()
        );
        let _ = writeln!(
            s,
            "  answer period      {} (wall, between answers)",
            self.answer_period.describe()
        );
        if let Some(stream) = &self.truth_stream {
            let _ = writeln!(s, "  truth stream       {}", stream.describe());
        }
        let p = &self.sim.plant;
        let _ = writeln!(
            s,
            "  vehicle            landed {}, hard landings {}, last touchdown {}",
            p.landed,
            p.hard_landings,
            p.last_touchdown_speed
                .map(|v| format!("{v:.2} m/s"))
                .unwrap_or_else(|| "-".into())
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_keeps_its_grid_and_zero_is_never() {
        // 5000 µs on a 4000 µs clock over 4 s: 200 Hz (not 125), plus the first sample's
        let mut r = Rate::every(5000);
        let sent = (1..=1000u64).filter(|k| r.take(k * 4000)).count();
        assert_eq!(sent, 801);
        let mut never = Rate::every(0);
        assert!(!(1..=100u64).any(|k| never.take(k * 4000)));
        // every sample at an interval below the period
        let mut fast = Rate::every(1000);
        assert!((1..=100u64).all(|k| fast.take(k * 4000)));
    }

    #[test]
    fn timing_quantiles() {
        let mut t = Timing::default();
        assert_eq!(t.quantile_us(0.5), None);
        assert_eq!(t.describe(), "-");
        for us in 1..=100u64 {
            t.record(Duration::from_micros(us));
        }
        t.record(Duration::from_secs(1));
        assert_eq!(t.quantile_us(0.5), Some(51));
        assert_eq!(t.quantile_us(0.99), Some(100));
        assert_eq!(t.quantile_us(1.0), Some(1_000_000));
        assert_eq!(t.max_us(), 1_000_000);
        assert_eq!(t.count(), 101);
    }

    fn actuators(controls: [f32; 4], armed: bool) -> HIL_ACTUATOR_CONTROLS_DATA {
        let mut c = [0.0; 16];
        c[..4].copy_from_slice(&controls);
        HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: 0,
            flags: HilActuatorControlsFlags::empty(),
            controls: c,
            mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
        }
    }

    #[test]
    fn controls_are_checked() {
        assert_eq!(
            motor_controls(&actuators([0.5, 0.5, 0.5, 0.5], true)),
            ControlsVerdict::Accepted {
                controls: [0.5; 4],
                armed: true,
                clamped: false
            }
        );
        assert_eq!(
            motor_controls(&actuators([1.5, -0.2, 0.5, 0.5], false)),
            ControlsVerdict::Accepted {
                controls: [1.0, 0.0, 0.5, 0.5],
                armed: false,
                clamped: true
            }
        );
        assert_eq!(
            motor_controls(&actuators([f32::NAN, 0.5, 0.5, 0.5], true)),
            ControlsVerdict::Refused
        );
        assert_eq!(
            motor_controls(&actuators([0.5, f32::INFINITY, 0.5, 0.5], true)),
            ControlsVerdict::Refused
        );
    }

    #[test]
    fn fields_updated_follow_px4_groups() {
        let imu = ImuSample {
            time: 0.0,
            accel: nalgebra::Vector3::zeros(),
            gyro: nalgebra::Vector3::zeros(),
            mag: Some(nalgebra::Vector3::new(0.2, 0.0, 0.4)),
            baro: Some(crate::sensors::BaroSample {
                pressure: 950.0,
                pressure_altitude: 500.0,
                temperature: 15.0,
            }),
        };
        let bits = |m: MavMessage| match m {
            MavMessage::HIL_SENSOR(s) => s.fields_updated.bits(),
            _ => unreachable!(),
        };
        assert_eq!(
            bits(hil_sensor(&imu, 1, true, true)),
            0x7 | 0x38 | 0x1C0 | 0x1A00
        );
        assert_eq!(bits(hil_sensor(&imu, 1, false, true)), 0x7 | 0x38 | 0x1A00);
        let imu_only = ImuSample {
            mag: None,
            baro: None,
            ..imu
        };
        assert_eq!(bits(hil_sensor(&imu_only, 1, true, true)), 0x3F);
    }

    #[test]
    fn speeds_parse() {
        assert_eq!("max".parse::<Speed>().unwrap(), Speed::Max);
        assert_eq!("10".parse::<Speed>().unwrap(), Speed::Factor(10.0));
        assert!("-1".parse::<Speed>().is_err());
        assert!("fast".parse::<Speed>().is_err());
    }
}
