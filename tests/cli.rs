//! Cross-process tests: the real `pliant` binary on real files (one test binary).
#![allow(clippy::unwrap_used)] // test helpers panic on failure by design

mod cli {
    pub mod bad_input;
    pub mod bench;
    pub mod delta;
    pub mod docs;
    pub mod exp4;
    pub mod experiments;
    pub mod failures;
    pub mod figures;
    pub mod fleet;
    pub mod hostile;
    pub mod netns;
    pub mod observer;
    pub mod protocol;
    pub mod qbmove;
    pub mod secure;
    pub mod simulate;
    pub mod support;
    pub mod teach;
}
