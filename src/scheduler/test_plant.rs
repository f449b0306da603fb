//! A plant for the loop's unit tests: only a record of what the loop sent it, and the
//! samples it sends.

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::dialects::common::*;

use super::ControlLoop;
use crate::link::transport::Transport;

/// A plant that is only a record of what the loop sent it.
#[derive(Default)]
pub(super) struct Recorder {
    pub(super) sent: Vec<Vec<u8>>,
}

impl Transport for Recorder {
    fn recv(&mut self, _: Duration) -> Option<(SocketAddr, crate::link::codec::DecodedDatagram)> {
        None
    }
    fn send_to(&mut self, _: SocketAddr, bytes: &[u8]) {
        self.sent.push(bytes.to_vec());
    }
    fn local_addr(&self) -> SocketAddr {
        "127.0.0.1:0".parse().unwrap()
    }
}

/// The samples the loop answered since the last look.
pub(super) fn answered(l: &mut ControlLoop<Recorder>) -> Vec<u64> {
    l.transport
        .sent
        .drain(..)
        .flat_map(|b| crate::link::codec::decode_datagram(&b).messages)
        .filter_map(|d| match d.message {
            MavMessage::HIL_ACTUATOR_CONTROLS(a) => Some(a.time_usec),
            _ => None,
        })
        .collect()
}

pub(super) fn sample(time_usec: u64) -> MavMessage {
    MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
        time_usec,
        zacc: -9.81,
        fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x3F),
        ..HIL_SENSOR_DATA::default()
    })
}
