//! Persistence of learning runs: every completed trial's logs are written to a state folder, so a
//! restarted learner resumes where it was. Because every step of a run (gain design, the update,
//! the session) is a deterministic function of the trials' logs, resuming is replaying: the
//! [`Persisting`] executor answers a trial it has on disk from the disk (when the tables it is asked
//! to run match those the stored trial ran on, by checksum) and only runs the others, storing each.
//! The tables, E(k) and roll-backs after a restart are then those the interrupted run would have
//! had, bit for bit.
//!
//! File `case<c>-trial<k>.bin` (learning) or `case<c>-ident<k>.bin` (identification),
//! little-endian: magic `PLIANT03`, then u64 fields `tables_checksum, joints, len, clamped_ticks,
//! late_commands, deadline_misses`, f64 fields `tick_lateness_p99_us, tick_lateness_max_us`, then
//! per joint the arrays `q, qd, r, r_ff, q_true` of `len` f64 each, and last the u64 FNV-1a
//! checksum of every byte before it. Written atomically (temporary file, fsync, rename). Files of
//! another format (e.g. `PLIANT02`, before the checksum) are not replayed: the trial runs again.
//!
//! A stored trial proves itself before it is replayed: its checksum must match its bytes (any
//! change of one byte is caught; FNV-1a guards against damage, not against someone who can write
//! the user's files), its header must fit the trial asked for (the joints of the run, at most the
//! table's length, sizes computed without overflow) and every number must be finite. A file that
//! fails is *damaged*: it is moved aside (`<file>.damaged`, kept), the trial runs again, and
//! [`Persisting::damaged`] lists it with the reason (the learner prints them).
//!
//! The folder belongs to one experiment: its file `fingerprint` holds
//! [`pliant_experiment::Experiment::fingerprint`] of the run that wrote it (config, models,
//! seeds, gains' settings, version). A run with another fingerprint does not replay it: the old
//! folder is moved aside whole (to `<state>.superseded-<its fingerprint>`, kept, never deleted)
//! and the run starts fresh, saying so ([`StateOpen::Superseded`]).

use pliant_control::TrialLog;
use pliant_experiment::{RealtimeStats, TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace};
use pliant_msgs::fnv1a64 as fnv1a;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"PLIANT03";
/// The magic's first six bytes: a Pliant state file of some version.
const MAGIC_FAMILY: &[u8; 6] = b"PLIANT";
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
    /// Stored trials found damaged (moved aside and run again): the file and why.
    pub damaged: Vec<(PathBuf, String)>,
}

/// Why a stored trial is not replayed.
#[derive(Debug, Clone, PartialEq)]
enum NotReplayed {
    /// Another format, or a trial of other tables: it runs again, nothing is wrong.
    Other(String),
    /// The file is damaged (module docs).
    Damaged(String),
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
        Ok((Self { inner, dir: dir.to_path_buf(), replayed: 0, damaged: Vec::new() }, opened))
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
    let mut out = Vec::with_capacity(8 + 8 * HEADER_WORDS + n * len * 40 + 8);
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
    let check = fnv1a(&out);
    out.extend_from_slice(&check.to_le_bytes());
    out
}

/// What the trial asked for: its tables' checksum, its joints and its table length.
#[derive(Debug, Clone, Copy)]
struct Expected {
    sum: u64,
    joints: usize,
    len: usize,
}

fn decode(bytes: &[u8], expected: Expected) -> Result<TrialTrace, NotReplayed> {
    let damaged = |why: String| Err(NotReplayed::Damaged(why));
    let Some(body) = bytes.strip_prefix(MAGIC.as_slice()) else {
        return match bytes.get(..8) {
            Some(m) if m.starts_with(MAGIC_FAMILY) => {
                Err(NotReplayed::Other(format!("written in format {}", String::from_utf8_lossy(m))))
            }
            _ => damaged("it is not a Pliant state file (no PLIANT magic)".into()),
        };
    };
    let Some(stored) = bytes.len().checked_sub(8).and_then(|end| bytes.get(end..)) else {
        return damaged("it is too short to hold a checksum".into());
    };
    let stored = u64::from_le_bytes(stored.try_into().unwrap_or([0; 8]));
    let content = &bytes[..bytes.len() - 8];
    if fnv1a(content) != stored {
        return damaged("its checksum does not match its contents".into());
    }
    let rest = &body[..body.len() - 8];
    let word = |k: usize| rest.get(8 * k..8 * k + 8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])));
    let Some(header) = (0..HEADER_WORDS).map(word).collect::<Option<Vec<u64>>>() else {
        return damaged(format!("its header is cut short ({} bytes)", rest.len()));
    };
    if header[0] != expected.sum {
        return Err(NotReplayed::Other("it ran on other tables than the ones asked for".into()));
    }
    let (n, len, clamped, late, misses) = (header[1], header[2], header[3], header[4], header[5]);
    let (p99, max) = (f64::from_bits(header[6]), f64::from_bits(header[7]));
    if n != expected.joints as u64 {
        return damaged(format!("its header says {n} joints, the run has {}", expected.joints));
    }
    if len > expected.len as u64 {
        return damaged(format!("its header says {len} ticks, beyond the trial's {}", expected.len));
    }
    let (n, len) = (n as usize, len as usize);
    let data = &rest[8 * HEADER_WORDS..];
    let size = n.checked_mul(len).and_then(|v| v.checked_mul(5 * 8));
    if size != Some(data.len()) {
        return damaged(format!(
            "it holds {} bytes of arrays, not the {n} x {len} x 5 numbers its header says",
            data.len()
        ));
    }
    if !(p99.is_finite() && max.is_finite()) {
        return damaged("its tick lateness is not finite".into());
    }
    let floats: Vec<f64> = data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect();
    if let Some(k) = floats.iter().position(|v| !v.is_finite()) {
        let (joint, array, tick) = (k / (5 * len), ["q", "qd", "r", "r_ff", "q_true"][(k / len) % 5], k % len);
        return damaged(format!("joint {joint}'s {array} at tick {tick} is not finite ({})", floats[k]));
    }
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
    for joint in floats.chunks_exact(5 * len.max(1)).take(n) {
        let array = |a: usize| joint[a * len..(a + 1) * len].to_vec();
        trace.logs.push(TrialLog { q: array(0), qd: array(1), r: array(2) });
        trace.feedforward.push(array(3));
        trace.q_true.push(array(4));
    }
    if len == 0 {
        for _ in 0..n {
            trace.logs.push(TrialLog { q: Vec::new(), qd: Vec::new(), r: Vec::new() });
            trace.feedforward.push(Vec::new());
            trace.q_true.push(Vec::new());
        }
    }
    Ok(trace)
}

impl<E: TrialExecutor> TrialExecutor for Persisting<E> {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        let sum = tables_checksum(plan.tables);
        let path = self.path(plan);
        if let Ok(bytes) = std::fs::read(&path) {
            let expected = Expected { sum, joints: plan.tables.len(), len: plan.tables.first().map_or(0, Vec::len) };
            match decode(&bytes, expected) {
                Ok(trace) => {
                    self.replayed += 1;
                    tracing::debug!(case = plan.case, trial = plan.trial, "trial replayed from the state folder");
                    return Ok(trace);
                }
                Err(NotReplayed::Other(why)) => {
                    tracing::warn!(path = %path.display(), "stored trial not replayed ({why}): running it again");
                }
                Err(NotReplayed::Damaged(why)) => {
                    let mut aside = path.clone().into_os_string();
                    aside.push(".damaged");
                    let aside = PathBuf::from(aside);
                    let kept = std::fs::rename(&path, &aside).is_ok();
                    tracing::warn!(
                        path = %path.display(),
                        kept = %if kept { aside.display().to_string() } else { "no".into() },
                        "stored trial is damaged ({why}): not replayed, running it again"
                    );
                    self.damaged.push((path.clone(), why));
                }
            }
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
        let expected = Expected { sum: 42, joints: 1, len: 2 };
        let bytes = encode(42, &trace);
        let back = decode(&bytes, expected).unwrap();
        assert_eq!(back.logs, trace.logs);
        assert_eq!(back.feedforward, trace.feedforward);
        assert_eq!(back.q_true, trace.q_true);
        assert_eq!(back.clamped_ticks, 7);
        assert_eq!(back.realtime, trace.realtime);
        let lockstep = TrialTrace { realtime: None, ..trace.clone() };
        assert_eq!(decode(&encode(42, &lockstep), expected).unwrap().realtime, None);
        // Other tables, another format: not replayed, nothing wrong.
        assert!(matches!(decode(&bytes, Expected { sum: 43, ..expected }), Err(NotReplayed::Other(_))));
        let mut old = bytes.clone();
        old[..8].copy_from_slice(b"PLIANT02");
        assert!(matches!(decode(&old, expected), Err(NotReplayed::Other(why)) if why.contains("PLIANT02")));
        // Damage: cut short, garbage, any one bit flipped anywhere.
        let damaged = |b: &[u8], e: Expected| match decode(b, e) {
            Err(NotReplayed::Damaged(why)) => why,
            other => panic!("not found damaged: {other:?}"),
        };
        assert!(damaged(&bytes[..bytes.len() - 1], expected).contains("checksum"));
        assert!(damaged(b"garbage", expected).contains("not a Pliant state file"));
        for byte in 8..bytes.len() {
            for bit in 0..8 {
                let mut flipped = bytes.clone();
                flipped[byte] ^= 1 << bit;
                assert!(matches!(decode(&flipped, expected), Err(NotReplayed::Damaged(_))), "byte {byte} bit {bit}");
            }
        }
    }

    /// A file that is whole (its checksum right) but whose content does not fit: a header that
    /// would size the arrays beyond the trial (without overflow), other joints, a NaN.
    #[test]
    fn a_whole_file_that_does_not_fit_the_trial_is_damaged() {
        let trace = TrialTrace {
            logs: vec![TrialLog { q: vec![0.1, 0.2], qd: vec![0.0, 1.5], r: vec![0.3, 0.4] }],
            feedforward: vec![vec![0.25, -0.5]],
            q_true: vec![vec![0.11, 0.19]],
            ..TrialTrace::default()
        };
        let expected = Expected { sum: 7, joints: 1, len: 2 };
        let reseal = |mut b: Vec<u8>| {
            let end = b.len() - 8;
            let check = fnv1a(&b[..end]);
            b[end..].copy_from_slice(&check.to_le_bytes());
            b
        };
        let bytes = encode(7, &trace);
        let why = |b: Vec<u8>| match decode(&reseal(b), expected) {
            Err(NotReplayed::Damaged(why)) => why,
            other => panic!("not found damaged: {other:?}"),
        };
        // joints = 2^61 + 1: n * len * 40 wraps to the real size in u64 arithmetic.
        let mut huge = bytes.clone();
        huge[16..24].copy_from_slice(&((1u64 << 61) + 1).to_le_bytes());
        assert!(why(huge).contains("2305843009213693953 joints, the run has 1"));
        let mut long = bytes.clone();
        long[24..32].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        assert!(why(long).contains("beyond the trial's 2"));
        let mut nan = bytes.clone();
        let at = 8 + 8 * HEADER_WORDS + 8; // joint 0's q[1]
        nan[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(why(nan).contains("joint 0's q at tick 1 is not finite"));
        assert!(decode(&bytes, Expected { joints: 2, ..expected }).is_err());
    }

    /// Runs every trial it is asked (counting them), giving back a fixed trace.
    #[derive(Debug, Default)]
    struct Counting(usize);
    impl TrialExecutor for Counting {
        fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
            self.0 += 1;
            let len = plan.tables[0].len();
            let log = TrialLog { q: vec![0.5; len], qd: vec![0.0; len], r: vec![0.5; len] };
            Ok(TrialTrace {
                logs: vec![log],
                feedforward: vec![vec![0.0; len]],
                q_true: vec![vec![0.5; len]],
                ..TrialTrace::default()
            })
        }
    }

    #[test]
    fn a_damaged_stored_trial_is_moved_aside_and_run_again() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run.state");
        let tables = vec![vec![0.1; 4]];
        let gains = vec![pliant_control::gains::JointGains::open_loop(4)];
        let references =
            vec![pliant_model::SampledProfile { value: vec![0.0; 4], rate: vec![0.0; 4], accel: vec![0.0; 4] }];
        let stiffness = vec![vec![0.0; 4]];
        let plan = TrialPlan {
            case: "c",
            case_index: 0,
            kind: TrialKind::Learning,
            trial: 4,
            episode: 4,
            tables: &tables,
            gains: &gains,
            references: &references,
            stiffness: &stiffness,
            q0: &[0.0],
            dt_s: 1e-3,
        };
        let (mut first, _) = Persisting::open(Counting::default(), &dir, "f").unwrap();
        let stored = first.run(&plan).unwrap();
        assert_eq!((first.inner().0, first.replayed), (1, 0));
        let file = dir.join("case0-trial4.bin");
        let (mut again, _) = Persisting::open(Counting::default(), &dir, "f").unwrap();
        assert_eq!(again.run(&plan).unwrap().logs, stored.logs);
        assert_eq!((again.inner().0, again.replayed), (0, 1), "a whole file is replayed");
        // One flipped bit of q: refused, kept aside, run again and stored anew.
        let mut bytes = std::fs::read(&file).unwrap();
        bytes[8 + 8 * HEADER_WORDS + 3] ^= 0x10;
        std::fs::write(&file, &bytes).unwrap();
        let (mut third, _) = Persisting::open(Counting::default(), &dir, "f").unwrap();
        third.run(&plan).unwrap();
        assert_eq!((third.inner().0, third.replayed), (1, 0));
        assert_eq!(third.damaged.len(), 1);
        assert_eq!(third.damaged[0].0, file);
        assert!(third.damaged[0].1.contains("checksum"), "{:?}", third.damaged);
        assert_eq!(std::fs::read(dir.join("case0-trial4.bin.damaged")).unwrap(), bytes);
        assert!(decode(&std::fs::read(&file).unwrap(), Expected { sum: tables_checksum(&tables), joints: 1, len: 4 })
            .is_ok());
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
        std::fs::write(dir.join("case0-trial1.bin"), b"PLIANT03").unwrap();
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
        std::fs::write(dir.join("case0-trial1.bin"), b"PLIANT03").unwrap();
        let (_, opened) = Persisting::open(Never, &dir, "bbbb").unwrap();
        assert!(matches!(opened, StateOpen::Superseded { found: None, .. }), "{opened:?}");
    }
}
