//! The parameter microservice, the link's side: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and
//! PARAM_SET for this system (checked by `params` before the control loop applies a set),
//! PREFLIGHT_STORAGE's read, write and reset of the parameter file, and each accepted change
//! broadcast and saved.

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
                // the control loop applies it and broadcasts the PARAM_VALUE it then holds
                if self.forward(ToControl::SetParam { name, value }).is_err() {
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
                if let Some(m) = params::param_value(&self.params, index) {
                    self.broadcast_budgeted(&m, now);
                }
            }
        }
    }

    /// A parameter the control loop changed (or kept, refusing a set): held, saved if this link
    /// saves, and broadcast.
    pub(super) fn on_param_value(&mut self, index: usize, value: f32, now: Instant) {
        if let Some(def) = Params::def(index) {
            let _ = self.params.set(def.name, value);
            if self.saves_params {
                self.save_param(index, value, now);
            }
        }
        if let Some(m) = params::param_value(&self.params, index) {
            self.broadcast_budgeted(&m, now);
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
}
