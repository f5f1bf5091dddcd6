//! Tests on the wall clock: how much CPU the host took from this (virtual) machine while one ran,
//! and the rule that tells a host that took the ticks apart from a fleet that missed them.
//! Shared by the CLI tests and pliant-fleet's in-process tests (included by `#[path]`).

/// The share of this machine's CPU the host may take while a real-time test runs (steal: every
/// CPU's stolen time over the wall time times the CPUs) for a failure to count. Above it, a 1 kHz
/// fleet cannot keep its period whatever it does: the host takes the CPU in bursts of several
/// milliseconds (a 2-core virtual machine measured 10-33 % during real-time tests that failed,
/// under 1 % on quiet days). 2 % is the line: below it a refused run is the fleet's to answer
/// for (one was seen at 1.5 %, and the tests' admission was widened for it, not excused).
pub const MAX_HOST_STEAL: f64 = 0.02;

/// CPU time the host took from this (virtual) machine since `start`, as `/proc/stat`'s `steal`
/// column counts it (every CPU's, s), beside the wall time: what a real-time test's failure
/// message says so that a host that stole its ticks is told apart from a slow fleet. `None`
/// where `/proc/stat` has no steal column.
#[derive(Debug, Clone, Copy)]
pub struct HostSteal {
    steal_ticks: Option<u64>,
    at: std::time::Instant,
}

impl HostSteal {
    pub fn start() -> Self {
        Self { steal_ticks: Self::read(), at: std::time::Instant::now() }
    }

    fn read() -> Option<u64> {
        let text = std::fs::read_to_string("/proc/stat").ok()?;
        // `cpu  user nice system idle iowait irq softirq steal ...`, in clock ticks (USER_HZ, 100).
        text.lines().next()?.split_whitespace().nth(8)?.parse().ok()
    }

    /// CPUs `/proc/stat` counts (its `cpuN` lines).
    fn cpus() -> Option<usize> {
        let text = std::fs::read_to_string("/proc/stat").ok()?;
        let n = text
            .lines()
            .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
            .count();
        (n > 0).then_some(n)
    }

    /// CPU seconds stolen since `start`.
    fn stolen_s(&self) -> Option<f64> {
        Some((Self::read()?.saturating_sub(self.steal_ticks?)) as f64 / 100.0)
    }

    /// The share of the machine's CPU stolen since `start` (0 to 1), when known.
    pub fn share(&self) -> Option<f64> {
        let wall = self.at.elapsed().as_secs_f64();
        Some(self.stolen_s()? / (wall * Self::cpus()? as f64).max(1e-9))
    }

    /// "host steal: 3.1 s of CPU over 25.0 s (6.2 % of 2 CPUs)" (or that it is not known).
    pub fn since(&self) -> String {
        let wall = self.at.elapsed().as_secs_f64();
        match (self.stolen_s(), Self::cpus(), self.share()) {
            (Some(s), Some(n), Some(share)) => {
                format!("host steal: {s:.1} s of CPU over {wall:.1} s ({:.1} % of {n} CPUs)", 100.0 * share)
            }
            _ => format!("host steal: not known (no steal column in /proc/stat), over {wall:.1} s"),
        }
    }
}

/// What the learner says when the admission refused a trial's late ticks as often as it may
/// (`trial N refused K times (...): not learning from a disturbed trial`), and what a real-time
/// test's failure message then carries (its assertion prints the fleet's output).
pub const REFUSED_FOR_LATE_TICKS: &str = "not learning from a disturbed trial";

/// Runs a test on the wall clock. A failure counts unless both: the host took more than
/// [`MAX_HOST_STEAL`] of the machine's CPU while the test ran, and the failure is the admission
/// refusing the fleet's late ticks (its message carries [`REFUSED_FOR_LATE_TICKS`]). Then the
/// test says it is inconclusive on this host (with the steal; the failure is printed above it
/// by the panic) and passes. Any other failure (a wrong E, a stop not acknowledged, a file left,
/// a take that does not read back) counts whatever the steal; so does any failure where the steal
/// is not known. `name` is the test's, for the message.
pub fn real_time_test(name: &str, body: impl FnOnce()) {
    let steal = HostSteal::start();
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(body));
    if let Err(panic) = outcome {
        let message = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        if message.contains(REFUSED_FOR_LATE_TICKS) && steal.share().is_some_and(|s| s > MAX_HOST_STEAL) {
            eprintln!(
                "INCONCLUSIVE: {name}: the admission refused the fleet's late ticks (above) while the host took more \
                 than {:.0} % of this machine's CPU ({}): the ticks were the host's, not the fleet's; run it on a \
                 host that does not steal",
                100.0 * MAX_HOST_STEAL,
                steal.since()
            );
            return;
        }
        std::panic::resume_unwind(panic);
    }
}
