//! The mission protocol's state machine (mission, fence and rally alike), without sockets: what
//! each message changes and what goes back. The accepted lists are kept here for downloads (the
//! control loop owns the copy it flies); one upload at a time, from one client, for any of the
//! links (they share one `Protocol`). An item is checked as it arrives; the first refusal ends
//! the upload with its MAV_MISSION_RESULT and the stored list stays as it was, as it does when a
//! client falls silent (re-requested `RETRIES` times, then MISSION_ACK ERROR). Pure: the wall
//! clock comes in.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use num_traits::{FromPrimitive, ToPrimitive};

use crate::commander::envelope::{Breach, Envelope};
use crate::commander::mission_items::{cmd, frame, MissionItem, MissionKind};
use crate::model::geodesy::GeoPoint;

/// An item not received this long is asked for again (PX4: 250 ms; a loaded machine needs more).
pub const ITEM_TIMEOUT: Duration = Duration::from_millis(500);
/// So many requests again, then the upload fails.
pub const RETRIES: u32 = 5;
/// The most items a list holds (PX4's dataman holds more; this bounds memory per client).
pub const MAX_ITEMS: [u16; 3] = [1000, 256, 64];

/// Who an answer goes to: the link, the address, the sender's ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Peer {
    pub link: usize,
    pub addr: SocketAddr,
    pub system: u8,
    pub component: u8,
}

/// What the protocol asks its shell to do.
// a few of them per message received, consumed at once: boxing would buy nothing
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Out {
    Send(Peer, MavMessage),
    /// An upload (or a clear) completed: hand the list to the control loop, then `commit` it
    /// (or `refuse_completed` when the control loop cannot take it now).
    Completed {
        peer: Peer,
        kind: MissionKind,
        items: Vec<MissionItem>,
    },
    /// MISSION_SET_CURRENT: for the commander.
    SetCurrent(u16),
    /// A refusal's reason for a STATUSTEXT (MISSION_ACK carries only a code).
    Say(String),
}

#[derive(Clone, Debug, PartialEq)]
struct Upload {
    peer: Peer,
    kind: MissionKind,
    count: u16,
    items: Vec<MissionItem>,
    asked: Instant,
    retries: u32,
    /// The client answers with MISSION_ITEM (floats): ask it with MISSION_REQUEST.
    float: bool,
}

#[derive(Clone, Debug, Default)]
pub struct Protocol {
    lists: [Vec<MissionItem>; 3],
    /// Changes with each accepted list (MISSION_COUNT's and MISSION_ACK's opaque_id).
    ids: [u32; 3],
    upload: Option<Upload>,
    /// The flight envelope around home, when home is known (the link sets it from its
    /// parameters and the vehicle's home before each message): mission and rally positions
    /// outside it are refused at upload.
    pub envelope: Option<(Envelope, GeoPoint)>,
}

/// The commands whose x, y, z are a place the vehicle flies to.
fn flies_to(kind: MissionKind, command: u16) -> bool {
    match kind {
        MissionKind::Mission => matches!(
            command,
            cmd::NAV_WAYPOINT | cmd::NAV_LOITER_UNLIM | cmd::NAV_LOITER_TIME | cmd::NAV_TAKEOFF
        ),
        MissionKind::Rally => command == cmd::NAV_RALLY_POINT,
        MissionKind::Fence => false,
    }
}

/// Checks item `seq`'s place against the envelope around `home`: the refusal's result and
/// its words ("Mission item 3 refused: 478.3 m below home").
pub fn envelope_check(
    kind: MissionKind,
    seq: u16,
    item: &MissionItem,
    envelope: &Envelope,
    home: &GeoPoint,
) -> Result<(), (MavMissionResult, String)> {
    use MavMissionResult::*;
    if !flies_to(kind, item.command) || !frame::global(item.frame) {
        return Ok(());
    }
    let altitude = if frame::relative(item.frame) {
        home.altitude + item.z as f64
    } else {
        item.z as f64
    };
    let target = GeoPoint {
        latitude: item.x as f64 * 1e-7,
        longitude: item.y as f64 * 1e-7,
        altitude,
    };
    envelope.check_geo(&target, home).map(|_| ()).map_err(|b| {
        let result = match b {
            Breach::BeyondFence { .. } => MAV_MISSION_INVALID_PARAM5_X,
            _ => MAV_MISSION_INVALID_PARAM7,
        };
        let label = match kind {
            MissionKind::Rally => "Rally point",
            _ => "Mission item",
        };
        (result, format!("{label} {seq} refused: {b}"))
    })
}

pub fn mission_type(kind: MissionKind) -> MavMissionType {
    match kind {
        MissionKind::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
        MissionKind::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
        MissionKind::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
    }
}

pub fn kind_of(t: MavMissionType) -> Option<MissionKind> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(MissionKind::Mission),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(MissionKind::Fence),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(MissionKind::Rally),
        _ => None,
    }
}

fn ack(peer: Peer, t: MavMissionType, result: MavMissionResult, opaque_id: u32) -> Out {
    Out::Send(
        peer,
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: peer.system,
            target_component: peer.component,
            mavtype: result,
            mission_type: t,
            opaque_id,
        }),
    )
}

fn request(peer: Peer, kind: MissionKind, seq: u16, float: bool) -> Out {
    let mission_type = mission_type(kind);
    #[allow(deprecated)]
    let m = if float {
        MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq,
            target_system: peer.system,
            target_component: peer.component,
            mission_type,
        })
    } else {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: peer.system,
            target_component: peer.component,
            mission_type,
        })
    };
    Out::Send(peer, m)
}

/// An item as it arrived, in either message.
#[derive(Clone, Copy, Debug)]
pub struct Incoming {
    pub seq: u16,
    pub kind: Option<MissionKind>,
    pub item: MissionItem,
    pub float: bool,
}

/// MISSION_ITEM_INT as an item.
pub fn from_int(m: &MISSION_ITEM_INT_DATA) -> Incoming {
    Incoming {
        seq: m.seq,
        kind: kind_of(m.mission_type),
        item: MissionItem {
            command: m.command.to_u16().unwrap_or(u16::MAX),
            frame: m.frame.to_u8().unwrap_or(u8::MAX),
            params: [m.param1, m.param2, m.param3, m.param4],
            x: m.x,
            y: m.y,
            z: m.z,
            autocontinue: m.autocontinue != 0,
        },
        float: false,
    }
}

/// Degrees (or a DO item's param5/6) as MISSION_ITEM_INT's integer: None when it does not fit.
fn to_int(v: f32, global: bool) -> Option<i32> {
    let v = if global { v as f64 * 1e7 } else { v as f64 };
    (v.is_finite() && v.abs() < i32::MAX as f64).then(|| v.round() as i32)
}

/// MISSION_ITEM (floats, degrees) as an item; a latitude that is no number becomes out of range
/// (refused by the checks as INVALID_PARAM5_X / 6_Y).
#[allow(deprecated)]
pub fn from_float(m: &MISSION_ITEM_DATA) -> Incoming {
    let f = m.frame.to_u8().unwrap_or(u8::MAX);
    let global = frame::global(f);
    Incoming {
        seq: m.seq,
        kind: kind_of(m.mission_type),
        item: MissionItem {
            command: m.command.to_u16().unwrap_or(u16::MAX),
            frame: f,
            params: [m.param1, m.param2, m.param3, m.param4],
            x: to_int(m.x, global).unwrap_or(i32::MAX),
            y: to_int(m.y, global).unwrap_or(i32::MAX),
            z: m.z,
            autocontinue: m.autocontinue != 0,
        },
        float: true,
    }
}

fn whole(v: f32) -> bool {
    v.is_finite() && v.fract() == 0.0
}

/// A position item's x, y and z.
fn check_position(i: &MissionItem) -> Result<(), MavMissionResult> {
    use MavMissionResult::*;
    if !frame::global(i.frame) {
        return Err(MAV_MISSION_UNSUPPORTED_FRAME);
    }
    if i.x.abs() > 900_000_000 {
        return Err(MAV_MISSION_INVALID_PARAM5_X);
    }
    if i.y.abs() > 1_800_000_000 {
        return Err(MAV_MISSION_INVALID_PARAM6_Y);
    }
    if !(i.z.is_finite() && (-1000.0..=20_000.0).contains(&i.z)) {
        return Err(MAV_MISSION_INVALID_PARAM7);
    }
    Ok(())
}

/// Is `i` an item Kestrel flies (or keeps, for fence and rally), with values in range? `count`
/// is the list's length (DO_JUMP's target must be in it).
pub fn check_item(kind: MissionKind, i: &MissionItem, count: u16) -> Result<(), MavMissionResult> {
    use MavMissionResult::*;
    let p = i.params;
    let nan_or = |v: f32, ok: fn(f32) -> bool| v.is_nan() || ok(v);
    match (kind, i.command) {
        (MissionKind::Mission, cmd::NAV_WAYPOINT) => {
            if !(p[0].is_finite() && p[0] >= 0.0 && p[0] <= 3600.0) {
                return Err(MAV_MISSION_INVALID_PARAM1);
            }
            if !nan_or(p[1], |v| (0.0..=1000.0).contains(&v)) {
                return Err(MAV_MISSION_INVALID_PARAM2);
            }
            if !nan_or(p[3], |v| v.abs() <= 360.0) {
                return Err(MAV_MISSION_INVALID_PARAM4);
            }
            check_position(i)
        }
        (MissionKind::Mission, cmd::NAV_LOITER_UNLIM) => check_position(i),
        (MissionKind::Mission, cmd::NAV_LOITER_TIME) => {
            if !(p[0].is_finite() && p[0] >= 0.0 && p[0] <= 86_400.0) {
                return Err(MAV_MISSION_INVALID_PARAM1);
            }
            check_position(i)
        }
        (MissionKind::Mission, cmd::NAV_TAKEOFF | cmd::NAV_LAND) => {
            if !nan_or(p[3], |v| v.abs() <= 360.0) {
                return Err(MAV_MISSION_INVALID_PARAM4);
            }
            check_position(i)
        }
        (MissionKind::Mission, cmd::NAV_RETURN_TO_LAUNCH) => {
            if i.frame != frame::MISSION && !frame::global(i.frame) {
                return Err(MAV_MISSION_UNSUPPORTED_FRAME);
            }
            Ok(())
        }
        (MissionKind::Mission, cmd::NAV_DELAY | cmd::DO_JUMP | cmd::DO_CHANGE_SPEED) => {
            if i.frame != frame::MISSION && !frame::global(i.frame) {
                return Err(MAV_MISSION_UNSUPPORTED_FRAME);
            }
            match i.command {
                cmd::NAV_DELAY if !(p[0].is_finite() && (0.0..=86_400.0).contains(&p[0])) => {
                    Err(MAV_MISSION_INVALID_PARAM1)
                }
                cmd::DO_JUMP if !(whole(p[0]) && p[0] >= 0.0 && p[0] < count as f32) => {
                    Err(MAV_MISSION_INVALID_PARAM1)
                }
                cmd::DO_JUMP if !(whole(p[1]) && p[1] >= -1.0 && p[1] <= 10_000.0) => {
                    Err(MAV_MISSION_INVALID_PARAM2)
                }
                // ground speed only (types 0 and 1); −1 no change, −2 back to the default
                cmd::DO_CHANGE_SPEED if !(p[0].is_nan() || p[0] == 0.0 || p[0] == 1.0) => {
                    Err(MAV_MISSION_INVALID_PARAM1)
                }
                cmd::DO_CHANGE_SPEED
                    if !(p[1] == -1.0 || p[1] == -2.0 || (p[1] > 0.0 && p[1] <= 100.0)) =>
                {
                    Err(MAV_MISSION_INVALID_PARAM2)
                }
                _ => Ok(()),
            }
        }
        (MissionKind::Mission, cmd::DO_SET_HOME) => {
            if p[0] == 1.0 {
                if i.frame != frame::MISSION && !frame::global(i.frame) {
                    return Err(MAV_MISSION_UNSUPPORTED_FRAME);
                }
                Ok(())
            } else if p[0] == 0.0 {
                check_position(i)
            } else {
                Err(MAV_MISSION_INVALID_PARAM1)
            }
        }
        // PX4 keeps them (a vehicle without a camera or gimbal passes over them): a plan with
        // a photo or a gimbal angle is not refused whole
        (MissionKind::Mission, c) if cmd::payload(c) => {
            if i.frame != frame::MISSION && !frame::global(i.frame) {
                return Err(MAV_MISSION_UNSUPPORTED_FRAME);
            }
            Ok(())
        }
        (
            MissionKind::Fence,
            cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ) => {
            if !(whole(p[0]) && p[0] >= 3.0 && p[0] <= count as f32) {
                return Err(MAV_MISSION_INVALID_PARAM1);
            }
            check_position(i)
        }
        (MissionKind::Fence, cmd::NAV_FENCE_CIRCLE_INCLUSION | cmd::NAV_FENCE_CIRCLE_EXCLUSION) => {
            if !(p[0].is_finite() && p[0] > 0.0 && p[0] <= 1.0e6) {
                return Err(MAV_MISSION_INVALID_PARAM1);
            }
            check_position(i)
        }
        (MissionKind::Fence, cmd::NAV_FENCE_RETURN_POINT)
        | (MissionKind::Rally, cmd::NAV_RALLY_POINT) => check_position(i),
        _ => Err(MAV_MISSION_UNSUPPORTED),
    }
}

/// An item for download, with its seq.
pub fn item_int(
    peer: Peer,
    kind: MissionKind,
    seq: u16,
    i: &MissionItem,
    current: bool,
) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: i.params[0],
        param2: i.params[1],
        param3: i.params[2],
        param4: i.params[3],
        x: i.x,
        y: i.y,
        z: i.z,
        seq,
        command: MavCmd::from_u16(i.command).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT),
        target_system: peer.system,
        target_component: peer.component,
        frame: MavFrame::from_u8(i.frame).unwrap_or(MavFrame::MAV_FRAME_GLOBAL),
        current: current as u8,
        autocontinue: i.autocontinue as u8,
        mission_type: mission_type(kind),
    })
}

#[allow(deprecated)]
fn item_float(
    peer: Peer,
    kind: MissionKind,
    seq: u16,
    i: &MissionItem,
    current: bool,
) -> MavMessage {
    let global = frame::global(i.frame);
    let deg = |v: i32| {
        if global {
            (v as f64 * 1e-7) as f32
        } else {
            v as f32
        }
    };
    MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
        param1: i.params[0],
        param2: i.params[1],
        param3: i.params[2],
        param4: i.params[3],
        x: deg(i.x),
        y: deg(i.y),
        z: i.z,
        seq,
        command: MavCmd::from_u16(i.command).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT),
        target_system: peer.system,
        target_component: peer.component,
        frame: MavFrame::from_u8(i.frame).unwrap_or(MavFrame::MAV_FRAME_GLOBAL),
        current: current as u8,
        autocontinue: i.autocontinue as u8,
        mission_type: mission_type(kind),
    })
}

impl Protocol {
    /// The protocol with lists already stored (read from the state directory at start).
    pub fn with_lists(lists: [Vec<MissionItem>; 3]) -> Self {
        Self {
            lists,
            ids: [1, 1, 1],
            ..Self::default()
        }
    }

    pub fn list(&self, kind: MissionKind) -> &[MissionItem] {
        &self.lists[kind.index()]
    }

    pub fn uploading(&self) -> bool {
        self.upload.is_some()
    }

    /// When `tick` has work for `link` next (the upload's request is due again), if ever.
    pub fn deadline(&self, link: usize) -> Option<Instant> {
        let u = self.upload.as_ref().filter(|u| u.peer.link == link)?;
        Some(u.asked + ITEM_TIMEOUT)
    }

    /// Stores a completed list (the control loop has it now) and tells its client.
    pub fn commit(&mut self, peer: Peer, kind: MissionKind, items: Vec<MissionItem>) -> Vec<Out> {
        let k = kind.index();
        self.lists[k] = items;
        self.ids[k] = self.ids[k].wrapping_add(1);
        vec![ack(
            peer,
            mission_type(kind),
            MavMissionResult::MAV_MISSION_ACCEPTED,
            self.ids[k],
        )]
    }

    /// A completed list the control loop could not take (its queue full): nothing changed.
    pub fn refuse_completed(&mut self, peer: Peer, kind: MissionKind) -> Vec<Out> {
        vec![ack(
            peer,
            mission_type(kind),
            MavMissionResult::MAV_MISSION_ERROR,
            0,
        )]
    }

    fn fail(&mut self, result: MavMissionResult) -> Vec<Out> {
        match self.upload.take() {
            Some(u) => vec![ack(u.peer, mission_type(u.kind), result, 0)],
            None => vec![],
        }
    }

    /// A mission-protocol message from `peer` at wall time `now`.
    #[allow(deprecated)]
    pub fn on_message(&mut self, msg: &MavMessage, peer: Peer, now: Instant) -> Vec<Out> {
        use MavMissionResult::*;
        match msg {
            MavMessage::MISSION_REQUEST_LIST(r) => {
                let Some(kind) = kind_of(r.mission_type) else {
                    return vec![ack(peer, r.mission_type, MAV_MISSION_UNSUPPORTED, 0)];
                };
                vec![Out::Send(
                    peer,
                    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count: self.lists[kind.index()].len() as u16,
                        target_system: peer.system,
                        target_component: peer.component,
                        mission_type: r.mission_type,
                        opaque_id: self.ids[kind.index()],
                    }),
                )]
            }
            MavMessage::MISSION_REQUEST_INT(r) => self.download(peer, r.mission_type, r.seq, false),
            MavMessage::MISSION_REQUEST(r) => self.download(peer, r.mission_type, r.seq, true),
            MavMessage::MISSION_CLEAR_ALL(c) => {
                let kinds: Vec<MissionKind> = match c.mission_type {
                    MavMissionType::MAV_MISSION_TYPE_ALL => MissionKind::ALL.to_vec(),
                    t => match kind_of(t) {
                        Some(k) => vec![k],
                        None => {
                            return vec![ack(peer, t, MAV_MISSION_UNSUPPORTED, 0)];
                        }
                    },
                };
                if self.upload.as_ref().is_some_and(|u| u.peer != peer) {
                    return vec![ack(peer, c.mission_type, MAV_MISSION_DENIED, 0)];
                }
                self.upload = None;
                kinds
                    .into_iter()
                    .map(|kind| Out::Completed {
                        peer,
                        kind,
                        items: vec![],
                    })
                    .collect()
            }
            MavMessage::MISSION_COUNT(c) => {
                let Some(kind) = kind_of(c.mission_type) else {
                    return vec![ack(peer, c.mission_type, MAV_MISSION_UNSUPPORTED, 0)];
                };
                // another client's upload goes on; the same client may start again
                if self.upload.as_ref().is_some_and(|u| u.peer != peer) {
                    return vec![ack(peer, c.mission_type, MAV_MISSION_DENIED, 0)];
                }
                if c.count > MAX_ITEMS[kind.index()] {
                    self.upload = None;
                    return vec![ack(peer, c.mission_type, MAV_MISSION_NO_SPACE, 0)];
                }
                if c.count == 0 {
                    self.upload = None;
                    return vec![Out::Completed {
                        peer,
                        kind,
                        items: vec![],
                    }];
                }
                self.upload = Some(Upload {
                    peer,
                    kind,
                    count: c.count,
                    items: Vec::with_capacity(c.count as usize),
                    asked: now,
                    retries: 0,
                    float: false,
                });
                vec![request(peer, kind, 0, false)]
            }
            MavMessage::MISSION_ITEM_INT(m) => self.on_item(from_int(m), peer, now),
            MavMessage::MISSION_ITEM(m) => self.on_item(from_float(m), peer, now),
            MavMessage::MISSION_SET_CURRENT(m) => vec![Out::SetCurrent(m.seq)],
            // the end of a download (or a client's refusal of one): nothing to answer
            MavMessage::MISSION_ACK(_) => vec![],
            _ => vec![],
        }
    }

    fn download(&mut self, peer: Peer, t: MavMissionType, seq: u16, float: bool) -> Vec<Out> {
        let Some(kind) = kind_of(t) else {
            return vec![ack(peer, t, MavMissionResult::MAV_MISSION_UNSUPPORTED, 0)];
        };
        // a request of ours answered by a request: a client mixing up directions
        if self.upload.as_ref().is_some_and(|u| u.peer == peer) {
            return self.fail(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
        }
        match self.lists[kind.index()].get(seq as usize) {
            Some(i) => {
                let m = if float {
                    item_float(peer, kind, seq, i, seq == 0)
                } else {
                    item_int(peer, kind, seq, i, seq == 0)
                };
                vec![Out::Send(peer, m)]
            }
            None => {
                vec![ack(
                    peer,
                    t,
                    MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                    0,
                )]
            }
        }
    }

    fn on_item(&mut self, item: Incoming, peer: Peer, now: Instant) -> Vec<Out> {
        use MavMissionResult::*;
        let Some(u) = self.upload.as_mut().filter(|u| u.peer == peer) else {
            // no upload of this client's under way
            let t = item
                .kind
                .map(mission_type)
                .unwrap_or(MavMissionType::MAV_MISSION_TYPE_MISSION);
            let result = if self.upload.is_some() {
                MAV_MISSION_DENIED
            } else {
                MAV_MISSION_INVALID_SEQUENCE
            };
            return vec![ack(peer, t, result, 0)];
        };
        if item.kind != Some(u.kind) {
            return self.fail(MAV_MISSION_INVALID);
        }
        let expected = u.items.len() as u16;
        if item.seq + 1 == expected {
            // a repeat of the one before (our request crossed it): ask again for the next
            return vec![request(peer, u.kind, expected, u.float)];
        }
        if item.seq != expected {
            return self.fail(MAV_MISSION_INVALID_SEQUENCE);
        }
        if let Err(result) = check_item(u.kind, &item.item, u.count) {
            return self.fail(result);
        }
        if let Some((envelope, home)) = &self.envelope {
            if let Err((result, why)) = envelope_check(u.kind, item.seq, &item.item, envelope, home)
            {
                let mut out = self.fail(result);
                out.push(Out::Say(why));
                return out;
            }
        }
        u.float = item.float;
        u.items.push(item.item);
        u.asked = now;
        u.retries = 0;
        if u.items.len() as u16 == u.count {
            let u = self.upload.take().expect("checked");
            return vec![Out::Completed {
                peer,
                kind: u.kind,
                items: u.items,
            }];
        }
        vec![request(peer, u.kind, u.items.len() as u16, u.float)]
    }

    /// An item whose command, frame or mission type the dialect does not define (it did not
    /// decode): the upload it belongs to ends with UNSUPPORTED, UNSUPPORTED_FRAME or INVALID.
    pub fn on_undecodable_item(
        &mut self,
        peer: Peer,
        command: u16,
        frame: u8,
        mission_type: u8,
    ) -> Vec<Out> {
        use MavMissionResult::*;
        let result = if MavCmd::from_u16(command).is_none() {
            MAV_MISSION_UNSUPPORTED
        } else if MavFrame::from_u8(frame).is_none() {
            MAV_MISSION_UNSUPPORTED_FRAME
        } else {
            MAV_MISSION_INVALID
        };
        if self.upload.as_ref().is_some_and(|u| u.peer == peer) {
            return self.fail(result);
        }
        let t = MavMissionType::from_u8(mission_type)
            .unwrap_or(MavMissionType::MAV_MISSION_TYPE_MISSION);
        vec![ack(peer, t, result, 0)]
    }

    /// The clock's work for the upload on link `link`: a request again after a silence, and
    /// after `RETRIES` of them the upload fails (the stored list unchanged).
    pub fn tick(&mut self, link: usize, now: Instant) -> Vec<Out> {
        let Some(u) = self.upload.as_mut().filter(|u| u.peer.link == link) else {
            return vec![];
        };
        if now.saturating_duration_since(u.asked) < ITEM_TIMEOUT {
            return vec![];
        }
        if u.retries >= RETRIES {
            return self.fail(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
        }
        u.retries += 1;
        u.asked = now;
        vec![request(u.peer, u.kind, u.items.len() as u16, u.float)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use MavMissionResult::*;

    fn peer(port: u16) -> Peer {
        Peer {
            link: 0,
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
            system: 255,
            component: 190,
        }
    }

    fn count(kind: MissionKind, n: u16) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type: mission_type(kind),
            opaque_id: 0,
        })
    }

    fn waypoint(seq: u16, lat: i32) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            param1: 0.0,
            param2: 1.0,
            param3: 0.0,
            param4: f32::NAN,
            x: lat,
            y: 85_455_940,
            z: 10.0,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }
    }

    fn acks(out: &[Out]) -> Vec<MavMissionResult> {
        out.iter()
            .filter_map(|o| match o {
                Out::Send(_, MavMessage::MISSION_ACK(a)) => Some(a.mavtype),
                _ => None,
            })
            .collect()
    }

    fn requested(out: &[Out]) -> Vec<u16> {
        out.iter()
            .filter_map(|o| match o {
                Out::Send(_, MavMessage::MISSION_REQUEST_INT(r)) => Some(r.seq),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn an_upload_outside_the_envelope_is_refused_naming_the_item() {
        let home = GeoPoint::default();
        let envelope = Envelope {
            ground_margin: 0.0,
            max_height: 120.0,
            max_distance: 1000.0,
        };
        let mut pr = Protocol {
            envelope: Some((envelope, home)),
            ..Protocol::default()
        };
        let p = peer(14550);
        // item 1 at 10 m AMSL: 478 m below a home at 488 m
        let mut low = waypoint(1, 473_977_420);
        low.frame = MavFrame::MAV_FRAME_GLOBAL;
        let out = upload(
            &mut pr,
            p,
            &[
                waypoint(0, 473_977_420),
                low.clone(),
                waypoint(2, 473_977_420),
            ],
        );
        assert_eq!(acks(&out), [MAV_MISSION_INVALID_PARAM7]);
        let said: Vec<_> = out
            .iter()
            .filter_map(|o| match o {
                Out::Say(t) => Some(t.as_str()),
                _ => None,
            })
            .collect();
        assert_eq!(said, ["Mission item 1 refused: 478.0 m below home"]);
        assert!(
            pr.list(MissionKind::Mission).is_empty(),
            "the old list stays"
        );
        // 0.02 degrees north: 2.2 km, beyond GF_MAX_HOR_DIST
        let out = upload(&mut pr, p, &[waypoint(0, 473_977_420 + 200_000)]);
        assert_eq!(acks(&out), [MAV_MISSION_INVALID_PARAM5_X]);
        // above the ceiling, relative to home
        let mut high = waypoint(0, 473_977_420);
        high.z = 130.0;
        assert_eq!(
            acks(&upload(&mut pr, p, &[high])),
            [MAV_MISSION_INVALID_PARAM7]
        );
        // inside: accepted; without a home nothing is checked here (the commander checks
        // each item when it starts)
        let out = upload(&mut pr, p, &[waypoint(0, 473_977_420)]);
        assert_eq!(acks(&out), [MAV_MISSION_ACCEPTED]);
        pr.envelope = None;
        low.seq = 0;
        assert_eq!(acks(&upload(&mut pr, p, &[low])), [MAV_MISSION_ACCEPTED]);
    }

    /// Uploads `items` from `p` and commits what completes.
    fn upload(pr: &mut Protocol, p: Peer, items: &[MISSION_ITEM_INT_DATA]) -> Vec<Out> {
        let now = Instant::now();
        let mut out = pr.on_message(&count(MissionKind::Mission, items.len() as u16), p, now);
        for i in items {
            if !pr.uploading() {
                // refused: the client stops
                break;
            }
            out.extend(pr.on_message(&MavMessage::MISSION_ITEM_INT(i.clone()), p, now));
        }
        let mut all = vec![];
        for o in out {
            match o {
                Out::Completed { peer, kind, items } => all.extend(pr.commit(peer, kind, items)),
                o => all.push(o),
            }
        }
        all
    }

    #[test]
    fn an_upload_is_requested_item_by_item_then_stored_and_downloaded() {
        let mut pr = Protocol::default();
        let p = peer(1);
        let now = Instant::now();
        let out = pr.on_message(&count(MissionKind::Mission, 2), p, now);
        assert_eq!(requested(&out), vec![0]);
        let out = pr.on_message(
            &MavMessage::MISSION_ITEM_INT(waypoint(0, 473_977_420)),
            p,
            now,
        );
        assert_eq!(requested(&out), vec![1]);
        // a repeat of item 0: item 1 asked for again, nothing lost
        let out = pr.on_message(
            &MavMessage::MISSION_ITEM_INT(waypoint(0, 473_977_420)),
            p,
            now,
        );
        assert_eq!(requested(&out), vec![1]);
        let out = pr.on_message(
            &MavMessage::MISSION_ITEM_INT(waypoint(1, 473_987_420)),
            p,
            now,
        );
        let Some(Out::Completed { kind, items, .. }) = out.into_iter().next() else {
            panic!("not completed")
        };
        assert_eq!(kind, MissionKind::Mission);
        assert_eq!(acks(&pr.commit(p, kind, items)), vec![MAV_MISSION_ACCEPTED]);
        assert_eq!(pr.list(MissionKind::Mission).len(), 2);
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        let out = pr.on_message(&list, peer(2), now);
        assert!(matches!(&out[0], Out::Send(_, MavMessage::MISSION_COUNT(c)) if c.count == 2));
        let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 1,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        let out = pr.on_message(&req, peer(2), now);
        let Out::Send(_, MavMessage::MISSION_ITEM_INT(i)) = &out[0] else {
            panic!("{out:?}")
        };
        assert_eq!((i.seq, i.x, i.z), (1, 473_987_420, 10.0));
        assert!(i.param4.is_nan());
        // out of range
        let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 2,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        assert_eq!(
            acks(&pr.on_message(&req, peer(2), now)),
            vec![MAV_MISSION_INVALID_SEQUENCE]
        );
    }

    #[test]
    fn a_refused_item_leaves_the_stored_mission_as_it_was() {
        let mut pr = Protocol::default();
        let p = peer(1);
        upload(&mut pr, p, &[waypoint(0, 473_977_420)]);
        // (as text: a NaN param is not equal to itself)
        let text =
            |pr: &Protocol| crate::commander::mission_items::to_text(pr.list(MissionKind::Mission));
        let before = text(&pr);
        let mut bad_frame = waypoint(1, 1);
        bad_frame.frame = MavFrame::MAV_FRAME_LOCAL_NED;
        let mut unknown = waypoint(1, 1);
        unknown.command = MavCmd::MAV_CMD_DO_SET_SERVO;
        let mut lat = waypoint(1, 1);
        lat.x = 950_000_000;
        let mut hold = waypoint(1, 1);
        hold.param1 = -1.0;
        let mut alt = waypoint(1, 1);
        alt.z = f32::NAN;
        for (bad, result) in [
            (bad_frame, MAV_MISSION_UNSUPPORTED_FRAME),
            (unknown, MAV_MISSION_UNSUPPORTED),
            (lat, MAV_MISSION_INVALID_PARAM5_X),
            (hold, MAV_MISSION_INVALID_PARAM1),
            (alt, MAV_MISSION_INVALID_PARAM7),
        ] {
            let out = upload(&mut pr, p, &[waypoint(0, 2), bad, waypoint(2, 3)]);
            assert_eq!(acks(&out), vec![result]);
            assert_eq!(text(&pr), before);
            assert!(!pr.uploading());
        }
        // out of order
        let out = upload(&mut pr, p, &[waypoint(0, 2), waypoint(2, 3)]);
        assert_eq!(acks(&out), vec![MAV_MISSION_INVALID_SEQUENCE]);
        assert_eq!(text(&pr), before);
    }

    #[test]
    fn an_item_the_dialect_cannot_decode_ends_the_upload_with_its_result() {
        use crate::link::codec::{decode_datagram, encode_v2, patch_payload};
        let mut pr = Protocol::default();
        let p = peer(1);
        let now = Instant::now();
        pr.on_message(&count(MissionKind::Mission, 2), p, now);
        // a command id no dialect defines, written into a real frame
        let header = mavlink::MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let mut frame = encode_v2(header, &MavMessage::MISSION_ITEM_INT(waypoint(0, 1)));
        patch_payload(&mut frame, 30, &65000u16.to_le_bytes());
        let d = decode_datagram(&frame);
        assert!(d.messages.is_empty() && !d.garbage && d.bad_frames == 0);
        let i = d.unknown_mission_items[0];
        assert_eq!((i.seq, i.command, i.frame), (0, 65000, 3));
        let out = pr.on_undecodable_item(p, i.command, i.frame, i.mission_type);
        assert_eq!(acks(&out), vec![MAV_MISSION_UNSUPPORTED]);
        assert!(!pr.uploading());
        // an unknown frame
        pr.on_message(&count(MissionKind::Mission, 2), p, now);
        let out = pr.on_undecodable_item(p, 16, 200, 0);
        assert_eq!(acks(&out), vec![MAV_MISSION_UNSUPPORTED_FRAME]);
    }

    #[test]
    fn a_second_upload_is_denied_and_a_silent_one_fails_after_its_retries() {
        let mut pr = Protocol::default();
        let t0 = Instant::now();
        pr.on_message(&count(MissionKind::Mission, 3), peer(1), t0);
        let out = pr.on_message(&count(MissionKind::Fence, 1), peer(2), t0);
        assert_eq!(acks(&out), vec![MAV_MISSION_DENIED]);
        let mut t = t0;
        for k in 1..=RETRIES {
            assert!(pr.tick(0, t + ITEM_TIMEOUT / 2).is_empty());
            t += ITEM_TIMEOUT;
            assert_eq!(requested(&pr.tick(0, t)), vec![0], "retry {k}");
        }
        t += ITEM_TIMEOUT;
        assert_eq!(acks(&pr.tick(0, t)), vec![MAV_MISSION_OPERATION_CANCELLED]);
        assert!(!pr.uploading());
        assert!(pr.list(MissionKind::Mission).is_empty());
        // now the other client may upload
        let out = pr.on_message(&count(MissionKind::Fence, 1), peer(2), t);
        assert!(acks(&out).is_empty());
    }

    #[test]
    #[allow(deprecated)]
    fn float_items_are_served_and_every_kind_and_frame_is_kept() {
        let mut pr = Protocol::default();
        let p = peer(1);
        let now = Instant::now();
        pr.on_message(&count(MissionKind::Rally, 1), p, now);
        let item = MISSION_ITEM_DATA {
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            x: 47.397742,
            y: 8.545594,
            z: 500.0,
            seq: 0,
            command: MavCmd::MAV_CMD_NAV_RALLY_POINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
        };
        let out = pr.on_message(&MavMessage::MISSION_ITEM(item), p, now);
        let Some(Out::Completed { kind, items, .. }) = out.into_iter().next() else {
            panic!()
        };
        assert_eq!(kind, MissionKind::Rally);
        // an f32 of degrees holds about 0.5 m at this latitude
        assert!((items[0].x - 473_977_420).abs() <= 50, "{}", items[0].x);
        pr.commit(p, kind, items);
        // a float client asks with MISSION_REQUEST and gets MISSION_ITEM
        let req = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq: 0,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
        });
        let out = pr.on_message(&req, p, now);
        assert!(
            matches!(&out[0], Out::Send(_, MavMessage::MISSION_ITEM(i)) if (i.x - 47.397742).abs() < 1e-5)
        );
        // fence polygon needs its vertex count; a circle its radius
        let poly = MissionItem {
            command: cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            frame: frame::GLOBAL,
            params: [4.0, 0.0, 0.0, 0.0],
            x: 1,
            y: 1,
            z: 0.0,
            autocontinue: true,
        };
        assert_eq!(check_item(MissionKind::Fence, &poly, 4), Ok(()));
        assert_eq!(
            check_item(MissionKind::Fence, &poly, 3),
            Err(MAV_MISSION_INVALID_PARAM1)
        );
        assert_eq!(
            check_item(MissionKind::Mission, &poly, 4),
            Err(MAV_MISSION_UNSUPPORTED)
        );
        let jump = MissionItem {
            command: cmd::DO_JUMP,
            frame: frame::MISSION,
            params: [3.0, 2.0, 0.0, 0.0],
            x: 0,
            y: 0,
            z: 0.0,
            autocontinue: true,
        };
        assert_eq!(check_item(MissionKind::Mission, &jump, 4), Ok(()));
        assert_eq!(
            check_item(MissionKind::Mission, &jump, 3),
            Err(MAV_MISSION_INVALID_PARAM1)
        );
        // MAVSDK's camera and gimbal items, kept as PX4 keeps them; DO_SET_SERVO is not
        for (command, result) in [
            (2000, Ok(())),
            (1000, Ok(())),
            (205, Ok(())),
            (183, Err(MAV_MISSION_UNSUPPORTED)),
        ] {
            let i = MissionItem { command, ..jump };
            assert_eq!(check_item(MissionKind::Mission, &i, 4), result, "{command}");
            let local = MissionItem {
                command,
                frame: 1,
                ..jump
            };
            assert!(check_item(MissionKind::Mission, &local, 4).is_err());
            assert!(check_item(MissionKind::Rally, &i, 4).is_err());
        }
        for f in [0, 3, 5, 6] {
            let wp = MissionItem {
                command: cmd::NAV_WAYPOINT,
                frame: f,
                params: [0.0, 0.0, 0.0, f32::NAN],
                x: 473_977_420,
                y: 85_455_940,
                z: 10.0,
                autocontinue: true,
            };
            assert_eq!(
                check_item(MissionKind::Mission, &wp, 1),
                Ok(()),
                "frame {f}"
            );
        }
        // an empty upload is a clear; a clear while another client uploads is denied
        let out = pr.on_message(&count(MissionKind::Rally, 0), p, now);
        assert!(matches!(&out[0], Out::Completed { items, .. } if items.is_empty()));
        pr.on_message(&count(MissionKind::Mission, 2), peer(3), now);
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
        });
        assert_eq!(
            acks(&pr.on_message(&clear, p, now)),
            vec![MAV_MISSION_DENIED]
        );
    }
}
