//! The parameter microservice, the link's side: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and
//! PARAM_SET for this system (checked by `params` before the control loop applies a set),
//! PREFLIGHT_STORAGE's read, write and reset of the parameter file, and each accepted change
//! saved, answered to its sender at once and told the other peers coalesced (`param_fanout`).

use std::net::SocketAddr;
use std::time::Instant;

use mavlink::dialects::common::*;

use super::commands::Storage;
use super::params;
use super::statustext::Cause;
use super::{GcsLink, Reply, ToControl};
use crate::params::Params;

impl GcsLink {
    pub(super) fn on_param_request_list(
        &mut self,
        from: SocketAddr,
        p: &PARAM_REQUEST_LIST_DATA,
        now: Instant,
    ) {
        if !self.for_us(p.target_system, p.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        for i in 0..Params::count() {
            if let Some(m) = params::param_value(&self.params, i) {
                self.send_to(from, &m, now);
            }
        }
    }

    pub(super) fn on_param_request_read(
        &mut self,
        from: SocketAddr,
        p: &PARAM_REQUEST_READ_DATA,
        now: Instant,
    ) {
        if !self.for_us(p.target_system, p.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        let index = if p.param_index >= 0 {
            Some(p.param_index as usize)
        } else {
            Params::index_of(&params::param_name(&p.param_id))
        };
        match index.and_then(|i| params::param_value(&self.params, i)) {
            Some(m) => self.send_to(from, &m, now),
            None => self.counters.refused_params += 1,
        }
    }

    pub(super) fn on_param_set(&mut self, from: SocketAddr, p: &PARAM_SET_DATA, now: Instant) {
        if !self.for_us(p.target_system, p.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        self.handle_param_set(from, p, now);
    }

    /// PREFLIGHT_STORAGE: the result now, or None when the control loop answers.
    pub(super) fn storage(&mut self, op: Storage, reply: Reply, now: Instant) -> Option<MavResult> {
        if self.snapshot.armed {
            self.status_text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Parameter storage refused while armed",
                Cause::Link,
                now,
            );
            return Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        let persist = self.persist.clone();
        let target = match (op, &persist) {
            (Storage::ResetToDefaults, _) => {
                // the system id stays: it names this instance (and applies at the next start)
                let mut d = Params::default();
                let _ = d.set("MAV_SYS_ID", self.params.get("MAV_SYS_ID"));
                d
            }
            (_, None) => {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "No parameter file: start kestrel with --params FILE",
                    Cause::Link,
                    now,
                );
                return Some(MavResult::MAV_RESULT_DENIED);
            }
            (Storage::Write, Some(p)) => {
                let p = p.lock().unwrap_or_else(|e| e.into_inner());
                return Some(match p.saved.save(&p.path) {
                    Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                    Err(e) => {
                        let text = format!("Parameters not saved: {e}");
                        log::error!("{text} ({})", p.path.display());
                        drop(p);
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &text,
                            Cause::Link,
                            now,
                        );
                        MavResult::MAV_RESULT_FAILED
                    }
                });
            }
            (Storage::Read, Some(p)) => {
                let path = p.lock().unwrap_or_else(|e| e.into_inner()).path.clone();
                let loaded = if path.exists() {
                    Params::load(&path)
                } else {
                    Ok(Params::default())
                };
                match loaded {
                    Ok(l) => l,
                    Err(e) => {
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Parameters not read: {e}"),
                            Cause::Link,
                            now,
                        );
                        return Some(MavResult::MAV_RESULT_FAILED);
                    }
                }
            }
        };
        let values = params::changes(&self.params, &target);
        if values.is_empty() {
            return Some(MavResult::MAV_RESULT_ACCEPTED);
        }
        match self.forward(ToControl::SetParams { values, reply }) {
            Ok(()) => None,
            Err(()) => {
                self.counters.busy += 1;
                Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
            }
        }
    }

    fn handle_param_set(&mut self, from: SocketAddr, p: &PARAM_SET_DATA, now: Instant) {
        match params::check_set(&self.params, p) {
            Ok((index, name, value)) => {
                // the control loop applies it and answers the PARAM_VALUE it then holds
                let answer = Some((self.index, from));
                let set = ToControl::SetParam {
                    name,
                    value,
                    from: answer,
                };
                if self.forward(set).is_err() {
                    self.counters.busy += 1;
                    if let Some(m) = params::param_value(&self.params, index) {
                        self.send_to(from, &m, now);
                    }
                }
            }
            Err(params::SetRefused::Unknown(name)) => {
                self.counters.refused_params += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("PARAM_SET: unknown parameter {name}"),
                    Cause::UnknownParam,
                    now,
                );
            }
            Err(params::SetRefused::Refused { index, why }) => {
                self.counters.refused_params += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &why,
                    Cause::RefusedParam,
                    now,
                );
                // nothing changed: the sender hears the value kept, no one else
                if let Some(m) = params::param_value(&self.params, index) {
                    self.send_to(from, &m, now);
                }
            }
        }
    }

    /// A parameter the control loop changed (or kept, refusing a set): held, saved if this link
    /// saves, answered at once to the peer that set it if it is ours, and, if it changed, told
    /// everyone coalesced: a flood of sets cannot multiply into every peer's stream.
    pub(super) fn on_param_value(
        &mut self,
        index: usize,
        value: f32,
        to: Option<(usize, SocketAddr)>,
        now: Instant,
    ) {
        let Some(def) = Params::def(index) else {
            return;
        };
        let changed = self.params.get_index(index) != Some(value);
        let _ = self.params.set(def.name, value);
        if self.saves_params {
            self.save_param(index, value, now);
        }
        if let Some((_, addr)) = to.filter(|(link, _)| *link == self.index) {
            if let Some(m) = params::param_value(&self.params, index) {
                self.send_to(addr, &m, now);
            }
        }
        if changed {
            self.param_fanout.changed(index, now);
            self.fan_out_params(now);
        }
    }

    /// The changed parameters due to all peers now (`param_fanout` says which): the link's
    /// tick calls this when [`ParamFanout::due_at`](super::param_fanout::ParamFanout::due_at).
    pub(super) fn fan_out_params(&mut self, now: Instant) {
        for index in self.param_fanout.take_due(now) {
            if let Some(m) = params::param_value(&self.params, index) {
                self.broadcast_budgeted(&m, now);
            }
        }
    }

    fn save_param(&mut self, index: usize, value: f32, now: Instant) {
        let Some(persist) = self.persist.clone() else {
            return;
        };
        let Some(def) = Params::def(index) else {
            return;
        };
        let mut p = persist.lock().unwrap_or_else(|e| e.into_inner());
        if p.saved.get_index(index) == Some(value) {
            return;
        }
        let _ = p.saved.set(def.name, value);
        if let Err(e) = p.saved.save(&p.path) {
            let text = format!("Parameters not saved: {e}");
            log::error!("{text} ({})", p.path.display());
            drop(p);
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text, Cause::Link, now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::params;
    use super::super::test_support::*;

    #[test]
    fn a_flood_of_spoofed_sources_and_unknown_parameters_stays_bounded() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1.0,
            target_system: 1,
            target_component: 1,
            param_id: params::param_id("NO_\x1b[31m").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        let f = frame(&set);
        for port in 0..30_000u16 {
            let from = SocketAddr::from(([10, 0, (port >> 8) as u8, port as u8], 1000 + port));
            l.on_bytes(&f, from, now);
        }
        assert_eq!(l.counters.refused_params, 30_000);
        let out = sent(&mut l);
        // one text, to the peers the table holds, printable
        assert!(out.len() <= MAX_PEERS + 1, "{}", out.len());
        for m in &out {
            let MavMessage::STATUSTEXT(t) = m else {
                panic!("{m:?}")
            };
            assert!(!t.text.contains(&0x1b));
        }
        assert_eq!(l.counters().peers_evicted, 30_000 - MAX_PEERS as u64);
    }

    #[test]
    fn a_param_set_flood_is_answered_to_its_sender_and_told_the_others_coalesced() {
        let (mut l, rx) = link();
        let t0 = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:14550".parse().unwrap();
        let stranger: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let index = Params::index_of("MPC_XY_CRUISE").unwrap();
        let set = |value: f32| {
            frame(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: 1,
                target_component: 1,
                param_id: params::param_id("MPC_XY_CRUISE").into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }))
        };
        let (mut to_gcs, mut to_stranger) = (0, 0);
        // 5 000 sets a second for 2 s, each applied by the control loop and answered
        for k in 0..10_000u32 {
            let now = t0 + Duration::from_micros(200 * k as u64);
            let value = if k % 2 == 0 { 6.0 } else { 7.0 };
            l.on_bytes(&set(value), stranger, now);
            let Ok(ToControl::SetParam { value, from, .. }) = rx.try_recv() else {
                panic!("not forwarded")
            };
            assert_eq!(from, Some((0, stranger)));
            l.on_reply(
                ToLink::ParamValue {
                    index,
                    value,
                    to: from,
                },
                now,
            );
            if k % 50 == 0 {
                l.tick(now);
            }
            for (to, _) in l.out.drain(..) {
                to_gcs += (to == gcs) as u32;
                to_stranger += (to == stranger) as u32;
            }
        }
        // the ground station: heartbeats, the startup text and one PARAM_VALUE a window (20
        // windows); before, one PARAM_VALUE per set: 10 000
        assert!(to_gcs <= 30, "{to_gcs}");
        assert!(to_gcs >= 15, "{to_gcs}");
        // the stranger: its answers, within its own budget
        assert!(to_stranger >= 2000, "{to_stranger}");
        // a quiet link's change reaches everyone at once
        let later = t0 + Duration::from_secs(5);
        l.on_reply(
            ToLink::ParamValue {
                index,
                value: 9.0,
                to: None,
            },
            later,
        );
        let out = sent(&mut l);
        assert_eq!(out.len(), 2, "the ground station and the stranger: {out:?}");
        assert!(out
            .iter()
            .all(|m| matches!(m, MavMessage::PARAM_VALUE(v) if v.param_value == 9.0)));
    }
}
