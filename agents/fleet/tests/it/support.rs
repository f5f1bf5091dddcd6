//! What the tests share: the repository's root and zenoh peers on loopback.

use std::path::{Path, PathBuf};
use zenoh::Wait;

/// The repository root (configs live in `configs/`).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// A zenoh peer listening on an ephemeral loopback port and linked to `connect`; returns the
/// session and the locator it listens on.
pub fn peer(connect: &[String]) -> (zenoh::Session, String) {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").expect("listen");
    let connect: Vec<String> = connect.iter().map(|l| format!("\"{l}\"")).collect();
    c.insert_json5("connect/endpoints", &format!("[{}]", connect.join(","))).expect("connect");
    let session = zenoh::open(c).wait().expect("a zenoh session");
    let locator = session.info().locators().wait().first().expect("a locator").to_string();
    (session, locator)
}
