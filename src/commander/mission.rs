//! AUTO.MISSION: the stored mission flown item by item on the trajectory generator (straight
//! legs at MPC_XY_CRUISE or DO_CHANGE_SPEED's speed, MPC_ACC_HOR, MPC_JERK_AUTO; a waypoint with
//! no hold time and a waypoint after it flown through at PX4's corner speed, the turn begun
//! ahead of it so that the jerk-limited reference keeps inside the corner, the others braked
//! onto), each item on when the reference is on it (a corner: comes nearest it) and the
//! vehicle within its acceptance radius, and
//! reported reached (MISSION_ITEM_REACHED) as PX4's navigator reports it: after the hold time,
//! DO items at once, DO_JUMP, NAV_LOITER_UNLIM and NAV_RETURN_TO_LAUNCH never. From the ground
//! a mission without a takeoff item climbs first. Hold pauses; MISSION_START or AUTO.MISSION
//! resumes the current item from where the vehicle is. Items' positions are turned into local
//! NED when the mission starts (with the origin and home of that moment). Pure.

use nalgebra::Vector3;

use super::manual::heading;
use super::mission_items::{cmd, frame, MissionItem, MissionKind};
use super::trajectory::{turn_lead, Trajectory, ARRIVAL_DISTANCE};
use super::{Commander, FlightMode, Outcome};
use crate::control::{Setpoint, VehicleState};
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;

/// A waypoint's acceptance radius when its param2 gives none (NaN or 0), m.
pub const DEFAULT_ACCEPTANCE_RADIUS: f64 = 1.0;
/// Below this corner speed a waypoint is stopped on rather than flown through, m/s.
const MIN_CORNER_SPEED: f64 = 0.3;
/// The most acceptance radius the corner speed is reckoned with, m: the vehicle lags the
/// reference into the turn by more the faster it flies it (half of PX4's 1 m default keeps a
/// right angle at 0.87 m/s).
const MAX_CORNER_RADIUS: f64 = 0.5;
/// The most of a waypoint's acceptance radius the reference may cut inside the corner: its
/// [`turn_lead`] times the turn's sine (the lead itself from a right angle on), so that at a
/// right angle the vehicle, a little behind the reference, is still within the radius when the
/// turn begins, and a shallow turn, whose small velocity across the next leg brakes over a
/// longer lead, is still flown at PX4's corner speed.
const MAX_LEAD_SHARE: f64 = 0.5;
/// Instantaneous items (DO_*) handled in one step at most (a DO_JUMP loop without a
/// position item between must not hang the loop).
const MAX_ITEMS_PER_STEP: usize = 64;

/// A waypoint flown through: the vehicle within this radius of it (m) when the reference's turn
/// begins (the acceptance radius, and a lead past [`MAX_LEAD_SHARE`] of it), and the waypoint
/// (local NED).
type Pass = (f64, Vector3<f64>);

/// How a waypoint is flown through (see [`Commander::corner`]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Corner {
    /// m/s.
    speed: f64,
    /// The acceptance radius, m.
    radius: f64,
    /// How far before the waypoint the turn begins, m.
    lead: f64,
    /// The next waypoint: its item and local NED.
    next: usize,
    to: Vector3<f64>,
}

/// MISSION_CURRENT's numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MissionStatus {
    pub seq: u16,
    pub total: u16,
    /// MISSION_STATE: 1 no mission, 2 not started, 3 active, 4 paused, 5 complete.
    pub state: u8,
    pub in_mission: bool,
}

impl Default for MissionStatus {
    fn default() -> Self {
        Self {
            seq: 0,
            total: 0,
            state: 1,
            in_mission: false,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// The current item is to begin.
    Start,
    /// Flying to the item's position.
    Travel,
    /// Up from the ground before a waypoint (PX4's climb work item: not reported reached).
    Climb,
    /// On it, for so long still, s (infinite: NAV_LOITER_UNLIM).
    Wait(f64),
    /// NAV_LAND's descent.
    Landing,
}

#[derive(Clone, Debug)]
pub struct Mission {
    pub items: Vec<MissionItem>,
    pub fence: Vec<MissionItem>,
    pub rally: Vec<MissionItem>,
    /// The item flown (items.len(): finished).
    pub current: usize,
    pub started: bool,
    phase: Phase,
    /// DO_JUMP repeats left, per item (set at the start).
    jumps_left: Vec<i64>,
    /// Local NED of each item with a position (at the start).
    targets: Vec<Option<Vector3<f64>>>,
    /// Items reached since the control loop last looked (MISSION_ITEM_REACHED).
    pub reached: Vec<u16>,
    /// The local frame's origin (set by the autopilot each step), for the rally points.
    pub origin: Option<GeoPoint>,
    /// The current waypoint is flown through (no hold, a waypoint next): the reference turns
    /// onto the next leg at its corner speed, at the turn's lead before the waypoint (the
    /// second, local NED), the vehicle within the first of it, m.
    pass: Option<Pass>,
    /// The reference is turning past the current waypoint (local NED) onto the next leg: the
    /// waypoint is reached where the reference comes nearest it (the second, m, so far).
    turn: Option<(Vector3<f64>, f64)>,
    /// The leg of this item, begun by the turn before it, and its pass.
    begun: Option<(usize, Option<Pass>)>,
}

impl Default for Mission {
    fn default() -> Self {
        Self {
            items: vec![],
            fence: vec![],
            rally: vec![],
            current: 0,
            started: false,
            phase: Phase::Start,
            jumps_left: vec![],
            targets: vec![],
            reached: vec![],
            origin: None,
            pass: None,
            turn: None,
            begun: None,
        }
    }
}

impl Mission {
    pub fn landing(&self) -> bool {
        self.phase == Phase::Landing
    }

    /// No turn under way, no leg begun ahead (a new leg, mission or current item).
    fn forget_turn(&mut self) {
        self.turn = None;
        self.begun = None;
    }

    fn reset_jumps(&mut self) {
        self.jumps_left = self
            .items
            .iter()
            .map(|i| {
                if i.command == cmd::DO_JUMP {
                    i.params[1] as i64
                } else {
                    0
                }
            })
            .collect();
    }
}

/// The local NED position of a global item: x, y degE7; z AMSL or above home by its frame.
pub fn local_target(
    item: &MissionItem,
    origin: &GeoPoint,
    home: Option<(Vector3<f64>, GeoPoint)>,
) -> Option<Vector3<f64>> {
    if !frame::global(item.frame) {
        return None;
    }
    let amsl = if frame::relative(item.frame) {
        home?.1.altitude + item.z as f64
    } else {
        item.z as f64
    };
    let p = origin.ned_to(&GeoPoint {
        latitude: item.x as f64 * 1e-7,
        longitude: item.y as f64 * 1e-7,
        altitude: amsl,
    });
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// A waypoint's acceptance radius: its param2, else [`DEFAULT_ACCEPTANCE_RADIUS`].
fn acceptance_radius(item: &MissionItem) -> f64 {
    match item.params[1] {
        r if item.command == cmd::NAV_WAYPOINT && r.is_finite() && r > 0.0 => r as f64,
        _ => DEFAULT_ACCEPTANCE_RADIUS,
    }
}

/// Items done in the step they begin (DO items), which MISSION_START on the ground looks past.
fn instant(command: u16) -> bool {
    matches!(
        command,
        cmd::DO_CHANGE_SPEED | cmd::DO_JUMP | cmd::DO_SET_HOME
    ) || cmd::payload(command)
}

/// Items a mission may begin with on the ground: a takeoff, or a waypoint that PX4 climbs to
/// first (straight up, to its altitude or MIS_TAKEOFF_ALT if higher) — MAVSDK's missions have
/// no takeoff item unless asked.
fn lifts_off(command: u16) -> bool {
    matches!(
        command,
        cmd::NAV_TAKEOFF | cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_LOITER_UNLIM
    )
}

impl Commander {
    /// Where a return goes from `position`: the nearest rally point when it is nearer than home
    /// (horizontally; the ground taken at home's height), with its index; else home.
    pub(super) fn return_destination(
        &self,
        home: Vector3<f64>,
        position: Vector3<f64>,
    ) -> (Vector3<f64>, Option<usize>) {
        let Some(o) = self.mission.origin else {
            return (home, None);
        };
        let home_geo = self.home_geo.map(|g| (home, g));
        let mut best = (home, None, (home - position).xy().norm());
        for (k, r) in self.mission.rally.iter().enumerate() {
            if let Some(p) = local_target(r, &o, home_geo) {
                let d = (p - position).xy().norm();
                if d < best.2 {
                    best = (Vector3::new(p.x, p.y, home.z), Some(k), d);
                }
            }
        }
        (best.0, best.1)
    }

    /// A list from a link, checked there. A new mission while one is flown: brake and hold.
    pub fn set_mission(
        &mut self,
        kind: MissionKind,
        items: Vec<MissionItem>,
        state: &VehicleState,
    ) {
        match kind {
            MissionKind::Fence => self.mission.fence = items,
            MissionKind::Rally => self.mission.rally = items,
            MissionKind::Mission => {
                let flying = self.mode == FlightMode::Mission;
                self.mission.items = items;
                self.mission.current = 0;
                self.mission.started = false;
                self.mission.phase = Phase::Start;
                self.mission.forget_turn();
                if flying {
                    self.brake_and_hold(state);
                    self.say("Mission changed: holding");
                }
            }
        }
    }

    /// MISSION_CURRENT's numbers now.
    pub fn mission_status(&self) -> MissionStatus {
        let m = &self.mission;
        let total = m.items.len();
        let in_mission = self.mode == FlightMode::Mission;
        let state = if total == 0 {
            1
        } else if m.current >= total {
            5
        } else if in_mission {
            3
        } else if m.started {
            4
        } else {
            2
        };
        MissionStatus {
            seq: m.current.min(total.saturating_sub(1)) as u16,
            total: total as u16,
            state,
            in_mission,
        }
    }

    /// MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: the item to fly next (in a mission: now).
    pub(super) fn set_mission_current(&mut self, seq: u16, state: &VehicleState) -> Outcome {
        if seq as usize >= self.mission.items.len() {
            return self.refuse("Mission", &format!("no item {seq}"), false);
        }
        self.mission.current = seq as usize;
        self.mission.phase = Phase::Start;
        self.mission.forget_turn();
        self.mission.reset_jumps();
        if self.mode == FlightMode::Mission {
            // the new leg starts from where the reference is
            let (position, velocity) = self.reference(state);
            self.path = Some(Trajectory::new(
                position,
                velocity,
                position,
                self.auto_limits(),
            ));
        }
        self.say(format!("Mission: next item {seq}"));
        Outcome::Accepted
    }

    /// AUTO.MISSION or MISSION_START (`first`: the item to start from): refused for an empty
    /// or finished mission; on the ground it needs a NAV_TAKEOFF to fly from.
    pub(super) fn mission_start(
        &mut self,
        first: Option<u16>,
        state: &VehicleState,
        status: &EstimatorStatus,
        origin: Option<GeoPoint>,
    ) -> Outcome {
        if self.mission.items.is_empty() {
            return self.refuse("Mission", "no mission", false);
        }
        if let Some(f) = first {
            if f as usize >= self.mission.items.len() {
                return self.refuse("Mission", &format!("no item {f}"), false);
            }
            self.mission.current = f as usize;
            self.mission.reset_jumps();
        }
        if self.mission.current >= self.mission.items.len() {
            return self.refuse("Mission", "mission finished", false);
        }
        if self.mode == FlightMode::Mission && first.is_none() {
            return Outcome::Accepted;
        }
        let Some(o) = origin.filter(|_| super::modes::position_valid(status, origin)) else {
            return self.refuse("Mission", "no position estimate", true);
        };
        let home = self.home.zip(self.home_geo).or_else(|| {
            // disarmed before home was set: home will be here
            Some((state.position, o.offset(&state.position)))
        });
        let targets: Vec<_> = self
            .mission
            .items
            .iter()
            .map(|i| local_target(i, &o, home))
            .collect();
        let on_ground = !self.armed || self.landed();
        let first = self.mission.items[self.mission.current..]
            .iter()
            .map(|i| i.command)
            .find(|&c| !instant(c));
        if on_ground && self.armed && !first.is_some_and(lifts_off) {
            return self.refuse(
                "Mission",
                "landed, and the next item is no takeoff or waypoint",
                false,
            );
        }
        if !self.mission.started {
            self.mission.reset_jumps();
        }
        self.mission.targets = targets;
        self.mission.forget_turn();
        let resumed = self.mission.started;
        self.cancel_climb_quietly();
        self.pending_takeoff = None;
        self.set_mode(FlightMode::Mission);
        if !on_ground {
            let (position, velocity) = self.reference(state);
            self.path = Some(Trajectory::new(
                position,
                velocity,
                position,
                self.auto_limits(),
            ));
        }
        self.mission.phase = Phase::Start;
        self.mission.started = true;
        let n = self.mission.current;
        self.say(if resumed {
            format!("Mission resumed at item {n}")
        } else {
            format!("Mission started at item {n}")
        });
        Outcome::Accepted
    }

    fn item_reached(&mut self) {
        let seq = self.mission.current as u16;
        self.mission.reached.push(seq);
        self.say(format!("Mission item {seq} reached"));
    }

    fn next_item(&mut self) {
        self.mission.pass = None;
        self.mission.current += 1;
        self.mission.phase = Phase::Start;
    }

    /// The leg's reference toward `target` from where the reference is now.
    fn leg_to(&mut self, target: Vector3<f64>, state: &VehicleState) {
        self.leg_along(target, None, state);
    }

    /// The leg's reference toward `target` on the line through it along `direction` (a leg
    /// begun at a turn: the line from the waypoint turned at, not from where the turn began;
    /// None: the line from where the reference is).
    fn leg_along(
        &mut self,
        target: Vector3<f64>,
        direction: Option<Vector3<f64>>,
        state: &VehicleState,
    ) {
        let limits = self.auto_limits();
        self.mission.pass = None;
        self.mission.forget_turn();
        if self.path.is_none() {
            let (position, velocity) = self.reference(state);
            self.path = Some(Trajectory::new(position, velocity, target, limits));
        }
        if let Some(p) = &mut self.path {
            match direction {
                Some(d) => p.set_target_along(target, d),
                None => p.set_target(target),
            }
            p.limits = limits;
        }
    }

    /// How waypoint `n` at `at`, its leg begun at `from`, is flown through (its [`Corner`]:
    /// speed, acceptance radius, lead, the next waypoint) when it holds for no time and a
    /// waypoint follows. The
    /// speed is PX4's multicopter speed at a waypoint (TrajectoryConstraints,
    /// `computeMaxSpeedInWaypoint`: a circle tangent to both legs within the acceptance radius
    /// r, at MPC_XY_TRAJ_P's half of the horizontal acceleration), v = sqrt(a/2 · r ·
    /// tan(α/2)), α the angle between the legs (π: straight on), r kept under half of either
    /// leg and under [`MAX_CORNER_RADIUS`]. The jerk-limited reference cannot turn on the spot:
    /// the velocity it has across the next leg takes a jerk-limited brake to take out, so it
    /// turns onto the next leg the lead before the waypoint ([`turn_lead`]), at v, and brakes
    /// onto the next leg's line rather than past it. The turn begins about where PX4's circle
    /// does (0.48 m before a right angle's waypoint at 0.87 m/s and 4 m/s³; the circle's
    /// tangent point is r = 0.5 m before it) and keeps inside the corner, as PX4's. A lead that
    /// would cut the corner by more than [`MAX_LEAD_SHARE`] of the radius (the lead times the
    /// turn's sine, the lead itself from a right angle on), or that would begin the turn in the
    /// leg's first half, lowers v until it fits: a 1° kink (a survey line's degE7 rounding)
    /// passes at the cruise speed, its turn begun about 5.6 m ahead and cutting it by 0.1 m.
    fn corner(&self, n: usize, from: Vector3<f64>, at: Vector3<f64>) -> Option<Corner> {
        let item = self.mission.items[n];
        if item.command != cmd::NAV_WAYPOINT || item.params[0] > 0.0 {
            return None;
        }
        let (next, to) = self.next_waypoint(n)?;
        let (a, b) = (at - from, to - at);
        let radius = acceptance_radius(&item)
            .min(a.norm() / 2.0)
            .min(b.norm() / 2.0);
        if radius < 0.05 {
            return None;
        }
        let turn = a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos();
        let alpha = std::f64::consts::PI - turn;
        let limits = self.auto_limits();
        let r = radius.min(MAX_CORNER_RADIUS);
        let mut v = (0.5 * limits.horizontal_acceleration * r * (alpha / 2.0).tan())
            .sqrt()
            .min(limits.horizontal_speed);
        let u = a.normalize();
        let cut_per_lead = if turn < std::f64::consts::FRAC_PI_2 {
            turn.sin()
        } else {
            1.0
        };
        let most_lead = (MAX_LEAD_SHARE * radius / cut_per_lead.max(1e-9)).min(a.norm() / 2.0);
        let mut lead = turn_lead(&at, &(u * v), &to, &limits);
        while lead > most_lead && v >= MIN_CORNER_SPEED {
            v *= 0.95;
            lead = turn_lead(&at, &(u * v), &to, &limits);
        }
        // a turn (nearly) back on itself: stop there
        (v >= MIN_CORNER_SPEED).then_some(Corner {
            speed: v,
            radius,
            lead,
            next,
            to,
        })
    }

    /// The waypoint flown after item `n` (its item and local NED) when the next item flown is
    /// one: past speed, home and payload items (a DO_JUMP: none).
    fn next_waypoint(&self, n: usize) -> Option<(usize, Vector3<f64>)> {
        let items = &self.mission.items;
        let next = (n + 1..items.len()).find(|&k| {
            let c = items[k].command;
            !(c == cmd::DO_CHANGE_SPEED || c == cmd::DO_SET_HOME || cmd::payload(c))
        })?;
        if items[next].command != cmd::NAV_WAYPOINT {
            return None;
        }
        Some((next, self.mission.targets.get(next).copied().flatten()?))
    }

    /// The leg to waypoint `n` at `t` on the line from `from` (the reference's position, or
    /// the waypoint turned at when the turn began it), flown through it if
    /// [`Commander::corner`] says so: its pass.
    fn waypoint_leg(
        &mut self,
        n: usize,
        from: Vector3<f64>,
        t: Vector3<f64>,
        state: &VehicleState,
    ) -> Option<Pass> {
        self.leg_along(t, Some(t - from), state);
        let c = self.corner(n, from, t)?;
        if let Some(path) = &mut self.path {
            if c.lead > 0.0 {
                // the turn begins the lead before the waypoint, on the leg's line
                let along = (t - from).normalize();
                path.set_target_along(t - along * c.lead, along);
            }
            path.exit_speed = c.speed;
        }
        // the vehicle may lag the turn's start by what it may at a lead of MAX_LEAD_SHARE
        let lagging = c.radius + (c.lead - MAX_LEAD_SHARE * c.radius).max(0.0);
        Some((lagging, t))
    }

    /// Begins the current item; true when it is done at once (DO items) and the next follows.
    fn begin_item(&mut self, state: &VehicleState, landed: bool) -> bool {
        let n = self.mission.current;
        let item = self.mission.items[n];
        let target = self.mission.targets.get(n).copied().flatten();
        let here = self.reference(state).0;
        let p = item.params;
        // checked at upload against the home of then; checked again against today's (a
        // landing's altitude is not flown: only where it is)
        let place = match item.command {
            cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_LOITER_UNLIM | cmd::NAV_TAKEOFF => {
                target
            }
            cmd::NAV_LAND => target.map(|t| Vector3::new(t.x, t.y, self.home_z(state))),
            _ => None,
        };
        if let Some(Err(e)) = place.map(|t| self.envelope_check(&t, state)) {
            self.say(format!("Mission item {n} refused: {e}"));
            self.brake_and_hold(state);
            return false;
        }
        match item.command {
            cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_LOITER_UNLIM => {
                let Some(t) = target else {
                    self.say(format!("Mission item {n} skipped: no position"));
                    self.next_item();
                    return true;
                };
                if landed {
                    let z = t.z.min(self.home_z(state) - self.config.takeoff_altitude);
                    self.leaving_ground = true;
                    self.hold_yaw = heading(state);
                    let top = Vector3::new(state.position.x, state.position.y, z);
                    let limits = self.auto_limits();
                    self.path = Some(Trajectory::new(
                        state.position,
                        Vector3::zeros(),
                        top,
                        limits,
                    ));
                    self.mission.phase = Phase::Climb;
                    self.say(format!("Mission: climbing before item {n}"));
                    return false;
                }
                if item.command == cmd::NAV_WAYPOINT && p[3].is_finite() {
                    self.hold_yaw = (p[3] as f64).to_radians();
                }
                self.mission.pass = match self.mission.begun.take() {
                    // the turn onto this leg began it
                    Some((k, pass)) if k == n => pass,
                    _ => self.waypoint_leg(n, here, t, state),
                };
                self.mission.phase = Phase::Travel;
            }
            cmd::NAV_TAKEOFF => {
                let z = target.map_or(here.z - self.config.takeoff_altitude, |t| t.z);
                if landed {
                    self.leaving_ground = true;
                    self.hold_yaw = heading(state);
                    self.path = Some(Trajectory::new(
                        state.position,
                        Vector3::zeros(),
                        Vector3::new(state.position.x, state.position.y, z),
                        self.auto_limits(),
                    ));
                } else {
                    self.leg_to(Vector3::new(here.x, here.y, z.min(here.z)), state);
                }
                self.mission.phase = Phase::Travel;
            }
            cmd::NAV_LAND => match target.filter(|_| item.x != 0 || item.y != 0) {
                Some(t) => {
                    self.leg_to(Vector3::new(t.x, t.y, here.z), state);
                    self.mission.phase = Phase::Travel;
                }
                None => self.begin_landing(state),
            },
            cmd::NAV_RETURN_TO_LAUNCH => {
                // PX4 hands over to RTL without a MISSION_ITEM_REACHED (MAVSDK counts on it)
                self.next_item();
                let _ = self.start_rtl(state);
                return false;
            }
            cmd::NAV_DELAY => {
                self.leg_to(here, state);
                self.mission.phase = Phase::Wait(p[0] as f64);
            }
            cmd::DO_CHANGE_SPEED => {
                let v = p[1] as f64;
                if v > 0.0 {
                    self.auto_speed = Some(v.min(self.config.max_horizontal_speed));
                } else if v == -2.0 {
                    self.auto_speed = None;
                }
                let limits = self.auto_limits();
                if let Some(path) = &mut self.path {
                    path.limits.horizontal_speed = limits.horizontal_speed;
                }
                self.item_reached();
                self.next_item();
                return true;
            }
            cmd::DO_JUMP => {
                let left = self.mission.jumps_left.get(n).copied().unwrap_or(0);
                let to = p[0] as usize;
                if (left > 0 || left == -1) && to < self.mission.items.len() {
                    if left > 0 {
                        self.mission.jumps_left[n] = left - 1;
                    }
                    self.mission.current = to;
                    self.mission.phase = Phase::Start;
                } else {
                    self.next_item();
                }
                return true;
            }
            cmd::DO_SET_HOME => {
                let at = if p[0] == 1.0 {
                    Some(state.position)
                } else {
                    target
                };
                if let (Some(local), Some(h)) = (at, self.home.zip(self.home_geo)) {
                    // the home's geographic point moves with its local one
                    let o = h.1.offset(&(local - h.0));
                    self.home = Some(local);
                    self.home_geo = Some(o);
                    self.say("Home set");
                }
                self.item_reached();
                self.next_item();
                return true;
            }
            c if cmd::payload(c) => {
                // no camera or gimbal: passed over, reached at once as in PX4
                self.item_reached();
                self.next_item();
                return true;
            }
            _ => {
                self.say(format!("Mission item {n} skipped: not supported"));
                self.next_item();
                return true;
            }
        }
        false
    }

    fn begin_landing(&mut self, state: &VehicleState) {
        let (position, _) = self.reference(state);
        self.path = None;
        self.hold_position = position;
        self.landed_for = 0.0;
        self.mission.phase = Phase::Landing;
        self.say("Mission: landing");
    }

    /// One step of AUTO.MISSION.
    pub(super) fn mission_step(
        &mut self,
        state: &VehicleState,
        landed: bool,
        dt: f64,
    ) -> Option<Setpoint> {
        for _ in 0..MAX_ITEMS_PER_STEP {
            if self.mission.current >= self.mission.items.len() {
                self.say("Mission finished");
                if landed {
                    self.set_mode(FlightMode::Hold);
                    return self.idle_on_ground(dt);
                }
                self.brake_and_hold(state);
                return Some(Setpoint::hold(self.hold_position, self.hold_yaw));
            }
            if self.mission.phase != Phase::Start {
                break;
            }
            let command = self.mission.items[self.mission.current].command;
            if landed && !(lifts_off(command) || instant(command)) {
                // on the ground (armed in AUTO.MISSION) with nothing to take off with
                return self.idle_on_ground(dt);
            }
            if !self.begin_item(state, landed) {
                match self.mode {
                    FlightMode::Mission => break,
                    // the mission handed over (NAV_RETURN_TO_LAUNCH)
                    FlightMode::ReturnToLaunch => return self.rtl_step(state, landed, dt),
                    // an item outside the envelope: holding
                    _ => return self.mode_setpoint(state, landed, dt),
                }
            }
        }
        if self.mission.phase == Phase::Start {
            // a DO_JUMP loop with nothing to fly: hold where it is
            self.say("Mission: jump loop without a position item, holding");
            self.brake_and_hold(state);
            return Some(Setpoint::hold(self.hold_position, self.hold_yaw));
        }
        if self.mission.phase == Phase::Landing {
            if landed && self.landed_for == 0.0 {
                self.item_reached();
                self.mission.current = self.mission.items.len();
            }
            return self.land_step(state, landed, dt);
        }
        if !landed {
            self.armed_idle_for = 0.0;
        }
        let Some(path) = &mut self.path else {
            self.mission.phase = Phase::Start;
            return Some(Setpoint::hold(self.hold_position, self.hold_yaw));
        };
        let s = path.step(dt);
        let target = path.target();
        let on_it = path.arrived();
        let sp = Setpoint {
            velocity: s.velocity,
            acceleration: s.acceleration,
            ..Setpoint::hold(s.position, self.hold_yaw)
        };
        self.hold_position = s.position;
        match self.mission.phase {
            Phase::Travel => {
                let item = self.mission.items[self.mission.current];
                let radius = acceptance_radius(&item);
                let waypoint = self.mission.pass.map_or(target, |p| p.1);
                let vehicle_in = |r: f64| (state.position - waypoint).norm() <= r;
                // flown through: the reference where its turn begins (within this step's
                // travel) at its corner speed, the vehicle within the acceptance radius
                let passed = match self.mission.pass {
                    Some((r, _))
                        if (s.position - target).norm()
                            <= s.velocity.norm() * dt + ARRIVAL_DISTANCE =>
                    {
                        if !vehicle_in(r) {
                            // the vehicle lags: the reference stops on the waypoint instead
                            self.mission.pass = None;
                            path.set_target(waypoint);
                        }
                        vehicle_in(r)
                    }
                    _ => false,
                };
                if let Some((w, nearest)) = self.mission.turn {
                    // turning: reached where the reference comes nearest the waypoint
                    let d = (s.position - w).norm();
                    if d > nearest {
                        self.mission.turn = None;
                        self.item_reached();
                        self.next_item();
                    } else {
                        self.mission.turn = Some((w, d));
                    }
                } else if passed {
                    // the turn begins: the next leg is flown from here on
                    let n = self.mission.current;
                    if let Some((next, to)) = self.next_waypoint(n) {
                        // on the line from this waypoint, which the turn brakes onto
                        let pass = self.waypoint_leg(next, waypoint, to, state);
                        self.mission.begun = Some((next, pass));
                    }
                    self.mission.turn = Some((waypoint, (s.position - waypoint).norm()));
                } else if on_it && vehicle_in(radius) {
                    match item.command {
                        cmd::NAV_LAND => self.begin_landing(state),
                        // PX4 never reports an unlimited loiter reached
                        cmd::NAV_LOITER_UNLIM => self.mission.phase = Phase::Wait(f64::INFINITY),
                        // reached once the hold time is over, as PX4's navigator reports it
                        cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME if item.params[0] > 0.0 => {
                            self.mission.phase = Phase::Wait(item.params[0] as f64);
                        }
                        _ => {
                            self.item_reached();
                            self.next_item();
                        }
                    }
                }
            }
            // up: the item itself begins now
            Phase::Climb
                if on_it && (state.position - target).norm() <= DEFAULT_ACCEPTANCE_RADIUS =>
            {
                self.mission.phase = Phase::Start;
            }
            Phase::Wait(left) => {
                let left = left - dt;
                if left <= 0.0 {
                    self.item_reached();
                    self.next_item();
                } else {
                    self.mission.phase = Phase::Wait(left);
                }
            }
            _ => {}
        }
        Some(sp)
    }
}

#[cfg(test)]
mod tests {
    use super::super::toy::{ready, Toy};
    use super::super::{LandedState, Request};
    use super::*;

    fn item(command: u16, north: f64, east: f64, up: f32, params: [f32; 4]) -> MissionItem {
        let g = GeoPoint::default().offset(&Vector3::new(north, east, 0.0));
        MissionItem {
            command,
            frame: frame::GLOBAL_RELATIVE_ALT_INT,
            params,
            x: (g.latitude * 1e7).round() as i32,
            y: (g.longitude * 1e7).round() as i32,
            z: up,
            autocontinue: true,
        }
    }

    fn wp(north: f64, east: f64) -> MissionItem {
        item(
            cmd::NAV_WAYPOINT,
            north,
            east,
            10.0,
            [0.0, 0.0, 0.0, f32::NAN],
        )
    }

    fn do_item(command: u16, params: [f32; 4]) -> MissionItem {
        MissionItem {
            command,
            frame: frame::MISSION,
            params,
            x: 0,
            y: 0,
            z: 0.0,
            autocontinue: true,
        }
    }

    fn reached(c: &mut Commander) -> Vec<u16> {
        std::mem::take(&mut c.mission.reached)
    }

    #[test]
    fn an_empty_or_finished_mission_is_refused() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        assert!(matches!(out, Outcome::Denied(_)));
        assert_eq!(c.messages.last().unwrap(), "Mission denied: no mission");
        c.set_mission(MissionKind::Mission, vec![wp(5.0, 0.0)], &toy.state);
        assert_eq!(c.mission_status().state, 2);
        assert_eq!(
            toy.handle(&mut c, Request::MissionStart { first: None }),
            Outcome::Accepted
        );
        toy.run(&mut c, 30.0, |c, _| c.mode != FlightMode::Mission);
        assert_eq!(c.mode, FlightMode::Hold);
        assert_eq!(reached(&mut c), vec![0]);
        assert_eq!(c.mission_status().state, 5);
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        assert!(matches!(out, Outcome::Denied(_)));
        assert_eq!(
            c.messages.last().unwrap(),
            "Mission denied: mission finished"
        );
        // from item 0 again: accepted
        assert_eq!(
            toy.handle(&mut c, Request::MissionStart { first: Some(0) }),
            Outcome::Accepted
        );
    }

    /// A line north with a turn of `degrees` at 20 m, on to 40 m further, flown: (the lowest
    /// speed of the vehicle until the turn's waypoint is reached, m/s; the worst distance from
    /// the two legs, m; the items reached).
    fn fly_a_turn(degrees: f64) -> (f64, f64, Vec<u16>) {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let (sin, cos) = degrees.to_radians().sin_cos();
        let bend = Vector3::new(20.0, 0.0, -10.0);
        let end = bend + Vector3::new(cos, sin, 0.0) * 40.0;
        c.set_mission(
            MissionKind::Mission,
            vec![wp(20.0, 0.0), wp(end.x, end.y)],
            &toy.state,
        );
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        let distance_to = |p: Vector3<f64>, a: Vector3<f64>, b: Vector3<f64>| {
            let d = (b - a).normalize();
            let t = (p - a).dot(&d).clamp(0.0, (b - a).norm());
            (p - a - d * t).norm()
        };
        let (mut slowest, mut worst) = (f64::INFINITY, 0.0f64);
        let start = Vector3::new(0.0, 0.0, -10.0);
        for _ in 0..(60.0 / super::super::toy::DT) as usize {
            toy.step(&mut c);
            let p = toy.state.position;
            worst = worst.max(distance_to(p, start, bend).min(distance_to(p, bend, end)));
            if c.mission.reached.is_empty() && p.x > 10.0 {
                slowest = slowest.min(toy.state.velocity.norm());
            }
            if c.mode != FlightMode::Mission {
                break;
            }
        }
        (slowest, worst, reached(&mut c))
    }

    #[test]
    fn a_shallow_turn_is_flown_through_at_px4_s_corner_speed_not_braked_to_a_walk() {
        // PX4's speed at a waypoint, sqrt(a/2 · r · tan(α/2)) with r 0.5 m, α = 180° − turn,
        // within the cruise speed; the reference's turn may cut the corner by half the 1 m
        // acceptance radius (its lead times the turn's sine), so a shallow turn, whose small
        // velocity across the next leg brakes over a long lead, is not slowed for it (before:
        // any turn of 0.001-45° passed at 0.9-1.0 m/s, as if it were a right angle)
        for (degrees, at_least) in [(1.0, 4.9), (5.0, 4.0), (10.0, 2.8), (30.0, 1.4)] {
            let (slowest, worst, items) = fly_a_turn(degrees);
            assert_eq!(items, vec![0, 1], "{degrees}°");
            assert!(slowest > at_least, "{degrees}°: {slowest} m/s");
            // the cut inside the corner, and the vehicle's lag behind the reference
            assert!(worst < 0.3, "{degrees}°: {worst} m off the legs");
        }
        // straight on: the cruise speed throughout
        let (slowest, _, items) = fly_a_turn(0.0);
        assert_eq!(items, vec![0, 1]);
        assert!(slowest > 4.99, "{slowest}");
    }

    #[test]
    fn a_square_is_flown_on_its_legs_with_each_corner_reached() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let corners = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)];
        let items: Vec<_> = corners.iter().map(|&(n, e)| wp(n, e)).collect();
        c.set_mission(MissionKind::Mission, items, &toy.state);
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        let mut worst: f64 = 0.0;
        let mut outside: f64 = 0.0;
        let mut top_speed: f64 = 0.0;
        let mut corner_speeds = vec![];
        let mut from = Vector3::new(0.0, 0.0, -10.0);
        let mut k = 0;
        let mut turning = false;
        for _ in 0..(120.0 / super::super::toy::DT) as usize {
            toy.step(&mut c);
            let p = toy.state.position;
            // distance from the leg's line (the square's sides)
            let to = Vector3::new(corners[k].0, corners[k].1, -10.0);
            let d = (to - from).normalize();
            let off = (p - from) - d * (p - from).dot(&d);
            worst = worst.max(off.norm());
            // how far outside the square
            // (of the square as uploaded: degE7 puts its far corner at 20.001 m north,
            // 19.997 m east)
            let far = c.mission.targets[1].unwrap();
            outside = outside.max((p.x - far.x).max(-p.x).max(p.y - far.y).max(-p.y));
            top_speed = top_speed.max(toy.state.velocity.norm());
            if c.mission.turn.is_some() && !turning {
                // the turn begins
                corner_speeds.push(toy.state.velocity.norm());
            }
            turning = c.mission.turn.is_some();
            if let Some(&seq) = c.mission.reached.last() {
                if seq as usize == k && k < 3 {
                    from = to;
                    k += 1;
                }
            }
            if c.mode != FlightMode::Mission {
                break;
            }
        }
        assert_eq!(reached(&mut c), vec![0, 1, 2, 3]);
        // degE7 holds 1.1 cm
        // flown through each corner at PX4's speed for a right angle, the 1 m acceptance radius
        // reckoned as 0.5 m: sqrt(3/2 · 0.5 · tan 45°) = 0.87 m/s (the later legs, begun at
        // their turns, a degree short of a right angle: 0.86), the turn begun 0.48 m before
        // the corner, where a jerk-limited brake (4 m/s³) of the old leg's 0.87 m/s ends on
        // the next leg's line; each corner reached where the reference comes nearest it, the
        // legs within 0.09 m of their lines (the turn's cut inside the corner, either side of
        // that), never outside the square by more than the step the turn begins in
        assert_eq!(corner_speeds.len(), 3);
        for v in &corner_speeds {
            assert!((v - 0.75f64.sqrt()).abs() < 0.02, "{corner_speeds:?}");
        }
        assert!(worst < 0.1, "cross-track {worst}");
        // outside by at most the travel of the step in which the turn begins (0.87 m/s × 4 ms)
        assert!(outside < 0.0035, "{outside} m outside the square");
        assert!(
            (top_speed - c.config.cruise_speed).abs() < 0.01,
            "{top_speed}"
        );
        assert!(toy.state.position.xy().norm() < 1e-3);
    }

    /// The 20 m square of the test above turned `degrees` about its first corner (home), flown:
    /// (worst cross-track from the leg's line, m; worst distance outside the square, m; the
    /// items reached).
    fn fly_turned_square(degrees: f64) -> (f64, f64, Vec<u16>) {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let (sin, cos) = degrees.to_radians().sin_cos();
        // the square's own axes (along its first side, along its last) in north/east
        let along = Vector3::new(cos, sin, 0.0);
        let across = Vector3::new(-sin, cos, 0.0);
        let corners: Vec<Vector3<f64>> = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)]
            .iter()
            .map(|&(a, b)| along * a + across * b + Vector3::new(0.0, 0.0, -10.0))
            .collect();
        let items: Vec<_> = corners.iter().map(|p| wp(p.x, p.y)).collect();
        c.set_mission(MissionKind::Mission, items, &toy.state);
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        let (mut worst, mut outside): (f64, f64) = (0.0, 0.0);
        let mut from = Vector3::new(0.0, 0.0, -10.0);
        let mut k = 0;
        for _ in 0..(120.0 / super::super::toy::DT) as usize {
            toy.step(&mut c);
            let p = toy.state.position;
            let d = (corners[k] - from).normalize();
            let off = (p - from) - d * (p - from).dot(&d);
            worst = worst.max(off.xy().norm());
            let (a, b) = (p.dot(&along), p.dot(&across));
            outside = outside.max((a - 20.0).max(-a).max(b - 20.0).max(-b));
            if let Some(&seq) = c.mission.reached.last() {
                if seq as usize == k && k < 3 {
                    from = corners[k];
                    k += 1;
                }
            }
            if c.mode != FlightMode::Mission {
                break;
            }
        }
        (worst, outside, reached(&mut c))
    }

    #[test]
    fn a_square_turned_off_north_is_flown_as_closely_as_the_square_along_it() {
        // the reference runs in each leg's frame, so the heading does not matter: 0.08-0.09 m
        // at every one (per north/east axis, as it was, 2.48 m at 30°, 0.77 m outside)
        for degrees in [0.0, 30.0, 45.0, 60.0, 135.0, 200.0] {
            let (worst, outside, reached) = fly_turned_square(degrees);
            assert_eq!(reached, vec![0, 1, 2, 3], "{degrees}°");
            assert!(worst < 0.1, "{degrees}°: cross-track {worst}");
            // degE7 moves the drawn corners by up to 5.5 mm, the turn's late step 3.5 mm
            assert!(
                outside < 0.009,
                "{degrees}°: {outside} m outside the square"
            );
        }
    }

    #[test]
    fn a_waypoint_is_reached_when_its_hold_time_is_over_as_px4_reports_it() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let hold = item(
            cmd::NAV_WAYPOINT,
            10.0,
            0.0,
            10.0,
            [2.0, 0.0, 0.0, f32::NAN],
        );
        let photo = do_item(2000, [0.0, 0.0, 1.0, f32::NAN]); // IMAGE_START_CAPTURE
        let items = vec![
            hold,
            photo,
            wp(10.0, 10.0),
            do_item(cmd::NAV_RETURN_TO_LAUNCH, [0.0; 4]),
        ];
        c.set_mission(MissionKind::Mission, items, &toy.state);
        toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        let corner = Vector3::new(10.0, 0.0, -10.0);
        let dt = super::super::toy::DT;
        let (mut t, mut arrived, mut reported) = (0.0, None, None);
        while t < 60.0 && c.mode == FlightMode::Mission {
            toy.step(&mut c);
            t += dt;
            // (degE7 holds 1.1 cm)
            let on_it = (toy.state.position - corner).norm() < 0.02;
            if arrived.is_none() && on_it && toy.state.velocity.norm() < 1e-3 {
                arrived = Some((t, toy.state.position));
            }
            if reported.is_none() && c.mission.reached.contains(&0) {
                reported = Some(t);
                // still holding where it arrived, nothing after it begun
                let at = arrived.expect("reported before arriving").1;
                assert!(
                    (toy.state.position - at).norm() < 1e-6,
                    "{}",
                    toy.state.position
                );
                assert_eq!(c.mission.reached, vec![0]);
            }
        }
        let arrived = arrived.map(|a| a.0);
        let (arrived, reported) = (arrived.unwrap(), reported.unwrap());
        assert!(
            (reported - arrived - 2.0).abs() <= 2.0 * dt,
            "arrived {arrived:.3} s, reported {reported:.3} s"
        );
        // the camera item passed over (reached at once); the return item hands over to RTL
        // without a report, as PX4's does
        assert_eq!(reached(&mut c), vec![0, 1, 2]);
        assert_eq!(c.mode, FlightMode::ReturnToLaunch);
    }

    #[test]
    fn hold_pauses_and_the_mission_resumes_where_it_paused() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        c.set_mission(
            MissionKind::Mission,
            vec![wp(30.0, 0.0), wp(30.0, 30.0)],
            &toy.state,
        );
        toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        toy.run(&mut c, 3.0, |_, _| false);
        toy.handle(&mut c, Request::Hold);
        assert_eq!(c.mission_status().state, 4);
        toy.run(&mut c, 10.0, |_, _| false);
        let paused = toy.state.position;
        assert!(paused.x > 5.0 && paused.x < 25.0, "{paused}");
        assert!(toy.state.velocity.norm() < 1e-6);
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        assert_eq!(c.messages.last().unwrap(), "Mission resumed at item 0");
        toy.run(&mut c, 60.0, |c, _| c.mode != FlightMode::Mission);
        assert_eq!(reached(&mut c), vec![0, 1]);
        assert!((toy.state.position - Vector3::new(30.0, 30.0, -10.0)).norm() < 1.0);
    }

    #[test]
    fn takeoff_jump_speed_delay_and_land_fly_as_their_items_say() {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        c.update_home(&toy.state, Some(GeoPoint::default()), true);
        let items = vec![
            item(cmd::NAV_TAKEOFF, 0.0, 0.0, 5.0, [0.0, 0.0, 0.0, f32::NAN]),
            do_item(cmd::DO_CHANGE_SPEED, [1.0, 2.0, -1.0, 0.0]),
            wp(10.0, 0.0),
            wp(0.0, 0.0),
            do_item(cmd::DO_JUMP, [2.0, 1.0, 0.0, 0.0]),
            do_item(cmd::NAV_DELAY, [2.0, -1.0, -1.0, -1.0]),
            item(cmd::NAV_LAND, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, f32::NAN]),
        ];
        c.set_mission(MissionKind::Mission, items, &toy.state);
        // disarmed: AUTO.MISSION waits for arming, then takes off
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        toy.handle(&mut c, Request::Arm { force: false });
        let mut top: f64 = 0.0;
        let mut height: f64 = 0.0;
        toy.run(&mut c, 200.0, |c, t| {
            top = top.max(t.state.velocity.xy().norm());
            height = height.max(-t.state.position.z);
            !c.armed
        });
        assert!(!c.armed, "{:?} {:?}", c.mode, c.mission.phase);
        // DO_CHANGE_SPEED is reached at once, DO_JUMP never, NAV_DELAY after its delay (PX4)
        assert_eq!(reached(&mut c), vec![0, 1, 2, 3, 2, 3, 5, 6]);
        assert!((top - 2.0).abs() < 0.01, "{top}");
        // the takeoff to 5 m, then the waypoints at 10 m (the climbing leg turns at 0.42 m/s,
        // 0.14 m before its waypoint: its climb braked jerk-limited onto the 10 m, not past it)
        assert!((height - 10.0).abs() < 0.02, "{height}");
        assert_eq!(c.landed_state(), LandedState::OnGround);
        assert_eq!(c.mission_status().state, 5);
        let _ = ready();
    }

    #[test]
    fn from_the_ground_a_mission_without_a_takeoff_climbs_first_as_px4_does() {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        c.update_home(&toy.state, Some(GeoPoint::default()), true);
        let items = vec![
            do_item(cmd::DO_CHANGE_SPEED, [1.0, 3.0, -1.0, 0.0]),
            wp(10.0, 0.0),
            wp(0.0, 0.0),
        ];
        c.set_mission(MissionKind::Mission, items, &toy.state);
        toy.handle(&mut c, Request::Arm { force: false });
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Accepted
        );
        let mut drift_low: f64 = 0.0;
        toy.run(&mut c, 60.0, |c, t| {
            if -t.state.position.z < 9.9 && c.mission.reached.len() < 2 {
                drift_low = drift_low.max(t.state.position.xy().norm());
            }
            c.mission.current >= 3
        });
        // straight up to the first waypoint's 10 m, then its leg; the climb is not reported
        assert!(drift_low < 1e-6, "moved {drift_low} m before reaching 10 m");
        assert_eq!(reached(&mut c), vec![0, 1, 2]);
        assert!(c
            .messages
            .iter()
            .any(|m| m == "Mission: climbing before item 1"));
        // a landing first is refused on the ground
        let mut c = Commander::default();
        let toy = Toy::on_ground();
        c.update_home(&toy.state, Some(GeoPoint::default()), true);
        let land = item(cmd::NAV_LAND, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, f32::NAN]);
        c.set_mission(MissionKind::Mission, vec![land], &toy.state);
        toy.handle(&mut c, Request::Arm { force: false });
        assert!(matches!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Mission)),
            Outcome::Denied(_)
        ));
    }

    #[test]
    fn the_return_goes_to_the_nearest_rally_point_when_nearer_than_home() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        c.mission.origin = Some(GeoPoint::default());
        let rally = vec![
            item(cmd::NAV_RALLY_POINT, 30.0, 0.0, 15.0, [0.0; 4]),
            item(cmd::NAV_RALLY_POINT, -40.0, 0.0, 15.0, [0.0; 4]),
        ];
        c.set_mission(MissionKind::Rally, rally, &toy.state);
        c.set_mission(MissionKind::Mission, vec![wp(25.0, 0.0)], &toy.state);
        toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        toy.run(&mut c, 30.0, |c, _| c.mode != FlightMode::Mission);
        assert_eq!(
            toy.handle(&mut c, Request::ReturnToLaunch),
            Outcome::Accepted
        );
        assert!(c
            .messages
            .iter()
            .any(|m| m.starts_with("Returning to rally point 0")));
        toy.run(&mut c, 200.0, |c, _| !c.armed);
        assert!(!c.armed);
        let p = toy.state.position;
        assert!((p.x - 30.0).abs() < 0.05 && p.y.abs() < 0.05, "{p}");
        // nearer home: home
        let mut c = Commander::default();
        let toy = Toy::flying_at(&mut c, 10.0);
        c.mission.origin = Some(GeoPoint::default());
        c.set_mission(
            MissionKind::Rally,
            vec![item(cmd::NAV_RALLY_POINT, 30.0, 0.0, 15.0, [0.0; 4])],
            &toy.state,
        );
        toy.handle(&mut c, Request::ReturnToLaunch);
        assert!(c
            .messages
            .iter()
            .any(|m| m.starts_with("Returning to launch")));
    }

    #[test]
    fn set_current_and_a_new_mission_while_flying() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        c.set_mission(
            MissionKind::Mission,
            vec![wp(10.0, 0.0), wp(0.0, 10.0)],
            &toy.state,
        );
        toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        assert_eq!(
            toy.handle(&mut c, Request::SetMissionCurrent { seq: 1 }),
            Outcome::Accepted
        );
        toy.run(&mut c, 30.0, |c, _| !c.mission.reached.is_empty());
        assert_eq!(reached(&mut c), vec![1]);
        assert!(matches!(
            toy.handle(&mut c, Request::SetMissionCurrent { seq: 2 }),
            Outcome::Denied(_)
        ));
        c.set_mission(MissionKind::Mission, vec![wp(0.0, 0.0)], &toy.state);
        assert_eq!(c.mode, FlightMode::Hold);
        assert_eq!(c.messages.last().unwrap(), "Mission changed: holding");
    }
}
