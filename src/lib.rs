//! Kestrel: a software-in-the-loop quadrotor autopilot.
//!
//! `model` (the seeds' vehicle, frames and equations) and `link::codec` (MAVLink framing) are
//! shared with the plant, `firmware-sim`. `run` (the autopilot process: its flags, wiring and
//! exit statuses) and `sitl` (the plant found, started and supervised beside it) are the
//! `kestrel` binary's commands; its `main.rs` only parses the command line and dispatches.

pub mod autopilot;
pub mod commander;
pub mod control;
pub mod estimation;
pub mod link;
pub mod model;
pub mod params;
pub mod run;
pub mod scheduler;
pub mod sitl;

pub use mavlink;
