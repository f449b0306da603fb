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
    fn failsafe(&mut self, action: Action, state: &VehicleState) {
        if !self.armed {
            return;
        }
        let flying = !self.landed();
        match action {
            Action::Warn => {}
            Action::Disarm => self.disarm("Failsafe: disarmed"),
            Action::Hold if flying => self.brake_and_hold(state),
            Action::Return if flying => {
                if self.start_rtl(state) != Outcome::Accepted {
                    self.land(state);
                }
            }
            Action::Land if flying => {
                if self.mode != FlightMode::Land {
                    self.land(state);
                }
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
    use super::*;
    use BatteryWarning::*;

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
