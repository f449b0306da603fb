//! Offboard setpoints and the joystick, the link's side: a setpoint or MANUAL_CONTROL sample
//! for this system, decoded (`offboard`) against the vehicle's origin, home and yaw, and passed
//! to the control loop within the streamed-input budget; a refused setpoint gets its
//! STATUSTEXT.

use std::time::Instant;

use mavlink::dialects::common::*;

use super::statustext::Cause;
use super::{offboard, GcsLink, ToControl};

impl GcsLink {
    /// Setpoints must name this system exactly (as PX4's offboard requires).
    pub(super) fn setpoint_for_us(&mut self, system: u8, component: u8) -> bool {
        let ok = system == self.config.system_id && (component == 0 || component == 1);
        if !ok {
            self.counters.not_for_us += 1;
        }
        ok
    }

    pub(super) fn frame(&self) -> offboard::Frame {
        let s = &self.snapshot;
        offboard::Frame {
            origin: s.origin,
            home_altitude: s.home.map(|(_, g)| g.altitude),
            yaw: crate::model::Euler::from_quaternion(&s.state.attitude).yaw,
        }
    }

    pub(super) fn offboard(
        &mut self,
        sp: Result<crate::commander::OffboardSetpoint, String>,
        now: Instant,
    ) {
        match sp {
            Ok(sp) => {
                if !self.streamed_inputs.take(now) || self.forward(ToControl::Offboard(sp)).is_err()
                {
                    self.counters.busy += 1;
                }
            }
            Err(why) => {
                self.counters.refused_setpoints += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Offboard setpoint refused: {why}"),
                    Cause::Link,
                    now,
                );
            }
        }
    }

    /// MANUAL_CONTROL: the joystick's sample for this system, within the same budget.
    pub(super) fn on_manual(&mut self, m: &MANUAL_CONTROL_DATA, now: Instant) {
        if m.target != self.config.system_id {
            self.counters.not_for_us += 1;
            return;
        }
        if !self.streamed_inputs.take(now)
            || self
                .forward(ToControl::Manual(offboard::manual(m)))
                .is_err()
        {
            self.counters.busy += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::link::STREAMED_INPUT_BURST;
    use super::super::test_support::*;

    #[test]
    fn a_flood_of_joystick_samples_cannot_fill_the_control_loop_s_queue() {
        let (tx, rx) = std::sync::mpsc::sync_channel(1000);
        let (mut l, _) = link();
        l.to_control = tx;
        let now = Instant::now();
        let m = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: 100,
            z: 500,
            target: 1,
            ..Default::default()
        });
        for _ in 0..1000 {
            l.on_bytes(&frame(&m), "127.0.0.1:40000".parse().unwrap(), now);
        }
        assert_eq!(rx.try_iter().count(), STREAMED_INPUT_BURST as usize);
        assert_eq!(l.counters.busy, 1000 - STREAMED_INPUT_BURST as u64);
    }
}
