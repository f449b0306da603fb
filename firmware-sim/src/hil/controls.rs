//! The autopilot's HIL_ACTUATOR_CONTROLS, checked: motor commands clamped to [0, 1] or refused
//! (untrusted input is counted, never fatal), and the armed flag.

use kestrel::mavlink::dialects::common::*;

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
