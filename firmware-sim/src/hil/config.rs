//! How the link runs: its speed against the wall clock, its transport and the rest of its
//! configuration (the plant's flags, `firmware-sim --help`).

use std::net::SocketAddr;
use std::time::Duration;

use kestrel::model::geodesy::GeoPoint;

/// How fast simulated time runs against the wall clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Speed {
    /// Simulated seconds per wall second.
    Factor(f64),
    /// As fast as the two processes exchange messages.
    Max,
}

impl std::fmt::Display for Speed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Speed::Factor(x) if *x == 1.0 => write!(f, "real time"),
            Speed::Factor(x) => write!(f, "{x}x real time"),
            Speed::Max => write!(f, "as fast as the autopilot answers"),
        }
    }
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(Speed::Max);
        }
        match s.parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 && f <= 10_000.0 => Ok(Speed::Factor(f)),
            _ => Err(format!(
                "'{s}' is not a speed: give a factor in (0, 10000] or 'max'"
            )),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TransportKind {
    Udp,
    Tcp,
    /// Shared memory with an autopilot on this host (`kestrel sitl --hil-transport shm`).
    Shm,
}

/// How the link runs.
#[derive(Clone, Debug)]
pub struct HilConfig {
    /// Where the plant listens (PX4: 4560).
    pub bind: SocketAddr,
    pub transport: TransportKind,
    pub lockstep: bool,
    pub speed: Speed,
    /// Where ground truth goes for tools (PX4's built-in simulator: 19410); None: nowhere.
    pub truth_addr: Option<SocketAddr>,
    /// HIL_STATE_QUATERNION rate, Hz, to the truth port and (until it asks otherwise) the peer.
    pub truth_rate: f64,
    /// Stop after this much simulated time, s.
    pub duration: Option<f64>,
    /// Resend the pending sample when no answer came for this long (UDP: datagrams get lost;
    /// over TCP the plant never resends).
    pub resend_after: Duration,
    /// A peer silent this long may be replaced by a new one.
    pub peer_timeout: Duration,
    /// Unpaced (`Speed::Max`): how long the first sample waits for its answer before the
    /// clock runs at real time for an autopilot that boots on simulated time and answers
    /// nothing until it has (PX4).
    pub first_answer_wait: Duration,
    /// Unpaced: how long a receive may busy-poll before it blocks (see
    /// `kestrel::link::transport::SpinBudget`); zero never.
    pub spin: Duration,
    pub home: GeoPoint,
    /// A peer known from the start (UDP): the plant speaks first, as PX4's UDP mode
    /// (`simulator_mavlink start -u 14560`) waits for, and only this address is served.
    pub peer: Option<SocketAddr>,
    /// Which sensor groups are sent.
    pub send_mag: bool,
    pub send_baro: bool,
    pub send_gps: bool,
}

impl Default for HilConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:4560".parse().unwrap(),
            transport: TransportKind::Udp,
            lockstep: true,
            speed: Speed::Factor(1.0),
            truth_addr: Some("127.0.0.1:19410".parse().unwrap()),
            truth_rate: 50.0,
            duration: None,
            resend_after: Duration::from_millis(500),
            peer_timeout: Duration::from_secs(5),
            first_answer_wait: Duration::from_secs(1),
            spin: Duration::ZERO,
            home: GeoPoint::default(),
            peer: None,
            send_mag: true,
            send_baro: true,
            send_gps: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds_parse() {
        assert_eq!("max".parse::<Speed>().unwrap(), Speed::Max);
        assert_eq!("10".parse::<Speed>().unwrap(), Speed::Factor(10.0));
        assert!("-1".parse::<Speed>().is_err());
        assert!("fast".parse::<Speed>().is_err());
    }
}
