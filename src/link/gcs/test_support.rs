//! What the link's unit tests share: a link on a test channel, frames as a ground station
//! sends them, and the messages the link sent.

pub(super) use std::net::SocketAddr;
pub(super) use std::time::{Duration, Instant};

pub(super) use mavlink::dialects::common::*;
pub(super) use mavlink::MavHeader;

pub(super) use super::{GcsLink, LinkConfig, Reply, ToControl, ToLink, MAX_PEERS};
pub(super) use crate::link::codec::encode_v2;
pub(super) use crate::link::telemetry::Snapshot;
pub(super) use crate::params::Params;

pub(super) fn link() -> (GcsLink, std::sync::mpsc::Receiver<ToControl>) {
    let (tx, rx) = std::sync::mpsc::sync_channel(8);
    let config = LinkConfig {
        name: "test",
        bind: "127.0.0.1:0".parse().unwrap(),
        default_peer: Some("127.0.0.1:14550".parse().unwrap()),
        system_id: 1,
        tcp: false,
    };
    (
        GcsLink::new(config, 0, Params::default(), tx, Instant::now()),
        rx,
    )
}

pub(super) fn frame(msg: &MavMessage) -> Vec<u8> {
    encode_v2(
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        },
        msg,
    )
}

pub(super) fn sent(l: &mut GcsLink) -> Vec<MavMessage> {
    l.out
        .drain(..)
        .flat_map(|(_, f)| crate::link::codec::decode_datagram(&f).messages)
        .map(|d| d.message)
        .collect()
}

pub(super) fn command(command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command,
        confirmation: 0,
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
    })
}
