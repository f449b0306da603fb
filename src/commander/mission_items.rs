//! Mission, fence and rally items as stored and flown: MISSION_ITEM_INT's numbers, kept raw (the
//! link checks them, the commander reads them), with a plain text form for the state directory.
//! Pure.

/// MAV_CMD numbers Kestrel reads.
pub mod cmd {
    pub const NAV_WAYPOINT: u16 = 16;
    pub const NAV_LOITER_UNLIM: u16 = 17;
    pub const NAV_LOITER_TIME: u16 = 19;
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    pub const NAV_LAND: u16 = 21;
    pub const NAV_TAKEOFF: u16 = 22;
    pub const NAV_DELAY: u16 = 93;
    pub const DO_JUMP: u16 = 177;
    pub const DO_CHANGE_SPEED: u16 = 178;
    pub const DO_SET_HOME: u16 = 179;
    pub const NAV_FENCE_RETURN_POINT: u16 = 5000;
    pub const NAV_FENCE_POLYGON_VERTEX_INCLUSION: u16 = 5001;
    pub const NAV_FENCE_POLYGON_VERTEX_EXCLUSION: u16 = 5002;
    pub const NAV_FENCE_CIRCLE_INCLUSION: u16 = 5003;
    pub const NAV_FENCE_CIRCLE_EXCLUSION: u16 = 5004;
    pub const NAV_RALLY_POINT: u16 = 5100;

    /// Camera, gimbal and region-of-interest items PX4 keeps in a mission and, with no camera
    /// or gimbal attached, passes over (reached at once): MAVSDK's `upload_mission` writes
    /// them for an item's camera action or gimbal angles, QGC's survey patterns too.
    pub const PAYLOAD: [u16; 19] = [
        200,  // DO_CONTROL_VIDEO
        201,  // DO_SET_ROI
        197,  // DO_SET_ROI_NONE
        203,  // DO_DIGICAM_CONTROL
        204,  // DO_MOUNT_CONFIGURE
        205,  // DO_MOUNT_CONTROL
        206,  // DO_SET_CAM_TRIGG_DIST
        214,  // DO_SET_CAM_TRIGG_INTERVAL
        260,  // OBLIQUE_SURVEY
        530,  // SET_CAMERA_MODE
        531,  // SET_CAMERA_ZOOM
        532,  // SET_CAMERA_FOCUS
        1000, // DO_GIMBAL_MANAGER_PITCHYAW
        1001, // DO_GIMBAL_MANAGER_CONFIGURE
        2000, // IMAGE_START_CAPTURE
        2001, // IMAGE_STOP_CAPTURE
        2003, // DO_TRIGGER_CONTROL
        2500, // VIDEO_START_CAPTURE
        2501, // VIDEO_STOP_CAPTURE
    ];

    pub fn payload(command: u16) -> bool {
        PAYLOAD.contains(&command)
    }
}

/// MAV_FRAME numbers Kestrel reads (QGC sends the plain ones with MISSION_ITEM_INT).
pub mod frame {
    pub const GLOBAL: u8 = 0;
    pub const MISSION: u8 = 2;
    pub const GLOBAL_RELATIVE_ALT: u8 = 3;
    pub const GLOBAL_INT: u8 = 5;
    pub const GLOBAL_RELATIVE_ALT_INT: u8 = 6;

    /// A frame whose z is above home (else AMSL).
    pub fn relative(f: u8) -> bool {
        f == GLOBAL_RELATIVE_ALT || f == GLOBAL_RELATIVE_ALT_INT
    }

    pub fn global(f: u8) -> bool {
        matches!(
            f,
            GLOBAL | GLOBAL_RELATIVE_ALT | GLOBAL_INT | GLOBAL_RELATIVE_ALT_INT
        )
    }
}

/// The three lists of the mission protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MissionKind {
    Mission,
    Fence,
    Rally,
}

impl MissionKind {
    pub const ALL: [MissionKind; 3] =
        [MissionKind::Mission, MissionKind::Fence, MissionKind::Rally];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            MissionKind::Mission => "mission",
            MissionKind::Fence => "fence",
            MissionKind::Rally => "rally",
        }
    }
}

/// One item, as MISSION_ITEM_INT carries it (x, y degE7 for global frames).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionItem {
    pub command: u16,
    pub frame: u8,
    pub params: [f32; 4],
    pub x: i32,
    pub y: i32,
    pub z: f32,
    pub autocontinue: bool,
}

impl MissionItem {
    /// One line: command frame p1 p2 p3 p4 x y z autocontinue (floats as their exact bits are
    /// not needed: Rust prints the shortest text that reads back the same f32).
    pub fn to_line(&self) -> String {
        let p = self.params;
        format!(
            "{} {} {:?} {:?} {:?} {:?} {} {} {:?} {}",
            self.command,
            self.frame,
            p[0],
            p[1],
            p[2],
            p[3],
            self.x,
            self.y,
            self.z,
            self.autocontinue as u8
        )
    }

    pub fn from_line(line: &str) -> Result<Self, String> {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 10 {
            return Err(format!("{} fields, 10 expected", f.len()));
        }
        let float = |s: &str| s.parse::<f32>().map_err(|e| format!("{s}: {e}"));
        Ok(Self {
            command: f[0].parse().map_err(|e| format!("{}: {e}", f[0]))?,
            frame: f[1].parse().map_err(|e| format!("{}: {e}", f[1]))?,
            params: [float(f[2])?, float(f[3])?, float(f[4])?, float(f[5])?],
            x: f[6].parse().map_err(|e| format!("{}: {e}", f[6]))?,
            y: f[7].parse().map_err(|e| format!("{}: {e}", f[7]))?,
            z: float(f[8])?,
            autocontinue: f[9] != "0",
        })
    }
}

/// The header of a stored list.
pub const FILE_HEADER: &str = "KESTREL MISSION 1";

/// A list as text: the header, then one item a line.
pub fn to_text(items: &[MissionItem]) -> String {
    let mut s = String::from(FILE_HEADER);
    s.push('\n');
    for i in items {
        s.push_str(&i.to_line());
        s.push('\n');
    }
    s
}

/// A stored list back; an error names the line.
pub fn from_text(text: &str) -> Result<Vec<MissionItem>, String> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(FILE_HEADER) {
        return Err(format!("not a Kestrel list (no \"{FILE_HEADER}\" line)"));
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| MissionItem::from_line(l).map_err(|e| format!("line {}: {e}", n + 2)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_list_reads_back_as_written_and_garbage_is_refused() {
        let items = vec![
            MissionItem {
                command: cmd::NAV_WAYPOINT,
                frame: frame::GLOBAL_RELATIVE_ALT_INT,
                params: [1.5, f32::NAN, 0.0, -90.0],
                x: 473_977_420,
                y: 85_455_940,
                z: 10.1,
                autocontinue: true,
            },
            MissionItem {
                command: cmd::DO_JUMP,
                frame: frame::MISSION,
                params: [0.0, 2.0, 0.0, 0.0],
                x: 0,
                y: 0,
                z: 0.0,
                autocontinue: false,
            },
        ];
        let back = from_text(&to_text(&items)).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1], items[1]);
        assert!(back[0].params[1].is_nan());
        assert_eq!(back[0].z, items[0].z);
        assert!(from_text("hello\n1 2 3").is_err());
        assert!(from_text(&format!("{FILE_HEADER}\n16 6 a 0 0 0 0 0 0 1\n"))
            .unwrap_err()
            .contains("line 2"));
        assert_eq!(from_text(&format!("{FILE_HEADER}\n")).unwrap(), vec![]);
    }
}
