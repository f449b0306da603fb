//! The invariants, checked every sensor period: what each one is and why is in
//! `tests/flight_envelope.rs`'s module documentation.

use std::fmt;

use firmware_sim::sim::TruthRecord;
use kestrel::autopilot::{ActuatorOutput, Autopilot};
use kestrel::commander::{FlightMode, OffboardSetpoint};
use kestrel::params::Params;

use super::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Invariant {
    /// The start could not be reached (no takeoff to 10 m): not an invariant, but a failure.
    Setup,
    GroundArmed,
    Speed,
    Geofence,
    Integrator,
    NonFiniteOutput,
    Panic,
}

#[derive(Clone, Debug)]
pub struct Violation {
    pub invariant: Invariant,
    /// What broke it, in few words and without numbers ("descent in OFFBOARD"): the bench
    /// groups violations by it.
    pub signature: String,
    /// Simulated time, s.
    pub at: f64,
    pub detail: String,
    /// The flight's last events.
    pub log: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:?} ({}) at t = {:.3} s: {}\n  last events:\n{}",
            self.invariant, self.signature, self.at, self.detail, self.log
        )
    }
}

/// The limits, read from the parameters (and the land detector's configuration).
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub disarm_preflight: f64,
    pub disarm_land: f64,
    pub land_detect: f64,
    /// LNDMC_XY_VEL_MAX and LNDMC_Z_VEL_MAX: slower, a vehicle on its legs is still.
    pub still_xy: f64,
    pub still_z: f64,
    pub xy_speed: f64,
    pub up_speed: f64,
    pub down_speed: f64,
    pub fence_horizontal: f64,
    pub fence_vertical: f64,
    pub fence_action: i32,
}

impl Limits {
    pub fn of(ap: &Autopilot) -> Self {
        let p = |n: &str| ap.params.get(n) as f64;
        let ld = ap.commander.config.land_detector;
        Self {
            disarm_preflight: p("COM_DISARM_PRFLT"),
            disarm_land: p("COM_DISARM_LAND"),
            land_detect: ld.contact_time + ld.hold_time,
            still_xy: ld.max_horizontal_speed,
            still_z: ld.max_vertical_speed,
            xy_speed: p("MPC_XY_VEL_MAX"),
            up_speed: p("MPC_Z_VEL_MAX_UP"),
            down_speed: p("MPC_Z_VEL_MAX_DN"),
            // GF_MAX_HOR_DIST may not be a parameter yet: the test's value is checked anyway
            fence_horizontal: Params::index_of("GF_MAX_HOR_DIST")
                .map_or(FENCE_HORIZONTAL, |_| p("GF_MAX_HOR_DIST")),
            fence_vertical: p("GF_MAX_VER_DIST"),
            fence_action: ap.params.get("GF_ACTION") as i32,
        }
    }

    /// How long it may sit on the ground armed: before any flight since arming, and after one.
    pub fn ground_allowance(&self, flew: bool) -> f64 {
        if flew {
            self.land_detect + self.disarm_land + LANDED_MARGIN
        } else {
            self.disarm_preflight + PREFLIGHT_MARGIN
        }
    }
}

/// The integrators of the flying controller, (name, value, bound).
fn integrators(ap: &Autopilot) -> Vec<(&'static str, f64, f64)> {
    ap.integrators()
        .into_iter()
        .map(|i| (i.name, i.value, i.bound))
        .collect()
}

/// The controller's velocity limits do not bound this flight: it flies on tilt (offboard
/// attitude or acceleration setpoints, ALTCTL's sticks horizontally), or with the motors off.
fn free_axes(ap: &Autopilot, out: &ActuatorOutput, truth: &TruthRecord) -> (bool, bool) {
    let c = &ap.commander;
    if !out.armed && !truth.landed {
        return (true, true);
    }
    if c.mode == FlightMode::Offboard {
        let tilt = matches!(
            c.offboard.last,
            Some(OffboardSetpoint::Attitude { .. })
                | Some(OffboardSetpoint::Trajectory {
                    position: None,
                    velocity: None,
                    acceleration: Some(_),
                    ..
                })
        );
        return (tilt, tilt);
    }
    (c.mode == FlightMode::Altitude, false)
}

/// The invariants' memory over one flight.
#[derive(Clone, Debug)]
pub struct Monitor {
    pub limits: Limits,
    was_armed: bool,
    /// Rose above [`LIFTOFF_HEIGHT`] since the last arming.
    pub flew: bool,
    /// On the ground since the last touchdown (hops below LIFTOFF_HEIGHT included: the clock
    /// runs on them while the vehicle is still).
    grounded: bool,
    /// Armed on the ground continuously, s.
    pub ground_armed_for: f64,
    xy_free_until: f64,
    z_free_until: f64,
    /// A breach seen at this time whose action has not shown yet.
    breach: Option<f64>,
    /// Back inside the fence since the last breach (a new breach counts).
    fence_ready: bool,
    /// The highest speeds seen where checked: horizontal, climb, descent.
    pub peak: (f64, f64, f64),
}

impl Monitor {
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            was_armed: false,
            flew: false,
            grounded: true,
            ground_armed_for: 0.0,
            xy_free_until: 0.0,
            z_free_until: 0.0,
            breach: None,
            fence_ready: true,
            peak: (0.0, 0.0, 0.0),
        }
    }

    /// One period's checks after the plant stepped: Err names the broken invariant.
    pub fn check(
        &mut self,
        ap: &Autopilot,
        out: &ActuatorOutput,
        truth: &TruthRecord,
        now: f64,
    ) -> Result<(), (Invariant, String)> {
        let l = self.limits;
        // never a non-finite or out-of-range actuator output
        if !out
            .controls
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        {
            return Err((
                Invariant::NonFiniteOutput,
                format!("controls {:?}", out.controls),
            ));
        }
        // never an integrator past its bound
        for (name, value, bound) in integrators(ap) {
            if !(value.is_finite() && bound.is_finite() && value.abs() <= bound * (1.0 + 1e-9)) {
                return Err((
                    Invariant::Integrator,
                    format!(
                        "{} integrator {name} = {value} beyond its bound {bound}",
                        ap.controller_name()
                    ),
                ));
            }
        }
        // never on the ground armed for longer than the land detector's delays allow
        let height = -truth.position.z;
        if out.armed && !self.was_armed {
            self.flew = false;
            self.ground_armed_for = 0.0;
        }
        self.was_armed = out.armed;
        self.grounded = truth.landed || (self.grounded && height < LIFTOFF_HEIGHT);
        if out.armed && height >= LIFTOFF_HEIGHT {
            self.flew = true;
        }
        // hopping on its legs counts while it is as still as the land detector asks (dragged
        // along the ground by the sticks, it is not a vehicle any detector calls landed)
        let v = truth.velocity;
        let still = v.xy().norm() < l.still_xy && v.z.abs() < l.still_z;
        // a thrust the client sets itself (offboard attitude setpoints) at or above the land
        // detector's low-thrust bar asks to fly, for PX4's detector as for Kestrel's: the clock
        // starts when it ends (a vehicle on the ground held at hover thrust is not landed)
        let c = &ap.commander;
        let thrust_commanded = c.mode == FlightMode::Offboard
            && matches!(c.offboard.last, Some(OffboardSetpoint::Attitude { thrust, .. })
                if thrust >= c.config.land_detector.low_thrust * c.hover_thrust);
        if out.armed && !thrust_commanded && (truth.landed || (self.grounded && still)) {
            self.ground_armed_for += DT;
            let allowed = l.ground_allowance(self.flew);
            if self.ground_armed_for > allowed + 1e-9 {
                return Err((
                    Invariant::GroundArmed,
                    format!(
                        "armed on the ground for {:.2} s (allowed {allowed:.2} s: {}); mode {}, landed state {:?}",
                        self.ground_armed_for,
                        if self.flew {
                            "LNDMC contact + hold + COM_DISARM_LAND + margin, after a flight"
                        } else {
                            "COM_DISARM_PRFLT + margin, no flight since arming"
                        },
                        ap.commander.mode.px4_name(),
                        ap.commander.landed_state()
                    ),
                ));
            }
        } else {
            self.ground_armed_for = 0.0;
        }
        // never faster than the velocity limits (while the controller bounds the velocity)
        let (xy, up, down) = (v.xy().norm(), (-v.z).max(0.0), v.z.max(0.0));
        let (xy_free, z_free) = free_axes(ap, out, truth);
        let grace = |excess: f64| now + SPEED_GRACE + excess.max(0.0) / SPEED_GRACE_BRAKE;
        if xy_free {
            self.xy_free_until = grace(xy - l.xy_speed);
        }
        if z_free {
            self.z_free_until = grace((up - l.up_speed).max(down - l.down_speed));
        }
        if now > self.xy_free_until {
            self.peak.0 = self.peak.0.max(xy);
            if xy > l.xy_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "horizontal speed {xy:.2} m/s > MPC_XY_VEL_MAX {} + {SPEED_MARGIN}; mode {}",
                        l.xy_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        if now > self.z_free_until {
            self.peak.1 = self.peak.1.max(up);
            self.peak.2 = self.peak.2.max(down);
            if up > l.up_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "climb {up:.2} m/s > MPC_Z_VEL_MAX_UP {} + {SPEED_MARGIN} at {height:.1} m; mode {}",
                        l.up_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
            if down > l.down_speed + SPEED_MARGIN {
                return Err((
                    Invariant::Speed,
                    format!(
                        "descent {down:.2} m/s > MPC_Z_VEL_MAX_DN {} + {SPEED_MARGIN} at {height:.1} m; mode {}",
                        l.down_speed,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        // never a geofence breach without its action
        self.fence(ap, out, truth, now)
    }

    fn fence(
        &mut self,
        ap: &Autopilot,
        out: &ActuatorOutput,
        truth: &TruthRecord,
        now: f64,
    ) -> Result<(), (Invariant, String)> {
        let l = self.limits;
        let Some(home) = ap.commander.home_geo else {
            return Ok(());
        };
        // home in the plant's frame: where the autopilot thinks it is, on the ground's truth
        let home = plant_home().ned_to(&home);
        let d = truth.position - home;
        let (horizontal, vertical) = (d.xy().norm(), -d.z);
        let over = |limit: f64, x: f64, margin: f64| limit > 0.0 && x > limit + margin;
        let beyond = over(l.fence_horizontal, horizontal, FENCE_MARGIN_HORIZONTAL)
            || over(l.fence_vertical, vertical, FENCE_MARGIN_VERTICAL);
        let inside =
            !over(l.fence_horizontal, horizontal, 0.0) && !over(l.fence_vertical, vertical, 0.0);
        let acted = !out.armed
            || match l.fence_action {
                2 => ap.commander.mode == FlightMode::Hold,
                // a return without a home lands
                3 => matches!(
                    ap.commander.mode,
                    FlightMode::ReturnToLaunch | FlightMode::Land
                ),
                5 => ap.commander.mode == FlightMode::Land,
                4 => false,
                _ => true,
            };
        if beyond && self.fence_ready && out.armed && !truth.landed {
            self.fence_ready = false;
            self.breach = Some(now);
        }
        if inside {
            self.fence_ready = true;
        }
        if let Some(since) = self.breach {
            if acted {
                self.breach = None;
            } else if now - since > FENCE_REACTION {
                self.breach = None;
                return Err((
                    Invariant::Geofence,
                    format!(
                        "{horizontal:.1} m from home horizontally, {vertical:.1} m above it (GF_MAX_HOR_DIST {}, GF_MAX_VER_DIST {}) for {FENCE_REACTION} s, GF_ACTION {} not taken: mode {}, armed",
                        l.fence_horizontal,
                        l.fence_vertical,
                        l.fence_action,
                        ap.commander.mode.px4_name()
                    ),
                ));
            }
        }
        Ok(())
    }
}
