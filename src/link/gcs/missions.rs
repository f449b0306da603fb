//! The mission protocol's link side: hands each mission message to the shared state machine
//! (`mission_protocol`), sends its answers, gives a completed list to the control loop (which
//! flies it) and to the state directory (`Store`), and streams MISSION_CURRENT and
//! MISSION_ITEM_REACHED from what the control loop says.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Instant;

use mavlink::dialects::common::*;

use super::mission_protocol::{Out, Peer, Protocol};
use super::statustext::Cause;
use super::{GcsLink, ToControl};
use crate::commander::envelope::Envelope;
use crate::commander::mission::MissionStatus;
use crate::commander::mission_items::{self, MissionItem, MissionKind};
use crate::model::geodesy::GeoPoint;

/// The targets of a mission-protocol message, for the "is it for us" check.
#[allow(deprecated)]
pub fn targets(msg: &MavMessage) -> Option<(u8, u8)> {
    match msg {
        MavMessage::MISSION_REQUEST_LIST(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_CLEAR_ALL(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_COUNT(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_REQUEST_INT(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_REQUEST(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_ACK(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_ITEM_INT(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_ITEM(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_SET_CURRENT(m) => Some((m.target_system, m.target_component)),
        _ => None,
    }
}

/// MISSION_CURRENT from the commander's mission status (streamed; QGC and MAVSDK read it).
pub fn mission_current(s: &MissionStatus) -> MavMessage {
    use num_traits::FromPrimitive;
    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
        seq: s.seq,
        total: s.total,
        mission_state: MissionState::from_u8(s.state)
            .unwrap_or(MissionState::MISSION_STATE_UNKNOWN),
        // 1: in AUTO.MISSION, 2: suspended (another mode)
        mission_mode: if s.in_mission { 1 } else { 2 },
        mission_id: 0,
        fence_id: 0,
        rally_points_id: 0,
    })
}

/// Where the lists persist: `<parameter file>.mission`, `.fence`, `.rally`, each written whole
/// to a temporary and renamed over the old one (a kill mid-write leaves the old list).
#[derive(Clone, Debug)]
pub struct Store {
    pub base: PathBuf,
}

impl Store {
    /// Next to the parameter file.
    pub fn beside(params: &Path) -> Self {
        Self {
            base: params.to_path_buf(),
        }
    }

    pub fn path(&self, kind: MissionKind) -> PathBuf {
        self.base.with_extension(kind.name())
    }

    pub fn save(&self, kind: MissionKind, items: &[MissionItem]) -> std::io::Result<()> {
        crate::params::save_atomically(&self.path(kind), mission_items::to_text(items).as_bytes())
    }

    /// Every stored list (a missing file: empty; a bad one: empty and said).
    pub fn load_all(&self) -> ([Vec<MissionItem>; 3], Vec<String>) {
        let mut lists: [Vec<MissionItem>; 3] = Default::default();
        let mut errors = vec![];
        for kind in MissionKind::ALL {
            let path = self.path(kind);
            match std::fs::read_to_string(&path) {
                Ok(text) => match mission_items::from_text(&text) {
                    Ok(items) => lists[kind.index()] = items,
                    Err(e) => errors.push(format!("{}: {e}", path.display())),
                },
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => errors.push(format!("{}: {e}", path.display())),
            }
        }
        (lists, errors)
    }
}

impl GcsLink {
    fn protocol(&self) -> std::sync::MutexGuard<'_, Protocol> {
        self.missions.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A mission-protocol message from `from`.
    pub(super) fn on_mission(
        &mut self,
        from: SocketAddr,
        sender: (u8, u8),
        msg: &MavMessage,
        now: Instant,
    ) {
        let peer = Peer {
            link: self.index,
            addr: from,
            system: sender.0,
            component: sender.1,
        };
        let envelope = self.upload_envelope();
        let out = {
            let mut protocol = self.protocol();
            protocol.envelope = envelope;
            protocol.on_message(msg, peer, now)
        };
        self.mission_out(out, now);
    }

    /// The envelope an upload is checked against: the parameters' limits around the vehicle's
    /// home (none before home is known: the commander checks each item again when it starts).
    fn upload_envelope(&self) -> Option<(Envelope, GeoPoint)> {
        let (_, home) = self.snapshot.home?;
        let g = |n: &str| self.params.get(n) as f64;
        let envelope = Envelope {
            ground_margin: g("KES_GND_MARGIN"),
            max_height: g("GF_MAX_VER_DIST"),
            max_distance: g("GF_MAX_HOR_DIST"),
        };
        Some((envelope, home))
    }

    /// A mission item the dialect cannot decode (its command or frame unknown): its upload
    /// refused with the matching result.
    pub(super) fn on_unknown_mission_item(
        &mut self,
        from: SocketAddr,
        i: &crate::link::codec::UnknownMissionItem,
        now: Instant,
    ) {
        if !self.for_us(i.target_system, i.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        let peer = Peer {
            link: self.index,
            addr: from,
            system: i.header.system_id as u8,
            component: i.header.component_id,
        };
        let out = self
            .protocol()
            .on_undecodable_item(peer, i.command, i.frame, i.mission_type);
        self.mission_out(out, now);
    }

    /// The wall clock's work: re-requests and timeouts of an upload on this link.
    pub(super) fn mission_tick(&mut self, now: Instant) {
        let out = self.protocol().tick(self.index, now);
        self.mission_out(out, now);
    }

    fn mission_out(&mut self, out: Vec<Out>, now: Instant) {
        for o in out {
            match o {
                Out::Send(peer, m) => {
                    if let MavMessage::MISSION_ACK(a) = &m {
                        if a.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED {
                            self.counters.refused_missions += 1;
                        }
                    }
                    self.send_to(peer.addr, &m, now)
                }
                Out::Completed { peer, kind, items } => {
                    let sent = self.forward(ToControl::Mission {
                        kind,
                        items: items.clone(),
                    });
                    let more = match sent {
                        Ok(()) => {
                            self.save_list(kind, &items, now);
                            self.protocol().commit(peer, kind, items)
                        }
                        Err(()) => {
                            self.counters.busy += 1;
                            self.protocol().refuse_completed(peer, kind)
                        }
                    };
                    self.mission_out(more, now);
                }
                Out::Say(text) => {
                    self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text, Cause::Link, now)
                }
                Out::SetCurrent(seq) => {
                    let reply = super::Reply {
                        link: usize::MAX,
                        addr: SocketAddr::from(([0, 0, 0, 0], 0)),
                        command: MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
                        system_id: 0,
                        component_id: 0,
                        token: 0,
                    };
                    let request = crate::commander::Request::SetMissionCurrent { seq };
                    if self.forward(ToControl::Command { request, reply }).is_err() {
                        self.counters.busy += 1;
                    }
                }
            }
        }
    }

    fn save_list(&mut self, kind: MissionKind, items: &[MissionItem], now: Instant) {
        let Some(store) = self.mission_store.clone() else {
            return;
        };
        if let Err(e) = store.save(kind, items) {
            let text = format!("{} not saved: {e}", kind.name());
            log::error!("{text} ({})", store.path(kind).display());
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text, Cause::Link, now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commander::mission_items::{cmd, frame};

    #[test]
    fn a_store_writes_atomically_and_reads_back() {
        let d = std::env::temp_dir().join(format!("kestrel-store-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let store = Store::beside(&d.join("params.toml"));
        let items = vec![MissionItem {
            command: cmd::NAV_RALLY_POINT,
            frame: frame::GLOBAL,
            params: [0.0; 4],
            x: 1,
            y: 2,
            z: 3.0,
            autocontinue: true,
        }];
        store.save(MissionKind::Rally, &items).unwrap();
        store.save(MissionKind::Rally, &items).unwrap();
        std::fs::write(store.path(MissionKind::Fence), "garbage").unwrap();
        let (lists, errors) = store.load_all();
        assert_eq!(lists[MissionKind::Rally.index()], items);
        assert!(lists[MissionKind::Mission.index()].is_empty());
        assert_eq!(errors.len(), 1, "{errors:?}");
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
