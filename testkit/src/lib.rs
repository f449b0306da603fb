//! What the Rust integration tests of both packages share, in one place: loopback ports
//! (`ports`), temporary folders (`dirs`), bounded waits (`wait`), children killed at drop
//! (`process`), and a plant served in a thread or started as a process (`plant`).
//!
//! A dev-dependency of kestrel and of firmware-sim, never published.

pub mod dirs;
pub mod plant;
pub mod ports;
pub mod process;
pub mod wait;

pub use dirs::TempDir;
pub use plant::{config, start_plant, tcp_plant, udp_plant, Plant};
pub use ports::{free_port, on_free_port};
pub use process::Proc;
pub use wait::{Deadline, WAIT};
