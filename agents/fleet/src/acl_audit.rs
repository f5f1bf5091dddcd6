//! A node's count of the messages its zenoh access control denied. zenoh reports each decision
//! only as a TRACE event of its access-control interceptor; this tracing layer, installed in every
//! node process, counts the denials (and keeps the latest) so the node can publish the count in
//! its [`pliant_msgs::NodeStats`]. Only ingress denials count (see [`AclAudit`]).
//!
//! Not every "unauthorized" event is a message: when a key expression is first declared, zenoh
//! 1.10 computes and caches the decision for each message kind and each subject the link matched
//! (`compute_keyexpr_cache` in `access_control.rs`; a QUIC link matches one subject per network
//! interface), logging each, right after a "caching permissions for `K`" event on the same
//! thread. Those decisions on `K` are skipped until the thread logs anything else; decisions for
//! messages then come "Using cached result", or, for a key never declared, straight from the
//! policy.
//!
//! Cost: zenoh logs a decision for every message that crosses a link. zenoh logs allowed and
//! denied decisions from different call sites, so the layer reads an event's text once per call
//! site and thread; after that an allowed decision costs one hash lookup, not a formatted string.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::{Context, Layer};

/// The tracing target of zenoh's access-control decisions.
pub const ACL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

static DENIED: AtomicU64 = AtomicU64::new(0);
static LATEST: Mutex<Option<String>> = Mutex::new(None);

/// What a call site of zenoh's access control logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Site {
    /// "... is authorized to ...".
    Allowed,
    /// Anything else: read every time.
    Other,
}

thread_local! {
    /// The key expression whose permissions this thread is caching, if it is.
    static CACHING: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
    /// Call sites already read on this thread, by their metadata's address.
    static SITES: std::cell::RefCell<HashMap<usize, Site>> = std::cell::RefCell::new(HashMap::new());
}

/// Messages denied so far in this process, and the latest denial's text.
pub fn denied() -> (u64, Option<String>) {
    let latest = LATEST.lock().map(|l| l.clone()).unwrap_or(None);
    (DENIED.load(Ordering::Relaxed), latest)
}

/// Counts zenoh's "... is unauthorized to ... (ingress)" events. Install it with a filter that
/// passes [`ACL_TARGET`] at TRACE ([`AclAudit::filter`]).
#[derive(Debug, Default)]
pub struct AclAudit;

impl AclAudit {
    /// The filter this layer needs: zenoh's access-control events at TRACE, nothing else.
    pub fn filter() -> tracing_subscriber::filter::Targets {
        tracing_subscriber::filter::Targets::new().with_target(ACL_TARGET, tracing::Level::TRACE)
    }
}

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
        let meta = event.metadata();
        if !meta.target().starts_with(ACL_TARGET) {
            return;
        }
        let site = std::ptr::from_ref(meta) as usize;
        if SITES.with(|m| m.borrow().get(&site).copied()) == Some(Site::Allowed) {
            return;
        }
        let mut m = Message(String::new());
        event.record(&mut m);
        if let Some(key) = m.0.split("caching permissions for `").nth(1).and_then(|k| k.split('`').next()) {
            CACHING.with(|c| *c.borrow_mut() = Some(key.to_string()));
            return;
        }
        let allowed = m.0.contains(" is authorized to ");
        SITES.with(|s| s.borrow_mut().insert(site, if allowed { Site::Allowed } else { Site::Other }));
        let caching = CACHING.with(|c| {
            let mut c = c.borrow_mut();
            let same = !m.0.starts_with("Using cached result")
                && c.as_ref().is_some_and(|k| m.0.ends_with(&format!(" on {k}")));
            if !same {
                *c = None;
            }
            same
        });
        if caching {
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
