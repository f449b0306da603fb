//! MAVLink transports and framing. The codec is shared with the plant.

pub mod codec;
