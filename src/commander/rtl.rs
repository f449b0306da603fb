//! AUTO.RTL: climb to RTL_RETURN_ALT above home if lower, fly home at that altitude, descend to
//! RTL_DESCEND_ALT, wait RTL_LAND_DELAY (−1: stay), land and disarm. Each leg is a trajectory,
//! so the return is smooth and continuous from whatever the vehicle was doing.

use nalgebra::Vector3;

use super::trajectory::Trajectory;
use super::{Commander, FlightMode, Outcome};
use crate::control::{Setpoint, VehicleState};

/// A climb shorter than this is skipped, m.
const MIN_LEG: f64 = 0.1;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RtlPhase {
    Climb,
    Return,
    Descend,
    /// Over home at the descent altitude for this long so far, s.
    Loiter(f64),
    Land,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rtl {
    pub phase: RtlPhase,
    pub home: Vector3<f64>,
    /// The altitude of the return leg and of the descent's end, local NED z.
    pub cruise_z: f64,
    pub descend_z: f64,
}

impl Rtl {
    /// The return from `position` to `home` with RTL_RETURN_ALT and RTL_DESCEND_ALT (m above
    /// home): never below where the vehicle is for the return, never a climb for the descent.
    pub fn plan(
        home: Vector3<f64>,
        position: Vector3<f64>,
        return_alt: f64,
        descend_alt: f64,
    ) -> Self {
        let cruise_z = position.z.min(home.z - return_alt);
        let descend_z = (home.z - descend_alt).max(cruise_z);
        let phase = if position.z - cruise_z > MIN_LEG {
            RtlPhase::Climb
        } else {
            RtlPhase::Return
        };
        Self {
            phase,
            home,
            cruise_z,
            descend_z,
        }
    }

    /// Where the current leg ends (None: no leg, loitering or landing).
    pub fn leg_target(&self, from: &Vector3<f64>) -> Option<Vector3<f64>> {
        match self.phase {
            RtlPhase::Climb => Some(Vector3::new(from.x, from.y, self.cruise_z)),
            RtlPhase::Return => Some(Vector3::new(self.home.x, self.home.y, self.cruise_z)),
            RtlPhase::Descend => Some(Vector3::new(self.home.x, self.home.y, self.descend_z)),
            _ => None,
        }
    }

    /// The leg after the one that ended.
    pub fn next_phase(&mut self) {
        self.phase = match self.phase {
            RtlPhase::Climb => RtlPhase::Return,
            RtlPhase::Return => RtlPhase::Descend,
            RtlPhase::Descend => RtlPhase::Loiter(0.0),
            p => p,
        };
    }
}

impl Commander {
    /// Starts the return from the current reference; refused (with the reason) on the ground or
    /// without home.
    pub(super) fn start_rtl(&mut self, state: &VehicleState) -> Outcome {
        let refuse = |c: &mut Commander, why: &str| {
            c.say(format!("RTL denied: {why}"));
            Outcome::Denied(why.to_string())
        };
        let Some(home) = self.home else {
            return refuse(self, "no home position");
        };
        if !self.armed || self.landed() {
            return refuse(self, "landed");
        }
        if self.mode == FlightMode::ReturnToLaunch {
            return Outcome::Accepted;
        }
        let (position, velocity) = self.reference(state);
        self.cancel_climb_quietly();
        let (destination, rally) = self.return_destination(home, position);
        let mut rtl = Rtl::plan(
            destination,
            position,
            self.config.rtl_return_alt,
            self.config.rtl_descend_alt,
        );
        let target = rtl.leg_target(&position);
        if target.is_none() {
            rtl.next_phase();
        }
        // (a new mode drops the old one's references: set it first)
        self.set_mode(FlightMode::ReturnToLaunch);
        self.path = rtl
            .leg_target(&position)
            .map(|t| Trajectory::new(position, velocity, t, self.auto_limits()));
        self.rtl = Some(rtl);
        match rally {
            Some(k) => self.say(format!(
                "Returning to rally point {k} at {:.0} m above home",
                home.z - rtl.cruise_z
            )),
            None => self.say(format!(
                "Returning to launch at {:.0} m above home",
                home.z - rtl.cruise_z
            )),
        }
        Outcome::Accepted
    }

    /// One step of the return.
    pub(super) fn rtl_step(
        &mut self,
        state: &VehicleState,
        landed: bool,
        dt: f64,
    ) -> Option<Setpoint> {
        let mut rtl = self.rtl?;
        let sp = match rtl.phase {
            RtlPhase::Land => return self.land_step(state, landed, dt),
            RtlPhase::Loiter(elapsed) => {
                let delay = self.config.rtl_land_delay;
                if delay >= 0.0 && elapsed >= delay {
                    rtl.phase = RtlPhase::Land;
                    self.hold_position = Vector3::new(rtl.home.x, rtl.home.y, state.position.z);
                    self.landed_for = 0.0;
                    self.say("RTL: landing");
                } else {
                    if elapsed == 0.0 && delay < 0.0 {
                        self.say("RTL: holding over home (RTL_LAND_DELAY -1)");
                    }
                    rtl.phase = RtlPhase::Loiter(elapsed + dt);
                }
                Setpoint::hold(self.hold_position, self.hold_yaw)
            }
            _ => {
                let Some(path) = &mut self.path else {
                    rtl.next_phase();
                    self.rtl = Some(rtl);
                    return Some(Setpoint::hold(self.hold_position, self.hold_yaw));
                };
                let s = path.step(dt);
                if path.arrived() {
                    self.hold_position = path.target();
                    rtl.next_phase();
                    self.path = rtl
                        .leg_target(&s.position)
                        .map(|t| Trajectory::new(s.position, s.velocity, t, self.auto_limits()));
                }
                Setpoint {
                    velocity: s.velocity,
                    acceleration: s.acceleration,
                    ..Setpoint::hold(s.position, self.hold_yaw)
                }
            }
        };
        self.rtl = Some(rtl);
        Some(sp)
    }
}

#[cfg(test)]
mod tests {
    use super::super::toy::Toy;
    use super::super::{LandedState, Reposition, Request};
    use super::*;
    use crate::model::geodesy::GeoPoint;

    /// Flies to 10 m, then `distance` m north at that height, holding there.
    fn away(c: &mut Commander, distance: f64) -> Toy {
        let mut toy = Toy::flying_at(c, 10.0);
        let there = GeoPoint::default().offset(&Vector3::new(distance, 0.0, -10.0));
        let out = toy.handle(
            c,
            Request::Reposition(Reposition {
                latitude: Some(there.latitude),
                longitude: Some(there.longitude),
                ..Reposition::default()
            }),
        );
        assert_eq!(out, Outcome::Accepted);
        toy.run(c, 60.0, |c, _| c.path.is_none());
        assert!(
            (toy.state.position.x - distance).abs() < 1e-3,
            "{}",
            toy.state.position
        );
        toy
    }

    #[test]
    fn rtl_climbs_flies_home_descends_lands_and_disarms() {
        let mut c = Commander::default();
        let mut toy = away(&mut c, 100.0);
        assert_eq!(
            toy.handle(&mut c, Request::ReturnToLaunch),
            Outcome::Accepted
        );
        assert_eq!(c.mode, FlightMode::ReturnToLaunch);
        assert_eq!(c.mode.custom_mode(), 84_148_224);
        assert!(c
            .messages
            .iter()
            .any(|m| m == "Returning to launch at 60 m above home"));
        let mut phases = vec![c.rtl_phase().unwrap()];
        let mut peak: f64 = 0.0;
        let mut landing_seen = false;
        let mut last = toy.state.position;
        let sps = toy.run(&mut c, 300.0, |c, toy| {
            let p = toy.state.position;
            assert!((p - last).norm() < 5.0 * 0.004 + 1e-6, "a jump at {p}");
            last = p;
            peak = peak.max(-p.z);
            if let Some(ph) = c.rtl_phase() {
                let kind = std::mem::discriminant(&ph);
                if std::mem::discriminant(phases.last().unwrap()) != kind {
                    phases.push(ph);
                }
                match ph {
                    // no horizontal motion until the return altitude
                    RtlPhase::Climb => assert!((p.x - 100.0).abs() < 1e-9),
                    RtlPhase::Land => {
                        assert!(p.xy().norm() < 1e-9, "landing away from home: {p}");
                        if p.z < -0.5 {
                            assert_eq!(c.landed_state(), LandedState::Landing);
                            landing_seen = true;
                        }
                    }
                    _ => assert_eq!(c.landed_state(), LandedState::InAir),
                }
            }
            !c.armed
        });
        assert!(
            !c.armed,
            "not disarmed after {} s",
            sps.len() as f64 * 0.004
        );
        assert!(landing_seen);
        assert!((peak - 60.0).abs() < 1e-6, "climbed to {peak} m");
        assert!(
            toy.state.position.norm() < 1e-6,
            "ended at {}",
            toy.state.position
        );
        let names: Vec<_> = phases.iter().map(|p| format!("{p:?}")).collect();
        assert_eq!(
            names,
            ["Climb", "Return", "Descend", "Loiter(0.0)", "Land"],
            "{names:?}"
        );
        assert!(c.messages.iter().any(|m| m == "RTL: landing"));
        assert!(c.messages.iter().any(|m| m == "Landed: disarmed"));
        assert_eq!(c.mode, FlightMode::Hold);
        assert_eq!(c.landed_state(), LandedState::OnGround);
    }

    #[test]
    fn rtl_from_above_the_return_altitude_returns_at_its_height_and_can_stay_over_home() {
        let mut c = Commander::new(super::super::CommanderConfig {
            rtl_return_alt: 5.0,
            rtl_descend_alt: 8.0,
            rtl_land_delay: -1.0,
            ..Default::default()
        });
        let mut toy = away(&mut c, 30.0);
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::ReturnToLaunch)),
            Outcome::Accepted
        );
        assert_eq!(c.rtl_phase(), Some(RtlPhase::Return));
        let mut lowest: f64 = f64::INFINITY;
        toy.run(&mut c, 120.0, |_, t| {
            lowest = lowest.min(-t.state.position.z);
            false
        });
        assert!(c.armed && c.mode == FlightMode::ReturnToLaunch);
        assert!(matches!(c.rtl_phase(), Some(RtlPhase::Loiter(_))));
        // returned at 10 m, descended to 8 m over home and stays there
        assert!((toy.state.position - Vector3::new(0.0, 0.0, -8.0)).norm() < 1e-6);
        assert!(lowest > 8.0 - 1e-6);
        assert!(c.messages.iter().any(|m| m.contains("RTL_LAND_DELAY -1")));
    }

    #[test]
    fn rtl_is_refused_on_the_ground_and_without_home() {
        let mut c = Commander::default();
        let toy = Toy::on_ground();
        let out = toy.handle(&mut c, Request::ReturnToLaunch);
        assert_eq!(out, Outcome::Denied("no home position".into()));
        c.home = Some(Vector3::zeros());
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::ReturnToLaunch));
        assert_eq!(out, Outcome::Denied("landed".into()));
        assert_eq!(c.messages.last().unwrap(), "RTL denied: landed");
        assert_eq!(c.mode, FlightMode::Hold);
        toy.handle(&mut c, Request::Arm { force: false });
        assert!(matches!(
            toy.handle(&mut c, Request::ReturnToLaunch),
            Outcome::Denied(_)
        ));
        assert!(c.armed && c.mode == FlightMode::Hold);
    }

    #[test]
    fn the_plan_climbs_only_when_lower_and_never_climbs_to_descend() {
        let home = Vector3::new(0.0, 0.0, 0.0);
        let low = Rtl::plan(home, Vector3::new(50.0, 0.0, -10.0), 60.0, 30.0);
        assert_eq!(low.phase, RtlPhase::Climb);
        assert_eq!((low.cruise_z, low.descend_z), (-60.0, -30.0));
        let high = Rtl::plan(home, Vector3::new(50.0, 0.0, -80.0), 60.0, 30.0);
        assert_eq!(high.phase, RtlPhase::Return);
        assert_eq!(high.cruise_z, -80.0);
        // RTL_RETURN_ALT below RTL_DESCEND_ALT: the descent leg goes nowhere up
        let odd = Rtl::plan(home, Vector3::new(50.0, 0.0, -5.0), 10.0, 30.0);
        assert_eq!((odd.cruise_z, odd.descend_z), (-10.0, -10.0));
    }
}
