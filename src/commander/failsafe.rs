//! What the failsafes decide: the data-link-loss action (NAV_DLL_ACT) and the low-battery
//! actions (BAT_*_THR with COM_LOW_BAT_ACT), with PX4's parameter values. Pure: the commander
//! carries them out.

use super::{Commander, FlightMode, Outcome};
use crate::autopilot::battery::{BatteryState, BatteryWarning};
use crate::control::VehicleState;

/// What a failsafe does to the flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Announce only.
    Warn,
    Hold,
    Return,
    Land,
    Disarm,
}

impl Action {
    /// The end of "Failsafe: <cause>: ..." in the STATUSTEXT.
    pub fn verb(&self) -> &'static str {
        match self {
            Action::Warn => "no action",
            Action::Hold => "holding",
            Action::Return => "returning",
            Action::Land => "landing",
            Action::Disarm => "disarming",
        }
    }
}

/// NAV_DLL_ACT: 0 off, 1 Hold, 2 Return, 3 Land, 6 disarm (PX4's 4 and 5 are RC-only: off).
pub fn datalink_action(nav_dll_act: i32) -> Action {
    match nav_dll_act {
        1 => Action::Hold,
        2 => Action::Return,
        3 => Action::Land,
        6 => Action::Disarm,
        _ => Action::Warn,
    }
}

/// The action at a battery level with COM_LOW_BAT_ACT (0 warn, 2 land at critical, 3 return at
/// critical and land at emergency; PX4's 1 is "return at critical" too).
pub fn battery_action(level: BatteryWarning, com_low_bat_act: i32) -> Action {
    match (level, com_low_bat_act) {
        (BatteryWarning::Critical, 2) => Action::Land,
        (BatteryWarning::Critical, 1 | 3) => Action::Return,
        (BatteryWarning::Emergency, 1..=3) => Action::Land,
        _ => Action::Warn,
    }
}

/// The STATUSTEXT of a battery level.
pub fn battery_text(level: BatteryWarning, remaining: f64, action: Action) -> String {
    let pct = (remaining * 100.0).round();
    match (level, action) {
        (BatteryWarning::Low, _) => format!("Battery low: {pct:.0}% remaining"),
        (BatteryWarning::Critical, Action::Warn) => {
            format!("Battery critical: {pct:.0}% remaining")
        }
        (BatteryWarning::Emergency, Action::Warn) => format!("Battery dying: {pct:.0}% remaining"),
        (BatteryWarning::Critical, a) => format!("Failsafe: battery critical: {}", a.verb()),
        (_, a) => format!("Failsafe: battery dying: {}", a.verb()),
    }
}

/// The failsafes' memory: what was announced.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Failsafe {
    pub datalink_lost: bool,
    /// The highest battery level announced (each once; back to None when recharged).
    pub battery_announced: BatteryWarning,
}

impl Failsafe {
    /// The battery levels newly reached at `level`, lowest first (each fires once, in order).
    pub fn battery_levels(&mut self, level: BatteryWarning) -> Vec<BatteryWarning> {
        use BatteryWarning::*;
        if level == None {
            self.battery_announced = None;
            return Vec::new();
        }
        let new: Vec<_> = [Low, Critical, Emergency]
            .into_iter()
            .filter(|l| *l > self.battery_announced && *l <= level)
            .collect();
        self.battery_announced = self.battery_announced.max(level);
        new
    }
}

impl Commander {
    /// Carries out a failsafe's action (in the air; on the ground only a disarm acts).
    pub(super) fn failsafe(&mut self, action: Action, state: &VehicleState) {
        if !self.armed {
            return;
        }
        let flying = !self.landed();
        match action {
            Action::Warn => {}
            Action::Disarm => self.disarm("Failsafe: disarmed"),
            Action::Hold if flying => self.brake_and_hold(state),
            Action::Return if flying => {
                // no home: land where it is
                let returning = self.start_rtl(state) == Outcome::Accepted;
                if !returning {
                    self.land(state);
                }
            }
            Action::Land if flying && self.mode != FlightMode::Land => {
                self.land(state);
            }
            _ => {}
        }
    }

    /// The ground station's heartbeat was lost (true) or came back (false): NAV_DLL_ACT while
    /// armed, announced either way.
    pub fn set_datalink_lost(&mut self, lost: bool, state: &VehicleState) {
        if lost == self.failsafe_state.datalink_lost {
            return;
        }
        self.failsafe_state.datalink_lost = lost;
        if !lost {
            self.say("Data link regained");
            return;
        }
        let action = datalink_action(self.config.datalink_action);
        if !self.armed || action == Action::Warn {
            self.say("Data link lost");
            return;
        }
        self.say(format!("Failsafe: data link lost: {}", action.verb()));
        self.failsafe(action, state);
    }

    /// The battery's level: each newly reached one announced once, in order, with its action.
    pub fn battery_check(&mut self, battery: &BatteryState, state: &VehicleState) {
        self.battery_warning = battery.warning;
        for level in self.failsafe_state.battery_levels(battery.warning) {
            let mut action = battery_action(level, self.config.low_battery_action);
            if !self.armed || self.landed() {
                action = Action::Warn;
            }
            self.say(battery_text(level, battery.remaining, action));
            self.failsafe(action, state);
        }
    }

    /// Offboard setpoints or manual input silent too long: Hold, said.
    pub(super) fn watchdogs(&mut self, state: &VehicleState) {
        let lost = match self.mode {
            FlightMode::Offboard => self.offboard.age(self.time) > self.config.offboard_loss_time,
            FlightMode::Position | FlightMode::Altitude => {
                self.manual.age(self.time) > self.config.manual_loss_time
            }
            _ => false,
        };
        if !lost {
            return;
        }
        let text = if self.mode == FlightMode::Offboard {
            "Offboard lost: holding"
        } else {
            "Manual control lost: holding"
        };
        self.say(text);
        self.brake_and_hold(state);
    }
}

#[cfg(test)]
mod tests {
    use super::super::toy::Toy;
    use super::super::{CommanderConfig, Request};
    use super::*;
    use BatteryWarning::*;

    fn battery(warning: BatteryWarning, remaining: f64) -> BatteryState {
        BatteryState {
            warning,
            remaining,
            ..BatteryState::default()
        }
    }

    #[test]
    fn data_link_loss_does_nav_dll_act_while_armed_and_says_so() {
        for (act, mode, text) in [
            (0, FlightMode::Hold, "Data link lost"),
            (1, FlightMode::Hold, "Failsafe: data link lost: holding"),
            (
                2,
                FlightMode::ReturnToLaunch,
                "Failsafe: data link lost: returning",
            ),
            (3, FlightMode::Land, "Failsafe: data link lost: landing"),
        ] {
            let mut c = Commander::new(CommanderConfig {
                datalink_action: act,
                ..CommanderConfig::default()
            });
            let mut toy = Toy::flying_at(&mut c, 10.0);
            c.set_datalink_lost(true, &toy.state);
            assert_eq!(c.mode, mode, "NAV_DLL_ACT {act}");
            assert!(c.messages.iter().any(|m| m == text), "{:?}", c.messages);
            c.set_datalink_lost(true, &toy.state);
            assert_eq!(
                c.messages.iter().filter(|m| *m == text).count(),
                1,
                "said once"
            );
            toy.run(&mut c, 1.0, |_, _| false);
            c.set_datalink_lost(false, &toy.state);
            assert_eq!(c.messages.last().unwrap(), "Data link regained");
            assert_eq!(c.mode, mode, "a regained link changes no mode");
        }
        // 6: disarm, in the air too (PX4's "terminate"-like choice)
        let mut c = Commander::new(CommanderConfig {
            datalink_action: 6,
            ..CommanderConfig::default()
        });
        let toy = Toy::flying_at(&mut c, 10.0);
        c.set_datalink_lost(true, &toy.state);
        assert!(!c.armed);
        // disarmed: announced, nothing done
        let mut c = Commander::new(CommanderConfig {
            datalink_action: 2,
            ..CommanderConfig::default()
        });
        c.set_datalink_lost(true, &Toy::on_ground().state);
        assert_eq!(c.messages, ["Data link lost"]);
    }

    #[test]
    fn low_battery_warns_then_returns_then_lands_each_once() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        c.battery_check(&battery(None, 0.5), &toy.state);
        assert!(c.messages.is_empty());
        c.battery_check(&battery(Low, 0.149), &toy.state);
        assert_eq!(c.messages, ["Battery low: 15% remaining"]);
        assert_eq!(c.mode, FlightMode::Hold);
        c.battery_check(&battery(Low, 0.14), &toy.state);
        assert_eq!(c.messages.len(), 1, "once");
        // COM_LOW_BAT_ACT 3: return at critical ...
        c.battery_check(&battery(Critical, 0.069), &toy.state);
        assert!(c
            .messages
            .iter()
            .any(|m| m == "Failsafe: battery critical: returning"));
        assert_eq!(c.mode, FlightMode::ReturnToLaunch);
        toy.run(&mut c, 2.0, |_, _| false);
        c.battery_check(&battery(Critical, 0.06), &toy.state);
        assert_eq!(c.mode, FlightMode::ReturnToLaunch);
        // ... and land at emergency
        c.battery_check(&battery(Emergency, 0.049), &toy.state);
        assert!(c
            .messages
            .iter()
            .any(|m| m == "Failsafe: battery dying: landing"));
        assert_eq!(c.mode, FlightMode::Land);
        toy.run(&mut c, 60.0, |c, _| !c.armed);
        assert!(!c.armed);
        // and arming is refused at critical
        let out = toy.handle(&mut c, Request::Arm { force: false });
        assert_eq!(
            out,
            crate::commander::Outcome::Denied("battery critical".into())
        );

        // COM_LOW_BAT_ACT 2: land at critical
        let mut c = Commander::new(CommanderConfig {
            low_battery_action: 2,
            ..CommanderConfig::default()
        });
        let toy = Toy::flying_at(&mut c, 10.0);
        c.battery_check(&battery(Critical, 0.06), &toy.state);
        assert_eq!(
            c.messages[..2],
            [
                "Battery low: 6% remaining",
                "Failsafe: battery critical: landing"
            ]
        );
        assert_eq!(c.mode, FlightMode::Land);
    }

    #[test]
    fn nav_dll_act_has_px4s_values() {
        assert_eq!(datalink_action(0), Action::Warn);
        assert_eq!(datalink_action(1), Action::Hold);
        assert_eq!(datalink_action(2), Action::Return);
        assert_eq!(datalink_action(3), Action::Land);
        assert_eq!(datalink_action(6), Action::Disarm);
    }

    #[test]
    fn battery_levels_fire_once_each_in_order() {
        let mut f = Failsafe::default();
        assert_eq!(f.battery_levels(None), []);
        assert_eq!(f.battery_levels(Low), [Low]);
        assert_eq!(f.battery_levels(Low), []);
        // a jump past critical still announces it first
        assert_eq!(f.battery_levels(Emergency), [Critical, Emergency]);
        assert_eq!(
            f.battery_levels(Critical),
            [],
            "no second announcement on a flicker"
        );
        assert_eq!(battery_action(Critical, 3), Action::Return);
        assert_eq!(battery_action(Critical, 2), Action::Land);
        assert_eq!(battery_action(Emergency, 3), Action::Land);
        assert_eq!(battery_action(Emergency, 0), Action::Warn);
        assert_eq!(
            battery_text(Critical, 0.068, Action::Return),
            "Failsafe: battery critical: returning"
        );
        assert_eq!(
            battery_text(Low, 0.149, Action::Warn),
            "Battery low: 15% remaining"
        );
    }
}
