//! The flight: a plant and an autopilot flown together in-process, the steps sent through the
//! link's own parsers, the streams at their rates, and the invariants checked every period.

use std::panic::{catch_unwind, AssertUnwindSafe};

use firmware_sim::sim::{SimConfig, Simulator, TruthRecord};
use kestrel::autopilot::{ActuatorOutput, Autopilot};
use kestrel::commander::mission_items::MissionKind;
use kestrel::commander::{FlightMode, Outcome};
use kestrel::link::gcs::commands::{self, Action};
use kestrel::link::gcs::offboard;
use kestrel::model::{Euler, Vehicle};
use kestrel::params::Params;
use mavlink::dialects::common::{MavCmd, MANUAL_CONTROL_DATA};

use super::*;

/// What became of a command.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    /// Answered by the link itself (a refusal: the `Action` as its Debug text, so that the
    /// link's answers may grow without this module knowing them).
    Link(String),
    /// Accepted by the link with nothing to do.
    Accepted,
    /// The commander's answer.
    Commander(Outcome),
}

impl Reply {
    /// DENIED, by the link or the commander.
    pub fn denied(&self) -> bool {
        match self {
            Reply::Link(a) => a.contains("DENIED") || a.starts_with("Denied"),
            Reply::Commander(o) => matches!(o, Outcome::Denied(_)),
            Reply::Accepted => false,
        }
    }
}

struct Stream<T> {
    what: T,
    period: f64,
    next: f64,
    refused: bool,
}

/// The test's parameters.
pub fn params(controller: Controller, fence_action: i32) -> Params {
    let mut p = Params::default();
    p.set("KES_CTRL", controller.kes_ctrl()).unwrap();
    p.set("MIS_TAKEOFF_ALT", HOVER_HEIGHT as f32).unwrap();
    p.set("GF_MAX_VER_DIST", FENCE_VERTICAL as f32).unwrap();
    // not a parameter yet on today's code: Limits checks FENCE_HORIZONTAL all the same
    let _ = p.set("GF_MAX_HOR_DIST", FENCE_HORIZONTAL as f32);
    p.set("GF_ACTION", fence_action as f32).unwrap();
    p.set("RTL_RETURN_ALT", RTL_RETURN_ALT as f32).unwrap();
    p
}

/// A plant and an autopilot flown together, with the streams, the invariants and a log.
pub struct Flight {
    pub sim: Simulator,
    pub ap: Autopilot,
    pub monitor: Monitor,
    /// Check the invariants every period (the regression tests measure their own).
    pub check: bool,
    pub log: Vec<String>,
    offboard: Option<Stream<Setpoint>>,
    sticks: Option<Stream<Sticks>>,
    last_mode: FlightMode,
    last_armed: bool,
    pub last_output: ActuatorOutput,
}

impl Flight {
    pub fn new(controller: Controller, fence_action: i32, seed: u64) -> Self {
        let sim = Simulator::new(SimConfig {
            seed,
            ..SimConfig::default()
        })
        .expect("the default plant");
        let mut ap = Autopilot::new(Vehicle::draganflyer(), params(controller, fence_action), DT)
            .expect("the default autopilot");
        ap.set_truth_origin(plant_home());
        let monitor = Monitor::new(Limits::of(&ap));
        let last_mode = ap.commander.mode;
        Self {
            sim,
            ap,
            monitor,
            check: true,
            log: vec![],
            offboard: None,
            sticks: None,
            last_mode,
            last_armed: false,
            last_output: ActuatorOutput {
                controls: [0.0; 4],
                armed: false,
            },
        }
    }

    pub fn now(&self) -> f64 {
        self.sim.time()
    }

    pub fn truth(&self) -> TruthRecord {
        self.sim.truth()
    }

    fn note(&mut self, text: impl AsRef<str>) {
        let line = format!("    {:8.3} s  {}", self.now(), text.as_ref());
        self.log.push(line);
    }

    /// The last `n` lines of the log.
    pub fn tail(&self, n: usize) -> String {
        let from = self.log.len().saturating_sub(n);
        self.log[from..].join("\n")
    }

    fn violation(&self, invariant: Invariant, detail: String) -> Violation {
        Violation {
            invariant,
            signature: self.signature(invariant, &detail),
            at: self.now(),
            detail,
            log: self.tail(40),
        }
    }

    /// A violation's kind: the invariant's own words and the mode it happened in.
    fn signature(&self, invariant: Invariant, detail: &str) -> String {
        let c = &self.ap.commander;
        let mode = c.mode.px4_name();
        let words = |n: usize| {
            detail
                .split_whitespace()
                .take(n)
                .collect::<Vec<_>>()
                .join(" ")
        };
        match invariant {
            Invariant::GroundArmed => format!(
                "{} in {mode}, landed state {:?}",
                if self.monitor.flew {
                    "after a flight"
                } else {
                    "before any flight"
                },
                c.landed_state()
            ),
            Invariant::Speed => format!("{} in {mode}", words(1)),
            Invariant::Geofence => {
                format!("GF_ACTION {} in {mode}", self.monitor.limits.fence_action)
            }
            Invariant::Integrator => words(3),
            Invariant::NonFiniteOutput => format!("in {mode}"),
            // the message without its numbers
            Invariant::Panic | Invariant::Setup => detail
                .chars()
                .filter(|ch| !ch.is_ascii_digit())
                .take(80)
                .collect(),
        }
    }

    /// Sends a command as a link does: parsed, then the commander's answer.
    pub fn command(&mut self, c: &Command) -> Reply {
        let ctx = commands::Context {
            home_altitude: self.ap.commander.home_geo.map(|g| g.altitude),
        };
        let reply = match commands::parse(&c.wire(), &ctx) {
            Action::Forward(request) => {
                let outcome = self.ap.request(request);
                self.note(format!("{c} -> {request:?} -> {outcome:?}"));
                Reply::Commander(outcome)
            }
            Action::Accept => Reply::Accepted,
            other => Reply::Link(format!("{other:?}")),
        };
        if !matches!(reply, Reply::Commander(_)) {
            self.note(format!("{c} -> link: {reply:?}"));
        }
        self.drain_messages();
        reply
    }

    fn set_mode(&mut self, mode: FlightMode) -> Reply {
        let custom = mode.custom_mode();
        let (main, sub) = ((custom >> 16) & 0xff, custom >> 24);
        self.command(&Command::long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        ))
    }

    /// Does what a step does (before its wait).
    pub fn act(&mut self, act: &Act) {
        match act {
            Act::Command(c) => {
                self.command(c);
            }
            Act::Offboard {
                setpoint,
                rate,
                engage,
            } => {
                self.note(format!("offboard stream: {setpoint} at {rate} Hz"));
                self.offboard = Some(Stream {
                    what: *setpoint,
                    period: 1.0 / rate,
                    next: self.now(),
                    refused: false,
                });
                self.send_streams();
                if *engage {
                    self.set_mode(FlightMode::Offboard);
                }
            }
            Act::StopOffboard => {
                self.note("offboard stream stopped");
                self.offboard = None;
            }
            Act::Sticks {
                sticks,
                rate,
                engage,
            } => {
                self.note(format!("manual stream: {sticks} at {rate} Hz"));
                self.sticks = Some(Stream {
                    what: *sticks,
                    period: 1.0 / rate,
                    next: self.now(),
                    refused: false,
                });
                self.send_streams();
                if let Some(m) = engage {
                    self.set_mode(*m);
                }
            }
            Act::StopSticks => {
                self.note("manual stream stopped");
                self.sticks = None;
            }
            Act::Mission { plan, start } => {
                self.note(format!("mission uploaded: {plan}"));
                self.ap.set_mission(MissionKind::Mission, plan.items());
                if *start {
                    self.command(&Command::long(
                        MavCmd::MAV_CMD_MISSION_START,
                        [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    ));
                }
            }
        }
    }

    /// Starts (or replaces) an offboard stream without asking for OFFBOARD.
    pub fn stream_offboard(&mut self, setpoint: Setpoint, rate: f64) {
        self.act(&Act::Offboard {
            setpoint,
            rate,
            engage: false,
        });
    }

    pub fn stop_offboard(&mut self) {
        self.act(&Act::StopOffboard);
    }

    fn send_streams(&mut self) {
        let now = self.now();
        let frame = offboard::Frame {
            origin: self.ap.origin(),
            home_altitude: self.ap.commander.home_geo.map(|g| g.altitude),
            yaw: Euler::from_quaternion(&self.ap.state().attitude).yaw,
        };
        let mut refusal = None;
        if let Some(s) = &mut self.offboard {
            while s.next <= now + 1e-9 {
                s.next += s.period;
                match s.what.decode(&frame) {
                    Ok(sp) => self.ap.offboard_setpoint(&sp),
                    Err(e) if !s.refused => {
                        s.refused = true;
                        refusal = Some(e);
                    }
                    Err(_) => {}
                }
            }
        }
        if let Some(e) = refusal {
            self.note(format!("offboard setpoint refused by the link: {e}"));
        }
        if let Some(s) = &mut self.sticks {
            while s.next <= now + 1e-9 {
                s.next += s.period;
                let m = s.what;
                self.ap
                    .manual_input(&offboard::manual(&MANUAL_CONTROL_DATA {
                        x: m.x,
                        y: m.y,
                        z: m.z,
                        r: m.r,
                        target: 1,
                        ..Default::default()
                    }));
            }
        }
    }

    fn drain_messages(&mut self) {
        let texts = std::mem::take(&mut self.ap.commander.messages);
        for t in texts {
            self.note(format!("STATUSTEXT \"{t}\""));
        }
    }

    /// One sensor period, with the streams, the log and (when `check`) the invariants.
    pub fn period(&mut self) -> Result<ActuatorOutput, Violation> {
        self.send_streams();
        let home = plant_home();
        let out = firmware_sim::direct::fly_one_period(&mut self.sim, &mut self.ap, &home);
        self.last_output = out;
        self.drain_messages();
        let c = &self.ap.commander;
        let (mode, armed) = (c.mode, c.armed);
        if mode != self.last_mode || armed != self.last_armed {
            let t = self.truth();
            let text = format!(
                "{} {}, landed state {:?}, truth at {:.1} m (NED {:.1}, {:.1}, {:.1}), speed {:.2} m/s",
                if armed { "armed" } else { "disarmed" },
                mode.px4_name(),
                c.landed_state(),
                -t.position.z,
                t.position.x,
                t.position.y,
                t.position.z,
                t.velocity.norm()
            );
            self.note(text);
            self.last_mode = mode;
            self.last_armed = armed;
        }
        if self.check {
            let truth = self.sim.truth();
            let now = self.now();
            if let Err((invariant, detail)) = self.monitor.check(&self.ap, &out, &truth, now) {
                let t = truth;
                let detail = format!(
                    "{detail}; truth NED ({:.2}, {:.2}, {:.2}) velocity ({:.2}, {:.2}, {:.2})",
                    t.position.x,
                    t.position.y,
                    t.position.z,
                    t.velocity.x,
                    t.velocity.y,
                    t.velocity.z
                );
                return Err(self.violation(invariant, detail));
            }
        }
        Ok(out)
    }

    /// Flies `seconds`.
    pub fn fly(&mut self, seconds: f64) -> Result<(), Violation> {
        let n = (seconds / DT).round() as u64;
        for _ in 0..n {
            self.period()?;
        }
        Ok(())
    }

    /// Flies until `done` holds (true) or `seconds` pass (false).
    pub fn fly_until(
        &mut self,
        seconds: f64,
        mut done: impl FnMut(&Flight) -> bool,
    ) -> Result<bool, Violation> {
        let n = (seconds / DT).round() as u64;
        for _ in 0..n {
            self.period()?;
            if done(self) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Boots until the autopilot is ready to arm (and 2 s have passed).
    pub fn boot(&mut self) -> Result<(), Violation> {
        let ready = self.fly_until(30.0, |f| f.ap.status().ready() && f.now() > 2.0)?;
        if !ready {
            return Err(self.violation(Invariant::Setup, "not ready to arm in 30 s".into()));
        }
        Ok(())
    }

    /// Boots, arms and takes off to 10 m (NAV_TAKEOFF with NaN altitude: MIS_TAKEOFF_ALT), and
    /// flies until the vehicle holds there.
    pub fn hover_at_10m(&mut self) -> Result<(), Violation> {
        self.boot()?;
        let nan = f32::NAN;
        self.command(&Command::long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ));
        self.command(&Command::long(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [nan, 0.0, 0.0, nan, nan, nan, nan],
        ));
        let start = self.now();
        let steady = self.fly_until(30.0, |f| {
            let t = f.truth();
            f.now() - start > 8.0
                && f.ap.commander.mode == FlightMode::Hold
                && (-t.position.z - HOVER_HEIGHT).abs() < 0.3
                && t.velocity.norm() < 0.2
        })?;
        if !steady {
            let t = self.truth();
            return Err(self.violation(
                Invariant::Setup,
                format!(
                    "no steady hover at 10 m 30 s after the takeoff: at {:.2} m, {:?}",
                    -t.position.z, self.ap.commander.mode
                ),
            ));
        }
        self.note("hovering at 10 m: the sequence starts");
        Ok(())
    }
}

/// What a case flew: simulated seconds (all of it, boot and takeoff included).
#[derive(Clone, Copy, Debug, Default)]
pub struct Flown {
    pub simulated: f64,
}

fn panic_text(e: &(dyn std::any::Any + Send)) -> String {
    e.downcast_ref::<String>()
        .cloned()
        .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "(no message)".into())
}

/// Flies a case from its start through its steps and the tail, the invariants checked every
/// period. A panic anywhere is a violation too.
pub fn fly(case: &Case) -> Result<Flown, Box<Violation>> {
    let mut f = Flight::new(case.controller, case.fence_action, case.seed);
    let run = |f: &mut Flight| -> Result<(), Violation> {
        match case.start {
            Start::Hovering => f.hover_at_10m()?,
            Start::Ground => f.boot()?,
        }
        for (k, step) in case.steps.iter().enumerate() {
            f.note(format!("step {}: {}", k + 1, step.act));
            f.act(&step.act);
            f.fly(step.wait)?;
        }
        f.note("tail");
        f.fly(TAIL)
    };
    match catch_unwind(AssertUnwindSafe(|| run(&mut f))) {
        Ok(Ok(())) => Ok(Flown { simulated: f.now() }),
        Ok(Err(v)) => Err(Box::new(v)),
        Err(e) => {
            let why = format!("panicked: {}", panic_text(e.as_ref()));
            Err(Box::new(f.violation(Invariant::Panic, why)))
        }
    }
}
