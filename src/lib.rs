//! Kestrel: a software-in-the-loop quadrotor autopilot.
//!
//! `model` (the seeds' vehicle, frames and equations) and `link::codec` (MAVLink framing) are
//! shared with the plant, `firmware-sim`. `run` and `sitl` are the `kestrel` binary's two
//! processes' set-up (its `main.rs` only parses the command line and dispatches).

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
