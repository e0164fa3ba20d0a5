//! The OS side of real time, the only module of the daemon that touches libc: memory locking
//! (`mlockall`), SCHED_FIFO and CPU affinity for the control thread (`thread-priority`,
//! `sched_setaffinity`), stack pre-faulting, the CPU wake-up latency request
//! (`/dev/cpu_dma_latency`, as cyclictest does), and [`WallClock`], absolute sleeps on
//! CLOCK_MONOTONIC with `clock_nanosleep(TIMER_ABSTIME)`. Errors say which limit to raise.

use std::time::{Duration, Instant};

use thiserror::Error;
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadSchedulePolicy,
};

use super::cycle::Clock;

/// Why real-time operation was refused.
#[derive(Debug, Error)]
pub enum RtError {
    /// `mlockall` failed.
    #[error(
        "mlockall refused ({0}): raise the locked-memory limit (LimitMEMLOCK=infinity in the \
         unit, `ulimit -l unlimited`, or CAP_IPC_LOCK)"
    )]
    MemLock(std::io::Error),
    /// The locked-memory limit is too small for everything to stay locked (a later thread
    /// or allocation would fail).
    #[error(
        "the locked-memory limit is {have_kib} KiB, finforced needs {need_mib} MiB locked: raise \
         it (LimitMEMLOCK=infinity in the unit, `ulimit -l unlimited`, or CAP_IPC_LOCK)"
    )]
    MemLockLimit {
        /// RLIMIT_MEMLOCK, KiB.
        have_kib: u64,
        /// What is needed, MiB.
        need_mib: u64,
    },
    /// SCHED_FIFO refused.
    #[error(
        "SCHED_FIFO priority {priority} refused ({why}): raise the real-time priority limit \
         (LimitRTPRIO={priority} in the unit, `ulimit -r {priority}`, or CAP_SYS_NICE)"
    )]
    Sched {
        /// Asked priority.
        priority: u8,
        /// The OS's answer.
        why: String,
    },
    /// Pinning to the CPU failed.
    #[error("pinning the control thread to CPU {cpu} refused ({err}): is the CPU online and allowed (cpuset, AllowedCPUs=)?")]
    Affinity {
        /// Asked CPU.
        cpu: usize,
        /// The OS error.
        err: std::io::Error,
    },
}

/// Ask the kernel's PM QoS to keep every CPU's wake-up latency at most `us` (0: no deep idle
/// states) for as long as the returned file stays open: `/dev/cpu_dma_latency`, what
/// cyclictest does. Without it an idle CPU sleeps deep and every wake-up of the control
/// thread pays the exit (tens of us on this project's machines, see docs/bench.md).
pub fn hold_cpu_wakeup_latency(us: u32) -> Result<std::fs::File, std::io::Error> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")?;
    let v = i32::try_from(us).unwrap_or(i32::MAX);
    f.write_all(&v.to_ne_bytes())?;
    Ok(f)
}

/// Locked memory the daemon needs: its threads' stacks, heap, the socket and the
/// shared-memory services, with room to spare.
pub const LOCKED_MIB: u64 = 64;

/// CAP_IPC_LOCK's bit in the capability sets (linux/capability.h).
const CAP_IPC_LOCK: u32 = 14;

/// Whether this process holds capability `bit` in its effective set (`CapEff` in
/// /proc/self/status; false when that cannot be read).
fn has_effective_cap(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| effective_caps(&s))
        .is_some_and(|caps| caps >> bit & 1 == 1)
}

/// The `CapEff:` mask of a /proc/PID/status text.
fn effective_caps(status: &str) -> Option<u64> {
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:"))?;
    u64::from_str_radix(hex.trim(), 16).ok()
}

/// Lock all current and future memory of the process, after checking that the limit leaves
/// room for what comes later (with MCL_FUTURE a too-small limit makes later thread creation
/// and allocation fail).
pub fn lock_memory() -> Result<(), RtError> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `lim` is a valid rlimit to write.
    let r = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
    // root, or CAP_IPC_LOCK (the unit's AmbientCapabilities): mlockall ignores the limit
    // SAFETY: geteuid has no preconditions.
    let privileged = unsafe { libc::geteuid() } == 0 || has_effective_cap(CAP_IPC_LOCK);
    if r == 0
        && !privileged
        && lim.rlim_cur != libc::RLIM_INFINITY
        && lim.rlim_cur < LOCKED_MIB << 20
    {
        return Err(RtError::MemLockLimit {
            have_kib: lim.rlim_cur >> 10,
            need_mib: LOCKED_MIB,
        });
    }
    // SAFETY: mlockall has no memory-safety preconditions; it only changes paging.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(RtError::MemLock(std::io::Error::last_os_error()))
    }
}

/// Touch `bytes` of stack so that the control thread never page-faults on it.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 4096;
    let mut buf = [0u8; CHUNK];
    for _ in 0..bytes / CHUNK {
        std::hint::black_box(&mut buf);
    }
    fn deep(n: usize) -> u8 {
        let page = std::hint::black_box([1u8; 4096]);
        if n == 0 {
            page[0]
        } else {
            deep(n - 1).wrapping_add(page[4095])
        }
    }
    std::hint::black_box(deep(bytes / 4096));
}

/// Make the calling thread SCHED_FIFO at `priority`, pinned to `cpu` when given.
pub fn make_realtime(priority: u8, cpu: Option<usize>) -> Result<(), RtError> {
    if let Some(cpu) = cpu {
        pin_to(cpu)?;
    }
    let p = ThreadPriority::Crossplatform(
        priority
            .try_into()
            .map_err(|why: String| RtError::Sched { priority, why })?,
    );
    set_thread_priority_and_policy(
        thread_native_id(),
        p,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| RtError::Sched {
        priority,
        why: match e {
            thread_priority::Error::OS(libc::EPERM) => "EPERM, not permitted".into(),
            e => e.to_string(),
        },
    })
}

fn pin_to(cpu: usize) -> Result<(), RtError> {
    // SAFETY: cpu_set_t is plain data; zeroed is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    if cpu >= 8 * std::mem::size_of::<libc::cpu_set_t>() {
        return Err(RtError::Affinity {
            cpu,
            err: std::io::Error::from_raw_os_error(libc::EINVAL),
        });
    }
    // SAFETY: cpu is within the set's size (checked above); `set` is a valid cpu_set_t.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 is the calling thread; the pointer and size describe `set`.
    let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) };
    if r == 0 {
        Ok(())
    } else {
        Err(RtError::Affinity {
            cpu,
            err: std::io::Error::last_os_error(),
        })
    }
}

/// Real time: `Instant` (CLOCK_MONOTONIC on Linux) with absolute sleeps on the same clock.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    base: Instant,
    base_ns: i128,
}

/// CLOCK_MONOTONIC now, ns (the clock every finforce process shares: cross-process latency).
pub fn monotonic_now_ns() -> u64 {
    u64::try_from(monotonic_ns()).unwrap_or(0)
}

fn monotonic_ns() -> i128 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)
}

/// Sleep until CLOCK_MONOTONIC reaches `ns` (absolute: never early, restarted on a signal).
pub fn sleep_until_mono_ns(ns: u64) {
    sleep_until_ns(i128::from(ns));
}

fn sleep_until_ns(ns: i128) {
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid absolute time; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// CPU time this process has used (every thread), ns.
pub fn process_cpu_ns() -> u64 {
    cpu_clock_ns(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// CPU time the calling thread has used, ns.
pub fn thread_cpu_ns() -> u64 {
    cpu_clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn cpu_clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; the process and thread CPU clocks always
    // exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    u64::try_from(i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)).unwrap_or(0)
}

/// Let this thread's timed sleeps end within `ns` of their deadline (the kernel's default
/// slack for a normal thread is 50 us; a real-time thread has none).
pub fn set_timer_slack_ns(ns: u64) -> Result<(), std::io::Error> {
    // SAFETY: PR_SET_TIMERSLACK takes an integer; no memory is passed.
    let r = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

impl WallClock {
    /// A clock whose `Instant`s map onto CLOCK_MONOTONIC.
    pub fn new() -> Self {
        Self {
            base: Instant::now(),
            base_ns: monotonic_ns(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now(&mut self) -> Instant {
        Instant::now()
    }

    fn sleep_until(&mut self, t: Instant) {
        if let Some(d) = t.checked_duration_since(self.base) {
            sleep_until_ns(self.base_ns + d.as_nanos() as i128);
        }
    }

    fn receive_deadline(&mut self, sync: Instant, nominal: Duration) -> Instant {
        sync + nominal
    }

    fn lockstep(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_effective_capabilities_come_from_cap_eff() {
        let status = "Name:\tfinforced\nCapInh:\t0000000000804000\nCapPrm:\t0000000000804000\n\
                      CapEff:\t0000000000804000\nCapBnd:\t000001ffffffffff\n";
        let caps = effective_caps(status).unwrap();
        assert_eq!(caps >> CAP_IPC_LOCK & 1, 1);
        assert_eq!(caps >> 23 & 1, 1); // CAP_SYS_NICE
        assert_eq!(caps & 1, 0);
        assert_eq!(effective_caps("CapEff:\tzz\n"), None);
        assert_eq!(effective_caps("Name:\tx\n"), None);
        // this process's own status parses
        assert!(std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| effective_caps(&s))
            .is_some());
    }

    #[test]
    fn absolute_sleeps_never_wake_early() {
        let mut c = WallClock::new();
        for _ in 0..20 {
            let t = c.now() + Duration::from_micros(500);
            c.sleep_until(t);
            assert!(Instant::now() >= t);
        }
        // a deadline in the past returns at once
        let past = c.now() - Duration::from_millis(5);
        c.sleep_until(past);
    }

    #[test]
    fn refusals_name_the_limit() {
        let e = RtError::Sched {
            priority: 80,
            why: "EPERM".into(),
        };
        assert!(e.to_string().contains("LimitRTPRIO=80"));
        let e = RtError::MemLock(std::io::Error::from_raw_os_error(libc::ENOMEM));
        assert!(e.to_string().contains("LimitMEMLOCK"));
    }
}
