//! Real-time scheduling for the nodes of a real-time fleet: a node that asks for it runs every
//! thread (its own, tokio's and zenoh's, all created after the call inherit it) under
//! `SCHED_FIFO`, so a tick is not delayed by ordinary processes. This needs `CAP_SYS_NICE` or an
//! `rtprio` limit (`ulimit -r`); without them the node keeps normal scheduling and says so. The
//! kernel's RT throttling (`kernel.sched_rt_runtime_us`, 95% by default) keeps the machine
//! responsive. A real-time node also locks its memory (`mlockall`): its code and data are never
//! paged out, so a rarely taken path does not stall a tick on a page fault (future allocations
//! are locked too where the memlock limit is unlimited, e.g. as root). The threads that serve
//! watchers (telemetry) leave `SCHED_FIFO` again ([`leave_realtime`]). Also the wall-clock wait
//! of a tick start ([`sleep_until`]).

use thread_priority::unix::{
    set_thread_priority_and_policy, thread_native_id, thread_schedule_policy, NormalThreadSchedulePolicy,
    RealtimeThreadSchedulePolicy, ThreadSchedulePolicy,
};
use thread_priority::{ThreadPriority, ThreadPriorityOsValue, ThreadPriorityValue};

/// Puts the calling thread, and every thread it creates afterwards, under `SCHED_FIFO` at
/// `priority` (1-99). Call it first thing, before any runtime starts.
pub fn request_fifo(priority: u8) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!("SCHED_FIFO priority must be 1-99, got {priority}"));
    }
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

/// The last part of a wait for a tick start spent spinning, not sleeping ([`sleep_until`]).
pub const SPIN: std::time::Duration = std::time::Duration::from_micros(200);

/// Waits until `due` on the wall clock: sleeps, then spins the last [`SPIN`] (a sleep wakes late
/// by up to the scheduler's slack; a spin does not).
pub fn sleep_until(due: std::time::Instant) {
    let now = std::time::Instant::now();
    if due > now + SPIN {
        std::thread::sleep(due - now - SPIN);
    }
    while std::time::Instant::now() < due {
        std::hint::spin_loop();
    }
}

/// Puts the calling thread back under normal scheduling (`SCHED_OTHER`, nice 0) if it inherited
/// a real-time policy; returns whether it did. For a real-time node's threads that serve watchers
/// (telemetry): their work grows with the watchers' demand and must never take a CPU from a tick.
pub fn leave_realtime() -> Result<bool, String> {
    match thread_schedule_policy().map_err(|e| format!("{e:?}"))? {
        ThreadSchedulePolicy::Realtime(_) => set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Os(ThreadPriorityOsValue::default()),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        )
        .map(|()| true)
        .map_err(|e| format!("{e:?}")),
        ThreadSchedulePolicy::Normal(_) => Ok(false),
    }
}

/// Locks the process's current memory, and its future memory if the memlock limit is unlimited;
/// returns whether future memory is locked.
#[cfg(target_os = "linux")]
pub fn lock_memory() -> Result<bool, String> {
    use nix::sys::mman::{mlockall, MlockAllFlags};
    use nix::sys::resource::{getrlimit, Resource, RLIM_INFINITY};
    let unlimited = getrlimit(Resource::RLIMIT_MEMLOCK).is_ok_and(|(soft, _)| soft == RLIM_INFINITY);
    let flags =
        if unlimited { MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE } else { MlockAllFlags::MCL_CURRENT };
    mlockall(flags).map(|()| unlimited).map_err(|e| e.to_string())
}

/// Not available off Linux.
#[cfg(not(target_os = "linux"))]
pub fn lock_memory() -> Result<bool, String> {
    Err("memory locking is only requested on Linux".into())
}

/// [`request_fifo`] and [`lock_memory`] if `priority` > 0, logging the outcome (a failure is not
/// fatal).
pub fn apply(priority: u8, node: &str) {
    if priority == 0 {
        return;
    }
    match lock_memory() {
        Ok(future) => tracing::info!(node, future, "memory locked"),
        Err(err) => tracing::warn!(node, %err, "could not lock memory (mlockall): page faults may stall ticks"),
    }
    match request_fifo(priority) {
        Ok(()) => tracing::info!(node, priority, "running under SCHED_FIFO"),
        Err(err) => tracing::warn!(
            node,
            priority,
            %err,
            "could not get SCHED_FIFO (needs CAP_SYS_NICE or `ulimit -r`): normal scheduling, expect more deadline misses"
        ),
    }
}
