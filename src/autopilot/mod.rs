//! The autopilot without I/O: estimator → commander → controller → mixer, one iteration per
//! IMU sample, on the samples' clock. The link shells feed it and send what it returns.

pub mod battery;
pub mod truth;

use nalgebra::{UnitQuaternion, Vector3};

use crate::commander::{
    Commander, CommanderConfig, FailureConfig, FailureInput, LandDetectorConfig, Outcome, Request,
};
use crate::control::lqr::{LqrController, LqrDesign, LqrLimits, LqrWeights};
use crate::control::mixer::Mixer;
use crate::control::pid::{PidCascade, PidGains};
use crate::control::{Controller, ThrustTorque, VehicleState};
use crate::estimation::{
    AttitudeGains, Estimator, EstimatorStatus, GpsInput, HoverThrustConfig, HoverThrustEstimator,
    ImuInput, PositionNoise,
};
use crate::model::geodesy::GeoPoint;
use crate::model::Vehicle;
use crate::params::{ParamError, Params};
pub use truth::{OdometrySample, TruthAnchor};

/// Rotor command fraction while armed on the ground (spinning, not lifting).
pub const IDLE_CONTROL: f64 = 0.15;

/// The hover-thrust estimator fuses only while the delivered collective is within this
/// fraction of the hover thrust from its lagged value.
pub const HOVER_FUSION_MAX_THRUST_STEP: f64 = 0.1;

/// ... and while the body turns slower than this, rad/s.
pub const HOVER_FUSION_MAX_RATE: f64 = 1.0;

/// Below this height above home in LAND the hover-thrust estimator does not fuse, m.
pub const NO_HOVER_FUSION_HEIGHT: f64 = 1.0;

/// What one iteration sends to the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorOutput {
    pub controls: [f64; 4],
    pub armed: bool,
}

fn commander_config(p: &Params, gravity: f64) -> CommanderConfig {
    let g = |n: &str| p.get(n) as f64;
    CommanderConfig {
        cruise_speed: g("MPC_XY_CRUISE"),
        horizontal_acceleration: g("MPC_ACC_HOR"),
        jerk: g("MPC_JERK_AUTO"),
        max_horizontal_speed: g("MPC_XY_VEL_MAX"),
        up_speed: g("MPC_Z_VEL_MAX_UP"),
        manual_speed: g("MPC_VEL_MANUAL"),
        manual_yaw_rate: g("MPC_MAN_Y_MAX").to_radians(),
        manual_loss_time: g("COM_RC_LOSS_T"),
        rtl_return_alt: g("RTL_RETURN_ALT"),
        rtl_descend_alt: g("RTL_DESCEND_ALT"),
        rtl_land_delay: g("RTL_LAND_DELAY"),
        datalink_action: p.get("NAV_DLL_ACT") as i32,
        offboard_loss_time: g("COM_OF_LOSS_T"),
        low_battery_action: p.get("COM_LOW_BAT_ACT") as i32,
        fence_action: p.get("GF_ACTION") as i32,
        gravity,
        takeoff_altitude: g("MIS_TAKEOFF_ALT"),
        takeoff_speed: g("MPC_TKO_SPEED").min(g("MPC_Z_VEL_MAX_UP")),
        land_speed: g("MPC_LAND_SPEED"),
        descent_speed: g("MPC_Z_VEL_MAX_DN"),
        disarm_after_land: g("COM_DISARM_LAND"),
        disarm_preflight: g("COM_DISARM_PRFLT"),
        max_altitude_above_home: g("GF_MAX_VER_DIST"),
        max_distance_from_home: g("GF_MAX_HOR_DIST"),
        ground_margin: g("KES_GND_MARGIN"),
        land_detector: LandDetectorConfig {
            max_vertical_speed: g("LNDMC_Z_VEL_MAX"),
            max_horizontal_speed: g("LNDMC_XY_VEL_MAX"),
            max_rotation: g("LNDMC_ROT_MAX").to_radians(),
            low_thrust: g("LNDMC_LOW_T_THR"),
            ..LandDetectorConfig::default()
        },
        failure: FailureConfig {
            max_roll: g("FD_FAIL_R").to_radians(),
            max_pitch: g("FD_FAIL_P").to_radians(),
            roll_time: g("FD_FAIL_R_TTRI"),
            pitch_time: g("FD_FAIL_P_TTRI"),
            takeoff_check_time: g("KES_FD_TKO_T"),
        },
        ..CommanderConfig::default()
    }
}

fn hover_thrust_config(p: &Params, gravity: f64) -> HoverThrustConfig {
    let g = |n: &str| p.get(n) as f64;
    HoverThrustConfig {
        process_noise: g("HTE_HT_NOISE"),
        initial_error: g("HTE_HT_ERR_INIT"),
        gate: g("HTE_ACC_GATE"),
        max_horizontal_speed: g("HTE_VXY_THR"),
        max_vertical_speed: g("HTE_VZ_THR"),
        gravity,
    }
}

/// The model's maximum collective, 4·b·Ω_max² (N): the unit of the normalised hover thrust.
pub fn max_thrust(vehicle: &Vehicle) -> f64 {
    4.0 * vehicle.thrust_coefficient * vehicle.max_rotor_speed.powi(2)
}

/// The hover thrust the estimator starts from, normalised: MPC_THR_HOVER, or the model's
/// m·g / T_max when it is 0.
pub fn initial_hover_thrust(vehicle: &Vehicle, p: &Params) -> f64 {
    let set = p.get("MPC_THR_HOVER") as f64;
    if set > 0.0 {
        set
    } else {
        vehicle.mass * vehicle.gravity / max_thrust(vehicle)
    }
}

/// Builds the controller the parameters select.
pub fn build_controller(
    vehicle: &Vehicle,
    params: &Params,
    dt: f64,
) -> Result<Box<dyn Controller>, String> {
    Ok(match ActiveController::build(vehicle, params, dt)? {
        ActiveController::Pid(c) => c,
        ActiveController::Lqr(c) => c,
    })
}

/// The controller flying, by type, so that a gain change can reach it in place.
#[derive(Clone)]
enum ActiveController {
    Pid(Box<PidCascade>),
    Lqr(Box<LqrController>),
}

impl ActiveController {
    fn build(vehicle: &Vehicle, params: &Params, dt: f64) -> Result<Self, String> {
        if params.get("KES_CTRL") as i32 == 1 {
            let mut c = LqrController::new(vehicle, &LqrWeights::from_params(params), dt)
                .map_err(|e| e.to_string())?;
            c.limits = LqrLimits::from_params(params);
            Ok(Self::Lqr(Box::new(c)))
        } else {
            Ok(Self::Pid(Box::new(PidCascade::new(
                vehicle,
                PidGains::from_params(params),
            ))))
        }
    }

    fn get(&self) -> &dyn Controller {
        match self {
            Self::Pid(c) => c.as_ref(),
            Self::Lqr(c) => c.as_ref(),
        }
    }

    fn get_mut(&mut self) -> &mut dyn Controller {
        match self {
            Self::Pid(c) => c.as_mut(),
            Self::Lqr(c) => c.as_mut(),
        }
    }

    /// New gains for the same controller, keeping its integrators and filters (no bump). The
    /// PID integrators hold their accumulated output, so they carry over exactly; the LQ-servo
    /// keeps its error integrals, whose contribution changes with the new gain matrix.
    fn retune(&mut self, vehicle: &Vehicle, params: &Params, dt: f64) -> Result<(), String> {
        match self {
            Self::Pid(c) => c.gains = PidGains::from_params(params),
            Self::Lqr(c) => {
                c.design = LqrDesign::new(vehicle, &LqrWeights::from_params(params), dt)
                    .map_err(|e| e.to_string())?;
                c.limits = LqrLimits::from_params(params);
            }
        }
        Ok(())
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

/// The parameters the control step reads every iteration, read once per change (a lookup by
/// name costs tens of ns, and a step made a dozen).
#[derive(Clone, Copy, Debug, PartialEq)]
struct StepParams {
    /// KES_EST_SRC = 1: fly on ground truth.
    truth: bool,
    /// MPC_USE_HTE = 1: the hover thrust is the estimator's.
    use_hte: bool,
    /// SYS_HAS_MAG = 0: no magnetometer is fitted.
    no_mag: bool,
    /// COM_RC_IN_MODE 0 or 4: no MANUAL_CONTROL is taken.
    no_manual: bool,
    /// COM_DL_LOSS_T, s.
    datalink_timeout: f64,
}

impl StepParams {
    fn read(p: &Params) -> Self {
        Self {
            truth: p.get("KES_EST_SRC") as i32 == 1,
            use_hte: p.get("MPC_USE_HTE") as i32 == 1,
            no_mag: p.get("SYS_HAS_MAG") as i32 == 0,
            no_manual: matches!(p.get("COM_RC_IN_MODE") as i32, 0 | 4),
            datalink_timeout: p.get("COM_DL_LOSS_T") as f64,
        }
    }
}

pub struct Autopilot {
    pub vehicle: Vehicle,
    /// Changed only through [`Autopilot::set_param`], which applies it (and re-reads what the
    /// step caches).
    pub params: Params,
    step_params: StepParams,
    pub estimator: Estimator,
    controller: ActiveController,
    design_dt: f64,
    mixer: Mixer,
    pub commander: Commander,
    /// The simulated battery, drained by the commanded thrust.
    pub battery: battery::Battery,
    truth: Option<TruthSample>,
    truth_origin: Option<GeoPoint>,
    /// Where the plant's float ODOMETRY frame sits (ground truth without quantisation).
    truth_anchor: TruthAnchor,
    last_imu_us: Option<u64>,
    last_gyro: Vector3<f64>,
    /// The hover-thrust estimator (normalised by [`max_thrust`]).
    pub hover: HoverThrustEstimator,
    /// Where it started (MPC_THR_HOVER or the model's).
    hover_start: f64,
    /// The delivered collective through the model's motor lag, normalised.
    lagged_thrust: f64,
    /// How long the controller has been flying (its lagged thrust is known after a while), s.
    commanding_for: f64,
    /// What the mixer delivered last step.
    pub last_achieved: ThrustTorque,
    /// The last demand and what the mixer made of it.
    pub last_demand: ThrustTorque,
    pub last_output: ActuatorOutput,
    /// Iterations run.
    pub iterations: u64,
    /// MANUAL_CONTROL samples ignored because COM_RC_IN_MODE takes none.
    pub ignored_manual_inputs: u64,
}

impl Autopilot {
    pub fn new(vehicle: Vehicle, params: Params, loop_dt: f64) -> Result<Self, String> {
        vehicle.validate().map_err(|e| e.to_string())?;
        let controller = ActiveController::build(&vehicle, &params, loop_dt)?;
        let gains = AttitudeGains {
            declination: (params.get("KES_MAG_DECL") as f64).to_radians(),
            ..AttitudeGains::default()
        };
        let hover_start = initial_hover_thrust(&vehicle, &params);
        let hover =
            HoverThrustEstimator::new(hover_thrust_config(&params, vehicle.gravity), hover_start);
        Ok(Self {
            hover,
            hover_start,
            lagged_thrust: 0.0,
            commanding_for: 0.0,
            last_achieved: ThrustTorque::default(),
            estimator: Estimator::new(gains, PositionNoise::default(), vehicle.gravity),
            mixer: Mixer::new(&vehicle),
            commander: Commander::new(commander_config(&params, vehicle.gravity)),
            battery: battery::Battery::new(battery::BatteryConfig::from_params(&params)),
            controller,
            design_dt: loop_dt,
            vehicle,
            step_params: StepParams::read(&params),
            params,
            truth: None,
            truth_origin: None,
            truth_anchor: TruthAnchor::default(),
            last_imu_us: None,
            last_gyro: Vector3::zeros(),
            last_demand: ThrustTorque::default(),
            last_output: ActuatorOutput {
                controls: [0.0; 4],
                armed: false,
            },
            iterations: 0,
            ignored_manual_inputs: 0,
        })
    }

    pub fn controller_name(&self) -> &'static str {
        self.controller.get().name()
    }

    /// The flying controller's integrators with their bounds.
    pub fn integrators(&self) -> Vec<crate::control::Integrator> {
        self.controller.get().integrators()
    }

    pub fn uses_truth(&self) -> bool {
        self.step_params.truth
    }

    /// COM_DL_LOSS_T, s.
    pub fn datalink_timeout(&self) -> f64 {
        self.step_params.datalink_timeout
    }

    /// Sets a parameter and applies it; the stored value on success. While armed, a parameter
    /// the table marks as not changeable in flight is refused ([`ParamError::NotWhileArmed`])
    /// unless the value is the one it already has; the old value stays.
    pub fn set_param(&mut self, name: &str, value: f32) -> Result<f32, ParamError> {
        let index = Params::index_of(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let def = &crate::params::PARAMS[index];
        if self.commander.armed && !def.in_flight && self.params.get_index(index) != Some(value) {
            return Err(ParamError::NotWhileArmed(def.name));
        }
        let old = self.params.clone();
        let v = self.params.set(name, value)?;
        if let Err(e) = self.rebuild() {
            // nothing was applied: a failed retune leaves the controller as it was
            self.params = old;
            self.step_params = StepParams::read(&self.params);
            return Err(ParamError::Rejected(format!(
                "{name} = {value} refused: {e}"
            )));
        }
        Ok(v)
    }

    /// Applies the parameters: the same controller is retuned in place (its integrators carry
    /// over, in flight too); another controller (KES_CTRL) is built, which `set_param` allows
    /// only while disarmed.
    fn rebuild(&mut self) -> Result<(), String> {
        let wanted_lqr = self.params.get("KES_CTRL") as i32 == 1;
        let same = matches!(
            (&self.controller, wanted_lqr),
            (ActiveController::Lqr(_), true) | (ActiveController::Pid(_), false)
        );
        if same {
            self.controller
                .retune(&self.vehicle, &self.params, self.design_dt)?;
        } else if !self.commander.armed {
            self.controller = ActiveController::build(&self.vehicle, &self.params, self.design_dt)?;
        } else {
            return Err("the controller cannot change while armed".into());
        }
        self.commander.config = commander_config(&self.params, self.vehicle.gravity);
        self.battery.config = battery::BatteryConfig::from_params(&self.params);
        self.hover.config = hover_thrust_config(&self.params, self.vehicle.gravity);
        // a new MPC_THR_HOVER restarts the estimator (disarmed); any other change keeps what it
        // learnt
        let start = initial_hover_thrust(&self.vehicle, &self.params);
        if !self.commander.armed && start != self.hover_start {
            self.hover.reset(start);
        }
        self.hover_start = start;
        self.estimator.attitude.gains.declination =
            (self.params.get("KES_MAG_DECL") as f64).to_radians();
        self.step_params = StepParams::read(&self.params);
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

    /// Ground truth (its position also anchors local NED at the first one); once ODOMETRY
    /// is anchored, that is the truth flown on and this only keeps the origin.
    pub fn on_truth(&mut self, truth: &TruthSample) {
        if self.truth_origin.is_none() {
            self.truth_origin = Some(truth.position);
        }
        if !self.truth_anchor.anchored() {
            self.truth = Some(*truth);
        }
    }

    /// A HIL_STATE_QUATERNION stamped `time_us`: ground truth, and the fix that anchors the
    /// plant's ODOMETRY frame ([`TruthAnchor`]).
    pub fn on_hil_state(&mut self, time_us: u64, truth: &TruthSample) {
        self.truth_anchor.fix(time_us, truth.position);
        self.on_truth(truth);
    }

    /// ODOMETRY: ground truth in float, once anchored (until then HIL_STATE_QUATERNION's).
    pub fn on_odometry(&mut self, odometry: &OdometrySample) {
        if let Some(position) = self
            .truth_anchor
            .locate(odometry.time_us, &odometry.position)
        {
            self.truth = Some(TruthSample {
                position,
                velocity: odometry.velocity,
                attitude: odometry.attitude,
                body_rates: odometry.body_rates,
            });
        }
    }

    /// The collective (N, as the mixer counts it) that carries the weight: the hover-thrust
    /// estimate (MPC_USE_HTE = 1) or MPC_THR_HOVER / the model's weight.
    pub fn hover_thrust(&self) -> f64 {
        let normalised = if self.step_params.use_hte {
            self.hover.hover_thrust()
        } else {
            // initial_hover_thrust, as rebuild keeps it
            self.hover_start
        };
        normalised * max_thrust(&self.vehicle)
    }

    /// The last collective thrust demand over the (estimated) hover thrust (0 with the motors
    /// off or idle).
    pub fn thrust_ratio(&self) -> f64 {
        self.last_demand.thrust / self.hover_thrust()
    }

    /// Landing within a metre of home's height: the ground may carry part of the weight before
    /// the land detector (which waits for the estimated descent to stop) says so.
    fn near_touchdown(&self, state: &VehicleState) -> bool {
        let height = self
            .commander
            .home
            .map_or(f64::INFINITY, |h| h.z - state.position.z);
        self.commander.landing() && height < NO_HOVER_FUSION_HEIGHT
    }

    /// One step of the hover-thrust estimator: the delivered collective through the motor lag
    /// against the upward acceleration, fused only in flight, off the ground, in its envelope.
    fn estimate_hover_thrust(&mut self, imu: &ImuInput, state: &VehicleState, dt: f64) {
        let t_max = max_thrust(&self.vehicle);
        let lag = (dt / self.vehicle.motor_time_constant.max(dt)).clamp(0.0, 1.0);
        let delivered = if self.last_output.armed {
            self.last_achieved.thrust / t_max
        } else {
            0.0
        };
        self.lagged_thrust += (delivered - self.lagged_thrust) * lag;
        self.commanding_for = if self.last_demand.thrust > 0.0 {
            self.commanding_for + dt
        } else {
            0.0
        };
        self.hover.predict(dt);
        // after the lag's settling (five time constants), in the air
        let flying = self.commander.armed
            && self.commanding_for > 5.0 * self.vehicle.motor_time_constant
            && self.last_demand.thrust > 0.0
            && !self.commander.landed()
            && !self.commander.land_detector.ground_contact
            && !self.near_touchdown(state)
            && self
                .hover
                .in_envelope(state.velocity.xy().norm(), state.velocity.z);
        if !flying {
            return;
        }
        let body_z = state.attitude * Vector3::z();
        // the lag is modelled on the thrust, the rotors lag on their speed: while the collective
        // changes fast, or the rotors spread apart for a fast rotation, the two differ, so only a
        // steady collective in calm flight is fused
        let settling = (delivered - self.lagged_thrust).abs()
            > HOVER_FUSION_MAX_THRUST_STEP * self.hover.hover_thrust();
        if body_z.z < 0.7 || settling || state.body_rates.norm() > HOVER_FUSION_MAX_RATE {
            return;
        }
        let a = state.attitude * imu.accel + Vector3::new(0.0, 0.0, self.vehicle.gravity);
        // the model's drag (on the ground speed) is not the rotors': take it out
        let drag = crate::model::dynamics::aerodynamic_wrench(
            &self.vehicle,
            &(state.attitude.inverse() * state.velocity),
            &state.body_rates,
        );
        let drag_accel = state.attitude * drag.force / self.vehicle.mass;
        self.hover
            .fuse(-(a.z - drag_accel.z), self.lagged_thrust * body_z.z, dt);
    }

    pub fn request(&mut self, request: Request) -> Outcome {
        let state = self.state();
        let status = self.status();
        let origin = self.origin();
        let was_armed = self.commander.armed;
        let out = self.commander.handle(request, &state, &status, origin);
        if self.commander.armed && !was_armed {
            self.controller.get_mut().reset();
        }
        out
    }

    /// A mission, fence or rally list a link received whole and checked.
    pub fn set_mission(
        &mut self,
        kind: crate::commander::mission_items::MissionKind,
        items: Vec<crate::commander::mission_items::MissionItem>,
    ) {
        let state = self.state();
        self.commander.set_mission(kind, items, &state);
    }

    /// An offboard setpoint from a link (its arrival restarts COM_OF_LOSS_T), stamped with
    /// the simulated time.
    pub fn offboard_setpoint(&mut self, setpoint: &crate::commander::OffboardSetpoint) {
        let state = self.state();
        self.commander.receive_offboard(*setpoint, &state);
    }

    /// A MANUAL_CONTROL sample from a link (its arrival restarts COM_RC_LOSS_T).
    pub fn manual_input(&mut self, input: &crate::commander::ManualInput) {
        // COM_RC_IN_MODE 0 (RC only: Kestrel has no RC receiver) and 4 (no manual input) take no
        // MANUAL_CONTROL, so POSCTL and ALTCTL have no sticks and are refused
        if self.step_params.no_manual {
            self.ignored_manual_inputs += 1;
            return;
        }
        let now = self.commander.time;
        self.commander.manual.receive(*input, now);
    }

    /// The ground station's heartbeat was lost (true) or came back (false): NAV_DLL_ACT.
    pub fn set_datalink_lost(&mut self, lost: bool) {
        let state = self.state();
        self.commander.set_datalink_lost(lost, &state);
    }

    /// The simulated battery now.
    pub fn battery(&self) -> battery::BatteryState {
        self.battery.state()
    }

    /// One control iteration for one IMU sample; a sample the estimator refuses (out of time
    /// order, not finite) is answered with the last output.
    pub fn on_imu(&mut self, imu: &ImuInput) -> ActuatorOutput {
        self.estimator.at_rest = self.commander.resting();
        // SYS_HAS_MAG 0: no magnetometer is fitted, whatever the simulator sends, so there is no
        // heading source and the arming checks say "no magnetometer"
        let without_mag;
        let imu = if self.step_params.no_mag && imu.mag.is_some() {
            without_mag = ImuInput { mag: None, ..*imu };
            &without_mag
        } else {
            imu
        };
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
            if let Ok(c) = ActiveController::build(&self.vehicle, &self.params, dt) {
                self.controller = c;
            }
        }
        let state = self.state();
        self.estimate_hover_thrust(imu, &state, dt);
        // the failure detector first: a failure stops the motors this very step
        let j = Vector3::from(self.vehicle.inertia);
        let fd_input = FailureInput {
            attitude: state.attitude,
            body_rates: state.body_rates,
            commanded_angular_accel: self.last_achieved.torque.component_div(&j),
        };
        // (the commander keeps it in `termination` and says it in a STATUSTEXT)
        self.commander
            .failure_check(&fd_input, self.vehicle.motor_time_constant, dt);
        // rally points are global: the return converts them with the origin of the moment
        self.commander.mission.origin = self.origin();
        if self.commander.home.is_none() {
            let (valid, origin) = (self.status().position_ok, self.origin());
            self.commander.update_home(&state, origin, valid);
        }
        let battery = self.battery.state();
        self.commander.battery_check(&battery, &state);
        self.commander.fence_check(&state);
        self.commander.hover_thrust = self.hover_thrust() / max_thrust(&self.vehicle);
        let setpoint = self.commander.step(&state, self.thrust_ratio(), dt);
        let hover_thrust = self.hover_thrust();
        let output = match setpoint {
            Some(sp) => {
                let controller = self.controller.get_mut();
                controller.set_hover_thrust(hover_thrust);
                let mut demand = controller.update(&state, &sp, dt);
                let ceiling = sp.max_thrust.map(|c| c * hover_thrust);
                let capped = ceiling.is_some_and(|c| demand.thrust > c);
                if let Some(c) = ceiling {
                    demand.thrust = demand.thrust.min(c);
                }
                let mixed = self.mixer.mix(&demand);
                let mut saturation = mixed.saturation;
                saturation.thrust_upper |= capped;
                controller.saturation(&saturation);
                self.last_demand = demand;
                self.last_achieved = mixed.achieved;
                ActuatorOutput {
                    controls: mixed.controls,
                    armed: true,
                }
            }
            None => {
                self.controller.get_mut().reset();
                self.last_demand = ThrustTorque::default();
                self.last_achieved = ThrustTorque::default();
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
        // the battery drains with the collective the controller commanded
        self.battery
            .step(self.commander.armed, self.thrust_ratio(), dt);
        output
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Setpoint;

    fn autopilot() -> Autopilot {
        Autopilot::new(Vehicle::draganflyer(), Params::default(), 0.004).unwrap()
    }

    fn flying(ap: &mut Autopilot) {
        ap.commander
            .take_over_in_air(Vector3::new(0.0, 0.0, -10.0), 0.0);
    }

    /// Runs the controller alone on a state off its setpoint, so that its integrators wind.
    fn wind(ap: &mut Autopilot) -> (VehicleState, Setpoint) {
        let state = VehicleState {
            position: Vector3::new(0.1, -0.1, -9.9),
            velocity: Vector3::new(0.05, 0.02, 0.03),
            attitude: UnitQuaternion::from_euler_angles(0.02, -0.01, 0.05),
            body_rates: Vector3::new(0.01, 0.02, -0.01),
        };
        let sp = Setpoint::hold(Vector3::new(0.0, 0.0, -10.0), 0.0);
        for _ in 0..500 {
            ap.controller.get_mut().update(&state, &sp, 0.004);
        }
        (state, sp)
    }

    #[test]
    fn what_the_step_caches_follows_every_parameter_change() {
        let mut ap = autopilot();
        assert_eq!(ap.step_params, StepParams::read(&ap.params));
        for (name, value) in [
            ("COM_DL_LOSS_T", 30.0),
            ("MPC_USE_HTE", 0.0),
            ("SYS_HAS_MAG", 0.0),
            ("COM_RC_IN_MODE", 4.0),
            ("KES_EST_SRC", 1.0),
        ] {
            let before = ap.step_params;
            assert_eq!(ap.set_param(name, value), Ok(value));
            assert_ne!(ap.step_params, before, "{name}");
            assert_eq!(ap.step_params, StepParams::read(&ap.params), "{name}");
        }
        assert_eq!(ap.datalink_timeout(), 30.0);
        assert!(ap.uses_truth());
        // the hover thrust without the estimator is MPC_THR_HOVER's, as it was read
        assert_eq!(ap.set_param("MPC_THR_HOVER", 0.4), Ok(0.4));
        assert!((ap.hover_thrust() - 0.4 * max_thrust(&ap.vehicle)).abs() < 1e-6);
    }

    #[test]
    fn flight_locked_parameters_are_refused_while_armed_and_keep_their_value() {
        let mut ap = autopilot();
        flying(&mut ap);
        for (name, value) in [
            ("KES_CTRL", 1.0),
            ("KES_EST_SRC", 1.0),
            ("KES_POS_RATE", 100.0),
            ("KES_MAG_DECL", 10.0),
        ] {
            let before = ap.params.get(name);
            let e = ap.set_param(name, value).unwrap_err();
            assert_eq!(
                e,
                ParamError::NotWhileArmed(
                    Params::def(Params::index_of(name).unwrap()).unwrap().name
                )
            );
            assert_eq!(
                e.to_string(),
                format!("{name} refused while armed: disarm first")
            );
            assert_eq!(ap.params.get(name), before, "{name} changed");
            // setting the value it has is no change, and accepted
            assert_eq!(ap.set_param(name, before), Ok(before));
        }
        assert_eq!(ap.controller_name(), "pid");
        assert!(!ap.uses_truth());
        // disarmed, the same changes apply
        ap.commander.armed = false;
        assert_eq!(ap.set_param("KES_CTRL", 1.0), Ok(1.0));
        assert_eq!(ap.controller_name(), "lqr");
        assert_eq!(ap.set_param("KES_EST_SRC", 1.0), Ok(1.0));
        assert!(ap.uses_truth());
        // an unknown name is still "unknown", armed or not
        flying(&mut ap);
        assert!(matches!(
            ap.set_param("NO_SUCH", 1.0),
            Err(ParamError::Unknown(_))
        ));
    }

    #[test]
    fn a_pid_gain_change_in_flight_is_applied_in_place_without_a_bump() {
        let mut ap = autopilot();
        flying(&mut ap);
        let (state, sp) = wind(&mut ap);
        // what the same controller does with the new gains and its integrators kept
        let mut expected = ap.controller.clone();
        let mut new_params = ap.params.clone();
        new_params.set("MPC_XY_VEL_I_ACC", 2.0).unwrap();
        new_params.set("MC_ROLLRATE_I", 30.0).unwrap();
        if let ActiveController::Pid(c) = &mut expected {
            c.gains = PidGains::from_params(&new_params);
        }
        let fresh = ActiveController::build(&ap.vehicle, &new_params, 0.004).unwrap();

        assert_eq!(ap.set_param("MPC_XY_VEL_I_ACC", 2.0), Ok(2.0));
        assert_eq!(ap.set_param("MC_ROLLRATE_I", 30.0), Ok(30.0));
        let ActiveController::Pid(c) = &ap.controller else {
            panic!("not the PID cascade")
        };
        assert_eq!(
            c.gains.xy_vel_i, 2.0,
            "the flying controller has the new gain"
        );
        assert_eq!(c.gains.rate_i.x, 30.0);
        let got = ap.controller.get_mut().update(&state, &sp, 0.004);
        let want = expected.get_mut().update(&state, &sp, 0.004);
        assert_eq!(got, want, "integrators were not carried over");
        let mut fresh = fresh;
        let reset = fresh.get_mut().update(&state, &sp, 0.004);
        assert!(
            (got.torque - reset.torque).norm() > 1e-6,
            "the test does not tell a kept integrator from a reset one"
        );
    }

    #[test]
    fn an_lqr_weight_change_in_flight_redesigns_the_gain_in_place() {
        let mut ap = autopilot();
        assert_eq!(ap.set_param("KES_CTRL", 1.0), Ok(1.0));
        flying(&mut ap);
        let (state, sp) = wind(&mut ap);
        let k_before = match &ap.controller {
            ActiveController::Lqr(c) => c.design.k,
            _ => panic!("not the LQ-servo"),
        };
        let mut expected = ap.controller.clone();
        let mut new_params = ap.params.clone();
        new_params.set("KES_LQR_Q_POS", 50.0).unwrap();
        if let ActiveController::Lqr(c) = &mut expected {
            c.design =
                LqrDesign::new(&ap.vehicle, &LqrWeights::from_params(&new_params), 0.004).unwrap();
        }
        assert_eq!(ap.set_param("KES_LQR_Q_POS", 50.0), Ok(50.0));
        let ActiveController::Lqr(c) = &ap.controller else {
            panic!("the controller changed")
        };
        assert!(
            (c.design.k - k_before).norm() > 1e-6,
            "the gain did not change"
        );
        let got = ap.controller.get_mut().update(&state, &sp, 0.004);
        let want = expected.get_mut().update(&state, &sp, 0.004);
        assert_eq!(got, want, "the servo's integrals were not carried over");
    }

    #[test]
    fn the_hover_thrust_starts_from_the_model_or_mpc_thr_hover_and_scales_the_thrust_ratio() {
        let mut ap = autopilot();
        let v = Vehicle::draganflyer();
        let model = v.mass * v.gravity / max_thrust(&v);
        assert!((ap.hover.hover_thrust() - model).abs() < 1e-12);
        assert!((ap.hover_thrust() - v.mass * v.gravity).abs() < 1e-9);
        assert_eq!(ap.set_param("MPC_THR_HOVER", 0.5), Ok(0.5));
        assert!((ap.hover.hover_thrust() - 0.5).abs() < 1e-6);
        ap.last_demand.thrust = 0.25 * max_thrust(&v);
        assert!((ap.thrust_ratio() - 0.5).abs() < 1e-6);
        // without the estimator the fixed value holds
        assert_eq!(ap.set_param("MPC_USE_HTE", 0.0), Ok(0.0));
        assert!((ap.hover_thrust() - 0.5 * max_thrust(&v)).abs() < 1e-6);
    }

    #[test]
    fn the_battery_follows_its_parameters_and_the_inputs_reach_the_commander() {
        let mut ap = autopilot();
        assert_eq!(ap.battery().remaining, 1.0);
        assert_eq!(ap.set_param("BAT1_N_CELLS", 6.0), Ok(6.0));
        assert_eq!(ap.battery().cells, 6);
        assert_eq!(ap.set_param("SIM_BAT_MIN_PCT", 20.0), Ok(20.0));
        assert!((ap.battery.config.min_remaining - 0.2).abs() < 1e-6);
        assert_eq!(ap.set_param("NAV_DLL_ACT", 2.0), Ok(2.0));
        assert_eq!(ap.commander.config.datalink_action, 2);
        assert_eq!(ap.commander.config.fence_action, 2);
        assert_eq!(ap.set_param("GF_ACTION", 3.0), Ok(3.0));
        assert_eq!(ap.commander.config.fence_action, 3);
        // the setpoints are stamped with the commander's (simulated) clock
        ap.commander.time = 12.5;
        ap.manual_input(&crate::commander::ManualInput::default());
        assert_eq!(ap.commander.manual.age(13.0), 0.5);
        ap.offboard_setpoint(&crate::commander::OffboardSetpoint::Attitude {
            attitude: None,
            body_rates: None,
            thrust: 0.5,
        });
        assert_eq!(ap.commander.offboard.age(12.5), 0.0);
        // the data link's loss reaches NAV_DLL_ACT (2: return) in flight
        flying(&mut ap);
        ap.set_datalink_lost(true);
        assert_eq!(
            ap.commander.mode,
            crate::commander::FlightMode::ReturnToLaunch
        );
    }

    #[test]
    fn commander_parameters_apply_in_flight() {
        let mut ap = autopilot();
        flying(&mut ap);
        assert_eq!(ap.set_param("GF_MAX_VER_DIST", 50.0), Ok(50.0));
        assert_eq!(ap.commander.config.max_altitude_above_home, 50.0);
        assert_eq!(ap.set_param("COM_DISARM_LAND", 3.0), Ok(3.0));
        assert_eq!(ap.commander.config.disarm_after_land, 3.0);
    }

    #[test]
    fn com_rc_in_mode_without_mavlink_takes_no_joystick_and_sys_has_mag_0_no_magnetometer() {
        use crate::commander::{FlightMode, ManualInput};
        let stick = ManualInput {
            throttle: 0.5,
            ..Default::default()
        };
        let mut ap = autopilot();
        flying(&mut ap);
        assert_eq!(ap.set_param("COM_RC_IN_MODE", 0.0), Ok(0.0));
        ap.manual_input(&stick);
        assert_eq!(ap.ignored_manual_inputs, 1);
        assert!(matches!(
            ap.request(Request::SetMode(FlightMode::Position)),
            Outcome::Denied(_) | Outcome::TemporarilyRejected(_)
        ));
        // MAVLink's MANUAL_CONTROL is what 1 takes
        assert_eq!(ap.set_param("COM_RC_IN_MODE", 1.0), Ok(1.0));
        ap.manual_input(&stick);
        assert_eq!(ap.ignored_manual_inputs, 1);

        // samples with a field: used with SYS_HAS_MAG 1, ignored with 0
        let sample = |t: u64| ImuInput {
            time_us: t,
            accel: Vector3::new(0.0, 0.0, -9.81),
            gyro: Vector3::zeros(),
            mag: Some(Vector3::new(0.2, 0.0, 0.43)),
            baro_altitude: None,
        };
        let mut ap = autopilot();
        for k in 1..=10 {
            ap.on_imu(&sample(k * 4000));
        }
        assert!(ap.status().mag_ok);
        let mut ap = autopilot();
        assert_eq!(ap.set_param("SYS_HAS_MAG", 0.0), Ok(0.0));
        for k in 1..=10 {
            ap.on_imu(&sample(k * 4000));
        }
        assert!(!ap.status().mag_ok);
        assert!(ap.status().missing().contains(&"no magnetometer"));
    }
}
