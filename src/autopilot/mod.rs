//! The autopilot without I/O: estimator → commander → controller → mixer, one iteration per
//! IMU sample, on the samples' clock. The link shells feed it and send what it returns.

use nalgebra::{UnitQuaternion, Vector3};

use crate::commander::{Commander, CommanderConfig, Outcome, Request};
use crate::control::lqr::{LqrController, LqrWeights};
use crate::control::mixer::Mixer;
use crate::control::pid::{PidCascade, PidGains};
use crate::control::{Controller, ThrustTorque, VehicleState};
use crate::estimation::{
    AttitudeGains, Estimator, EstimatorStatus, GpsInput, ImuInput, PositionNoise,
};
use crate::model::geodesy::GeoPoint;
use crate::model::Vehicle;
use crate::params::{ParamError, Params};

/// Rotor command fraction while armed on the ground (spinning, not lifting).
pub const IDLE_CONTROL: f64 = 0.15;

/// What one iteration sends to the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorOutput {
    pub controls: [f64; 4],
    pub armed: bool,
}

fn commander_config(p: &Params) -> CommanderConfig {
    let g = |n: &str| p.get(n) as f64;
    CommanderConfig {
        takeoff_altitude: g("MIS_TAKEOFF_ALT"),
        takeoff_speed: g("MPC_TKO_SPEED").min(g("MPC_Z_VEL_MAX_UP")),
        land_speed: g("MPC_LAND_SPEED"),
        descent_speed: g("MPC_Z_VEL_MAX_DN"),
        disarm_after_land: g("COM_DISARM_LAND"),
        disarm_preflight: g("COM_DISARM_PRFLT"),
        ..CommanderConfig::default()
    }
}

/// Builds the controller the parameters select.
pub fn build_controller(
    vehicle: &Vehicle,
    params: &Params,
    dt: f64,
) -> Result<Box<dyn Controller>, String> {
    if params.get("KES_CTRL") as i32 == 1 {
        let c = LqrController::new(vehicle, &LqrWeights::from_params(params), dt)
            .map_err(|e| e.to_string())?;
        Ok(Box::new(c))
    } else {
        Ok(Box::new(PidCascade::new(
            vehicle,
            PidGains::from_params(params),
        )))
    }
}

/// Ground truth (one HIL_STATE_QUATERNION) in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    pub position: GeoPoint,
    /// NED, m/s.
    pub velocity: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    /// Body FRD, rad/s.
    pub body_rates: Vector3<f64>,
}

pub struct Autopilot {
    pub vehicle: Vehicle,
    pub params: Params,
    pub estimator: Estimator,
    controller: Box<dyn Controller>,
    design_dt: f64,
    mixer: Mixer,
    pub commander: Commander,
    truth: Option<TruthSample>,
    truth_origin: Option<GeoPoint>,
    last_imu_us: Option<u64>,
    last_gyro: Vector3<f64>,
    /// The last demand and what the mixer made of it.
    pub last_demand: ThrustTorque,
    pub last_output: ActuatorOutput,
    /// Iterations run.
    pub iterations: u64,
}

impl Autopilot {
    pub fn new(vehicle: Vehicle, params: Params, loop_dt: f64) -> Result<Self, String> {
        vehicle.validate().map_err(|e| e.to_string())?;
        let controller = build_controller(&vehicle, &params, loop_dt)?;
        let gains = AttitudeGains {
            declination: (params.get("KES_MAG_DECL") as f64).to_radians(),
            ..AttitudeGains::default()
        };
        Ok(Self {
            estimator: Estimator::new(gains, PositionNoise::default(), vehicle.gravity),
            mixer: Mixer::new(&vehicle),
            commander: Commander::new(commander_config(&params)),
            controller,
            design_dt: loop_dt,
            vehicle,
            params,
            truth: None,
            truth_origin: None,
            last_imu_us: None,
            last_gyro: Vector3::zeros(),
            last_demand: ThrustTorque::default(),
            last_output: ActuatorOutput {
                controls: [0.0; 4],
                armed: false,
            },
            iterations: 0,
        })
    }

    pub fn controller_name(&self) -> &'static str {
        self.controller.name()
    }

    pub fn uses_truth(&self) -> bool {
        self.params.get("KES_EST_SRC") as i32 == 1
    }

    /// Sets a parameter and applies it; the stored value on success.
    pub fn set_param(&mut self, name: &str, value: f32) -> Result<f32, ParamError> {
        let old = self.params.clone();
        let v = self.params.set(name, value)?;
        if let Err(e) = self.rebuild() {
            self.params = old;
            return Err(ParamError::Rejected(format!(
                "{name} = {value} refused: {e}"
            )));
        }
        Ok(v)
    }

    fn rebuild(&mut self) -> Result<(), String> {
        let armed = self.commander.armed;
        let controller = build_controller(&self.vehicle, &self.params, self.design_dt)?;
        // a controller is swapped only on the ground; gains of the same one change in flight
        if !armed || controller.name() == self.controller.name() {
            self.controller = controller;
        }
        self.commander.config = commander_config(&self.params);
        self.estimator.attitude.gains.declination =
            (self.params.get("KES_MAG_DECL") as f64).to_radians();
        Ok(())
    }

    /// The state the controller flies on: estimated, or ground truth when KES_EST_SRC = 1.
    pub fn state(&self) -> VehicleState {
        match (self.uses_truth(), self.truth, self.truth_origin) {
            (true, Some(t), Some(o)) => VehicleState {
                position: o.ned_to(&t.position),
                velocity: t.velocity,
                attitude: t.attitude,
                body_rates: t.body_rates,
            },
            _ => self.estimator.state(&self.last_gyro),
        }
    }

    /// Where local NED is anchored.
    pub fn origin(&self) -> Option<GeoPoint> {
        if self.uses_truth() {
            self.truth_origin
        } else {
            self.estimator.origin()
        }
    }

    pub fn status(&self) -> EstimatorStatus {
        let s = self.estimator.status();
        if self.uses_truth() {
            let t = self.truth.is_some();
            EstimatorStatus {
                attitude_ok: t,
                position_ok: t,
                gps_ok: s.gps_ok || t,
                ..s
            }
        } else {
            s
        }
    }

    /// Anchors ground truth at `origin` instead of the first truth sample.
    pub fn set_truth_origin(&mut self, origin: GeoPoint) {
        self.truth_origin = Some(origin);
    }

    pub fn on_gps(&mut self, gps: &GpsInput) {
        self.estimator.update_gps(gps);
    }

    pub fn on_truth(&mut self, truth: &TruthSample) {
        if self.truth_origin.is_none() {
            self.truth_origin = Some(truth.position);
        }
        self.truth = Some(*truth);
    }

    /// The last collective thrust demand over the hover thrust (0 with the motors off or idle).
    pub fn thrust_ratio(&self) -> f64 {
        self.last_demand.thrust / (self.vehicle.mass * self.vehicle.gravity)
    }

    pub fn request(&mut self, request: Request) -> Outcome {
        let state = self.state();
        let status = self.status();
        let origin = self.origin();
        let was_armed = self.commander.armed;
        let out = self.commander.handle(request, &state, &status, origin);
        if self.commander.armed && !was_armed {
            self.controller.reset();
        }
        out
    }

    /// One control iteration for one IMU sample; a sample the estimator refuses (out of time
    /// order, not finite) is answered with the last output.
    pub fn on_imu(&mut self, imu: &ImuInput) -> ActuatorOutput {
        self.estimator.at_rest = self.commander.resting();
        if !self.estimator.update_imu(imu) {
            return self.last_output;
        }
        // accepted: later than every sample the estimator took, so later than ours too
        let dt = self
            .last_imu_us
            .map_or(self.design_dt, |last| (imu.time_us - last) as f64 * 1e-6)
            .min(0.1);
        self.last_imu_us = Some(imu.time_us);
        self.last_gyro = imu.gyro;
        self.iterations += 1;
        if (dt - self.design_dt).abs() > 0.1 * self.design_dt
            && self.iterations > 2
            && !self.commander.armed
        {
            // the plant runs at another rate: redesign for it (LQR is discrete at the loop rate)
            self.design_dt = dt;
            if let Ok(c) = build_controller(&self.vehicle, &self.params, dt) {
                self.controller = c;
            }
        }
        let state = self.state();
        let setpoint = self.commander.step(&state, self.thrust_ratio(), dt);
        let output = match setpoint {
            Some(sp) => {
                let demand = self.controller.update(&state, &sp, dt);
                let mixed = self.mixer.mix(&demand);
                self.controller.saturation(&mixed.saturation);
                self.last_demand = demand;
                ActuatorOutput {
                    controls: mixed.controls,
                    armed: true,
                }
            }
            None => {
                self.controller.reset();
                self.last_demand = ThrustTorque::default();
                let idle = if self.commander.armed {
                    IDLE_CONTROL
                } else {
                    0.0
                };
                ActuatorOutput {
                    controls: [idle; 4],
                    armed: self.commander.armed,
                }
            }
        };
        self.last_output = output;
        output
    }
}
