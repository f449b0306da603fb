//! The plant's end read: what its stderr said about why it stopped, and the failure (with its
//! exit status) its exit status or signal is.

use std::sync::mpsc::sync_channel;

use crate::run::Failure;

/// What the plant's stderr says about why it stopped: clap's "error: ..." line (a flag it
/// refused), a panic's message, else its last "firmware-sim: ..." line (its own failures are
/// one such line, its last).
#[derive(Debug, Default)]
struct PlantWords {
    refused: Option<String>,
    panic: Option<String>,
    in_panic: bool,
    last: Option<String>,
}

impl PlantWords {
    fn read(&mut self, line: &str) {
        if std::mem::take(&mut self.in_panic) {
            self.panic
                .get_or_insert_with(|| format!("panicked: {line}"));
        } else if let Some(e) = line.strip_prefix("error: ") {
            self.refused.get_or_insert_with(|| e.to_string());
        } else if line.starts_with("thread '") && line.contains(" panicked at ") {
            self.in_panic = true;
        } else if let Some(m) = line.strip_prefix("firmware-sim: ") {
            self.last = Some(m.to_string());
        }
    }

    fn message(self) -> Option<String> {
        self.refused.or(self.panic).or(self.last)
    }
}

/// Copies the plant's stderr to ours, line by line; at its end (the plant's exit) gives what
/// it said about why it stopped.
pub(super) fn relay_plant_stderr(
    pipe: std::process::ChildStderr,
) -> std::io::Result<std::sync::mpsc::Receiver<Option<String>>> {
    let (tx, rx) = sync_channel(1);
    std::thread::Builder::new()
        .name("plant-stderr".into())
        .spawn(move || {
            use std::io::{BufRead, Write};
            let mut reader = std::io::BufReader::new(pipe);
            let mut words = PlantWords::default();
            let mut line = Vec::new();
            while matches!(reader.read_until(b'\n', &mut line), Ok(n) if n > 0) {
                let _ = std::io::stderr().write_all(&line);
                words.read(String::from_utf8_lossy(&line).trim_end());
                line.clear();
            }
            let _ = tx.send(words.message());
        })?;
    Ok(rx)
}

/// A signal's name ("SIGKILL"), for the common ones.
fn signal_name(signal: i32) -> Option<&'static str> {
    Some(match signal {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGTERM => "SIGTERM",
        _ => return None,
    })
}

/// The failure a plant's exit is, if it is one, with what the plant said: its exit status 2 is
/// a flag it refused (a usage error, ours too), any other a failure, as is a signal.
pub(super) fn plant_failure(
    status: &std::io::Result<std::process::ExitStatus>,
    said: Option<String>,
) -> Option<Failure> {
    use std::os::unix::process::ExitStatusExt;
    let status = match status {
        Ok(s) if s.success() => return None,
        Ok(s) => s,
        Err(e) => return Some(Failure::Run(format!("cannot wait for firmware-sim: {e}"))),
    };
    let why = said.map(|w| format!(": {w}")).unwrap_or_default();
    Some(match (status.code(), status.signal()) {
        (Some(2), _) => Failure::Usage(format!("firmware-sim refused its flags{why}")),
        (Some(code), _) => Failure::Run(format!("firmware-sim failed (exit status {code}){why}")),
        (None, Some(signal)) => Failure::Run(format!(
            "firmware-sim was killed by signal {signal}{}",
            signal_name(signal)
                .map(|n| format!(" ({n})"))
                .unwrap_or_default()
        )),
        (None, None) => Failure::Run(format!("firmware-sim ended: {status}")),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_s_end_is_a_failure_with_its_own_words() {
        use std::os::unix::process::ExitStatusExt;
        let ended = |raw: i32| Ok(std::process::ExitStatus::from_raw(raw));
        assert_eq!(plant_failure(&ended(0), None), None);
        assert_eq!(
            plant_failure(
                &ended(2 << 8),
                Some("unexpected argument '--x' found".into())
            ),
            Some(Failure::Usage(
                "firmware-sim refused its flags: unexpected argument '--x' found".into()
            ))
        );
        let f = plant_failure(&ended(1 << 8), Some("cannot write the truth log x".into()));
        assert_eq!(f.as_ref().map(Failure::code), Some(1));
        assert!(f
            .unwrap()
            .message()
            .ends_with(": cannot write the truth log x"));
        assert_eq!(
            plant_failure(&ended(libc::SIGKILL), Some("first answer".into())),
            Some(Failure::Run(
                "firmware-sim was killed by signal 9 (SIGKILL)".into()
            ))
        );
        // what it says: clap's error line, a panic's message, else its last line of its own
        let mut words = PlantWords::default();
        for line in [
            "firmware-sim: DraganFlyer on UDP 127.0.0.1:4560; waiting for an autopilot",
            "firmware-sim: cannot write the truth log /proc/x: No such file or directory",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("cannot write the truth log /proc/x: No such file or directory")
        );
        let mut words = PlantWords::default();
        for line in [
            "error: invalid value '0' for '--speed <FACTOR|max>': '0' is not a speed",
            "",
            "For more information, try '--help'.",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("invalid value '0' for '--speed <FACTOR|max>': '0' is not a speed")
        );
        let mut words = PlantWords::default();
        for line in [
            "firmware-sim: first answer at 0.004 s of simulated time: lockstep from here",
            "thread 'main' (42) panicked at firmware-sim/src/hil.rs:1:1:",
            "index out of bounds",
            "note: run with `RUST_BACKTRACE=1`",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("panicked: index out of bounds")
        );
    }
}
