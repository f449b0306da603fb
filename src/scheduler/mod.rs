//! The control loop's thread: takes HIL messages from the plant, runs one autopilot iteration per
//! HIL_SENSOR, answers it with HIL_ACTUATOR_CONTROLS, and trades channels with the ground-station
//! links: their requests in a bounded queue, replies out on a lossless one, telemetry out as the
//! latest snapshot. Events (arming, modes, landings, failsafes, plant restarts) go to the log with
//! simulated time and once each as a STATUSTEXT. Plumbing only: the math is in `autopilot`.
//!
//! One room per concern: `control_loop` (the loop itself: HIL in, one step per sample, the
//! answer out), `requests` (the links' requests), `events` (what the log and the STATUSTEXTs
//! say), `hold` (KES_CMD_SIM_HOLD's hold of the simulation), `clock` (the data-link-loss
//! clock), `restart` (a new simulation, and how one is told from a reordered datagram),
//! `snapshot` (the state the links show), `counters` (the summary's counts).

mod clock;
mod control_loop;
mod counters;
mod events;
mod hold;
mod requests;
mod restart;
mod snapshot;
#[cfg(test)]
mod test_plant;

pub use clock::DataLinkClock;
pub use control_loop::{ControlLoop, LoopLinks};
pub use counters::LoopCounters;
pub use hold::{HoldAnswer, SimHold};
