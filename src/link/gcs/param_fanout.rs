//! Which changed parameters a link tells all its peers, and when: the sender of a PARAM_SET is
//! answered at once elsewhere; everyone else hears each changed parameter at most once per
//! window (its latest value), at most a budget of them per window, so a stranger's PARAM_SET
//! flood cannot multiply into every ground station's stream. Pure: the clock comes in.

use std::time::{Duration, Instant};

/// A changed parameter is broadcast at most once per this window.
pub const FANOUT_EVERY: Duration = Duration::from_millis(100);
/// Parameters broadcast per window at most (the rest wait for the next): 100 a second, which
/// with the streams at rest (54 a second) keeps a flooded link's ground station under 200.
pub const FANOUT_BUDGET: usize = 10;

/// The parameters changed since they were last broadcast.
#[derive(Clone, Debug, Default)]
pub struct ParamFanout {
    /// Their indices, in the order they first changed (each once: bounded by the list's size).
    pending: Vec<usize>,
    /// When the first of them changed (a quiet link broadcasts a change at once).
    since: Option<Instant>,
    /// When the last window's broadcast went out.
    last: Option<Instant>,
}

impl ParamFanout {
    /// Parameter `index` changed: it is to be broadcast (once, however often it changes).
    pub fn changed(&mut self, index: usize, now: Instant) {
        if !self.pending.contains(&index) {
            self.pending.push(index);
        }
        self.since.get_or_insert(now);
    }

    /// When the next broadcast is due (None: nothing is waiting).
    pub fn due_at(&self) -> Option<Instant> {
        let since = self.since.filter(|_| !self.pending.is_empty())?;
        Some(self.last.map_or(since, |t| since.max(t + FANOUT_EVERY)))
    }

    /// The parameters to broadcast now, their latest values to be read by the caller (empty
    /// before the window allows).
    pub fn take_due(&mut self, now: Instant) -> Vec<usize> {
        if self.due_at().is_none_or(|t| now < t) {
            return Vec::new();
        }
        let n = self.pending.len().min(FANOUT_BUDGET);
        let due: Vec<usize> = self.pending.drain(..n).collect();
        self.last = Some(now);
        self.since = (!self.pending.is_empty()).then_some(now);
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_quiet_link_broadcasts_a_change_at_once_and_a_flood_once_per_window() {
        let t0 = Instant::now();
        let mut f = ParamFanout::default();
        assert_eq!(f.due_at(), None);
        assert!(f.take_due(t0).is_empty());
        f.changed(3, t0);
        assert_eq!(f.due_at(), Some(t0));
        assert_eq!(f.take_due(t0), vec![3]);
        // a flood of sets of one parameter, 5 a millisecond for a second: once per window
        let mut sent = Vec::new();
        for ms in 1..=1000u64 {
            let now = t0 + MS * ms as u32;
            for _ in 0..5 {
                f.changed(3, now);
            }
            let due = f.take_due(now);
            if !due.is_empty() {
                sent.push(ms);
            }
        }
        assert_eq!(sent, (1..=10).map(|k| k * 100).collect::<Vec<_>>());
        // the last change goes out at the end of its window, then nothing more
        assert_eq!(f.due_at(), None);
        f.changed(3, t0 + 1050 * MS);
        assert_eq!(f.due_at(), Some(t0 + 1100 * MS));
        assert!(f.take_due(t0 + 1099 * MS).is_empty());
        assert_eq!(f.take_due(t0 + 1100 * MS), vec![3]);
    }

    #[test]
    fn many_changed_parameters_go_within_the_budget_each_once_the_rest_in_later_windows() {
        let t0 = Instant::now();
        let mut f = ParamFanout::default();
        for i in 0..25 {
            f.changed(i, t0);
            f.changed(i, t0);
        }
        let first = f.take_due(t0);
        assert_eq!(first, (0..10).collect::<Vec<_>>());
        assert_eq!(f.due_at(), Some(t0 + FANOUT_EVERY));
        assert!(f.take_due(t0 + 50 * MS).is_empty());
        assert_eq!(f.take_due(t0 + 100 * MS), (10..20).collect::<Vec<_>>());
        assert_eq!(f.take_due(t0 + 200 * MS), (20..25).collect::<Vec<_>>());
        assert_eq!(f.due_at(), None);
    }
}
