//! Where the two processes run: `--pin`'s choice of CPU (beside the caller's, by default,
//! when unpaced), how long receives spin, and the system calls that read and set it.

/// How an unpaced pair is placed, and how long its receives may spin, µs.
#[derive(Debug, PartialEq, Eq)]
pub(super) struct Placement {
    pub(super) cpu: Option<usize>,
    pub(super) spin_us: u64,
}

/// Unpaced shared memory without pinning spins this long by default, µs: a post is seen in
/// well under a µs across cores, and the spin only runs while the peer is on another CPU.
const SHM_SPIN_US: u64 = 50;

/// Where `--pin` puts the pair and how long it spins (`--spin-us`, else a default). "auto",
/// unpaced: both run on one CPU, the one after the CPU the caller (the parent process: a
/// script watching the run, a campaign's worker) last ran on, so that the caller keeps a CPU
/// of its own (on the 2-core machine a watching script on the pair's CPU took lockstep from
/// about 300x to 180-210x); a wake-up across cores costs ~50 µs here, and over shared memory
/// the pair apart and spinning was faster on average but not steadier (README, Performance).
/// Unpinned ("none"), shared memory spins for up to [`SHM_SPIN_US`] while the peer is on
/// another CPU.
pub(super) fn placement(
    pin: &str,
    speed: &str,
    shm: bool,
    spin_us: Option<u64>,
) -> Result<Placement, String> {
    let unpaced = speed == "max";
    let cpu = match pin {
        "none" => None,
        "auto" if unpaced => {
            // SAFETY: no arguments; returns the calling thread's CPU or -1
            let own = usize::try_from(unsafe { libc::sched_getcpu() }).ok();
            own.map(|own| beside_caller(caller_cpu(), &allowed_cpus(), own))
        }
        "auto" => None,
        n => Some(
            n.parse()
                .map_err(|_| format!("--pin {n}: give a CPU number, auto or none"))?,
        ),
    };
    let spin_us = spin_us.unwrap_or(if shm && unpaced && cpu.is_none() {
        SHM_SPIN_US
    } else {
        0
    });
    Ok(Placement { cpu, spin_us })
}

/// The CPU for an "auto" pair: the first of `allowed` after the caller's CPU (cyclic), so
/// that the two do not share one; this process's own CPU when there is no other (one CPU
/// allowed) or the caller's is not known.
fn beside_caller(caller: Option<usize>, allowed: &[usize], own: usize) -> usize {
    match caller {
        Some(c) if allowed.len() > 1 => allowed
            .iter()
            .copied()
            .find(|&k| k > c)
            .unwrap_or(allowed[0]),
        _ => own,
    }
}

/// The CPU the parent process last ran on (/proc/PPID/stat, field 39), if it can be read.
fn caller_cpu() -> Option<usize> {
    let stat = std::fs::read_to_string(format!(
        "/proc/{}/stat",
        std::os::unix::process::parent_id()
    ))
    .ok()?;
    // the fields after the command name, which is in parentheses and may hold spaces
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(36)?.parse().ok()
}

/// The CPUs this process may run on, in order.
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it; CPU_ISSET reads within it
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return vec![];
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&k| libc::CPU_ISSET(k, &set))
            .collect()
    }
}

/// Runs this process (its threads to come, and the children it starts) on one CPU.
pub(super) fn pin_to(cpu: usize) -> Result<(), String> {
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET stays within it for cpu < CPU_SETSIZE
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(format!("--pin {cpu}: no such CPU"));
        }
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!("--pin {cpu}: {}", std::io::Error::last_os_error()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_puts_the_pair_beside_its_caller() {
        assert_eq!(beside_caller(Some(0), &[0, 1], 0), 1);
        assert_eq!(beside_caller(Some(1), &[0, 1], 1), 0);
        assert_eq!(beside_caller(Some(2), &[0, 1, 2, 3], 2), 3);
        assert_eq!(beside_caller(Some(3), &[0, 1, 2, 3], 0), 0);
        // a caller outside the allowed set: the next allowed one
        assert_eq!(beside_caller(Some(0), &[2, 3], 2), 2);
        // one CPU, or the caller unknown: where this process runs
        assert_eq!(beside_caller(Some(0), &[0], 0), 0);
        assert_eq!(beside_caller(None, &[0, 1], 1), 1);
        // this test's own parent (cargo) ran on some CPU
        assert!(caller_cpu().is_some());
        assert!(!allowed_cpus().is_empty());
    }

    #[test]
    fn auto_pins_unpaced_runs_and_unpinned_shared_memory_spins() {
        for shm in [false, true] {
            let p = placement("auto", "max", shm, None).unwrap();
            assert!(p.cpu.is_some());
            assert_eq!(p.spin_us, 0);
        }
        let shm = placement("none", "max", true, None).unwrap();
        assert_eq!((shm.cpu, shm.spin_us), (None, SHM_SPIN_US));
        assert_eq!(placement("none", "max", false, None).unwrap().spin_us, 0);
        // paced: nowhere, no spin; a given spin or CPU wins
        assert_eq!(
            placement("auto", "1", true, None).unwrap(),
            Placement {
                cpu: None,
                spin_us: 0
            }
        );
        assert_eq!(placement("auto", "max", true, Some(0)).unwrap().spin_us, 0);
        assert_eq!(
            placement("0", "max", true, None).unwrap(),
            Placement {
                cpu: Some(0),
                spin_us: 0
            }
        );
        assert!(placement("x", "max", false, None).is_err());
    }
}
