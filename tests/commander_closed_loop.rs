//! The commander's issue-9 modes flown by the whole autopilot (estimator on ground truth,
//! either controller, mixer) on a small rigid-body plant built from `kestrel::model`: rotor lag,
//! Newton-Euler, drag and a flat ground. Lockstep in simulated time, every wait bounded.

use kestrel::autopilot::{Autopilot, TruthSample};
use kestrel::commander::{
    FlightMode, LandedState, ManualInput, OffboardSetpoint, Outcome, Reposition, Request,
};
use kestrel::estimation::ImuInput;
use kestrel::model::dynamics::{
    aerodynamic_wrench, newton_euler, rotor_wrench, world_acceleration,
};
use kestrel::model::geodesy::GeoPoint;
use kestrel::model::{Allocation, RigidBodyState, Vehicle};
use kestrel::params::Params;
use nalgebra::{UnitQuaternion, Vector3};

const CONTROL_DT: f64 = 0.004;
const SUBSTEPS: usize = 4;

struct Flight {
    vehicle: Vehicle,
    allocation: Allocation,
    body: RigidBodyState,
    rotor: [f64; 4],
    command: [f64; 4],
    accel_body: Vector3<f64>,
    time_us: u64,
    home: GeoPoint,
    ap: Autopilot,
    /// Every STATUSTEXT so far.
    said: Vec<String>,
}

impl Flight {
    fn new(controller: f32, tweak: &[(&str, f32)]) -> Self {
        let vehicle = Vehicle::draganflyer();
        let mut params = Params::default();
        params.set("KES_EST_SRC", 1.0).unwrap();
        params.set("KES_CTRL", controller).unwrap();
        for (name, value) in tweak {
            params.set(name, *value).unwrap();
        }
        let home = GeoPoint::default();
        let mut ap = Autopilot::new(vehicle.clone(), params, CONTROL_DT).unwrap();
        ap.set_truth_origin(home);
        Self {
            allocation: Allocation::new(&vehicle),
            vehicle,
            body: RigidBodyState::default(),
            rotor: [0.0; 4],
            command: [0.0; 4],
            accel_body: Vector3::new(0.0, 0.0, -9.80665),
            time_us: 0,
            home,
            ap,
            said: Vec::new(),
        }
    }

    fn position(&self) -> Vector3<f64> {
        self.body.position
    }

    fn velocity(&self) -> Vector3<f64> {
        self.body.world_velocity()
    }

    fn plant_step(&mut self, dt: f64) {
        let lag = (dt / self.vehicle.motor_time_constant).min(1.0);
        for i in 0..4 {
            self.rotor[i] += (self.command[i] - self.rotor[i]) * lag;
        }
        let wrench = rotor_wrench(&self.allocation, &self.rotor[..])
            + aerodynamic_wrench(&self.vehicle, &self.body.velocity, &self.body.body_rates);
        let d = newton_euler(&self.vehicle, &self.body, &wrench);
        let mut a_world = world_acceleration(&self.body, &d);
        let b = &mut self.body;
        b.position += d.position * dt;
        b.velocity += d.velocity * dt;
        b.attitude = UnitQuaternion::new_normalize(b.attitude.quaternion() + d.attitude * dt);
        b.body_rates += d.body_rates * dt;
        b.position.z = b.position.z.min(0.0);
        if b.position.z >= 0.0 && b.world_velocity().z >= 0.0 {
            // flat ground: it stops the fall and keeps the vehicle level
            let (_, _, yaw) = b.attitude.euler_angles();
            b.position.z = 0.0;
            b.velocity = Vector3::zeros();
            b.body_rates = Vector3::zeros();
            b.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            a_world = Vector3::zeros();
        }
        self.accel_body =
            b.attitude.inverse() * (a_world - Vector3::new(0.0, 0.0, self.vehicle.gravity));
    }

    /// One control period: truth and IMU in, the motors commanded, the plant stepped.
    fn step(&mut self) {
        self.ap.on_truth(&TruthSample {
            position: self.home.offset(&self.body.position),
            velocity: self.body.world_velocity(),
            attitude: self.body.attitude,
            body_rates: self.body.body_rates,
        });
        let out = self.ap.on_imu(&ImuInput {
            time_us: self.time_us,
            accel: self.accel_body,
            gyro: self.body.body_rates,
            mag: Some(self.body.attitude.inverse() * Vector3::new(0.21, 0.0, 0.42)),
            baro_altitude: Some(self.home.altitude - self.body.position.z),
        });
        let max = self.vehicle.max_rotor_speed;
        for i in 0..4 {
            self.command[i] = if out.armed {
                out.controls[i].clamp(0.0, 1.0) * max
            } else {
                0.0
            };
        }
        for _ in 0..SUBSTEPS {
            self.plant_step(CONTROL_DT / SUBSTEPS as f64);
        }
        self.time_us += (CONTROL_DT * 1e6) as u64;
        self.said
            .extend(std::mem::take(&mut self.ap.commander.messages));
    }

    /// Steps for at most `seconds` of simulated time, or until `until` holds; the time taken.
    fn run(&mut self, seconds: f64, mut until: impl FnMut(&Flight) -> bool) -> f64 {
        let n = (seconds / CONTROL_DT).round() as usize;
        for k in 0..n {
            self.step();
            if until(self) {
                return (k + 1) as f64 * CONTROL_DT;
            }
        }
        seconds
    }

    /// Steps `seconds` feeding `each` at `rate` Hz (a stream from a companion or a joystick).
    fn stream(&mut self, seconds: f64, rate: f64, mut each: impl FnMut(&mut Autopilot)) {
        let period = (1.0 / rate / CONTROL_DT).round() as usize;
        for k in 0..(seconds / CONTROL_DT).round() as usize {
            if k % period == 0 {
                each(&mut self.ap);
            }
            self.step();
        }
    }

    fn request(&mut self, r: Request) -> Outcome {
        self.ap.request(r)
    }

    /// Taken off to `height` m above home (MAVProxy's `takeoff <height>`) and holding.
    fn take_off(&mut self, height: f64) {
        self.run(1.0, |_| false);
        let out = self.request(Request::Takeoff {
            altitude: Some(height),
        });
        assert_eq!(out, Outcome::Accepted);
        assert!(self
            .said
            .iter()
            .chain(&self.ap.commander.messages)
            .any(|m| m.contains("read as height above home")));
        // on ground truth the estimator's sensor checks are not all met: arm forced
        assert_eq!(
            self.request(Request::Arm { force: true }),
            Outcome::Accepted
        );
        let t = self.run(30.0, |f| f.ap.commander.mode == FlightMode::Hold);
        assert!(t < 30.0, "takeoff did not complete");
        self.run(3.0, |_| false);
        assert!(
            (self.position().z + height).abs() < 0.3,
            "at {} m",
            -self.position().z
        );
    }
}

fn goto(f: &Flight, north: f64, east: f64, height: f64) -> Request {
    let p = f.home.offset(&Vector3::new(north, east, -height));
    Request::Reposition(Reposition {
        latitude: Some(p.latitude),
        longitude: Some(p.longitude),
        altitude: Some(p.altitude),
        change_mode: true,
        ..Reposition::default()
    })
}

fn return_to_launch(controller: f32) {
    let mut f = Flight::new(
        controller,
        &[("RTL_RETURN_ALT", 15.0), ("RTL_DESCEND_ALT", 8.0)],
    );
    f.take_off(10.0);
    assert_eq!(f.request(goto(&f, 25.0, -15.0, 10.0)), Outcome::Accepted);
    let t = f.run(30.0, |f| {
        (f.position() - Vector3::new(25.0, -15.0, -10.0)).norm() < 0.3 && f.velocity().norm() < 0.2
    });
    assert!(t < 30.0, "reposition: at {} {:?}", f.position(), f.said);
    assert_eq!(f.request(Request::ReturnToLaunch), Outcome::Accepted);
    let mut peak: f64 = 0.0;
    let mut landing = false;
    let t = f.run(120.0, |f| {
        peak = peak.max(-f.position().z);
        landing |= f.ap.commander.landed_state() == LandedState::Landing;
        !f.ap.commander.armed
    });
    assert!(t < 120.0, "still armed at {}", f.position());
    assert!((peak - 15.0).abs() < 0.5, "returned at {peak} m");
    assert!(landing, "no LANDING state");
    assert!(f.position().xy().norm() < 1.0, "landed at {}", f.position());
    assert!(
        f.said.iter().any(|m| m == "Landed: disarmed"),
        "{:?}",
        f.said
    );
    assert_eq!(f.ap.commander.landed_state(), LandedState::OnGround);
    // the battery drained with the flight, more than the electronics alone would
    let b = f.ap.battery();
    let flight_time = f.time_us as f64 * 1e-6;
    assert!(b.consumed_mah > 0.5 * flight_time / 3.6 * 5.0, "{b:?}");
    assert!(b.remaining < 1.0 && b.remaining > 0.5);
}

#[test]
fn rtl_flies_home_lands_and_disarms_with_the_pid_cascade() {
    return_to_launch(0.0);
}

#[test]
fn rtl_flies_home_lands_and_disarms_with_the_lq_servo() {
    return_to_launch(1.0);
}

fn offboard_and_joystick(controller: f32) {
    let mut f = Flight::new(controller, &[("MPC_VEL_MANUAL", 4.0)]);
    f.take_off(8.0);
    // OFFBOARD: refused without a stream, then a velocity stream at 20 Hz
    assert!(matches!(
        f.request(Request::SetMode(FlightMode::Offboard)),
        Outcome::TemporarilyRejected(_)
    ));
    let v = OffboardSetpoint::Trajectory {
        position: None,
        velocity: Some(Vector3::new(1.5, -1.0, 0.0)),
        acceleration: None,
        yaw: None,
        yaw_rate: None,
    };
    f.stream(0.3, 20.0, |ap| ap.offboard_setpoint(&v));
    assert_eq!(
        f.request(Request::SetMode(FlightMode::Offboard)),
        Outcome::Accepted
    );
    let z0 = f.position().z;
    f.stream(5.0, 20.0, |ap| ap.offboard_setpoint(&v));
    let vel = f.velocity();
    assert!(
        (vel - Vector3::new(1.5, -1.0, 0.0)).norm() < 0.25,
        "offboard velocity {vel}"
    );
    assert!((f.position().z - z0).abs() < 0.5, "altitude drifted");
    // the stream stops: Hold after COM_OF_LOSS_T, braking to a stop
    let t = f.run(3.0, |f| f.ap.commander.mode != FlightMode::Offboard);
    assert!((t - 1.0).abs() < 0.1, "offboard lost after {t} s");
    assert!(f.said.iter().any(|m| m == "Offboard lost: holding"));
    f.run(5.0, |_| false);
    assert!(
        f.velocity().norm() < 0.2,
        "still moving at {}",
        f.velocity()
    );
    // POSCTL from the virtual joystick at 25 Hz: full forward is MPC_VEL_MANUAL
    let stick = |pitch: f64| ManualInput {
        pitch,
        roll: 0.0,
        yaw: 0.0,
        throttle: 0.5,
    };
    assert!(matches!(
        f.request(Request::SetMode(FlightMode::Position)),
        Outcome::TemporarilyRejected(_)
    ));
    f.stream(0.2, 25.0, |ap| ap.manual_input(&stick(0.0)));
    assert_eq!(
        f.request(Request::SetMode(FlightMode::Position)),
        Outcome::Accepted
    );
    let (_, _, yaw) = f.body.attitude.euler_angles();
    f.stream(5.0, 25.0, |ap| ap.manual_input(&stick(1.0)));
    let heading = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let vel = f.velocity();
    assert!((vel - heading * 4.0).norm() < 0.3, "POSCTL velocity {vel}");
    // centred: it brakes and holds
    f.stream(4.0, 25.0, |ap| ap.manual_input(&stick(0.0)));
    let held = f.position();
    f.stream(2.0, 25.0, |ap| ap.manual_input(&stick(0.0)));
    assert!((f.position() - held).norm() < 0.2, "drifted from {held}");
    // the joystick stops: Hold
    let t = f.run(2.0, |f| f.ap.commander.mode != FlightMode::Position);
    assert!(t < 1.0, "manual loss after {t} s");
    assert!(f.said.iter().any(|m| m == "Manual control lost: holding"));
}

#[test]
fn offboard_velocity_and_the_virtual_joystick_with_the_pid_cascade() {
    offboard_and_joystick(0.0);
}

#[test]
fn offboard_velocity_and_the_virtual_joystick_with_the_lq_servo() {
    offboard_and_joystick(1.0);
}
