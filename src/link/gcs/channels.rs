//! What a link and the control loop say to each other: requests and inputs go in a bounded
//! queue (full: TEMPORARILY_REJECTED, or dropped for streamed inputs), replies come back on a
//! lossless one; telemetry travels apart, as the latest snapshot.

use std::net::SocketAddr;

use mavlink::dialects::common::{MavCmd, MavResult, MavSeverity};

use super::commands;
use crate::commander::Request;

/// From a link to the control loop.
#[derive(Debug)]
pub enum ToControl {
    Command {
        request: Request,
        reply: Reply,
    },
    /// `from`: the link and peer that sent the PARAM_SET, answered at once (the others hear
    /// the change coalesced).
    SetParam {
        name: String,
        value: f32,
        from: Option<(usize, SocketAddr)>,
    },
    /// Several parameters at once (PREFLIGHT_STORAGE read or reset), answered by one ACK.
    SetParams {
        values: Vec<(String, f32)>,
        reply: Reply,
    },
    /// Streamed, no reply: a full queue drops it (the next one follows within 20-500 ms).
    Offboard(crate::commander::OffboardSetpoint),
    Manual(crate::commander::ManualInput),
    /// A ground station's HEARTBEAT reached link `link` (the data-link-loss failsafe's clock).
    GcsHeartbeat {
        link: usize,
    },
    /// KES_CMD_SIM_HOLD, for the control loop itself (not the commander). `retry`: it may be a
    /// retransmission (COMMAND_LONG's confirmation > 0, any COMMAND_INT), so a hold already
    /// reached for it is not started again.
    SimHold {
        request: commands::SimHoldRequest,
        retry: bool,
        reply: Reply,
    },
    /// An uploaded (or cleared) mission, fence or rally list, checked whole: the commander's now.
    Mission {
        kind: crate::commander::mission_items::MissionKind,
        items: Vec<crate::commander::mission_items::MissionItem>,
    },
}

/// Who to answer, and for which command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply {
    pub link: usize,
    pub addr: SocketAddr,
    pub command: MavCmd,
    pub system_id: u8,
    pub component_id: u8,
    /// The command's identity for retries (`commands::retry_key`).
    pub token: u64,
}

/// Replies from the control loop to the links: every one is delivered (telemetry travels apart,
/// as the latest snapshot).
#[derive(Clone, Debug)]
pub enum ToLink {
    /// A command's answer; `result_param2` is 0 but for KES_CMD_SIM_HOLD (the held sample's
    /// time, ms).
    Ack {
        reply: Reply,
        result: MavResult,
        result_param2: i32,
    },
    StatusText {
        severity: MavSeverity,
        text: String,
    },
    /// A parameter changed (or a set was refused: the value now stored).
    /// `to`: the link and peer whose PARAM_SET this answers (None: a storage operation's).
    ParamValue {
        index: usize,
        value: f32,
        to: Option<(usize, SocketAddr)>,
    },
    /// The mission reached item `seq` (MISSION_ITEM_REACHED).
    MissionReached {
        seq: u16,
    },
}
