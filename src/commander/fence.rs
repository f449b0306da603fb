//! The geofence: inclusion and exclusion polygons and circles from the fence list, and the breach
//! action (PX4's GF_ACTION numbers: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land),
//! taken once per breach, in every mode, while flying. As PX4: inside the fence means inside at
//! least one inclusion zone (when there is any) and outside every exclusion zone. Pure.

use nalgebra::{Vector2, Vector3};

use super::failsafe::Action;
use super::mission::local_target;
use super::mission_items::{cmd, MissionItem};
use super::{Commander, Envelope};
use crate::control::VehicleState;
use crate::model::geodesy::GeoPoint;

#[derive(Clone, Debug, PartialEq)]
pub enum Zone {
    Polygon {
        inclusion: bool,
        vertices: Vec<Vector2<f64>>,
    },
    Circle {
        inclusion: bool,
        center: Vector2<f64>,
        radius: f64,
    },
}

/// The zones of a fence list in local NED (horizontal); a polygon whose vertices are not all
/// there (a shorter run than its count) is left out.
pub fn zones(items: &[MissionItem], origin: &GeoPoint) -> Vec<Zone> {
    let at = |i: &MissionItem| local_target(i, origin, None).map(|p| p.xy());
    let mut out = vec![];
    let mut k = 0;
    while k < items.len() {
        let i = &items[k];
        match i.command {
            cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                let n = (i.params[0].max(0.0) as usize).max(1);
                let run: Vec<_> = items[k..(k + n).min(items.len())]
                    .iter()
                    .filter(|v| v.command == i.command)
                    .filter_map(|v| {
                        at(&{
                            // vertices carry no altitude: any frame's z is fine here
                            let mut v = *v;
                            v.frame = super::mission_items::frame::GLOBAL;
                            v
                        })
                    })
                    .collect();
                if run.len() == n && n >= 3 {
                    out.push(Zone::Polygon {
                        inclusion: i.command == cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                        vertices: run,
                    });
                }
                k += n;
            }
            cmd::NAV_FENCE_CIRCLE_INCLUSION | cmd::NAV_FENCE_CIRCLE_EXCLUSION => {
                let mut c = *i;
                c.frame = super::mission_items::frame::GLOBAL;
                if let Some(center) = at(&c) {
                    out.push(Zone::Circle {
                        inclusion: i.command == cmd::NAV_FENCE_CIRCLE_INCLUSION,
                        center,
                        radius: i.params[0] as f64,
                    });
                }
                k += 1;
            }
            _ => k += 1,
        }
    }
    out
}

fn inside_polygon(p: &Vector2<f64>, v: &[Vector2<f64>]) -> bool {
    // ray casting along +y
    let mut inside = false;
    let mut j = v.len() - 1;
    for i in 0..v.len() {
        let (a, b) = (v[i], v[j]);
        if (a.x > p.x) != (b.x > p.x) && p.y < (b.y - a.y) * (p.x - a.x) / (b.x - a.x) + a.y {
            inside = !inside;
        }
        j = i;
    }
    inside
}

impl Zone {
    fn inclusion(&self) -> bool {
        match self {
            Zone::Polygon { inclusion, .. } | Zone::Circle { inclusion, .. } => *inclusion,
        }
    }

    fn contains(&self, p: &Vector2<f64>) -> bool {
        match self {
            Zone::Polygon { vertices, .. } => inside_polygon(p, vertices),
            Zone::Circle { center, radius, .. } => (p - center).norm() <= *radius,
        }
    }
}

/// The zones of the fence list last checked and the origin they were built for: [`zones`] is a
/// pure function of the two, so it runs again only when either changes (it converted every
/// vertex from degrees on every 4 ms step).
#[derive(Clone, Debug, Default)]
pub struct ZoneCache {
    /// The items and the origin's bits (compared bit for bit: a change of any bit rebuilds).
    key: Option<(Vec<MissionItem>, [u64; 3])>,
    zones: Vec<Zone>,
}

fn same_items(a: &[MissionItem], b: &[MissionItem]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(a, b)| {
            a.command == b.command
                && a.frame == b.frame
                && a.params.map(f32::to_bits) == b.params.map(f32::to_bits)
                && a.x == b.x
                && a.y == b.y
                && a.z.to_bits() == b.z.to_bits()
                && a.autocontinue == b.autocontinue
        })
}

impl ZoneCache {
    /// `zones(items, origin)`, built again only when the items or the origin changed.
    pub fn get(&mut self, items: &[MissionItem], origin: &GeoPoint) -> &[Zone] {
        let bits = [
            origin.latitude.to_bits(),
            origin.longitude.to_bits(),
            origin.altitude.to_bits(),
        ];
        let fresh = matches!(&self.key, Some((i, b)) if *b == bits && same_items(i, items));
        if !fresh {
            self.zones = zones(items, origin);
            self.key = Some((items.to_vec(), bits));
        }
        &self.zones
    }
}

/// Where `p` breaks the fence, if it does: "outside the inclusion zones" or "in exclusion zone k".
pub fn breach(zones: &[Zone], p: &Vector3<f64>) -> Option<String> {
    let p = p.xy();
    // (no list of the inclusion zones: nothing is allocated unless there is a breach to say)
    let mut inclusions = zones.iter().filter(|z| z.inclusion()).peekable();
    if inclusions.peek().is_some() && !inclusions.any(|z| z.contains(&p)) {
        return Some("outside the fence".into());
    }
    zones
        .iter()
        .position(|z| !z.inclusion() && z.contains(&p))
        .map(|k| format!("inside exclusion zone {k}"))
}

/// How far past GF_MAX_HOR_DIST or GF_MAX_VER_DIST the vehicle may be before it is a breach,
/// m (a target on the limit may overshoot it by that much).
pub const VEHICLE_BREACH_MARGIN: f64 = 0.5;

/// GF_ACTION as a failsafe action.
pub fn fence_action(gf_action: i32) -> Action {
    match gf_action {
        2 => Action::Hold,
        3 => Action::Return,
        4 => Action::Disarm,
        5 => Action::Land,
        _ => Action::Warn,
    }
}

impl Commander {
    /// The fence check of one step: a breach while flying is said and acted on once (again
    /// only after the vehicle was back inside).
    pub fn fence_check(&mut self, state: &VehicleState) {
        if !self.armed || self.landed() {
            self.fence_breached = false;
            return;
        }
        // GF_MAX_HOR_DIST and GF_MAX_VER_DIST (past the overshoot a target on the limit may
        // have), then the uploaded fence
        let home = self.home_local(state);
        // (0 disables a limit, and stays 0)
        let past = |limit: f64| {
            if limit > 0.0 {
                limit + VEHICLE_BREACH_MARGIN
            } else {
                0.0
            }
        };
        let limits = Envelope {
            ground_margin: f64::INFINITY,
            max_height: past(self.config.max_altitude_above_home),
            max_distance: past(self.config.max_distance_from_home),
        };
        let mut why = limits
            .breach_of_vehicle(&state.position, &home)
            .map(|b| b.to_string());
        if why.is_none() && !self.mission.fence.is_empty() {
            if let Some(o) = self.mission.origin {
                let zones = self.fence_zones.get(&self.mission.fence, &o);
                why = breach(zones, &state.position);
            }
        }
        match why {
            Some(why) if !self.fence_breached => {
                self.fence_breached = true;
                let action = fence_action(self.config.fence_action);
                if self.config.fence_action == 0 {
                    return;
                }
                self.say(format!("Geofence breached: {why}: {}", action.verb()));
                self.failsafe(action, state);
            }
            Some(_) => {}
            None => self.fence_breached = false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::mission_items::frame;
    use super::super::toy::Toy;
    use super::super::{FlightMode, Reposition, Request};
    use super::*;

    fn vertex(command: u16, n: usize, north: f64, east: f64) -> MissionItem {
        let g = GeoPoint::default().offset(&Vector3::new(north, east, 0.0));
        MissionItem {
            command,
            frame: frame::GLOBAL,
            params: [n as f32, 0.0, 0.0, 0.0],
            x: (g.latitude * 1e7).round() as i32,
            y: (g.longitude * 1e7).round() as i32,
            z: 0.0,
            autocontinue: true,
        }
    }

    fn square(command: u16, half: f64) -> Vec<MissionItem> {
        [(-half, -half), (half, -half), (half, half), (-half, half)]
            .iter()
            .map(|&(n, e)| vertex(command, 4, n, e))
            .collect()
    }

    #[test]
    fn polygons_and_circles_include_and_exclude() {
        let o = GeoPoint::default();
        let mut items = square(cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION, 50.0);
        items.push(vertex(cmd::NAV_FENCE_CIRCLE_EXCLUSION, 0, 20.0, 0.0));
        items.last_mut().unwrap().params[0] = 5.0;
        let z = zones(&items, &o);
        assert_eq!(z.len(), 2);
        assert_eq!(breach(&z, &Vector3::new(0.0, 0.0, -10.0)), None);
        assert_eq!(
            breach(&z, &Vector3::new(60.0, 0.0, -10.0)).as_deref(),
            Some("outside the fence")
        );
        assert!(breach(&z, &Vector3::new(21.0, 1.0, -10.0))
            .unwrap()
            .contains("exclusion"));
        // a polygon short of its count is left out
        assert!(zones(&items[..3], &o).is_empty());
        let circle = [vertex(cmd::NAV_FENCE_CIRCLE_INCLUSION, 0, 0.0, 0.0)];
        let mut circle = circle.to_vec();
        circle[0].params[0] = 10.0;
        let z = zones(&circle, &o);
        assert_eq!(breach(&z, &Vector3::new(7.0, 7.0, 0.0)), None);
        assert!(breach(&z, &Vector3::new(8.0, 8.0, 0.0)).is_some());
    }

    #[test]
    fn the_cached_zones_follow_the_items_and_the_origin() {
        let mut cache = ZoneCache::default();
        let o = GeoPoint::default();
        let mut items = square(cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION, 50.0);
        assert_eq!(cache.get(&items, &o), zones(&items, &o).as_slice());
        assert_eq!(cache.get(&items, &o).len(), 1);
        // another vertex, another origin, another list: built again
        items[2].x += 1000;
        assert_eq!(cache.get(&items, &o), zones(&items, &o).as_slice());
        let moved = o.offset(&Vector3::new(10.0, 0.0, 0.0));
        assert_eq!(cache.get(&items, &moved), zones(&items, &moved).as_slice());
        assert_ne!(zones(&items, &moved), zones(&items, &o));
        items.push(vertex(cmd::NAV_FENCE_CIRCLE_EXCLUSION, 0, 20.0, 0.0));
        items.last_mut().unwrap().params[0] = 5.0;
        assert_eq!(cache.get(&items, &moved).len(), 2);
        items.last_mut().unwrap().params[0] = 6.0;
        assert_eq!(cache.get(&items, &moved), zones(&items, &moved).as_slice());
        assert!(cache.get(&[], &moved).is_empty());
    }

    #[test]
    fn a_breach_holds_once_by_default_and_returns_with_gf_action_3() {
        for (action, mode) in [(2, FlightMode::Hold), (3, FlightMode::ReturnToLaunch)] {
            let mut c = Commander::default();
            c.config.fence_action = action;
            let mut toy = Toy::flying_at(&mut c, 10.0);
            c.mission.origin = Some(GeoPoint::default());
            c.set_mission(
                super::super::mission_items::MissionKind::Fence,
                square(cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION, 20.0),
                &toy.state,
            );
            let there = GeoPoint::default().offset(&Vector3::new(40.0, 0.0, -10.0));
            toy.handle(
                &mut c,
                Request::Reposition(Reposition {
                    latitude: Some(there.latitude),
                    longitude: Some(there.longitude),
                    ..Reposition::default()
                }),
            );
            let mut texts = vec![];
            for _ in 0..(30.0 / super::super::toy::DT) as usize {
                toy.step(&mut c);
                c.fence_check(&toy.state);
                texts.extend(c.messages.drain(..).filter(|m| m.contains("Geofence")));
            }
            assert_eq!(texts.len(), 1, "{texts:?}");
            assert_eq!(c.mode, mode, "GF_ACTION {action}");
            if action == 2 {
                // stopped shortly past the fence, not at the reposition's target
                assert!(toy.state.position.x < 30.0, "{}", toy.state.position);
            }
        }
    }
}
