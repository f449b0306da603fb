//! KES_CMD_SIM_HOLD's hold of the simulation: the pure decision per sample (`SimHold`), and
//! the loop's side of it (answering the requests, running the held sample on release).

use std::time::Instant;

use mavlink::dialects::common::*;

use super::ControlLoop;
use crate::link::gcs::commands::{SimHoldRequest, HOLD_ON_DISARMED, HOLD_ON_MISSION_COMPLETE};
use crate::link::gcs::{Reply, ToLink};
use crate::link::hil::imu_from_hil_sensor;
use crate::link::transport::Transport;

/// KES_CMD_SIM_HOLD's hold of the simulation, decided per sample. The loop holds a sample by
/// not answering it: a lockstep plant waits for the answer, so simulated time stops there, and
/// whatever a ground station does meanwhile applies at exactly that sample. Pure: the samples'
/// stamps and the vehicle's state come in; `W` is who waits for a hold to be reached.
#[derive(Clone, Debug, PartialEq)]
pub struct SimHold<W> {
    /// Hold at the first sample stamped at or after this, µs.
    target: Option<u64>,
    /// Or at the first sample at which one of these (`HOLD_ON_*`) holds.
    events: u32,
    /// Held at the sample with this stamp (it is pending, unanswered).
    held_at: Option<u64>,
    /// The request last reached: a retransmission of it is answered, not held again.
    reached: Option<SimHoldRequest>,
    /// Who waits for the hold in progress (ACCEPTED when it is reached).
    waiters: Vec<W>,
    /// The first sample of a simulation is never held: the plant leaves its boot on its answer.
    started: bool,
}

impl<W> Default for SimHold<W> {
    fn default() -> Self {
        Self {
            target: None,
            events: 0,
            held_at: None,
            reached: None,
            waiters: Vec::new(),
            started: false,
        }
    }
}

/// Waiters of one hold kept at most (each retry of a hold in progress is owed its ACK).
const HOLD_WAITERS: usize = 8;

/// Why a hold is refused, said with its DENIED.
pub const HOLD_DENIED: &str =
    "Simulation hold denied: start the SITL with --start-held or --allow-sim-hold";
/// A flood of refused holds says so at most this often (each is counted and answered).
const HOLD_DENIED_SAID_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

/// What a KES_CMD_SIM_HOLD request was answered.
#[derive(Debug, PartialEq)]
pub struct HoldAnswer<W> {
    /// The ACK now: ACCEPTED (released, or held already), IN_PROGRESS (ACCEPTED follows when the
    /// hold is reached), DENIED (too many waiters).
    pub result: MavResult,
    /// Waiters of a hold this request replaced or released: answered CANCELLED.
    pub cancelled: Vec<W>,
    /// The held sample is to run now.
    pub resume: bool,
}

impl<W> SimHold<W> {
    /// The stamp of the held sample.
    pub fn held_at(&self) -> Option<u64> {
        self.held_at
    }

    /// --start-held: hold at the next sample (unless a request said otherwise already).
    pub fn hold_next(&mut self) {
        if self.target.is_none() && self.events == 0 {
            self.target = Some(0);
        }
    }

    pub fn request(&mut self, r: SimHoldRequest, retry: bool, who: W) -> HoldAnswer<W> {
        let mut answer = HoldAnswer {
            result: MavResult::MAV_RESULT_ACCEPTED,
            cancelled: Vec::new(),
            resume: false,
        };
        let SimHoldRequest::Hold { at_us, events } = r else {
            answer.cancelled = std::mem::take(&mut self.waiters);
            (self.target, self.events) = (None, 0);
            answer.resume = self.held_at.take().is_some();
            return answer;
        };
        if retry && self.reached == Some(r) {
            // its hold was reached (and may have been released since): not a second one
            return answer;
        }
        match self.held_at {
            // held there already
            Some(p) if at_us <= p => return answer,
            Some(_) => {
                self.held_at = None;
                answer.resume = true;
            }
            None => {}
        }
        if retry && self.target == Some(at_us) && self.events == events {
            // a retransmission while the hold is in progress
            if self.waiters.len() >= HOLD_WAITERS {
                answer.result = MavResult::MAV_RESULT_DENIED;
                return answer;
            }
        } else {
            answer.cancelled = std::mem::take(&mut self.waiters);
            (self.target, self.events) = (Some(at_us), events);
        }
        self.waiters.push(who);
        answer.result = MavResult::MAV_RESULT_IN_PROGRESS;
        answer
    }

    /// A new sample stamped `t_us`, with the vehicle as the last step left it: Some(the waiters
    /// to answer ACCEPTED) when the loop is to hold it.
    pub fn hold_here(
        &mut self,
        t_us: u64,
        disarmed: bool,
        mission_complete: bool,
    ) -> Option<Vec<W>> {
        if !std::mem::replace(&mut self.started, true) || self.held_at.is_some() {
            return None;
        }
        let due = self.target.is_some_and(|t| t_us >= t)
            || self.events & HOLD_ON_DISARMED != 0 && disarmed
            || self.events & HOLD_ON_MISSION_COMPLETE != 0 && mission_complete;
        if !due {
            return None;
        }
        self.held_at = Some(t_us);
        self.reached = self.target.map(|at_us| SimHoldRequest::Hold {
            at_us,
            events: self.events,
        });
        (self.target, self.events) = (None, 0);
        Some(std::mem::take(&mut self.waiters))
    }

    /// A new simulation: the held sample is void, and a hold in progress is cancelled (its
    /// time is the old simulation's); returns its waiters.
    pub fn restarted(&mut self) -> Vec<W> {
        let waiters = std::mem::take(&mut self.waiters);
        *self = Self::default();
        waiters
    }
}

impl<T: Transport> ControlLoop<T> {
    /// A KES_CMD_SIM_HOLD answer; `at_us` the held sample's stamp (result_param2, in ms).
    pub(super) fn hold_ack(&mut self, reply: Reply, result: MavResult, at_us: Option<u64>) {
        let result_param2 = at_us.map_or(0, |t| (t / 1000).min(i32::MAX as u64) as i32);
        self.send_to_links(ToLink::Ack {
            reply,
            result,
            result_param2,
        });
    }

    pub(super) fn on_sim_hold(&mut self, request: SimHoldRequest, retry: bool, reply: Reply) {
        if !self.may_hold {
            self.counters.holds_denied += 1;
            let now = Instant::now();
            if self
                .hold_denied_said
                .is_none_or(|t| now.saturating_duration_since(t) >= HOLD_DENIED_SAID_EVERY)
            {
                self.hold_denied_said = Some(now);
                self.say(HOLD_DENIED.into());
            }
            self.hold_ack(reply, MavResult::MAV_RESULT_DENIED, None);
            return;
        }
        if request == SimHoldRequest::Release {
            // a release before the first sample cancels --start-held too
            self.start_held = false;
        }
        let answer = self.hold.request(request, retry, reply);
        for r in answer.cancelled {
            self.hold_ack(r, MavResult::MAV_RESULT_CANCELLED, None);
        }
        let at = self.hold.held_at();
        self.hold_ack(reply, answer.result, at);
        if answer.resume {
            log::info!("[{:9.3} s] simulation released", self.sim_s());
        }
    }

    /// Runs the held sample once the hold is released, then what the plant sent after it.
    pub(super) fn resume_if_released(&mut self) {
        if self.hold.held_at().is_some() {
            return;
        }
        let Some(s) = self.held.take() else {
            return;
        };
        // the plant waited on us: its silence was ours
        self.last_sensor_wall = Some(Instant::now());
        if let Some(imu) = imu_from_hil_sensor(&s) {
            self.step(&s, &imu);
        }
        for m in std::mem::take(&mut self.deferred) {
            self.on_plant_message(m);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autopilot::Autopilot;
    use crate::link::gcs::ToControl;
    use crate::link::telemetry::Snapshot;
    use crate::scheduler::test_plant::{answered, sample, Recorder};
    use crate::scheduler::LoopLinks;
    use tokio::sync::watch;

    const ACCEPTED: MavResult = MavResult::MAV_RESULT_ACCEPTED;
    const IN_PROGRESS: MavResult = MavResult::MAV_RESULT_IN_PROGRESS;

    /// A control loop of the default vehicle on a recording plant, with one link's channels.
    fn control_loop() -> (
        ControlLoop<Recorder>,
        std::sync::mpsc::SyncSender<ToControl>,
        tokio::sync::mpsc::UnboundedReceiver<ToLink>,
        watch::Receiver<Snapshot>,
    ) {
        let (to_control, from_links) = std::sync::mpsc::sync_channel(16);
        let (to_link, replies) = tokio::sync::mpsc::unbounded_channel();
        let (telemetry, snapshots) = watch::channel(Snapshot::default());
        let links = LoopLinks {
            from_links,
            to_links: vec![to_link],
            telemetry,
        };
        let vehicle = crate::model::Vehicle::draganflyer();
        let ap = Autopilot::new(vehicle, crate::params::Params::default(), 0.004).unwrap();
        let plant = "127.0.0.1:4560".parse().unwrap();
        let l = ControlLoop::new(ap, Recorder::default(), plant, 1, links, 0.004);
        (l, to_control, replies, snapshots)
    }

    /// Where a ground station's KES_CMD_SIM_HOLD is answered.
    fn hold_reply() -> Reply {
        Reply {
            link: 0,
            addr: "127.0.0.1:40000".parse().unwrap(),
            command: crate::link::gcs::commands::KES_CMD_SIM_HOLD,
            system_id: 255,
            component_id: 190,
            token: 0,
        }
    }

    fn at(ms: u64) -> SimHoldRequest {
        SimHoldRequest::Hold {
            at_us: ms * 1000,
            events: 0,
        }
    }

    #[test]
    fn a_hold_is_reached_at_the_first_sample_at_or_after_its_time_and_released() {
        let mut h = SimHold::<u32>::default();
        // asked before the first sample, which is answered all the same (the plant's boot)
        let a = h.request(at(0), false, 1);
        assert_eq!((a.result, a.resume), (IN_PROGRESS, false));
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.hold_here(8000, true, false), Some(vec![1]));
        assert_eq!(h.held_at(), Some(8000));
        // held there: a hold at an earlier time is held already
        let a = h.request(at(5), false, 2);
        assert_eq!((a.result, a.resume), (ACCEPTED, false));
        // further: the held sample runs, the next hold is in progress
        let a = h.request(at(20), false, 3);
        assert_eq!((a.result, a.resume), (IN_PROGRESS, true));
        assert_eq!(h.held_at(), None);
        for t in [8000, 12000, 16000] {
            assert_eq!(h.hold_here(t, true, false), None);
        }
        assert_eq!(h.hold_here(20000, true, false), Some(vec![3]));
        // a time already past: the next sample
        let a = h.request(SimHoldRequest::Release, false, 4);
        assert_eq!((a.result, a.resume), (ACCEPTED, true));
        assert_eq!(h.hold_here(20000, true, false), None);
        assert_eq!(h.request(at(10), false, 5).result, IN_PROGRESS);
        assert_eq!(h.hold_here(24000, true, false), Some(vec![5]));
        // released, runs free
        assert!(h.request(SimHoldRequest::Release, false, 6).resume);
        for t in (28..1000).step_by(4) {
            assert_eq!(h.hold_here(t * 1000, true, false), None);
        }
    }

    #[test]
    fn a_retry_joins_or_is_answered_and_never_holds_twice() {
        let mut h = SimHold::<u32>::default();
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.request(at(100), false, 1).result, IN_PROGRESS);
        // a retransmission while in progress waits too; another request replaces it
        assert_eq!(h.request(at(100), true, 2).result, IN_PROGRESS);
        assert_eq!(h.hold_here(100_000, true, false), Some(vec![1, 2]));
        let a = h.request(SimHoldRequest::Release, false, 3);
        assert!(a.resume && a.cancelled.is_empty());
        // a late retry of the hold reached and released: answered, not held again
        let a = h.request(at(100), true, 4);
        assert_eq!((a.result, a.resume), (ACCEPTED, false));
        assert_eq!(h.hold_here(104_000, true, false), None);
        // a first transmission of the same is a new hold (at the next sample)
        assert_eq!(h.request(at(100), false, 5).result, IN_PROGRESS);
        let a = h.request(at(200), false, 6);
        assert_eq!((a.result, a.cancelled), (IN_PROGRESS, vec![5]));
        let a = h.request(SimHoldRequest::Release, false, 7);
        assert_eq!((a.cancelled, a.resume), (vec![6], false));
        assert_eq!(h.hold_here(108_000, true, false), None);
    }

    #[test]
    fn a_hold_on_disarming_or_the_mission_s_end_comes_at_the_next_sample() {
        let mut h = SimHold::<u32>::default();
        assert_eq!(h.hold_here(4000, true, false), None);
        let on_disarm = SimHoldRequest::Hold {
            at_us: u64::MAX,
            events: HOLD_ON_DISARMED,
        };
        assert_eq!(h.request(on_disarm, false, 1).result, IN_PROGRESS);
        assert_eq!(h.hold_here(8000, false, true), None);
        assert_eq!(h.hold_here(12000, true, false), Some(vec![1]));
        // its retry, held: answered; a time limit before the event holds at the time
        assert_eq!(h.request(on_disarm, true, 2).result, ACCEPTED);
        assert_eq!(h.held_at(), Some(12000));
        let either = SimHoldRequest::Hold {
            at_us: 40_000,
            events: HOLD_ON_MISSION_COMPLETE,
        };
        assert!(h.request(either, false, 3).resume);
        assert_eq!(h.hold_here(16000, true, false), None);
        assert_eq!(h.hold_here(40000, true, false), Some(vec![3]));
        // held at its time already; further on, the mission's end comes first
        assert_eq!(h.request(either, false, 4).result, ACCEPTED);
        let later = SimHoldRequest::Hold {
            at_us: 80_000,
            events: HOLD_ON_MISSION_COMPLETE,
        };
        assert!(h.request(later, false, 5).resume);
        assert_eq!(h.hold_here(44000, true, true), Some(vec![5]));
        // --start-held: the first sample of a new simulation runs, the next is held
        assert_eq!(h.restarted(), Vec::<u32>::new());
        h.hold_next();
        assert_eq!(h.hold_here(4000, true, false), None);
        assert_eq!(h.hold_here(8000, true, false), Some(vec![]));
    }

    /// The ACKs the loop sent the links: (result, result_param2).
    fn hold_acks(
        replies: &mut tokio::sync::mpsc::UnboundedReceiver<ToLink>,
    ) -> Vec<(MavResult, i32)> {
        std::iter::from_fn(|| replies.try_recv().ok())
            .filter_map(|m| match m {
                ToLink::Ack {
                    result,
                    result_param2,
                    ..
                } => Some((result, result_param2)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_held_sample_waits_unanswered_with_what_came_after_it_and_runs_on_release() {
        let (mut l, to_control, mut replies, snapshots) = control_loop();
        l.start_held = true;
        l.may_hold = true;
        let reply = hold_reply();
        let hold = |request| ToControl::SimHold {
            request,
            retry: false,
            reply,
        };
        // --start-held: the first sample is answered (the plant's boot ends), the second held
        l.on_plant_message(sample(4000));
        assert_eq!(answered(&mut l), vec![4000]);
        l.on_plant_message(sample(8000));
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        assert_eq!(snapshots.borrow().time_us, 8000);
        // its resend is not answered; the GPS after it and a newer sample wait, each once
        let gps = MavMessage::HIL_GPS(HIL_GPS_DATA {
            time_usec: 8000,
            fix_type: 3,
            ..HIL_GPS_DATA::default()
        });
        for m in [sample(8000), gps.clone(), gps, sample(12000)] {
            l.on_plant_message(m);
        }
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        let c = &l.counters;
        assert_eq!(
            (
                c.held_resends,
                c.deferred,
                c.deferred_dropped,
                c.gps_messages
            ),
            (1, 2, 1, 0)
        );
        // on to 20 ms: the held sample runs, then what came after it, in order
        to_control
            .send(hold(SimHoldRequest::Hold {
                at_us: 20_000,
                events: 0,
            }))
            .unwrap();
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), vec![8000, 12000]);
        assert_eq!(l.counters.gps_messages, 1);
        l.on_plant_message(sample(16000));
        l.on_plant_message(sample(20000));
        assert_eq!(answered(&mut l), vec![16000]);
        use MavResult::*;
        assert_eq!(
            hold_acks(&mut replies),
            vec![(MAV_RESULT_IN_PROGRESS, 0), (MAV_RESULT_ACCEPTED, 20)]
        );
        // a parameter set while held shows at once; a release runs the held sample
        to_control
            .send(ToControl::SetParam {
                name: "MPC_XY_CRUISE".into(),
                value: 7.0,
                from: None,
            })
            .unwrap();
        l.handle_link_requests();
        assert_eq!(l.autopilot.params.get("MPC_XY_CRUISE"), 7.0);
        assert_eq!(answered(&mut l), Vec::<u64>::new());
        to_control.send(hold(SimHoldRequest::Release)).unwrap();
        l.handle_link_requests();
        l.resume_if_released();
        assert_eq!(answered(&mut l), vec![20000]);
        assert_eq!(hold_acks(&mut replies), vec![(MAV_RESULT_ACCEPTED, 0)]);
        for t in [24000, 28000] {
            l.on_plant_message(sample(t));
        }
        assert_eq!(answered(&mut l), vec![24000, 28000]);
        assert_eq!(l.counters.holds, 2);
    }

    #[test]
    fn a_hold_is_denied_with_its_reason_unless_the_simulation_may_be_held() {
        let (mut l, _to_control, mut replies, _snapshots) = control_loop();
        let reply = hold_reply();
        l.on_plant_message(sample(4000));
        for _ in 0..3 {
            l.on_sim_hold(at(0), false, reply);
        }
        // the simulation runs on: the next samples are answered
        l.on_plant_message(sample(8000));
        l.on_plant_message(sample(12000));
        assert_eq!(answered(&mut l), vec![4000, 8000, 12000]);
        let out: Vec<ToLink> = std::iter::from_fn(|| replies.try_recv().ok()).collect();
        let denied = out
            .iter()
            .filter(|m| {
                matches!(m, ToLink::Ack { result, .. } if *result == MavResult::MAV_RESULT_DENIED)
            })
            .count();
        let said = out
            .iter()
            .filter(|m| matches!(m, ToLink::StatusText { text, .. } if text == HOLD_DENIED))
            .count();
        assert_eq!((denied, said), (3, 1), "{out:?}");
        assert_eq!((l.counters.holds, l.counters.holds_denied), (0, 3));
    }
}
