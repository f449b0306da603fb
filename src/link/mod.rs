//! MAVLink transports and framing (shared with the plant), the HIL client conversions, and the
//! ground-station links with their telemetry.

pub mod codec;
pub mod crc;
pub mod gcs;
pub mod hil;
pub mod shm;
pub mod streams;
pub mod telemetry;
pub mod transport;
