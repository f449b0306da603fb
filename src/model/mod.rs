//! The vehicle model shared by the plant and the autopilot: parameters, frames, equations of
//! motion and their linearisation about hover. Pure: no I/O, no clock.

pub mod allocation;
pub mod atmosphere;
pub mod dynamics;
#[cfg(test)]
pub(crate) mod fixtures;
pub mod geodesy;
pub mod linear;
pub mod rotation;
pub mod vehicle;

pub use allocation::{Allocation, Collective, GeometryError, PerRotor, Rotor, MAX_ROTORS};
pub use dynamics::{RigidBodyDerivative, RigidBodyState, Wrench};
pub use rotation::Euler;
pub use vehicle::{FrameGeometry, RotorSpec, SpinDirection, Vehicle, VehicleError};
