//! A shared-memory HIL transport for a plant and an autopilot on one host (`kestrel sitl
//! --hil-transport shm`). The frames are the same MAVLink 2 datagrams as over UDP; only the
//! carrier differs: two single-producer, single-consumer rings in one mapped file, and a futex
//! on each ring's head to sleep on. On one core a round trip costs a futex wake and two context
//! switches instead of the loopback stack (measured here: about 5 µs against 12 µs); with the
//! peer on another core, a bounded spin takes an answer without any system call.
//!
//! Whatever the peer process writes is untrusted: lengths and cursors are checked, and a
//! datagram is copied out of the mapping before it is decoded.

use std::cell::UnsafeCell;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::codec::{decode_datagram, DecodedDatagram};
use super::transport::{SpinBudget, Transport};

/// The mapping's first word: the layout's name and version.
const MAGIC: u64 = u64::from_le_bytes(*b"KESHIL01");
/// Datagrams a ring holds: a sample and the odd command or acknowledgement in flight.
const SLOTS: u32 = 16;
/// The largest datagram, bytes (a sample with every frame is under 400).
pub const MAX_DATAGRAM: usize = 4096 - 16;

/// The address both ends give the other over shared memory (there is one peer).
pub const SHM_PEER: SocketAddr = SocketAddr::V4(std::net::SocketAddrV4::new(
    std::net::Ipv4Addr::LOCALHOST,
    0,
));

/// One cursor or flag on a cache line of its own, so that the two processes' writes do not
/// contend for one line.
#[repr(C, align(64))]
struct Word(AtomicU32);

#[repr(C, align(64))]
struct Slot {
    len: AtomicU32,
    _pad: u32,
    /// When the datagram was posted, CLOCK_MONOTONIC ns (the receiver's arrival time).
    posted_ns: AtomicU64,
    data: UnsafeCell<[u8; MAX_DATAGRAM]>,
}

#[repr(C)]
struct Ring {
    /// Datagrams posted (wrapping); written by the producer; the futex word.
    head: Word,
    /// Datagrams taken (wrapping); written by the consumer.
    tail: Word,
    /// 1 while the consumer sleeps (or is about to) on `head`: the producer then wakes it.
    waiting: Word,
    /// The CPU the producer last posted from, plus one (0: not yet).
    producer_cpu: Word,
    slots: [Slot; SLOTS as usize],
}

#[repr(C)]
struct Layout {
    magic: AtomicU64,
    to_autopilot: Ring,
    to_plant: Ring,
}

/// Which end of the link this process is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Autopilot,
    Plant,
}

/// The mapped file.
struct Mapping {
    layout: *mut Layout,
}

// SAFETY: the mapping is only reached through atomics and the slots' UnsafeCells, whose
// accesses the rings' cursors order (one producer, one consumer per ring)
unsafe impl Send for Mapping {}
unsafe impl Sync for Mapping {}

impl Mapping {
    fn map(path: &Path, create: bool) -> std::io::Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(create)
            // the HIL traffic is this user's: nobody else reads or writes it
            .mode(0o600)
            .open(path)?;
        let mapped = Self::map_file(&file, path, create);
        if mapped.is_err() && create {
            // a file this call made and could not map is not left behind
            let _ = std::fs::remove_file(path);
        }
        mapped
    }

    fn map_file(file: &std::fs::File, path: &Path, create: bool) -> std::io::Result<Self> {
        use std::os::fd::AsRawFd;
        let size = std::mem::size_of::<Layout>();
        if create {
            // every page allocated now: a full /dev/shm is an error here, not a SIGBUS at the
            // first write to a page later in the run (a sparse file on tmpfs)
            // SAFETY: a valid fd; offset and length in range
            let r = unsafe { libc::posix_fallocate(file.as_raw_fd(), 0, size as libc::off_t) };
            if r != 0 {
                return Err(std::io::Error::from_raw_os_error(r));
            }
        } else if file.metadata()?.len() != size as u64 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} is not a Kestrel HIL mapping (size)", path.display()),
            ));
        }
        // SAFETY: a fresh shared mapping of the whole file; the fd may close after mmap
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                size,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error());
        }
        let m = Self {
            layout: ptr as *mut Layout,
        };
        if create {
            // a new file is zeros: empty rings; the magic last, for the attacher to check
            m.layout().magic.store(MAGIC, Ordering::Release);
        } else if m.layout().magic.load(Ordering::Acquire) != MAGIC {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} is not a Kestrel HIL mapping (magic)", path.display()),
            ));
        }
        Ok(m)
    }

    fn layout(&self) -> &Layout {
        // SAFETY: mapped for the mapping's lifetime, size and alignment (page) checked
        unsafe { &*self.layout }
    }

    fn ring(&self, to: Side) -> &Ring {
        match to {
            Side::Autopilot => &self.layout().to_autopilot,
            Side::Plant => &self.layout().to_plant,
        }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: the pointer and size mmap returned
        unsafe {
            libc::munmap(
                self.layout as *mut libc::c_void,
                std::mem::size_of::<Layout>(),
            );
        }
    }
}

fn futex_wait(word: &AtomicU32, expected: u32, timeout: Duration) -> i64 {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: a valid word and timespec; a shared (not PRIVATE) futex, as the word is in a
    // mapping of two processes
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &ts as *const libc::timespec,
        )
    }
}

fn futex_wake(word: &AtomicU32) {
    // SAFETY: a valid word
    unsafe {
        libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAKE, i32::MAX);
    }
}

fn monotonic_ns() -> u64 {
    super::transport::clock_ns(libc::CLOCK_MONOTONIC)
}

fn this_cpu_plus_one() -> u32 {
    // SAFETY: no arguments; -1 on failure
    let cpu = unsafe { libc::sched_getcpu() };
    u32::try_from(cpu).map_or(0, |c| c + 1)
}

/// What the shared-memory link refused or dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShmCounters {
    /// Sends dropped because the peer's ring was full (a peer that does not read).
    pub dropped_full: u64,
    /// Sends dropped for being larger than a slot.
    pub dropped_large: u64,
    /// Received slots refused: a length past the slot, or cursors no ring can have.
    pub refused_slots: u64,
}

/// One end of the shared-memory link.
pub struct ShmTransport {
    map: Arc<Mapping>,
    side: Side,
    /// The file, until the peer has spoken (then both have it mapped and it is unlinked).
    path: Option<PathBuf>,
    buf: Vec<u8>,
    spin: SpinBudget,
    last_posted_ns: Option<u64>,
    pub counters: ShmCounters,
}

/// Wakes the autopilot's receive from another thread (`kestrel sitl`, when the plant ends).
#[derive(Clone)]
pub struct ShmWaker {
    map: Arc<Mapping>,
    side: Side,
}

impl ShmWaker {
    pub fn wake(&self) {
        futex_wake(&self.map.ring(self.side).head.0);
    }
}

impl ShmTransport {
    /// Creates a new mapping at `path` (which must not exist) as `side`; the peer attaches.
    /// The file is unlinked once the peer has spoken, or when this end goes.
    pub fn create(path: &Path, side: Side) -> std::io::Result<Self> {
        let map = Mapping::map(path, true)?;
        Ok(Self::new(map, side, Some(path.to_path_buf())))
    }

    /// Attaches to the mapping another process created at `path`, as `side`.
    pub fn attach(path: &Path, side: Side) -> std::io::Result<Self> {
        let map = Mapping::map(path, false)?;
        Ok(Self::new(map, side, None))
    }

    fn new(map: Mapping, side: Side, path: Option<PathBuf>) -> Self {
        Self {
            map: Arc::new(map),
            side,
            path,
            buf: vec![0; MAX_DATAGRAM],
            spin: SpinBudget::default(),
            last_posted_ns: None,
            counters: ShmCounters::default(),
        }
    }

    /// A fresh path for a mapping: in /dev/shm where there is one (memory, never a disk).
    pub fn fresh_path(instance: u16) -> PathBuf {
        let dir = Path::new("/dev/shm");
        let dir = if dir.is_dir() {
            dir.to_path_buf()
        } else {
            std::env::temp_dir()
        };
        dir.join(format!("kestrel-hil-{}-{instance}", std::process::id()))
    }

    pub fn waker(&self) -> ShmWaker {
        ShmWaker {
            map: self.map.clone(),
            side: self.side,
        }
    }

    fn inbound(&self) -> &Ring {
        self.map.ring(self.side)
    }

    fn unlink(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = std::fs::remove_file(p);
        }
    }

    /// The next datagram's length, copied into `buf`, if one is there.
    fn take(&mut self) -> Option<usize> {
        let map = self.map.clone();
        let ring = map.ring(self.side);
        let tail = ring.tail.0.load(Ordering::Relaxed);
        let head = ring.head.0.load(Ordering::Acquire);
        if head == tail {
            return None;
        }
        if head.wrapping_sub(tail) > SLOTS {
            // no ring holds more than its slots: the peer wrote nonsense; start from its head
            self.counters.refused_slots += 1;
            ring.tail.0.store(head, Ordering::Release);
            return None;
        }
        let slot = &ring.slots[(tail % SLOTS) as usize];
        let len = slot.len.load(Ordering::Relaxed) as usize;
        let taken = if len <= MAX_DATAGRAM {
            // SAFETY: the producer finished this slot before publishing head (Acquire above)
            // and does not reuse it before we advance tail; copied out before decoding
            unsafe {
                std::ptr::copy_nonoverlapping(
                    slot.data.get() as *const u8,
                    self.buf.as_mut_ptr(),
                    len,
                );
            }
            self.last_posted_ns = Some(slot.posted_ns.load(Ordering::Relaxed));
            Some(len)
        } else {
            self.counters.refused_slots += 1;
            None
        };
        ring.tail.0.store(tail.wrapping_add(1), Ordering::Release);
        if self.path.is_some() {
            // the peer has the mapping: the name is no longer needed, and a crash leaves nothing
            self.unlink();
        }
        taken
    }

    /// Whether spinning can catch the peer's next post: only while it runs on another CPU.
    fn peer_elsewhere(&self) -> bool {
        let peer = self.inbound().producer_cpu.0.load(Ordering::Relaxed);
        peer != 0 && peer != this_cpu_plus_one()
    }

    fn wait_for_datagram(&mut self, timeout: Duration) -> Option<usize> {
        if let Some(n) = self.take() {
            return Some(n);
        }
        if timeout.is_zero() {
            return None;
        }
        let start = Instant::now();
        // with spinning on, each wait tells the budget how long it took (a zero budget comes
        // back after an answer within the limit)
        let spinning = !self.spin.limit().is_zero() && self.peer_elsewhere();
        if spinning {
            let spin = self.spin.budget().min(timeout);
            while start.elapsed() < spin {
                if let Some(n) = self.take() {
                    self.spin.waited(start.elapsed());
                    return Some(n);
                }
                std::hint::spin_loop();
            }
        }
        let got = loop {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                break None;
            }
            let ring = self.inbound();
            // Dekker with the producer (head stored, then waiting read, both SeqCst): either we
            // see its head or it sees us waiting; the futex compares head once more
            ring.waiting.0.store(1, Ordering::SeqCst);
            let head = ring.head.0.load(Ordering::SeqCst);
            if head == ring.tail.0.load(Ordering::Relaxed) {
                let r = futex_wait(&ring.head.0, head, left);
                let woken = r == 0;
                ring.waiting.0.store(0, Ordering::Relaxed);
                if let Some(n) = self.take() {
                    break Some(n);
                }
                if woken {
                    // woken with nothing to take: a waker (the caller looks at its flags)
                    break None;
                }
            } else {
                ring.waiting.0.store(0, Ordering::Relaxed);
                if let Some(n) = self.take() {
                    break Some(n);
                }
            }
        };
        if spinning {
            self.spin
                .waited(got.map_or(Duration::MAX, |_| start.elapsed()));
        }
        got
    }
}

impl Drop for ShmTransport {
    fn drop(&mut self) {
        self.unlink();
    }
}

impl Transport for ShmTransport {
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)> {
        let n = self.wait_for_datagram(timeout)?;
        Some((SHM_PEER, decode_datagram(&self.buf[..n])))
    }

    fn send_to(&mut self, _peer: SocketAddr, bytes: &[u8]) {
        if bytes.len() > MAX_DATAGRAM {
            self.counters.dropped_large += 1;
            return;
        }
        let map = self.map.clone();
        let ring = self.outbound_of(&map);
        let head = ring.head.0.load(Ordering::Relaxed);
        let tail = ring.tail.0.load(Ordering::Acquire);
        if head.wrapping_sub(tail) >= SLOTS {
            // as a full socket buffer drops a datagram
            self.counters.dropped_full += 1;
            return;
        }
        let slot = &ring.slots[(head % SLOTS) as usize];
        // SAFETY: the consumer has taken this slot (tail is past it) and reads it only after
        // head is published below
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), slot.data.get() as *mut u8, bytes.len());
        }
        slot.len.store(bytes.len() as u32, Ordering::Relaxed);
        slot.posted_ns.store(monotonic_ns(), Ordering::Relaxed);
        ring.producer_cpu
            .0
            .store(this_cpu_plus_one(), Ordering::Relaxed);
        ring.head.0.store(head.wrapping_add(1), Ordering::SeqCst);
        if ring.waiting.0.load(Ordering::SeqCst) != 0 {
            futex_wake(&ring.head.0);
        }
    }

    fn local_addr(&self) -> SocketAddr {
        SHM_PEER
    }

    fn set_spin(&mut self, limit: Duration) {
        self.spin = SpinBudget::new(limit);
    }

    fn dropped_datagrams(&self) -> u64 {
        let c = &self.counters;
        c.dropped_full + c.dropped_large + c.refused_slots
    }

    fn last_arrival(&self) -> Option<Instant> {
        let posted = self.last_posted_ns?;
        let age = monotonic_ns().saturating_sub(posted);
        Instant::now().checked_sub(Duration::from_nanos(age))
    }

    /// Every slot carries its posting time.
    fn stamp_arrivals(&mut self) -> bool {
        true
    }
}

impl ShmTransport {
    fn outbound_of<'a>(&self, map: &'a Mapping) -> &'a Ring {
        map.ring(match self.side {
            Side::Autopilot => Side::Plant,
            Side::Plant => Side::Autopilot,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(name: &str) -> (ShmTransport, ShmTransport) {
        let path = std::env::temp_dir().join(format!("kestrel-shm-{name}-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let autopilot = ShmTransport::create(&path, Side::Autopilot).unwrap();
        let plant = ShmTransport::attach(&path, Side::Plant).unwrap();
        (autopilot, plant)
    }

    fn heartbeat() -> Vec<u8> {
        crate::link::codec::encode_v2(
            crate::link::codec::header(1, 1, 0),
            &mavlink::dialects::common::MavMessage::HEARTBEAT(Default::default()),
        )
    }

    #[test]
    fn datagrams_cross_both_ways_in_order() {
        let (mut a, mut p) = pair("order");
        let hb = heartbeat();
        for _ in 0..3 {
            p.send_to(SHM_PEER, &hb);
        }
        for _ in 0..3 {
            let (from, batch) = a.recv(Duration::from_millis(100)).expect("a datagram");
            assert_eq!(from, SHM_PEER);
            assert_eq!(batch.messages.len(), 1);
        }
        assert!(a.recv(Duration::ZERO).is_none());
        a.send_to(SHM_PEER, &hb);
        assert_eq!(
            p.recv(Duration::from_millis(100)).unwrap().1.messages.len(),
            1
        );
        assert!(a.last_arrival().is_some());
    }

    #[test]
    fn the_name_goes_once_the_peer_has_spoken() {
        let path = std::env::temp_dir().join(format!("kestrel-shm-unlink-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let mut a = ShmTransport::create(&path, Side::Autopilot).unwrap();
        let mut p = ShmTransport::attach(&path, Side::Plant).unwrap();
        assert!(path.exists());
        p.send_to(SHM_PEER, &heartbeat());
        a.recv(Duration::from_millis(100)).unwrap();
        assert!(!path.exists());
        // and a file that is not a mapping is refused, by its size or, the right size, by its
        // magic word
        std::fs::write(&path, b"not a mapping").unwrap();
        let e = ShmTransport::attach(&path, Side::Plant).err().unwrap();
        assert!(e.to_string().contains("(size)"), "{e}");
        std::fs::write(&path, vec![0u8; std::mem::size_of::<Layout>()]).unwrap();
        let e = ShmTransport::attach(&path, Side::Plant).err().unwrap();
        assert!(e.to_string().contains("(magic)"), "{e}");
        // a path that exists is not taken over, nor removed
        assert!(ShmTransport::create(&path, Side::Autopilot).is_err());
        assert!(path.exists());
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_new_mapping_is_the_user_s_alone() {
        use std::os::unix::fs::PermissionsExt;
        let path = std::env::temp_dir().join(format!("kestrel-shm-mode-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let _a = ShmTransport::create(&path, Side::Autopilot).unwrap();
        let meta = std::fs::metadata(&path).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        assert_eq!(meta.len() as usize, std::mem::size_of::<Layout>());
    }

    #[test]
    fn a_full_ring_drops_and_counts_and_a_wait_times_out() {
        let (mut a, mut p) = pair("full");
        let hb = heartbeat();
        for _ in 0..SLOTS + 2 {
            p.send_to(SHM_PEER, &hb);
        }
        assert_eq!(p.counters.dropped_full, 2);
        p.send_to(SHM_PEER, &vec![0u8; MAX_DATAGRAM + 1]);
        assert_eq!(p.counters.dropped_large, 1);
        for _ in 0..SLOTS {
            assert!(a.recv(Duration::ZERO).is_some());
        }
        let t = Instant::now();
        assert!(a.recv(Duration::from_millis(20)).is_none());
        assert!(t.elapsed() >= Duration::from_millis(20));
    }

    #[test]
    fn a_peer_s_nonsense_is_refused_not_trusted() {
        let (mut a, mut p) = pair("nonsense");
        p.send_to(SHM_PEER, &heartbeat());
        // a length past the slot
        a.inbound().slots[0].len.store(u32::MAX, Ordering::Relaxed);
        assert!(a.recv(Duration::ZERO).is_none());
        assert_eq!(a.counters.refused_slots, 1);
        // a head no ring can have
        a.inbound().head.0.store(1000, Ordering::Release);
        assert!(a.recv(Duration::ZERO).is_none());
        assert_eq!(a.counters.refused_slots, 2);
        // and the link goes on from the peer's head
        p.send_to(SHM_PEER, &heartbeat());
        assert!(a.recv(Duration::from_millis(100)).is_some());
        // garbage bytes decode as garbage
        p.send_to(SHM_PEER, &[0xfd, 1, 2, 3]);
        assert!(a.recv(Duration::from_millis(100)).unwrap().1.garbage);
    }

    #[test]
    fn a_ping_pong_across_threads_loses_nothing_and_keeps_the_order() {
        // the lockstep pattern, with the spin on: each side waits for the other's numbered
        // datagram; a lost wake-up would stall a side until its 20 s timeout and fail here
        let (mut a, mut p) = pair("pingpong");
        a.set_spin(Duration::from_micros(20));
        p.set_spin(Duration::from_micros(20));
        let seq = |n: u8| {
            crate::link::codec::encode_v2(
                crate::link::codec::header(1, 1, n),
                &mavlink::dialects::common::MavMessage::HEARTBEAT(Default::default()),
            )
        };
        const ROUNDS: u32 = 5_000;
        let echo = std::thread::spawn(move || {
            for _ in 0..ROUNDS {
                let (_, batch) = a
                    .recv(Duration::from_secs(20))
                    .expect("the plant's datagram");
                let n = batch.messages[0].header.sequence;
                a.send_to(SHM_PEER, &seq(n));
            }
            a.counters
        });
        for k in 0..ROUNDS {
            p.send_to(SHM_PEER, &seq(k as u8));
            let (_, batch) = p
                .recv(Duration::from_secs(20))
                .expect("the autopilot's answer");
            assert_eq!(batch.messages[0].header.sequence, k as u8);
        }
        assert_eq!(echo.join().unwrap(), ShmCounters::default());
        assert_eq!(p.counters, ShmCounters::default());
    }

    #[test]
    fn a_sleeping_receiver_is_woken_by_a_post_and_by_a_waker() {
        let (mut a, p) = pair("wake");
        let waker = a.waker();
        let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let done2 = done.clone();
        let t = std::thread::spawn(move || {
            let mut p = p;
            std::thread::sleep(Duration::from_millis(20));
            p.send_to(SHM_PEER, &heartbeat());
            // then wakes without posting until the receiver has returned (a wake before it
            // sleeps would be lost, and a loaded machine may delay it)
            while !done2.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(10));
                waker.wake();
            }
            p
        });
        assert!(a.recv(Duration::from_secs(20)).is_some());
        let woken = Instant::now();
        assert!(a.recv(Duration::from_secs(20)).is_none());
        done.store(true, Ordering::SeqCst);
        assert!(
            woken.elapsed() < Duration::from_secs(20),
            "the waker did not wake the receive"
        );
        t.join().unwrap();
    }
}
