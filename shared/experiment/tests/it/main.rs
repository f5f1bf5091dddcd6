//! pliant-experiment's integration tests (one test binary): accuracy against references, admission, bad configs, the fingerprint, the run budget, PII tuning, teach-mode load models, feedforward that carries over.

mod accuracy;
mod admission;
mod bad_config;
mod budget;
mod fingerprint;
mod pii;
mod teach;
mod transfer;
