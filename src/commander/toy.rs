//! A toy vehicle for the commander's tests: it follows each setpoint exactly (position and
//! velocity, or the vertical velocity while landing) above flat ground at z = 0, and turns to
//! the setpoint's yaw.

use nalgebra::{UnitQuaternion, Vector3};

use super::{Commander, Outcome, Request};
use crate::control::{Setpoint, VehicleState};
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;

pub const DT: f64 = 0.004;

pub fn ready() -> EstimatorStatus {
    EstimatorStatus {
        imu_ok: true,
        mag_ok: true,
        baro_ok: true,
        gps_ok: true,
        attitude_ok: true,
        position_ok: true,
    }
}

pub struct Toy {
    pub state: VehicleState,
    pub last: Option<Setpoint>,
}

impl Toy {
    pub fn on_ground() -> Self {
        Self {
            state: VehicleState::default(),
            last: None,
        }
    }

    fn thrust_ratio(&self) -> f64 {
        if self.state.position.z < -0.01 || self.state.velocity.z < -0.01 {
            1.0
        } else {
            0.3
        }
    }

    pub fn step(&mut self, c: &mut Commander) -> Option<Setpoint> {
        let sp = c.step(&self.state, self.thrust_ratio(), DT);
        match sp {
            Some(sp) => {
                match sp.vertical_velocity {
                    Some(vz) => {
                        self.state.position.x = sp.position.x;
                        self.state.position.y = sp.position.y;
                        self.state.position.z += vz * DT;
                        self.state.velocity = Vector3::new(0.0, 0.0, vz);
                    }
                    None => {
                        self.state.position = sp.position;
                        self.state.velocity = sp.velocity;
                    }
                }
                self.state.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, sp.yaw);
            }
            None => self.state.velocity = Vector3::zeros(),
        }
        if self.state.position.z >= 0.0 {
            self.state.position.z = 0.0;
            self.state.velocity.z = self.state.velocity.z.min(0.0);
        }
        self.last = sp;
        sp
    }

    /// Steps for `seconds` or until `until` holds; the setpoints.
    pub fn run(
        &mut self,
        c: &mut Commander,
        seconds: f64,
        mut until: impl FnMut(&Commander, &Toy) -> bool,
    ) -> Vec<Option<Setpoint>> {
        let mut out = Vec::new();
        for _ in 0..(seconds / DT).round() as usize {
            out.push(self.step(c));
            if until(c, self) {
                break;
            }
        }
        out
    }

    pub fn handle(&self, c: &mut Commander, r: Request) -> Outcome {
        c.handle(r, &self.state, &ready(), Some(GeoPoint::default()))
    }

    /// Armed, taken off to `height` m and holding there.
    pub fn flying_at(c: &mut Commander, height: f64) -> Toy {
        let mut toy = Toy::on_ground();
        let amsl = GeoPoint::default().altitude + height;
        assert_eq!(
            toy.handle(
                c,
                Request::Takeoff {
                    altitude: Some(amsl)
                }
            ),
            Outcome::Accepted
        );
        assert_eq!(
            toy.handle(c, Request::Arm { force: false }),
            Outcome::Accepted
        );
        toy.run(c, 60.0, |c, _| c.mode == super::FlightMode::Hold);
        assert!((toy.state.position.z + height).abs() < 1e-6);
        c.messages.clear();
        toy
    }
}
