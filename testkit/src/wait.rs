//! Bounded waits: a test that waits for something fails with what it waited for, never hangs.

use std::time::{Duration, Instant};

/// The longest any test waits for one message, or for the plant's thread to stop.
pub const WAIT: Duration = Duration::from_secs(10);

/// Panics with `what` once `limit` of wall time has passed since `new`: the bound of a
/// test's loop that waits for something.
pub struct Deadline {
    end: Instant,
    limit: Duration,
    what: &'static str,
}

impl Deadline {
    pub fn new(limit: Duration, what: &'static str) -> Self {
        Self {
            end: Instant::now() + limit,
            limit,
            what,
        }
    }

    pub fn check(&self) {
        assert!(
            Instant::now() < self.end,
            "waited {:?} of wall time for {}",
            self.limit,
            self.what
        );
    }
}
