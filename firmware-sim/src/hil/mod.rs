//! The HIL link: PX4's simulator MAVLink API over UDP (default) or TCP, lockstep or free-running.
//!
//! The plant answers whoever first sends it a valid MAVLink 2 message (the peer), and handles
//! that message: PX4's simulator module speaks first with SET_MESSAGE_INTERVAL. Unpaced
//! (`--speed max`), the first sample (stamped one period, never 0) then waits up to
//! `first_answer_wait` for its answer: Kestrel answers at once, so its boot is that one sample.
//! Otherwise, until the peer's first actuator message, the simulated clock runs at real-time
//! pace (times the speed factor) from the first period, and HIL_SENSOR, HIL_GPS and ground
//! truth flow on it, while the vehicle is held where it starts (`Simulator::hold`): PX4's boot
//! sleeps on simulated time and sends no actuator message before it has booted, and a vehicle
//! that starts in the air waits for its autopilot. The first actuator message starts lockstep:
//! the plant sends the sample for t, waits for the HIL_ACTUATOR_CONTROLS answering t, steps one
//! period, and sends t + dt. Everything received is untrusted: refused input is counted, never
//! fatal.

mod config;
mod controls;
mod inbox;
mod messages;
mod rate;
mod report;
mod run;
mod session;

pub use config::{HilConfig, Speed, TransportKind};
pub use controls::{motor_controls, ControlsVerdict};
pub use kestrel::link::transport::{TcpTransport, Transport, UdpTransport};
pub use messages::{
    hil_gps, hil_sensor, hil_state_quaternion, odometry, PLANT_COMPONENT_ID, PLANT_SYSTEM_ID,
};
pub use rate::Rate;
pub use report::{console, Counters, Timing};
pub use session::HilSession;
