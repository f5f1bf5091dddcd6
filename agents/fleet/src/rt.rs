//! Real-time scheduling for the nodes of a real-time fleet: a node that asks for it runs every
//! thread (its own, tokio's and zenoh's, all created after the call inherit it) under
//! `SCHED_FIFO`, so a tick is not delayed by ordinary processes. This needs `CAP_SYS_NICE` or an
//! `rtprio` limit (`ulimit -r`); without them the node keeps normal scheduling and says so. The
//! kernel's RT throttling (`kernel.sched_rt_runtime_us`, 95% by default) keeps the machine
//! responsive.

use thread_priority::unix::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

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

/// [`request_fifo`] if `priority` > 0, logging the outcome (a failure is not fatal).
pub fn apply(priority: u8, node: &str) {
    if priority == 0 {
        return;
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
