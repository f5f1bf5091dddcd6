//! pliant-experiment's integration tests (one test binary): accuracy against references, admission, the run budget, PII tuning, teach-mode load models.

mod accuracy;
mod admission;
mod budget;
mod pii;
mod teach;
