//! The loops: the wait for a peer, the boot on the running clock (the vehicle held), then
//! lockstep (a sample, its answer, one period) or free-running, paced to the wall clock or not.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kestrel::link::transport::Transport;

use super::config::{Speed, TransportKind};
use super::controls::ControlsVerdict;
use super::report::console;
use super::session::HilSession;

/// At most this many datagrams already queued are taken in one go, so that a flood on the
/// HIL port cannot hold the plant's clock (the rest wait for the next period).
const MAX_QUEUED_TAKEN: usize = 256;

impl<T: Transport> HilSession<T> {
    /// Wall-clock instant at which simulated time `t_us` is due in lockstep or free-running, or
    /// None when unpaced.
    fn due_at(&self, t_us: u64) -> Option<Instant> {
        match (self.config.speed, self.pace_origin) {
            (Speed::Factor(f), Some((start, origin))) => {
                Some(start + Duration::from_secs_f64(t_us.saturating_sub(origin) as f64 * 1e-6 / f))
            }
            _ => None,
        }
    }

    /// Sleeps until `due` (None: unpaced, no sleep).
    fn sleep_until(&self, due: Option<Instant>) {
        if let Some(due) = due {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }

    /// Takes what arrives until `until`; returns the first actuator message's verdict, if any.
    fn receive_until(&mut self, until: Instant) -> Option<ControlsVerdict> {
        loop {
            let now = Instant::now();
            if now >= until {
                return None;
            }
            if let Some((from, batch)) = self.transport.recv(until - now) {
                self.handle(from, batch);
                if let Some(&(_, v)) = self.actuators.first() {
                    return Some(v);
                }
            }
        }
    }

    /// Takes what already arrived, without waiting; returns the first actuator message's
    /// verdict, if any.
    fn take_queued(&mut self) -> Option<ControlsVerdict> {
        let mut first = None;
        for _ in 0..MAX_QUEUED_TAKEN {
            let Some((from, batch)) = self.transport.recv(Duration::ZERO) else {
                break;
            };
            self.handle(from, batch);
            if let Some(&(_, v)) = self.actuators.first() {
                first = first.or(Some(v));
            }
        }
        first
    }

    /// Holds the vehicle for one more boot period, logs it and sends its sample.
    fn boot_sample(&mut self) {
        self.sim.hold();
        self.log_truth();
        self.prepare_sample();
        self.send_pending();
        self.counters.boot_samples += 1;
    }

    /// Unpaced: the first sample waits for its answer up to `first_answer_wait`; returns the
    /// answer, or None to boot on the running clock. It is not resent: a client that took it
    /// without answering (a script, PX4 booting) gets the running clock's next sample after
    /// the wait, as it would have got it before.
    fn wait_first_answer(&mut self, stop: &AtomicBool) -> Option<ControlsVerdict> {
        self.boot_sample();
        let give_up = Instant::now() + self.config.first_answer_wait;
        while Instant::now() < give_up && !stop.load(Ordering::Relaxed) {
            // in slices, so that a stop is seen
            let slice = (Instant::now() + Duration::from_millis(100)).min(give_up);
            if let Some(v) = self.receive_until(slice) {
                return Some(v);
            }
        }
        None
    }

    /// Runs until `stop` is set or the duration has passed.
    pub fn run(&mut self, stop: &AtomicBool) {
        // nobody to talk to: nothing is sent and the clock stands at 0 (unless the peer was
        // given: then the plant speaks first)
        let mut first = None;
        while self.peer.is_none() {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            if let Some((from, batch)) = self.transport.recv(Duration::from_millis(100)) {
                self.handle(from, batch);
                first = self.actuators.first().map(|a| a.1);
            }
        }
        // what the peer sent with its first message (PX4, Kestrel: their truth requests right
        // after it) is taken before the first sample, so that it is the same on every run
        first = first.or(self.take_queued());
        self.wall_started = Some(Instant::now());
        // unpaced, an autopilot that answers at once (Kestrel) has its first sample wait for
        // it: the boot is that one sample on every run, and the start takes no wall time
        if first.is_none() && self.config.speed == Speed::Max {
            first = self.wait_first_answer(stop);
            if first.is_none() && !self.finished(stop) {
                console(format_args!(
                    "no answer to the first sample within {:.1} s: the clock runs at real time until the autopilot's first answer",
                    self.config.first_answer_wait.as_secs_f64()
                ));
            }
        }
        // the boot: the clock runs at real-time pace (times the speed factor; "max" boots at
        // real time, as there is nobody to keep pace with yet) with the vehicle held, until the
        // peer's first actuator message
        let boot_speed = match self.config.speed {
            Speed::Factor(f) => f,
            Speed::Max => 1.0,
        };
        let boot_start = Instant::now();
        let boot_origin = self.sim.time_us();
        while first.is_none() {
            if self.finished(stop) {
                self.flush_truth_log();
                return;
            }
            self.boot_sample();
            let elapsed = (self.sim.time_us() - boot_origin) as f64 * 1e-6 / boot_speed;
            first = self.receive_until(boot_start + Duration::from_secs_f64(elapsed));
        }
        let first = first.unwrap_or(ControlsVerdict::Refused);
        self.lockstep_started = true;
        self.lockstep_from_us = Some(self.sim.time_us());
        console(format_args!(
            "first answer at {:.3} s of simulated time: {}",
            self.sim.time_us() as f64 * 1e-6,
            if self.config.lockstep {
                "lockstep from here"
            } else {
                "free-running from here"
            }
        ));
        self.pace_origin = Some((Instant::now(), self.sim.time_us()));
        if self.config.lockstep {
            self.run_lockstep(first, stop);
        } else {
            self.run_free(first, stop);
        }
        self.flush_truth_log();
    }

    fn run_lockstep(&mut self, first: ControlsVerdict, stop: &AtomicBool) {
        let mut answer = Some(first);
        let mut sent_at: Option<Instant> = None;
        // the transport's drops before the last send: over shared memory a sample is lost only
        // when it is dropped (a full ring), and only then resent
        let mut drops_before_send = 0;
        let mut last_answer: Option<Instant> = None;
        // paced, over a transport that stamps arrivals (shared memory; UDP with the kernel's
        // SO_TIMESTAMPNS), the plant wakes once per period: it sleeps to the next sample's time
        // and takes the answer that came meanwhile (each wake-up costs tens of µs of a core on
        // a VM); elsewhere (TCP, or unpaced) it wakes on the answer, whose arrival time its own
        // clock then gives
        let one_wake =
            matches!(self.config.speed, Speed::Factor(_)) && self.transport.stamp_arrivals();
        while !self.finished(stop) {
            if let Some(verdict) = answer.take() {
                let arrived = self.transport.last_arrival().unwrap_or_else(Instant::now);
                if let Some(t) = sent_at.take() {
                    self.answer_latency
                        .record(arrived.saturating_duration_since(t));
                }
                if let Some(t) = last_answer.replace(arrived) {
                    self.answer_period
                        .record(arrived.saturating_duration_since(t));
                }
                self.counters.lockstep_answers += 1;
                self.step(verdict);
                self.sleep_until(self.due_at(self.sim.time_us()));
                // before the send: the answer may come before the sample's last frame is out
                sent_at = Some(Instant::now());
                drops_before_send = self.transport.dropped_datagrams();
                self.send_pending();
            }
            let pending_t = self.sim.time_us();
            if one_wake && answer.is_none() {
                self.sleep_until(self.due_at(pending_t + self.sim.period_us()));
            }
            let deadline = Instant::now() + self.config.resend_after;
            while answer.is_none() && !stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                if now >= deadline {
                    // a datagram may have been lost over UDP, and over shared memory when the
                    // transport dropped or refused one since the send; over TCP nothing is, and a
                    // duplicate would only be refused (PX4's vehicle_imu rejects a repeated stamp)
                    let dropped = self.transport.dropped_datagrams() != drops_before_send;
                    if self.config.transport == TransportKind::Udp
                        || (self.config.transport == TransportKind::Shm && dropped)
                    {
                        self.counters.resent_samples += 1;
                        drops_before_send = self.transport.dropped_datagrams();
                        self.send_pending();
                    }
                    break;
                }
                let wait = (deadline - now).min(Duration::from_millis(100));
                if let Some((from, batch)) = self.transport.recv(wait) {
                    self.handle(from, batch);
                    for i in 0..self.actuators.len() {
                        let (t, verdict) = self.actuators[i];
                        // PX4 stamps its answer with the sample's time; 0 means unstamped
                        if (t == pending_t || t == 0) && answer.is_none() {
                            answer = Some(verdict);
                        } else {
                            self.counters.stale_actuators += 1;
                        }
                    }
                }
            }
        }
    }

    fn run_free(&mut self, first: ControlsVerdict, stop: &AtomicBool) {
        let mut latest = first;
        let mut fresh = true;
        while !self.finished(stop) {
            if !fresh {
                self.counters.missed_periods += 1;
            }
            fresh = false;
            self.step(latest);
            self.send_pending();
            let sent_t = self.sim.time_us();
            let due = self
                .due_at(sent_t + self.sim.period_us())
                .unwrap_or_else(Instant::now);
            // until the next period is due; unpaced (`--speed max`), at least what already came,
            // but no more than MAX_QUEUED_TAKEN past due: a flood must not stop the clock
            let mut past_due = 0;
            loop {
                let left = due.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    past_due += 1;
                    if past_due > MAX_QUEUED_TAKEN {
                        break;
                    }
                }
                let Some((from, batch)) = self.transport.recv(left) else {
                    break;
                };
                self.handle(from, batch);
                for i in 0..self.actuators.len() {
                    let (t, verdict) = self.actuators[i];
                    if t != 0 && t < sent_t {
                        self.counters.late_actuators += 1;
                    }
                    latest = verdict;
                    fresh = true;
                }
            }
        }
    }
}
