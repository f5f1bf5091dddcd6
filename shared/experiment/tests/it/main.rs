//! pliant-experiment's integration tests (one test binary): accuracy against references, admission, bad configs, the run budget, PII tuning, teach-mode load models, feedforward that carries over.

mod accuracy;
mod admission;
mod bad_config;
mod budget;
mod pii;
mod teach;
mod transfer;
