//! Kestrel: a software-in-the-loop quadrotor autopilot.
//!
//! `model` is shared with the plant (`firmware-sim`): the seeds' vehicle, frames and equations.

pub mod model;
