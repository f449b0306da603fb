//! Who keeps a TCP slot: a client whose connection does not drain (its queue full for
//! [`STALL_LIMIT`]) is dropped, and when every slot is taken a newcomer takes the slot of the
//! client idle longest, so that clients that connect and never read cannot lock a ground
//! station out. Pure: the clock comes in.

use std::time::{Duration, Instant};

/// A client whose send queue stays full this long is dropped (its slot freed).
pub const STALL_LIMIT: Duration = Duration::from_secs(2);

/// What the link knows of one TCP client's activity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    pub connected: Instant,
    /// When it last sent us bytes (None: never).
    pub last_received: Option<Instant>,
    /// Since when its send queue has refused every frame (None: it took the last one).
    pub full_since: Option<Instant>,
}

impl Slot {
    pub fn new(now: Instant) -> Self {
        Self {
            connected: now,
            last_received: None,
            full_since: None,
        }
    }

    pub fn received(&mut self, now: Instant) {
        self.last_received = Some(now);
    }

    /// A frame for it was queued (`queued`) or refused by its full queue: true when it has not
    /// drained for [`STALL_LIMIT`] and is to be dropped.
    pub fn sent(&mut self, queued: bool, now: Instant) -> bool {
        if queued {
            self.full_since = None;
            return false;
        }
        let since = *self.full_since.get_or_insert(now);
        now.saturating_duration_since(since) >= STALL_LIMIT
    }

    /// How it ranks for eviction, least worth keeping first: a client that never sent anything
    /// before any that did (the oldest connection first), then the one heard least recently.
    fn idle_key(&self) -> (bool, Instant) {
        match self.last_received {
            Some(t) => (true, t),
            None => (false, self.connected),
        }
    }
}

/// The client whose slot a newcomer takes when every slot is taken: the one idle longest.
pub fn evict<K: Copy>(slots: impl IntoIterator<Item = (K, Slot)>) -> Option<K> {
    slots
        .into_iter()
        .min_by_key(|(_, s)| s.idle_key())
        .map(|(k, _)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Duration = Duration::from_secs(1);

    #[test]
    fn a_client_is_dropped_once_its_queue_stayed_full_for_the_limit() {
        let t0 = Instant::now();
        let mut s = Slot::new(t0);
        assert!(!s.sent(true, t0));
        assert!(!s.sent(false, t0 + S));
        assert!(!s.sent(false, t0 + 2 * S));
        // it drained once: the clock starts again
        assert!(!s.sent(true, t0 + 2 * S));
        assert!(!s.sent(false, t0 + 3 * S));
        assert!(!s.sent(false, t0 + 4 * S));
        assert!(s.sent(false, t0 + 5 * S));
    }

    #[test]
    fn a_newcomer_takes_the_slot_of_the_client_idle_longest_silent_ones_first() {
        let t0 = Instant::now();
        let at = |k: u32| t0 + S * k;
        let heard = |connected: u32, last: u32| Slot {
            connected: at(connected),
            last_received: Some(at(last)),
            full_since: None,
        };
        // a ground station heard a second ago, one heard long ago, silent ones connected later
        let mut slots = vec![(1, heard(0, 99)), (2, heard(0, 50))];
        slots.extend((3..9).map(|k| (k, Slot::new(at(90 + k)))));
        assert_eq!(
            evict(slots.clone()),
            Some(3),
            "the oldest silent connection"
        );
        slots.retain(|(k, _)| *k < 3);
        assert_eq!(
            evict(slots.clone()),
            Some(2),
            "then the one heard least recently"
        );
        assert_eq!(evict(Vec::<(u8, Slot)>::new()), None);
    }
}
