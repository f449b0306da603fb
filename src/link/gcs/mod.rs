//! The ground-station links (QGroundControl's UDP 14550, MAVSDK's UDP 14540, TCP 5760), split by
//! MAVLink microservice as PX4's mavlink module is: `link` holds the link itself (its state and
//! the dispatch of what arrives), `send` what goes where within which budget, `peers` who is
//! answered; each microservice has its link side (`command_service`, `param_service`,
//! `missions`, `offboard_service`, `stream_service`) beside its pure parts (`commands` with
//! `command_rules`, `params`, `param_fanout`, `mission_protocol`, `offboard`, `heartbeat`,
//! `identity`, `statustext`, `tcp_slots`); `tlog` records; `net` runs each link as a task on a
//! small tokio runtime.
//!
//! A link meets the control loop only through channels that cannot delay it (`channels`):
//! requests go in a bounded queue (full: TEMPORARILY_REJECTED), replies come back on a lossless
//! one, telemetry as the latest snapshot, which a slow link skips instead of queueing.
//! Everything received is untrusted: a refused input gets its answer (ACK, PARAM_VALUE with the
//! old value, STATUSTEXT) and a counter (`counters`), never a panic; what a link sends is
//! bounded per peer and per cause.

pub mod channels;
pub mod command_rules;
mod command_service;
pub mod commands;
pub mod counters;
pub mod heartbeat;
pub mod identity;
pub mod link;
pub mod mission_protocol;
pub mod missions;
pub mod net;
pub mod offboard;
mod offboard_service;
pub mod param_fanout;
mod param_service;
pub mod params;
pub mod peers;
mod send;
pub mod signing;
mod signing_service;
pub mod statustext;
mod stream_service;
pub mod tcp_slots;
#[cfg(test)]
mod test_support;
pub mod tlog;

pub use channels::{Reply, ToControl, ToLink};
pub use counters::LinkCounters;
pub use link::{GcsLink, LinkConfig, Persist, MAX_PEERS, MAX_TCP_CLIENTS, PEER_EXPIRY};
pub use params::{decode_param, encode_param};
