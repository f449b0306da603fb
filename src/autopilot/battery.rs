//! The simulated battery, as PX4 SITL has one in the autopilot: it drains with the thrust
//! actually commanded and sags under load. Pure: the autopilot steps it with its own clock.

use crate::params::Params;

/// What the electronics draw, armed or not, A.
pub const BASE_CURRENT: f64 = 0.5;

/// PX4's battery warning levels (MAV_BATTERY_CHARGE_STATE).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, PartialOrd, Ord)]
pub enum BatteryWarning {
    #[default]
    None,
    Low,
    Critical,
    Emergency,
}

/// What BATTERY_STATUS and SYS_STATUS report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatteryState {
    /// Terminal voltage of the pack, V.
    pub voltage: f64,
    pub cells: u8,
    /// Current drawn, A.
    pub current: f64,
    /// Charge drawn since start, mAh.
    pub consumed_mah: f64,
    /// Remaining charge, 0..1.
    pub remaining: f64,
    pub warning: BatteryWarning,
}

impl Default for BatteryState {
    fn default() -> Self {
        Self {
            voltage: 16.2,
            cells: 4,
            current: 0.0,
            consumed_mah: 0.0,
            remaining: 1.0,
            warning: BatteryWarning::None,
        }
    }
}

/// BAT1_*, BAT_*_THR, SIM_BAT_* and KES_BAT_HOVER_A.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatteryConfig {
    pub enabled: bool,
    pub cells: u8,
    pub capacity_mah: f64,
    /// Open-circuit cell voltages full and empty, V.
    pub v_charged: f64,
    pub v_empty: f64,
    /// Per cell, Ω.
    pub r_internal: f64,
    pub low: f64,
    pub critical: f64,
    pub emergency: f64,
    /// The charge the simulation stops draining at, 0..1.
    pub min_remaining: f64,
    /// The current at hover thrust, A.
    pub hover_current: f64,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            cells: 4,
            capacity_mah: 5000.0,
            v_charged: 4.05,
            v_empty: 3.6,
            r_internal: 0.005,
            low: 0.15,
            critical: 0.07,
            emergency: 0.05,
            min_remaining: 0.5,
            hover_current: 20.0,
        }
    }
}

impl BatteryConfig {
    pub fn from_params(p: &Params) -> Self {
        let g = |n: &str| p.get(n) as f64;
        Self {
            enabled: g("SIM_BAT_ENABLE") >= 0.5,
            cells: g("BAT1_N_CELLS").clamp(1.0, 255.0) as u8,
            capacity_mah: g("BAT1_CAPACITY").max(1.0),
            v_charged: g("BAT1_V_CHARGED"),
            v_empty: g("BAT1_V_EMPTY"),
            r_internal: g("BAT1_R_INTERNAL"),
            low: g("BAT_LOW_THR"),
            critical: g("BAT_CRIT_THR"),
            emergency: g("BAT_EMERGEN_THR"),
            min_remaining: (g("SIM_BAT_MIN_PCT") / 100.0).clamp(0.0, 1.0),
            hover_current: g("KES_BAT_HOVER_A"),
        }
    }

    /// The warning level at `remaining` charge.
    pub fn warning(&self, remaining: f64) -> BatteryWarning {
        if remaining < self.emergency {
            BatteryWarning::Emergency
        } else if remaining < self.critical {
            BatteryWarning::Critical
        } else if remaining < self.low {
            BatteryWarning::Low
        } else {
            BatteryWarning::None
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Battery {
    pub config: BatteryConfig,
    consumed_mah: f64,
    current: f64,
}

impl Battery {
    pub fn new(config: BatteryConfig) -> Self {
        Self {
            config,
            consumed_mah: 0.0,
            current: BASE_CURRENT,
        }
    }

    /// The current at a collective of `thrust_ratio` times the hover thrust, A.
    pub fn current_at(&self, armed: bool, thrust_ratio: f64) -> f64 {
        if !armed {
            return BASE_CURRENT;
        }
        let r = if thrust_ratio.is_finite() {
            thrust_ratio.max(0.0)
        } else {
            0.0
        };
        BASE_CURRENT + self.config.hover_current * r.powf(1.5)
    }

    /// Draws the current for `dt` s; the charge stops at SIM_BAT_MIN_PCT.
    pub fn step(&mut self, armed: bool, thrust_ratio: f64, dt: f64) {
        self.current = self.current_at(armed, thrust_ratio);
        if !self.config.enabled || dt.is_nan() || dt <= 0.0 {
            return;
        }
        let floor = (1.0 - self.config.min_remaining) * self.config.capacity_mah;
        self.consumed_mah = (self.consumed_mah + self.current * dt / 3.6).min(floor.max(0.0));
    }

    pub fn remaining(&self) -> f64 {
        if !self.config.enabled {
            return 1.0;
        }
        (1.0 - self.consumed_mah / self.config.capacity_mah).clamp(0.0, 1.0)
    }

    pub fn state(&self) -> BatteryState {
        let c = &self.config;
        let remaining = self.remaining();
        let open_circuit = c.v_empty + (c.v_charged - c.v_empty) * remaining;
        let cells = f64::from(c.cells);
        BatteryState {
            voltage: (cells * (open_circuit - self.current * c.r_internal)).max(0.0),
            cells: c.cells,
            current: self.current,
            consumed_mah: if c.enabled { self.consumed_mah } else { 0.0 },
            remaining,
            warning: c.warning(remaining),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(b: &mut Battery, armed: bool, ratio: f64, seconds: f64) {
        for _ in 0..(seconds / 0.01) as usize {
            b.step(armed, ratio, 0.01);
        }
    }

    #[test]
    fn the_battery_drains_faster_at_higher_thrust_and_sags_under_load() {
        let config = BatteryConfig::default();
        let mut hover = Battery::new(config);
        let mut climb = Battery::new(config);
        drain(&mut hover, true, 1.0, 60.0);
        drain(&mut climb, true, 1.5, 60.0);
        // 20.5 A for a minute: 341.7 mAh
        let h = hover.state();
        assert!((h.consumed_mah - 20.5 * 60.0 / 3.6).abs() < 1e-6, "{h:?}");
        assert!((h.current - 20.5).abs() < 1e-12);
        let c = climb.state();
        assert!((c.current - (0.5 + 20.0 * 1.5f64.powf(1.5))).abs() < 1e-9);
        assert!(c.remaining < h.remaining);
        // the terminal voltage: open-circuit by charge, less the sag I·R·cells
        let ocv = 3.6 + 0.45 * h.remaining;
        assert!((h.voltage - 4.0 * (ocv - 20.5 * 0.005)).abs() < 1e-9);
        let mut rested = hover.clone();
        rested.step(false, 0.0, 0.0);
        assert!(rested.state().voltage > h.voltage, "no sag at rest");
        // disarmed: the electronics only
        let mut idle = Battery::new(config);
        drain(&mut idle, false, 1.0, 36.0);
        assert!((idle.state().consumed_mah - 5.0).abs() < 1e-6);
    }

    #[test]
    fn the_charge_stops_at_sim_bat_min_pct_and_warns_at_the_thresholds() {
        let config = BatteryConfig {
            capacity_mah: 100.0,
            min_remaining: 0.0,
            ..BatteryConfig::default()
        };
        let mut b = Battery::new(config);
        let mut levels = vec![b.state().warning];
        for _ in 0..200 {
            drain(&mut b, true, 1.0, 0.1);
            let w = b.state().warning;
            if *levels.last().unwrap() != w {
                levels.push(w);
            }
        }
        use BatteryWarning::*;
        assert_eq!(levels, [None, Low, Critical, Emergency]);
        assert_eq!(b.remaining(), 0.0);
        assert!((b.state().voltage - 4.0 * (3.6 - 20.5 * 0.005)).abs() < 1e-9);
        // with the default floor of 50 % it never gets there
        let mut b = Battery::new(BatteryConfig {
            capacity_mah: 100.0,
            ..BatteryConfig::default()
        });
        drain(&mut b, true, 2.0, 600.0);
        assert!((b.remaining() - 0.5).abs() < 1e-12);
        assert_eq!(b.state().warning, None);
        // SIM_BAT_ENABLE 0: always full
        let mut b = Battery::new(BatteryConfig {
            enabled: false,
            ..config
        });
        drain(&mut b, true, 2.0, 600.0);
        assert_eq!(b.remaining(), 1.0);
        assert_eq!(b.state().consumed_mah, 0.0);
    }

    #[test]
    fn the_parameters_configure_it() {
        let mut p = Params::default();
        let c = BatteryConfig::from_params(&p);
        assert_eq!((c.cells, c.capacity_mah, c.enabled), (4, 5000.0, true));
        assert!((c.min_remaining - 0.5).abs() < 1e-6 && (c.hover_current - 20.0).abs() < 1e-6);
        p.set("SIM_BAT_MIN_PCT", 10.0).unwrap();
        p.set("BAT1_N_CELLS", 6.0).unwrap();
        let c = BatteryConfig::from_params(&p);
        assert!((c.min_remaining - 0.1).abs() < 1e-6);
        assert_eq!(c.cells, 6);
        assert!((Battery::new(c).state().voltage - 6.0 * (4.05 - 0.5 * 0.005)).abs() < 1e-5);
    }
}
