//! The simulated battery, as PX4 SITL has one in the autopilot: it drains with the thrust
//! actually commanded and sags under load. (Issue 9 fills in the model.)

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
