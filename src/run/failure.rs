//! Why a command failed, and the exit status that says so: the process's contract with its
//! callers (0 a clean stop, 1 a failure while running, 2 a usage error; README, Exit statuses).

/// Why a command failed: its one-line message, and its exit status.
#[derive(Debug, PartialEq)]
pub enum Failure {
    /// A flag's value refused before anything started: exit 2, as clap's own usage errors.
    Usage(String),
    /// A failure while starting or running (the plant died, the autopilot panicked): exit 1.
    Run(String),
}

impl Failure {
    pub fn code(&self) -> u8 {
        match self {
            Failure::Usage(_) => 2,
            Failure::Run(_) => 1,
        }
    }

    pub fn message(&self) -> &str {
        match self {
            Failure::Usage(m) | Failure::Run(m) => m,
        }
    }
}
