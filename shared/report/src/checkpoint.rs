//! Persistence of learning runs: every completed trial's logs are written to a state folder, so a
//! restarted learner resumes where it was. Because every step of a run (gain design, the update,
//! the session) is a deterministic function of the trials' logs, resuming is replaying: the
//! [`Persisting`] executor answers a trial it has on disk from the disk (when the tables it is asked
//! to run match those the stored trial ran on, by checksum) and only runs the others, storing each.
//! The tables, E(k) and roll-backs after a restart are then those the interrupted run would have
//! had, bit for bit.
//!
//! File `case<c>-trial<k>.bin` (learning) or `case<c>-ident<k>.bin` (identification),
//! little-endian: magic `PLIANT02`, then u64 fields `tables_checksum, joints, len, clamped_ticks,
//! late_commands, deadline_misses`, f64 fields `tick_lateness_p99_us, tick_lateness_max_us`, then
//! per joint the arrays `q, qd, r, r_ff, q_true` of `len` f64 each. Written atomically (temporary
//! file, fsync, rename). Files of another format (e.g. `PLIANT01`) are not replayed: the trial
//! runs again.
//!
//! The folder belongs to one experiment: its file `fingerprint` holds
//! [`pliant_experiment::Experiment::fingerprint`] of the run that wrote it (config, models,
//! seeds, gains' settings, version). A run with another fingerprint does not replay it: the old
//! folder is moved aside whole (to `<state>.superseded-<its fingerprint>`, kept, never deleted)
//! and the run starts fresh, saying so ([`StateOpen::Superseded`]).

use pliant_control::TrialLog;
use pliant_experiment::{RealtimeStats, TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"PLIANT02";
/// u64 and f64 words before the arrays.
const HEADER_WORDS: usize = 8;

/// The tables' checksum: the wire checksum (FNV-1a over the little-endian bytes) of every table.
fn tables_checksum(tables: &[Vec<f64>]) -> u64 {
    let arrays: Vec<&[f64]> = tables.iter().map(Vec::as_slice).collect();
    pliant_msgs::checksum(&arrays)
}

/// Wraps an executor with a state folder (see the module docs).
#[derive(Debug)]
pub struct Persisting<E> {
    inner: E,
    dir: PathBuf,
    /// Trials answered from the state folder.
    pub replayed: usize,
}

/// What [`Persisting::open`] found in the state folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StateOpen {
    /// No state folder (or an empty one): a fresh start.
    Fresh,
    /// A folder of this very experiment: its trials are replayed.
    Resumed,
    /// A folder of another experiment (or of a build before fingerprints): moved aside to `to`,
    /// and a fresh start.
    Superseded { found: Option<String>, to: PathBuf },
}

impl std::fmt::Display for StateOpen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Fresh => write!(f, "a new state folder"),
            Self::Resumed => write!(f, "resuming from the state folder (same fingerprint)"),
            Self::Superseded { found, to } => write!(
                f,
                "the state folder was written by another experiment (fingerprint {}): moved it to {} and starting fresh",
                found.as_deref().unwrap_or("none"),
                to.display()
            ),
        }
    }
}

/// The file of a state folder that names its experiment.
pub const FINGERPRINT_FILE: &str = "fingerprint";

impl<E: TrialExecutor> Persisting<E> {
    /// Uses (and creates) `dir` as the state folder of the experiment of `fingerprint` (module
    /// docs): replays it if it is this experiment's, moves it aside otherwise.
    pub fn open(inner: E, dir: &Path, fingerprint: &str) -> Result<(Self, StateOpen), crate::ReportError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |e| crate::ReportError::io(&p, e)
        };
        let stamp = dir.join(FINGERPRINT_FILE);
        let found = std::fs::read_to_string(&stamp).ok().map(|s| s.trim().to_string());
        let has_files = std::fs::read_dir(dir).map(|mut d| d.next().is_some()).unwrap_or(false);
        let opened = match found {
            Some(f) if f == fingerprint => StateOpen::Resumed,
            _ if !has_files => StateOpen::Fresh,
            found => {
                // `<state>.superseded-<fingerprint>`, then `-1`, `-2`... if taken.
                let aside = |suffix: String| {
                    let mut p = dir.as_os_str().to_owned();
                    p.push(format!(".superseded-{}{suffix}", found.as_deref().unwrap_or("unknown")));
                    PathBuf::from(p)
                };
                let to = (0..)
                    .map(|k| aside(if k == 0 { String::new() } else { format!("-{k}") }))
                    .find(|p| !p.exists())
                    .unwrap_or_else(|| aside(format!("-{}", std::process::id())));
                std::fs::rename(dir, &to).map_err(io(dir))?;
                StateOpen::Superseded { found, to }
            }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        if opened != StateOpen::Resumed {
            crate::write_file_atomic(&stamp, format!("{fingerprint}\n").as_bytes())?;
        }
        Ok((Self { inner, dir: dir.to_path_buf(), replayed: 0 }, opened))
    }

    pub fn inner(&self) -> &E {
        &self.inner
    }

    fn path(&self, plan: &TrialPlan<'_>) -> PathBuf {
        let kind = match plan.kind {
            TrialKind::Learning => "trial",
            TrialKind::Identification => "ident",
        };
        self.dir.join(format!("case{}-{kind}{}.bin", plan.case_index, plan.trial))
    }
}

fn encode(sum: u64, trace: &TrialTrace) -> Vec<u8> {
    let n = trace.logs.len();
    let len = trace.logs.first().map_or(0, TrialLog::len);
    let mut out = Vec::with_capacity(8 + 8 * HEADER_WORDS + n * len * 40);
    out.extend_from_slice(MAGIC);
    let rt = trace.realtime.unwrap_or_default();
    for v in [sum, n as u64, len as u64, trace.clamped_ticks, rt.late_commands, rt.deadline_misses] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in [rt.tick_lateness_p99_us, rt.tick_lateness_max_us] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for i in 0..n {
        for a in [&trace.logs[i].q, &trace.logs[i].qd, &trace.logs[i].r, &trace.feedforward[i], &trace.q_true[i]] {
            for v in a.iter() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    out
}

fn decode(bytes: &[u8], sum: u64) -> Option<TrialTrace> {
    let rest = bytes.strip_prefix(MAGIC.as_slice())?;
    let word = |k: usize| rest.get(8 * k..8 * k + 8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])));
    if word(0)? != sum {
        return None;
    }
    let (n, len, clamped) = (word(1)? as usize, word(2)? as usize, word(3)?);
    let (late, misses) = (word(4)?, word(5)?);
    let (p99, max) = (f64::from_bits(word(6)?), f64::from_bits(word(7)?));
    let data = rest.get(8 * HEADER_WORDS..)?;
    if data.len() != n * len * 5 * 8 {
        return None;
    }
    let mut floats = data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])));
    let take = |floats: &mut dyn Iterator<Item = f64>| floats.take(len).collect::<Vec<f64>>();
    let mut trace = TrialTrace {
        clamped_ticks: clamped,
        // All zero: not a real-time trial (see `trace_from_logs`).
        realtime: (late > 0 || misses > 0 || p99 != 0.0 || max != 0.0).then_some(RealtimeStats {
            late_commands: late,
            deadline_misses: misses,
            tick_lateness_p99_us: p99,
            tick_lateness_max_us: max,
        }),
        ..TrialTrace::default()
    };
    for _ in 0..n {
        let (q, qd, r, ff, qt) =
            (take(&mut floats), take(&mut floats), take(&mut floats), take(&mut floats), take(&mut floats));
        trace.logs.push(TrialLog { q, qd, r });
        trace.feedforward.push(ff);
        trace.q_true.push(qt);
    }
    Some(trace)
}

impl<E: TrialExecutor> TrialExecutor for Persisting<E> {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        let sum = tables_checksum(plan.tables);
        let path = self.path(plan);
        if let Ok(bytes) = std::fs::read(&path) {
            if let Some(trace) = decode(&bytes, sum) {
                self.replayed += 1;
                tracing::debug!(case = plan.case, trial = plan.trial, "trial replayed from the state folder");
                return Ok(trace);
            }
            tracing::warn!(path = %path.display(), "stored trial does not match the tables asked for: running it again");
        }
        let trace = self.inner.run(plan)?;
        crate::write_file_atomic(&path, &encode(sum, &trace))
            .map_err(|source| TrialError::Persist { trial: plan.trial, source: Box::new(source) })?;
        Ok(trace)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traces_round_trip_and_checksums_guard_them() {
        let trace = TrialTrace {
            logs: vec![TrialLog { q: vec![0.1, 0.2], qd: vec![0.0, 1.5], r: vec![0.3, f64::MIN_POSITIVE] }],
            feedforward: vec![vec![0.25, -0.5]],
            q_true: vec![vec![0.11, 0.19]],
            clamped_ticks: 7,
            realtime: Some(RealtimeStats {
                late_commands: 3,
                deadline_misses: 2,
                tick_lateness_p99_us: 41.5,
                tick_lateness_max_us: 1234.25,
            }),
            ..TrialTrace::default()
        };
        let bytes = encode(42, &trace);
        let back = decode(&bytes, 42).unwrap();
        assert_eq!(back.logs, trace.logs);
        assert_eq!(back.feedforward, trace.feedforward);
        assert_eq!(back.q_true, trace.q_true);
        assert_eq!(back.clamped_ticks, 7);
        assert_eq!(back.realtime, trace.realtime);
        let lockstep = TrialTrace { realtime: None, ..trace.clone() };
        assert_eq!(decode(&encode(42, &lockstep), 42).unwrap().realtime, None);
        assert!(decode(&bytes, 43).is_none());
        assert!(decode(&bytes[..bytes.len() - 1], 42).is_none());
        assert!(decode(b"garbage", 42).is_none());
    }

    #[derive(Debug)]
    struct Never;
    impl TrialExecutor for Never {
        fn run(&mut self, _: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
            unreachable!("not run in this test")
        }
    }

    #[test]
    fn a_state_folder_of_another_experiment_is_moved_aside_not_replayed() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run.state");
        let (_, opened) = Persisting::open(Never, &dir, "aaaa").unwrap();
        assert_eq!(opened, StateOpen::Fresh);
        std::fs::write(dir.join("case0-trial1.bin"), b"PLIANT02").unwrap();
        let (_, opened) = Persisting::open(Never, &dir, "aaaa").unwrap();
        assert_eq!(opened, StateOpen::Resumed);
        let (_, opened) = Persisting::open(Never, &dir, "bbbb").unwrap();
        let aside = tmp.path().join("run.state.superseded-aaaa");
        assert_eq!(opened, StateOpen::Superseded { found: Some("aaaa".into()), to: aside.clone() });
        assert!(aside.join("case0-trial1.bin").is_file(), "the old trials are kept");
        assert_eq!(std::fs::read_to_string(dir.join(FINGERPRINT_FILE)).unwrap().trim(), "bbbb");
        assert!(!dir.join("case0-trial1.bin").exists());
        // A folder from before fingerprints (trials, no stamp) is not trusted either.
        std::fs::remove_file(dir.join(FINGERPRINT_FILE)).unwrap();
        std::fs::write(dir.join("case0-trial1.bin"), b"PLIANT02").unwrap();
        let (_, opened) = Persisting::open(Never, &dir, "bbbb").unwrap();
        assert!(matches!(opened, StateOpen::Superseded { found: None, .. }), "{opened:?}");
    }
}
