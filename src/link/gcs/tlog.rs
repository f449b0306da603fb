//! The telemetry log (.tlog) of the ground-station links, as QGroundControl and MAVProxy write
//! it and pymavlink's `mavlogdump.py` reads it: each MAVLink frame sent or received, after an
//! 8-byte big-endian timestamp (µs since the Unix epoch). The links hand frames to a writer
//! thread through a bounded queue (full: the frame is counted and dropped, the link never
//! waits); a write error ends the log with one error line, never the link, and so does the
//! size limit (a client flooding the link at 10 000 messages/s writes 0.4 MB/s).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Frames waiting for the writer at most.
const QUEUE: usize = 8192;
/// The writer flushes at least this often (a crash loses at most this much).
const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// A log stops at this size, bytes (about a day of a ground station's ordinary traffic).
pub const MAX_BYTES: u64 = 512 << 20;

/// One record: the timestamp and the frame.
pub fn record(time_us: u64, frame: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(8 + frame.len());
    r.extend_from_slice(&time_us.to_be_bytes());
    r.extend_from_slice(frame);
    r
}

/// The records of a log: (timestamp, frame). Err names the offset of the first record that is
/// not a timestamp and a whole MAVLink frame.
pub fn records(bytes: &[u8]) -> Result<Vec<(u64, &[u8])>, String> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let rest = &bytes[at..];
        if rest.len() < 10 {
            return Err(format!("truncated record at byte {at}"));
        }
        let t = u64::from_be_bytes(rest[..8].try_into().expect("8 bytes"));
        let frame = &rest[8..];
        let len = match frame[0] {
            0xFD => {
                let signed = frame.get(2).is_some_and(|f| f & 1 != 0);
                12 + frame[1] as usize + if signed { 13 } else { 0 }
            }
            0xFE => 8 + frame[1] as usize,
            b => {
                return Err(format!(
                    "byte {at}: no MAVLink magic after the timestamp ({b:#x})"
                ))
            }
        };
        if frame.len() < len {
            return Err(format!("truncated frame at byte {at}"));
        }
        out.push((t, &frame[..len]));
        at += 8 + len;
    }
    Ok(out)
}

/// Now, µs since the Unix epoch.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// "YYYY-MM-DD_HH-MM-SS" (UTC) of a Unix time, s.
pub fn stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // civil date from days since 1970-01-01 (Howard Hinnant's algorithm)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!(
        "{y:04}-{m:02}-{d:02}_{:02}-{:02}-{:02}",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// The links' end of the log: cheap to clone, never blocks.
#[derive(Clone, Debug)]
pub struct Tlog {
    tx: SyncSender<Vec<u8>>,
    dropped: Arc<AtomicU64>,
}

impl Tlog {
    /// Creates `dir` and a new log in it, named by the UTC time, the instance and the pid;
    /// starts its writer. Returns the log and its path.
    pub fn create(dir: &Path, instance: u16) -> std::io::Result<(Tlog, PathBuf)> {
        std::fs::create_dir_all(dir)?;
        let unix_s = now_us() / 1_000_000;
        let path = dir.join(format!(
            "{}_kestrel-{instance}-{}.tlog",
            stamp(unix_s),
            std::process::id()
        ));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)?;
        let (tx, rx) = sync_channel(QUEUE);
        let shown = path.clone();
        std::thread::Builder::new()
            .name("tlog".into())
            .spawn(move || {
                write_log(
                    std::io::BufWriter::with_capacity(1 << 16, file),
                    rx,
                    &shown,
                    MAX_BYTES,
                )
            })?;
        Ok((
            Tlog {
                tx,
                dropped: Arc::new(AtomicU64::new(0)),
            },
            path,
        ))
    }

    /// Logs one frame now.
    pub fn frame(&self, frame: &[u8]) {
        match self.tx.try_send(record(now_us(), frame)) {
            Ok(()) => {}
            // full, or the writer stopped after an error: counted, the link goes on
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

fn write_log(mut out: impl Write, rx: Receiver<Vec<u8>>, path: &Path, limit: u64) {
    let fail = |e: std::io::Error| {
        log::error!("tlog {}: {e}; telemetry log stopped", path.display());
    };
    let mut written = 0u64;
    loop {
        match rx.recv_timeout(FLUSH_EVERY) {
            Ok(r) => {
                written += r.len() as u64;
                if written > limit {
                    let _ = out.flush();
                    log::warn!(
                        "tlog {}: {} MiB reached; telemetry log stopped",
                        path.display(),
                        limit >> 20
                    );
                    return;
                }
                if let Err(e) = out.write_all(&r) {
                    return fail(e);
                }
            }
            Err(RecvTimeoutError::Timeout) => {
                if let Err(e) = out.flush() {
                    return fail(e);
                }
            }
            Err(RecvTimeoutError::Disconnected) => {
                if let Err(e) = out.flush() {
                    fail(e);
                }
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{encode_v2, header};
    use mavlink::dialects::common::*;

    #[test]
    fn records_are_a_timestamp_and_a_frame() {
        let msg = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 1,
            time_boot_ms: 2,
        });
        let frame = encode_v2(header(1, 1, 0), &msg);
        let mut log = record(1_700_000_000_000_000, &frame);
        log.extend(record(1_700_000_000_000_001, &frame));
        let r = records(&log).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r[1].0, 1_700_000_000_000_001);
        assert_eq!(r[0].1, &frame[..]);
        assert!(records(&log[..log.len() - 1]).is_err());
        assert!(records(&[0u8; 12]).is_err());
    }

    #[test]
    fn stamps_are_utc_dates() {
        assert_eq!(stamp(0), "1970-01-01_00-00-00");
        assert_eq!(stamp(1_700_000_000), "2023-11-14_22-13-20");
        assert_eq!(stamp(951_782_400), "2000-02-29_00-00-00");
    }

    #[test]
    fn the_log_is_written_and_a_full_disk_stops_only_the_log() {
        let dir = std::env::temp_dir().join(format!("kestrel-tlog-{}", std::process::id()));
        let (log, path) = Tlog::create(&dir, 3).unwrap();
        let frame = encode_v2(
            header(1, 1, 0),
            &crate::link::gcs::identity::protocol_version(),
        );
        for _ in 0..10 {
            log.frame(&frame);
        }
        drop(log);
        // the writer flushes when the last sender goes
        let mut bytes = Vec::new();
        for _ in 0..100 {
            bytes = std::fs::read(&path).unwrap();
            if bytes.len() >= 10 * (8 + frame.len()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        assert_eq!(records(&bytes).unwrap().len(), 10);
        let _ = std::fs::remove_dir_all(&dir);
        // a writer that fails: the sender side only counts
        struct Full;
        impl Write for Full {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("disk full"))
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let (tx, rx) = sync_channel(4);
        let t = Tlog {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
        };
        let w = std::thread::spawn(move || write_log(Full, rx, Path::new("full"), MAX_BYTES));
        t.frame(&frame);
        w.join().unwrap();
        for _ in 0..5 {
            t.frame(&frame);
        }
        assert_eq!(t.dropped(), 5);
    }

    #[test]
    fn the_log_stops_at_its_size_limit_with_whole_records() {
        let (tx, rx) = sync_channel(16);
        let w = std::thread::spawn(move || {
            let mut out = Vec::new();
            write_log(&mut out, rx, Path::new("capped"), 25);
            out
        });
        for k in 0..10u8 {
            tx.send(vec![k; 10]).unwrap();
        }
        drop(tx);
        // two 10-byte records fit in 25 bytes, the third would not: the log ends after two
        assert_eq!(w.join().unwrap(), [vec![0u8; 10], vec![1u8; 10]].concat());
    }
}
