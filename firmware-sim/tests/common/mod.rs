// Shared set-up for the plant's integration tests: the seeds' ideal vehicle, open-loop runs, a
// stand-in autopilot; the plant in a thread and the waits come from `testkit`.
#![allow(dead_code)]

use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::model::Vehicle;

/// The seeds' ideal vehicle (no aerodynamics), noiseless sensors, starting from `scenario`.
pub fn ideal(scenario: &str) -> Simulator {
    Simulator::new(SimConfig {
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse(scenario, "test.toml").unwrap(),
        ..SimConfig::default()
    })
    .unwrap()
}

/// Runs `seconds` of simulated time with fixed rotor speeds (rad/s), rotors starting there.
pub fn run_open_loop(sim: &mut Simulator, rotor_speed: [f64; 4], seconds: f64) {
    let max = sim.plant.vehicle.max_rotor_speed;
    sim.plant.state.rotor_speed = rotor_speed.into();
    let controls = rotor_speed.map(|w| w / max);
    let steps = (seconds * 1e6 / sim.period_us() as f64).round() as usize;
    for _ in 0..steps {
        sim.set_motors(&controls, true);
        sim.advance();
    }
}

pub const EIGHT_METRES_UP: &str = "[initial]\nposition = [0.0, 0.0, -8.0]\n";

use kestrel::link::codec::{decode_datagram, encode_v1, encode_v2, header};
use kestrel::mavlink::dialects::common::*;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};
// the plant in a thread, bounded waits and temporary folders, shared with kestrel's tests
// each test crate uses a part of these, as of the rest of this module
#[allow(unused_imports)]
pub use testkit::{start_plant, Deadline, Plant, TempDir, WAIT};

/// A stand-in autopilot on its own socket.
pub struct FakeAutopilot {
    pub sock: UdpSocket,
    pub plant: SocketAddr,
    seq: u8,
}

impl FakeAutopilot {
    pub fn new(plant: SocketAddr) -> Self {
        // port 0: the OS picks a free port, so tests (and two `cargo test` runs) never collide
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(WAIT)).unwrap();
        Self {
            sock,
            plant,
            seq: 0,
        }
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let bytes = encode_v2(header(1, 1, self.seq), msg);
        self.seq = self.seq.wrapping_add(1);
        self.sock.send_to(&bytes, self.plant).unwrap();
    }

    pub fn send_v1(&mut self, msg: &MavMessage) {
        let bytes = encode_v1(header(1, 1, self.seq), msg);
        self.sock.send_to(&bytes, self.plant).unwrap();
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.sock.send_to(bytes, self.plant).unwrap();
    }

    /// A PX4 autopilot's HEARTBEAT, flags built explicitly.
    pub fn heartbeat_message() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    pub fn heartbeat(&mut self) {
        self.send(&Self::heartbeat_message());
    }

    /// The next HIL_SENSOR (and what else came before it or in its datagram: a sample's
    /// frames travel together), or None when none came within [`WAIT`] of wall time (a
    /// silence, or only other messages).
    pub fn next_sensor(&self) -> Option<(HIL_SENSOR_DATA, Vec<MavMessage>)> {
        let deadline = Instant::now() + WAIT;
        let mut buf = [0u8; 2048];
        let mut others = Vec::new();
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            self.sock
                .set_read_timeout(Some(left.max(Duration::from_millis(1))))
                .unwrap();
            let n = self.sock.recv(&mut buf).ok()?;
            let mut sensor = None;
            for d in decode_datagram(&buf[..n]).messages {
                match d.message {
                    MavMessage::HIL_SENSOR(s) if sensor.is_none() => sensor = Some(s),
                    m => others.push(m),
                }
            }
            if let Some(s) = sensor {
                return Some((s, others));
            }
        }
    }

    /// The next datagram's messages, or None when none came within [`WAIT`].
    pub fn datagram(&self) -> Option<Vec<MavMessage>> {
        let mut buf = [0u8; 2048];
        self.sock.set_read_timeout(Some(WAIT)).unwrap();
        let n = self.sock.recv(&mut buf).ok()?;
        Some(
            decode_datagram(&buf[..n])
                .messages
                .into_iter()
                .map(|d| d.message)
                .collect(),
        )
    }

    /// The sample the plant waits on after the first answer: the last one before the stream
    /// pauses for `quiet` (samples of the running clock sent before the answer arrived may come
    /// first); bounded by [`WAIT`] overall.
    pub fn pending_sensor(&self, quiet: Duration) -> HIL_SENSOR_DATA {
        let deadline = Deadline::new(WAIT, "a pause in the samples after the first answer");
        let mut buf = [0u8; 2048];
        let mut last = None;
        loop {
            self.sock.set_read_timeout(Some(quiet)).unwrap();
            let Ok(n) = self.sock.recv(&mut buf) else {
                break;
            };
            for d in decode_datagram(&buf[..n]).messages {
                if let MavMessage::HIL_SENSOR(s) = d.message {
                    last = Some(s);
                }
            }
            deadline.check();
        }
        last.unwrap_or_else(|| panic!("no HIL_SENSOR from the plant at {}", self.plant))
    }

    /// The next HIL_SENSOR, or a panic that says what did not come.
    pub fn sensor(&self) -> (HIL_SENSOR_DATA, Vec<MavMessage>) {
        self.next_sensor().unwrap_or_else(|| {
            panic!(
                "no HIL_SENSOR from the plant at {} within {WAIT:?} of wall time",
                self.plant
            )
        })
    }

    /// The next HIL_SENSOR stamped after `t`, skipping resends of the sample at `t` (the plant
    /// resends a pending sample every `resend_after`, and a loaded machine may answer later
    /// than that); what else came is returned, resends' included.
    pub fn sensor_after(&self, t: u64) -> (HIL_SENSOR_DATA, Vec<MavMessage>) {
        let deadline = Deadline::new(WAIT, "a HIL_SENSOR after the answered one");
        let mut all = Vec::new();
        loop {
            let (s, others) = self.sensor();
            all.extend(others);
            if s.time_usec != t {
                return (s, all);
            }
            deadline.check();
        }
    }

    pub fn actuators(&mut self, time_usec: u64, controls: [f32; 4], armed: bool) {
        let mut c = [0.0f32; 16];
        c[..4].copy_from_slice(&controls);
        self.send(&MavMessage::HIL_ACTUATOR_CONTROLS(
            HIL_ACTUATOR_CONTROLS_DATA {
                time_usec,
                flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                controls: c,
                mode: if armed {
                    MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                } else {
                    MavModeFlag::empty()
                },
            },
        ));
    }
}

use kestrel::autopilot::{ActuatorOutput, Autopilot};

/// Feeds one sensor period of `sim` to `ap` as the HIL link would, returns its output.
pub fn autopilot_step(sim: &mut Simulator, ap: &mut Autopilot) -> ActuatorOutput {
    let home = firmware_sim::sensors::SensorConfig::default().home;
    firmware_sim::direct::fly_one_period(sim, ap, &home)
}
