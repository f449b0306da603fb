//! The mission protocol's link side. Kestrel stores no mission yet (issue 10): every list —
//! mission, fence, rally — is empty, so a ground station's plan sync ends at once, a clear is
//! accepted, an upload is refused, and MISSION_CURRENT says there is no mission. Pure.

use mavlink::dialects::common::*;

/// The answer to a mission-protocol message from `sender` (system, component), if it has one.
pub fn answer(msg: &MavMessage, sender: (u8, u8)) -> Option<MavMessage> {
    let (system, component) = sender;
    let ack = |mission_type, result| {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: system,
            target_component: component,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        })
    };
    match msg {
        MavMessage::MISSION_REQUEST_LIST(r) => {
            Some(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 0,
                target_system: system,
                target_component: component,
                mission_type: r.mission_type,
                opaque_id: 0,
            }))
        }
        MavMessage::MISSION_CLEAR_ALL(c) => {
            Some(ack(c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED))
        }
        // an upload of nothing is a clear; of something, not served yet
        MavMessage::MISSION_COUNT(c) if c.count == 0 => {
            Some(ack(c.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED))
        }
        MavMessage::MISSION_COUNT(c) => Some(ack(
            c.mission_type,
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        )),
        // an item of a list that is empty
        MavMessage::MISSION_REQUEST_INT(r) => Some(ack(
            r.mission_type,
            MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
        )),
        #[allow(deprecated)]
        MavMessage::MISSION_REQUEST(r) => Some(ack(
            r.mission_type,
            MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
        )),
        _ => None,
    }
}

/// The targets of a mission-protocol message, for the "is it for us" check.
pub fn targets(msg: &MavMessage) -> Option<(u8, u8)> {
    match msg {
        MavMessage::MISSION_REQUEST_LIST(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_CLEAR_ALL(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_COUNT(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_REQUEST_INT(m) => Some((m.target_system, m.target_component)),
        #[allow(deprecated)]
        MavMessage::MISSION_REQUEST(m) => Some((m.target_system, m.target_component)),
        MavMessage::MISSION_ACK(m) => Some((m.target_system, m.target_component)),
        _ => None,
    }
}

/// MISSION_CURRENT with no mission (streamed; QGC and MAVSDK read the state).
pub fn mission_current() -> MavMessage {
    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
        seq: 0,
        total: 0,
        mission_state: MissionState::MISSION_STATE_NO_MISSION,
        mission_mode: 0,
        mission_id: 0,
        fence_id: 0,
        rally_points_id: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_list_is_empty_and_a_clear_is_accepted() {
        for t in [
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            MavMissionType::MAV_MISSION_TYPE_FENCE,
            MavMissionType::MAV_MISSION_TYPE_RALLY,
        ] {
            let req = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: t,
            });
            let Some(MavMessage::MISSION_COUNT(c)) = answer(&req, (255, 190)) else {
                panic!("no MISSION_COUNT")
            };
            assert_eq!(
                (c.count, c.mission_type, c.target_system, c.target_component),
                (0, t, 255, 190)
            );
            let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: t,
            });
            let Some(MavMessage::MISSION_ACK(a)) = answer(&clear, (255, 190)) else {
                panic!("no MISSION_ACK")
            };
            assert_eq!(a.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
        }
        let upload = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 3,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        let Some(MavMessage::MISSION_ACK(a)) = answer(&upload, (255, 190)) else {
            panic!()
        };
        assert_eq!(a.mavtype, MavMissionResult::MAV_MISSION_UNSUPPORTED);
        let MavMessage::MISSION_CURRENT(m) = mission_current() else {
            unreachable!()
        };
        assert_eq!(m.mission_state, MissionState::MISSION_STATE_NO_MISSION);
    }
}
