//! Kestrel: a software-in-the-loop quadrotor autopilot.
//!
//! `model` (the seeds' vehicle, frames and equations) and `link::codec` (MAVLink framing) are
//! shared with the plant, `firmware-sim`.

pub mod control;
pub mod link;
pub mod model;

pub use mavlink;
