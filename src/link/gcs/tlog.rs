//! The telemetry log (.tlog) of the ground-station links, as QGroundControl and MAVProxy write
//! it and pymavlink's `mavlogdump.py` reads it: each MAVLink frame sent or received, after an
//! 8-byte big-endian timestamp (µs since the Unix epoch). The links append frames to a bounded
//! buffer that a writer thread takes in batches (full: the frame is counted and dropped, the
//! link never waits); a write error ends the log with one error line, never the link, and so
//! does the size limit (a client flooding the link at 10 000 messages/s writes 0.4 MB/s).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Bytes of records waiting for the writer at most (8 192 of the largest frames).
const QUEUE_BYTES: usize = 8192 * (8 + 280);
/// The writer takes what was logged this often, in one write and flush (so it wakes at most
/// 4 times a second; a crash loses at most this much, where it lost up to 500 ms before).
const BATCH_EVERY: Duration = Duration::from_millis(250);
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

/// The links' end of the log: cheap to clone, never blocks. Frames go into one shared buffer
/// that the writer takes whole every [`BATCH_EVERY`], so it wakes a few times a second, not once
/// per frame; the last clone dropped ends the log and waits until it is on disk (the process
/// exits right after the links).
#[derive(Clone, Debug)]
pub struct Tlog {
    shared: Arc<Shared>,
    _writer: Arc<WriterHandle>,
}

/// What the links and the writer share.
#[derive(Debug)]
struct Shared {
    queue: Mutex<Queue>,
    /// The writer waits on this for the first frame of a batch and for the end.
    wake: Condvar,
    dropped: AtomicU64,
    /// The log stops at this size, bytes.
    limit: u64,
}

#[derive(Debug, Default)]
struct Queue {
    /// Records logged and not yet taken by the writer.
    buf: Vec<u8>,
    /// Bytes of all records accepted so far.
    accepted: u64,
    /// The next record would pass the size limit: the log ends with what it holds.
    full: bool,
    /// The writer stopped (a write error or the limit): frames are only counted.
    stopped: bool,
    /// Every link's end is gone: the writer writes what is left and ends.
    closed: bool,
    /// The writer sleeps until a frame comes (only then does a frame wake it).
    idle: bool,
}

/// Ends the log when the last [`Tlog`] goes: tells the writer and waits for it.
#[derive(Debug)]
struct WriterHandle {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for WriterHandle {
    fn drop(&mut self) {
        lock(&self.shared).closed = true;
        self.shared.wake.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The queue, also after a panic elsewhere (it holds only bytes and flags).
fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, Queue> {
    shared.queue.lock().unwrap_or_else(|e| e.into_inner())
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
        let log = Self::start(
            std::io::BufWriter::with_capacity(1 << 16, file),
            path.clone(),
            MAX_BYTES,
        )?;
        Ok((log, path))
    }

    /// A log written to `out` by a thread of its own, stopping at `limit` bytes.
    fn start(out: impl Write + Send + 'static, path: PathBuf, limit: u64) -> std::io::Result<Tlog> {
        let shared = Arc::new(Shared {
            queue: Mutex::default(),
            wake: Condvar::new(),
            dropped: AtomicU64::new(0),
            limit,
        });
        let theirs = shared.clone();
        let thread = std::thread::Builder::new()
            .name("tlog".into())
            .spawn(move || write_log(out, &theirs, &path))?;
        Ok(Tlog {
            shared: shared.clone(),
            _writer: Arc::new(WriterHandle {
                shared,
                thread: Some(thread),
            }),
        })
    }

    /// Logs one frame now.
    pub fn frame(&self, frame: &[u8]) {
        let time_us = now_us();
        let mut q = lock(&self.shared);
        let len = (8 + frame.len()) as u64;
        if !q.full && !q.stopped && q.accepted + len > self.shared.limit {
            q.full = true;
        }
        // full, beyond the queue's bound, or the writer stopped after an error: counted, the
        // link goes on
        if q.full || q.stopped || q.buf.len() + len as usize > QUEUE_BYTES {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        q.accepted += len;
        q.buf.extend_from_slice(&time_us.to_be_bytes());
        q.buf.extend_from_slice(frame);
        if std::mem::take(&mut q.idle) {
            drop(q);
            self.shared.wake.notify_one();
        }
    }

    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

/// The writer: takes the whole buffer, writes and flushes it, sleeps out the batch period (or
/// until the links are gone), again; sleeps without a timeout while nothing is logged.
fn write_log(mut out: impl Write, shared: &Shared, path: &Path) {
    let stop = |e: Option<std::io::Error>| {
        lock(shared).stopped = true;
        if let Some(e) = e {
            log::error!("tlog {}: {e}; telemetry log stopped", path.display());
        }
    };
    let mut batch = Vec::new();
    loop {
        let (closed, full) = {
            let mut q = lock(shared);
            while q.buf.is_empty() && !q.closed && !q.full {
                q.idle = true;
                q = shared.wake.wait(q).unwrap_or_else(|e| e.into_inner());
            }
            q.idle = false;
            std::mem::swap(&mut q.buf, &mut batch);
            (q.closed, q.full)
        };
        if let Err(e) = out.write_all(&batch).and_then(|()| out.flush()) {
            return stop(Some(e));
        }
        batch.clear();
        if full {
            log::warn!(
                "tlog {}: {} MiB reached; telemetry log stopped",
                path.display(),
                shared.limit >> 20
            );
            return stop(None);
        }
        if closed {
            return;
        }
        let until = Instant::now() + BATCH_EVERY;
        let mut q = lock(shared);
        while !q.closed {
            let Some(left) = until.checked_duration_since(Instant::now()) else {
                break;
            };
            q = shared
                .wake
                .wait_timeout(q, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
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
        let t = Tlog::start(Full, "full".into(), MAX_BYTES).unwrap();
        t.frame(&frame);
        for _ in 0..100 {
            if lock(&t.shared).stopped {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        for _ in 0..5 {
            t.frame(&frame);
        }
        assert_eq!(t.dropped(), 5);
    }

    /// A `Write` whose bytes the test reads after the log has ended.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn the_last_end_dropped_waits_until_every_frame_is_written() {
        let out = Shared::default();
        let log = Tlog::start(out.clone(), "batched".into(), MAX_BYTES).unwrap();
        let other = log.clone();
        for k in 0..1000u32 {
            log.frame(&k.to_le_bytes());
        }
        drop(log);
        other.frame(b"last");
        // no waiting for the batch period: the drop ends the log at once, and only then returns
        let started = Instant::now();
        drop(other);
        assert!(started.elapsed() < BATCH_EVERY, "{:?}", started.elapsed());
        let bytes = out.0.lock().unwrap().clone();
        assert_eq!(bytes.len(), 1000 * 12 + 12);
        assert_eq!(&bytes[bytes.len() - 4..], b"last");
        assert_eq!(&bytes[8 + 12 * 999..12 * 1000], &999u32.to_le_bytes());
    }

    #[test]
    fn the_log_stops_at_its_size_limit_with_whole_records() {
        let out = Shared::default();
        let log = Tlog::start(out.clone(), "capped".into(), 25).unwrap();
        for k in 0..10u8 {
            log.frame(&[k; 2]);
        }
        assert_eq!(log.dropped(), 8);
        drop(log);
        // two 10-byte records fit in 25 bytes, the third would not: the log ends after two, and
        // what came after is counted as dropped
        let bytes = out.0.lock().unwrap().clone();
        assert_eq!(bytes.len(), 20);
        assert_eq!(
            (&bytes[8..10], &bytes[18..20]),
            (&[0u8; 2][..], &[1u8; 2][..])
        );
    }
}
