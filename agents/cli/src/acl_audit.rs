//! The router's count of messages its access control denied. zenoh reports each decision only as
//! a TRACE event of its access-control interceptor; this layer, installed in `pliant router`
//! alone, counts the denials (and keeps the latest) so the router can log them once a second and
//! report the total when it stops. Only ingress denials count (see [`AclAudit`]).
//!
//! Not every "unauthorized" event is a message: when a key expression is first seen, zenoh 1.10
//! computes and caches the decision for each of its [`CACHED_DECISIONS`] message kinds
//! (`compute_keyexpr_cache` in `access_control.rs`), logging each, right after a "caching
//! permissions" event on the same thread; those are skipped. (With one subject per user, as
//! `pliant_fleet::secure` writes, each decision is one event.)

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::{Context, Layer};

/// The tracing target of zenoh's access-control decisions.
pub const ACL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

/// Decisions zenoh logs when it caches a key expression's permissions (9 message kinds).
pub const CACHED_DECISIONS: u32 = 9;

static DENIED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Decision events still to skip on this thread (a cache being computed).
    static SKIP: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}
static LATEST: Mutex<Option<String>> = Mutex::new(None);

/// Messages denied so far, and the latest denial's text.
pub fn denied() -> (u64, Option<String>) {
    let latest = LATEST.lock().map(|l| l.clone()).unwrap_or(None);
    (DENIED.load(Ordering::Relaxed), latest)
}

/// Counts zenoh's "... is unauthorized to ..." events.
#[derive(Debug, Default)]
pub struct AclAudit;

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for AclAudit {
    fn on_event(&self, event: &tracing::Event<'_>, _: Context<'_, S>) {
        if !event.metadata().target().starts_with(ACL_TARGET) {
            return;
        }
        let mut m = Message(String::new());
        event.record(&mut m);
        if m.0.contains("caching permissions for") {
            SKIP.with(|s| s.set(CACHED_DECISIONS));
            return;
        }
        let decision = m.0.contains(" is unauthorized to ") || m.0.contains(" is authorized to ");
        if decision && SKIP.with(|s| s.get()) > 0 {
            SKIP.with(|s| s.set(s.get() - 1));
            return;
        }
        // Ingress only: a node trying to publish, declare or query what it may not. Egress
        // denials are the filtering of what a subscriber receives (an observer subscribed to the
        // whole fleet is not sent its commands), not an attempt.
        if m.0.contains(" is unauthorized to ") && m.0.contains("(ingress)") {
            DENIED.fetch_add(1, Ordering::Relaxed);
            if let Ok(mut l) = LATEST.lock() {
                *l = Some(m.0);
            }
        }
    }
}
