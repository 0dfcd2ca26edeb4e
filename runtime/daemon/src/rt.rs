//! Real-time settings of the daemon's threads: SCHED_FIFO, affinity, mlockall.
//!
//! `[realtime]` in the configuration gives each class of thread — the driver thread (`mcu`:
//! serial link, drivers, attitude and, in one process, the controller), the controller in a
//! thread of its own, the watchdog, every other component — a SCHED_FIFO priority and a CPU
//! set, and locks the daemon's memory. Each thread applies its own settings when it starts, before its
//! component runs ([`apply_to_this_thread`]); the memory is locked once, before the threads
//! start ([`lock_memory`]).
//!
//! What the system refuses (no CAP_SYS_NICE and RLIMIT_RTPRIO below the priority; a limited
//! RLIMIT_MEMLOCK without CAP_IPC_LOCK) is never a failure: one warning per kind, naming what
//! was refused and how to allow it, then normal scheduling.

use std::sync::atomic::{AtomicBool, Ordering};

use nix::errno::Errno;
use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};
use pipebot_config::RealtimeConfig;

/// Which real-time settings a component's thread gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThreadClass {
    /// The driver thread (`mcu`): serial link, drivers, attitude, controller in-process.
    Driver,
    /// The controller in a thread of its own (`--only controller`).
    Controller,
    /// The watchdog, which arms the motors: starved past the safety timeout, it brakes them.
    Watchdog,
    /// Every other component.
    Other,
}

impl ThreadClass {
    /// The class of the component called `name` (as in `pipebot run --only`).
    pub fn of(name: &str) -> Self {
        match name {
            "mcu" => Self::Driver,
            "controller" => Self::Controller,
            "watchdog" => Self::Watchdog,
            _ => Self::Other,
        }
    }

    /// SCHED_FIFO priority (1–99) of this class; 0: normal scheduling.
    pub fn priority(self, rt: &RealtimeConfig) -> u8 {
        match self {
            Self::Driver => rt.driver_priority,
            Self::Controller => rt.controller_priority,
            Self::Watchdog => rt.watchdog_priority,
            Self::Other => rt.other_priority,
        }
    }

    /// CPUs this class may run on; empty: any.
    pub fn cpus(self, rt: &RealtimeConfig) -> &[u16] {
        match self {
            Self::Driver => &rt.driver_cpus,
            Self::Controller => &rt.controller_cpus,
            Self::Watchdog | Self::Other => &rt.other_cpus,
        }
    }
}

/// One warning per kind of refusal for the whole process, however many threads meet it.
static WARNED_SCHEDULER: AtomicBool = AtomicBool::new(false);
static WARNED_AFFINITY: AtomicBool = AtomicBool::new(false);
static WARNED_MEMLOCK: AtomicBool = AtomicBool::new(false);

fn first_time(flag: &AtomicBool) -> bool {
    !flag.swap(true, Ordering::Relaxed)
}

/// Capability numbers of linux/capability.h.
const CAP_IPC_LOCK: u32 = 14;

/// Whether this process has capability `cap` in its effective set (from /proc/self/status,
/// so no capability library is needed for one bit).
fn has_capability(cap: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        })
        .is_some_and(|mask| mask & (1u64 << cap) != 0)
}

/// A resource limit's soft value as text for a message ("unlimited" or the number).
fn limit_text(resource: Resource, unit_div: u64) -> String {
    match getrlimit(resource) {
        Ok((soft, _)) if soft == RLIM_INFINITY => "unlimited".to_owned(),
        Ok((soft, _)) => (soft / unit_div).to_string(),
        Err(e) => format!("unknown ({e})"),
    }
}

/// Locks the daemon's memory, present and future, as it is touched (`mlockall(MCL_CURRENT |
/// MCL_FUTURE | MCL_ONFAULT)`), when
/// `[realtime]` asks for it; call once, before the component threads start. With a limited
/// RLIMIT_MEMLOCK and without CAP_IPC_LOCK it is skipped with a warning: once all future
/// mappings are locked, every allocation beyond the limit (a thread stack, a bus segment)
/// would fail later, at a worse moment.
pub fn lock_memory(rt: &RealtimeConfig) {
    if !rt.enabled || !rt.lock_memory {
        return;
    }
    let unlimited = matches!(getrlimit(Resource::RLIMIT_MEMLOCK), Ok((s, _)) if s == RLIM_INFINITY);
    if !unlimited && !has_capability(CAP_IPC_LOCK) {
        if first_time(&WARNED_MEMLOCK) {
            tracing::warn!(
                "real-time: memory locking (mlockall) refused: RLIMIT_MEMLOCK is {} KiB and \
                 CAP_IPC_LOCK is missing; allow it with LimitMEMLOCK=infinity in the unit (or \
                 `ulimit -l unlimited`, or AmbientCapabilities=CAP_IPC_LOCK); running with \
                 memory unlocked",
                limit_text(Resource::RLIMIT_MEMLOCK, 1024)
            );
        }
        return;
    }
    match mlockall_on_fault() {
        Ok(()) => tracing::info!(
            "real-time: memory locked (mlockall current and future, on fault; the real-time \
             threads' stacks pre-faulted)"
        ),
        Err(e) => {
            if first_time(&WARNED_MEMLOCK) {
                tracing::warn!(
                    "real-time: memory locking (mlockall) refused: {e} (RLIMIT_MEMLOCK {} KiB); \
                     allow it with LimitMEMLOCK=infinity in the unit (or AmbientCapabilities=\
                     CAP_IPC_LOCK); running with memory unlocked",
                    limit_text(Resource::RLIMIT_MEMLOCK, 1024)
                );
            }
        }
    }
}

/// Applies the settings of `class` to the calling thread: CPU affinity, SCHED_FIFO at the
/// class's priority, and a pre-faulted stack for a real-time thread. Refusals are warned
/// about once per kind; the thread then keeps normal scheduling.
pub fn apply_to_this_thread(rt: &RealtimeConfig, class: ThreadClass) {
    if !rt.enabled {
        return;
    }
    let name = std::thread::current()
        .name()
        .unwrap_or("unnamed")
        .to_owned();
    let cpus = class.cpus(rt);
    let pinned = !cpus.is_empty() && set_affinity(cpus, &name);
    let priority = class.priority(rt);
    // The limit that allows every class, for the warning's advice.
    let highest = rt
        .driver_priority
        .max(rt.controller_priority)
        .max(rt.watchdog_priority)
        .max(rt.other_priority);
    let fifo = priority > 0 && set_fifo(priority, highest, &name);
    if fifo {
        prefault_stack(rt.prefault_stack_kib as usize);
    }
    if fifo || pinned {
        tracing::info!(
            thread = %name,
            policy = if fifo { "SCHED_FIFO" } else { "SCHED_OTHER" },
            priority = if fifo { priority } else { 0 },
            cpus = ?cpus,
            "real-time settings applied"
        );
    }
}

fn set_affinity(cpus: &[u16], thread: &str) -> bool {
    use nix::sched::{CpuSet, sched_setaffinity};
    use nix::unistd::Pid;
    let mut set = CpuSet::new();
    for cpu in cpus {
        // The configuration allows CPUs below 1024, CpuSet's size.
        if set.set(usize::from(*cpu)).is_err() {
            continue;
        }
    }
    // Pid 0: the calling thread (Linux schedules threads, not processes).
    match sched_setaffinity(Pid::from_raw(0), &set) {
        Ok(()) => true,
        Err(e) => {
            if first_time(&WARNED_AFFINITY) {
                let online = std::thread::available_parallelism().map_or(0, usize::from);
                let why = if e == Errno::EINVAL {
                    format!("none of these CPUs is online or allowed (this machine has {online})")
                } else {
                    e.to_string()
                };
                tracing::warn!(
                    "real-time: CPU affinity {cpus:?} for thread {thread} refused: {why}; fix \
                     realtime.*_cpus in the configuration; running on any CPU"
                );
            }
            false
        }
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`: pages are locked once touched, so a
/// thread's 2 MiB stack costs what it uses (plus what is pre-faulted), not 2 MiB of RAM each —
/// without `MCL_ONFAULT` the daemon's resident memory grew from 34 MB to 61 MB.
#[allow(unsafe_code)] // FFI: nix's mlockall has no MCL_ONFAULT on glibc.
fn mlockall_on_fault() -> Result<(), Errno> {
    // SAFETY: mlockall takes only flags and touches no memory of ours.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
    if rc == 0 { Ok(()) } else { Err(Errno::last()) }
}

#[allow(unsafe_code)] // FFI: sched_setscheduler has no safe wrapper in libc or nix.
fn set_fifo(priority: u8, highest: u8, thread: &str) -> bool {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // Children of a real-time thread (helper threads, processes) start with normal
    // scheduling: only the thread that asked for it runs SCHED_FIFO.
    let policy = libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK;
    // SAFETY: `param` is a valid, initialised sched_param that outlives the call; pid 0 is
    // the calling thread; the call only reads `param`.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 {
        return true;
    }
    let e = Errno::last();
    if first_time(&WARNED_SCHEDULER) {
        if e == Errno::EPERM {
            tracing::warn!(
                "real-time: SCHED_FIFO priority {priority} for thread {thread} refused \
                 (RLIMIT_RTPRIO is {}, no CAP_SYS_NICE); allow it with LimitRTPRIO={highest} \
                 (the highest configured priority) or more in the unit (or `ulimit -r \
                 {highest}`, or AmbientCapabilities=CAP_SYS_NICE); running with normal \
                 scheduling",
                limit_text(Resource::RLIMIT_RTPRIO, 1)
            );
        } else {
            tracing::warn!(
                "real-time: SCHED_FIFO priority {priority} for thread {thread} refused: {e}; \
                 running with normal scheduling"
            );
        }
    }
    false
}

/// Touches `kib` KiB of the calling thread's stack, so the pages are present (and, with
/// memory locked, stay) before the control loop first needs them.
fn prefault_stack(kib: usize) {
    const CHUNK_KIB: usize = 16;
    if kib == 0 {
        return;
    }
    // A zeroed local array is written page by page; black_box keeps the optimiser from
    // removing it, recursion takes the next chunk deeper down the stack.
    let chunk = [0u8; CHUNK_KIB * 1024];
    std::hint::black_box(&chunk);
    prefault_stack(kib.saturating_sub(CHUNK_KIB));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_fall_into_their_classes() {
        assert_eq!(ThreadClass::of("mcu"), ThreadClass::Driver);
        assert_eq!(ThreadClass::of("controller"), ThreadClass::Controller);
        assert_eq!(ThreadClass::of("watchdog"), ThreadClass::Watchdog);
        assert_eq!(ThreadClass::of("navigation"), ThreadClass::Other);
        let rt = RealtimeConfig {
            other_cpus: vec![0],
            ..RealtimeConfig::default()
        };
        assert_eq!(ThreadClass::Driver.priority(&rt), 80);
        assert_eq!(ThreadClass::Other.priority(&rt), 0);
        assert_eq!(ThreadClass::Other.cpus(&rt), &[0]);
        assert_eq!(ThreadClass::Watchdog.priority(&rt), 70);
        assert_eq!(ThreadClass::Watchdog.cpus(&rt), &[0]);
    }

    #[test]
    fn disabled_settings_leave_the_thread_alone() {
        let rt = RealtimeConfig::default();
        assert!(!rt.enabled);
        std::thread::spawn(move || {
            apply_to_this_thread(&rt, ThreadClass::Driver);
            // SCHED_OTHER is 0.
            let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
            let after_comm = &stat[stat.rfind(')').unwrap() + 2..];
            let policy: u32 = after_comm.split(' ').nth(38).unwrap().parse().unwrap();
            assert_eq!(policy, 0);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn prefaulting_a_megabyte_of_stack_fits_the_thread() {
        std::thread::Builder::new()
            .stack_size(2 << 20)
            .spawn(|| prefault_stack(1024))
            .unwrap()
            .join()
            .unwrap();
    }
}
