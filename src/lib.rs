//! Kestrel: a software-in-the-loop quadrotor autopilot.
//!
//! `model` (the seeds' vehicle, frames and equations) and `link::codec` (MAVLink framing) are
//! shared with the plant, `firmware-sim`.

pub mod autopilot;
pub mod commander;
pub mod control;
pub mod estimation;
pub mod link;
pub mod model;
pub mod params;
pub mod scheduler;

pub use mavlink;
