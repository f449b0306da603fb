//! The per-step work of both processes, without the transports, for an instruction count:
//! the plant's step (physics, sensors, HIL frames encoded, the truth-log row, the answer
//! decoded) and the autopilot's (the frames decoded, `Autopilot::on_imu`, the answer encoded),
//! hovering at 10 m after a takeoff. Only `measured` is counted:
//!
//! ```text
//! cargo build --release -p firmware-sim --example step_cost
//! valgrind --tool=callgrind --toggle-collect='*step_cost*measured*' \
//!     target/release/examples/step_cost [--seconds 20] [--fence] [--lqr] [--truth] [--truth-log]
//! callgrind_annotate --inclusive=yes callgrind.out.PID | head -40
//! ```
//!
//! Total instructions / steps = per step; `--inclusive` splits them between `Autopilot::on_imu`,
//! `Simulator::advance` and the rest. It also prints a hash of the answers (and of the truth
//! log with `--truth-log`) and the final position's bits, so that a change can be checked to
//! change no result bit (same flags, same hashes).
//! `--fence` loads a fence (an inclusion polygon and an exclusion circle around home), `--goto N`
//! flies N m north in the counted part (with `--fence`, 300 crosses it), `--lqr`
//! flies the LQ-servo, `--truth` flies on ground truth (the plant sends ODOMETRY and
//! HIL_STATE_QUATERNION every step, as it does when Kestrel asks for them).

use std::hash::Hasher;
use std::hint::black_box;
use std::io::Write;

use firmware_sim::hil::ControlsVerdict;
use firmware_sim::hil::{hil_gps, hil_sensor, hil_state_quaternion, motor_controls, odometry};
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use firmware_sim::truth::TruthLog;
use kestrel::autopilot::Autopilot;
use kestrel::commander::mission_items::{cmd, frame, MissionItem, MissionKind};
use kestrel::commander::{Reposition, Request};
use kestrel::link::codec::{decode_datagram, frame_v2, header, recycle};
use kestrel::link::hil::{
    actuator_message, gps_from_hil_gps, imu_from_hil_sensor, truth_from_hil_state,
    truth_from_odometry,
};
use kestrel::mavlink::dialects::common::MavMessage;
use kestrel::model::geodesy::GeoPoint;
use kestrel::model::Vehicle;
use kestrel::params::Params;
use nalgebra::Vector3;

/// A writer that only hashes what it is given.
struct HashWriter(std::collections::hash_map::DefaultHasher);

impl Write for HashWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

struct PlantSide {
    sim: Simulator,
    home: GeoPoint,
    truth_frames: bool,
    pending: Vec<u8>,
    sequence: u8,
    /// The truth log's CSV (`--truth-log`: its rows cost more than the rest of the step).
    log: Option<TruthLog<HashWriter>>,
}

impl PlantSide {
    fn push(&mut self, msg: &MavMessage) {
        let h = header(1, 51, self.sequence);
        self.sequence = self.sequence.wrapping_add(1);
        self.pending.extend_from_slice(frame_v2(h, msg).raw_bytes());
    }

    /// Measures the state and encodes its frames, as `HilSession::prepare_sample`.
    fn prepare(&mut self) {
        let t_us = self.sim.time_us();
        let out = self.sim.sample();
        self.pending.clear();
        let truth = self.sim.truth();
        if self.truth_frames {
            self.push(&odometry(&truth));
        }
        self.push(&hil_sensor(&out.imu, t_us, true, true));
        if let Some(g) = out.gps {
            self.push(&hil_gps(&g, t_us));
        }
        if self.truth_frames {
            let g = self.sim.plant.vehicle.gravity;
            self.push(&hil_state_quaternion(&truth, &self.home, g));
        }
    }

    /// Takes the answer, steps one period and logs it.
    fn step(&mut self, answer: &[u8]) {
        let batch = decode_datagram(answer);
        let mut verdict = None;
        for d in &batch.messages {
            if let MavMessage::HIL_ACTUATOR_CONTROLS(m) = &d.message {
                verdict = Some(motor_controls(m));
            }
        }
        recycle(batch.messages);
        if let Some(ControlsVerdict::Accepted {
            controls, armed, ..
        }) = verdict
        {
            self.sim.set_motors(&controls, armed);
        }
        self.sim.advance();
        if let Some(log) = &mut self.log {
            log.record(&self.sim.truth()).unwrap();
        }
    }
}

struct AutopilotSide {
    ap: Autopilot,
    answer: Vec<u8>,
    sequence: u8,
    answers: std::collections::hash_map::DefaultHasher,
}

impl AutopilotSide {
    /// The frames of one datagram in order, as the scheduler takes them; the answer encoded.
    fn step(&mut self, datagram: &[u8]) {
        let batch = decode_datagram(datagram);
        self.answer.clear();
        for d in &batch.messages {
            match &d.message {
                MavMessage::HIL_SENSOR(s) => {
                    if let Some(imu) = imu_from_hil_sensor(s) {
                        let out = self.ap.on_imu(&imu);
                        for c in out.controls {
                            self.answers.write_u64(c.to_bits());
                        }
                        let h = header(1, 1, self.sequence);
                        self.sequence = self.sequence.wrapping_add(1);
                        let msg = actuator_message(s.time_usec, &out);
                        self.answer.extend_from_slice(frame_v2(h, &msg).raw_bytes());
                    }
                }
                MavMessage::HIL_GPS(g) => self.ap.on_gps(&gps_from_hil_gps(g)),
                MavMessage::HIL_STATE_QUATERNION(s) => {
                    if let Some(t) = truth_from_hil_state(s) {
                        self.ap.on_hil_state(s.time_usec, &t);
                    }
                }
                MavMessage::ODOMETRY(o) => {
                    if let Some(t) = truth_from_odometry(o) {
                        self.ap.on_odometry(&t);
                    }
                }
                _ => {}
            }
        }
        recycle(batch.messages);
        // what the scheduler does with them (sent to the links)
        self.ap.commander.messages.clear();
        self.ap.commander.mission.reached.clear();
    }
}

fn one_period(plant: &mut PlantSide, ap: &mut AutopilotSide) {
    plant.prepare();
    ap.step(&plant.pending);
    plant.step(&ap.answer);
}

/// The counted part: `steps` periods.
#[inline(never)]
fn measured(plant: &mut PlantSide, ap: &mut AutopilotSide, steps: usize) {
    for _ in 0..steps {
        one_period(plant, ap);
    }
    black_box(&plant.sim.plant.state);
}

fn fence_items(home: &GeoPoint) -> Vec<MissionItem> {
    let item = |command: u16, param: f32, north: f64, east: f64| {
        let g = home.offset(&Vector3::new(north, east, 0.0));
        MissionItem {
            command,
            frame: frame::GLOBAL,
            params: [param, 0.0, 0.0, 0.0],
            x: (g.latitude * 1e7).round() as i32,
            y: (g.longitude * 1e7).round() as i32,
            z: 0.0,
            autocontinue: true,
        }
    };
    let v = cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION;
    let mut items: Vec<_> = [
        (-200.0, -200.0),
        (200.0, -200.0),
        (250.0, 0.0),
        (200.0, 200.0),
    ]
    .iter()
    .chain(&[(-200.0, 200.0), (-250.0, 0.0)])
    .map(|&(n, e)| item(v, 6.0, n, e))
    .collect();
    items.push(item(cmd::NAV_FENCE_CIRCLE_EXCLUSION, 20.0, 100.0, 100.0));
    items
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |f: &str| args.iter().any(|a| a == f);
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .map_or(20.0, |i| args[i + 1].parse().expect("seconds"));
    let (fence, lqr, truth) = (flag("--fence"), flag("--lqr"), flag("--truth"));
    let truth_log = flag("--truth-log");
    let goto: Option<f64> = args
        .iter()
        .position(|a| a == "--goto")
        .map(|i| args[i + 1].parse().expect("metres north"));

    let mut params = Params::default();
    params.set("MIS_TAKEOFF_ALT", 10.0).unwrap();
    if lqr {
        params.set("KES_CTRL", 1.0).unwrap();
    }
    if truth {
        params.set("KES_EST_SRC", 1.0).unwrap();
    }
    let sim = Simulator::new(SimConfig::default()).unwrap();
    let home = SensorConfig::default().home;
    let mut plant = PlantSide {
        sim,
        home,
        truth_frames: truth,
        pending: Vec::with_capacity(512),
        sequence: 0,
        log: truth_log.then(|| TruthLog::new(HashWriter(Default::default())).unwrap()),
    };
    let mut ap = AutopilotSide {
        ap: Autopilot::new(Vehicle::draganflyer(), params, 0.004).unwrap(),
        answer: Vec::with_capacity(64),
        sequence: 0,
        answers: Default::default(),
    };
    if fence {
        let items = fence_items(&home);
        ap.ap.set_mission(MissionKind::Fence, items);
    }
    // the boot, the takeoff and 10 s of hover: not counted
    let mut armed_at = None;
    while plant.sim.time() < 60.0 {
        one_period(&mut plant, &mut ap);
        if armed_at.is_none() && ap.ap.status().ready() && plant.sim.time() > 2.0 {
            let a = ap.ap.request(Request::Arm { force: false });
            let t = ap.ap.request(Request::Takeoff { altitude: None });
            println!("arm {a:?}, takeoff {t:?} at {:.3} s", plant.sim.time());
            armed_at = Some(plant.sim.time());
        }
        if armed_at.is_some_and(|t| plant.sim.time() > t + 20.0) {
            break;
        }
    }
    assert!(armed_at.is_some(), "never ready to arm");
    if let Some(north) = goto {
        let there = home.offset(&Vector3::new(north, 0.0, 0.0));
        let r = ap.ap.request(Request::Reposition(Reposition {
            latitude: Some(there.latitude),
            longitude: Some(there.longitude),
            ..Reposition::default()
        }));
        println!("go {north} m north: {r:?}");
    }
    let steps = (seconds / 0.004).round() as usize;
    let start = std::time::Instant::now();
    measured(&mut plant, &mut ap, steps);
    let wall = start.elapsed();
    let t = plant.sim.truth();
    println!(
        "{steps} steps counted ({seconds} s simulated{}{}{}), {:.2} µs a step of wall time; at {:.3} s: \
         height {:.3} m, mode {:?}",
        if fence { ", fence" } else { "" },
        if lqr { ", lqr" } else { "" },
        if truth { ", on truth" } else { "" },
        wall.as_secs_f64() * 1e6 / steps as f64,
        plant.sim.time(),
        -t.position.z,
        ap.ap.commander.mode,
    );
    let log = plant
        .log
        .map(|l| format!("{:016x}", l.into_inner().0.finish()));
    println!(
        "truth log hash {}, answers hash {:016x}, final state {:?}",
        log.as_deref().unwrap_or("-"),
        ap.answers.finish(),
        t.position.map(f64::to_bits).as_slice(),
    );
}
