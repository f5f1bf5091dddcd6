//! pliant-experiment's integration tests (one test binary): accuracy against references, admission, bad configs, the run budget, PII tuning, teach-mode load models.

mod accuracy;
mod admission;
mod bad_config;
mod budget;
mod pii;
mod teach;
