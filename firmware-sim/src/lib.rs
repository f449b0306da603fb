//! firmware-sim: the plant. The seeds' Newton-Euler quadrotor with rotors, motor lag, drag,
//! ground contact and wind (`dynamics`, `scenario`), seeded sensors (`sensors`), all on one
//! simulated clock (`sim`), served to an autopilot over PX4's simulator MAVLink API (`hil`).

pub mod direct;
pub mod dynamics;
pub mod hil;
pub mod scenario;
pub mod sensors;
pub mod sim;
pub mod truth;
pub mod truth_stream;
