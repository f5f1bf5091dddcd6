//! Hostile input (issue "Trust nothing on the wire"): configs that would exhaust the machine,
//! names that would escape `out/`, files that are not what a config says, and state folders of
//! another run. Each is refused by `check` and by `run` (or, for state, not replayed), with an
//! error naming the file and the field, and nothing is written or deleted.

use super::support::{pliant, root, stderr, stdout, write};
use std::path::Path;

fn exp1() -> String {
    std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap()
}

/// exp1.toml with `from` replaced by `to`, in `dir`.
fn broken(dir: &Path, from: &str, to: &str) -> String {
    let text = exp1();
    assert!(text.contains(from), "fixture text `{from}` not in exp1.toml");
    write(dir, "hostile.toml", &text.replacen(from, to, 1))
}

/// `check` and `run` both refuse `cfg`, with `expected` in the message; nothing appears in
/// `dir` but the config, and nothing under `out/`.
fn refused(dir: &Path, cfg: &str, expected: &str) {
    let check = pliant(&["check", cfg]);
    assert!(!check.status.success(), "check accepted it ({expected}): {}", stdout(&check));
    assert!(stderr(&check).contains(expected), "check: {}", stderr(&check));
    let out = dir.join("out");
    let run = pliant(&["run", cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(!run.status.success(), "run accepted it ({expected})");
    assert!(stderr(&run).contains(expected), "run: {}", stderr(&run));
    assert!(!out.exists());
}

#[test]
fn configs_that_would_exhaust_the_machine_are_refused_before_running() {
    let cases: &[(&str, &str, &str)] = &[
        ("period_s = 0.001", "period_s = 1e-12", "`timing.period_s`: must lie in [1e-5, 0.1] s, got 1e-12"),
        ("period_s = 0.001", "period_s = 1e-7", "`timing.period_s`"),
        ("duration_s = 2.0", "duration_s = 1e9", "`timing.duration_s`: must lie in [0, 3600] s, got 1e9"),
        ("hold_s = 1.0", "hold_s = 1e9", "`impact.hold_s`"),
        ("max_iterations = 100", "max_iterations = 1000000000", "`learning.max_iterations`: must be 1 to 100000"),
        ("r = 1.0", "r = 1e-300", "`cases[0].r`: must lie in [1e-6, 1e6], got 1e-300"),
        ("r = 1.0", "r = 1e300", "`cases[0].r`: must lie in [1e-6, 1e6], got 1e300"),
        ("substeps = 10", "substeps = 1000000000", "`impact.substeps`: must be 1 to 256"),
        ("[learning]", "[identification]\nsettle_s = 1e9\n\n[learning]", "`identification.settle_s`"),
    ];
    for (from, to, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let cfg = broken(dir.path(), from, to);
        refused(dir.path(), &cfg, expected);
    }
}

#[test]
fn a_run_estimated_over_the_limits_is_refused_and_the_limit_can_be_raised() {
    let dir = tempfile::tempdir().unwrap();
    // 3 cases x 100 000 trials of 2 s: valid field by field, about 5 min of simulation.
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 100000");
    let o = pliant(&["check", &cfg, "--max-cpu-hours", "0.01"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("hostile.toml") && err.contains("over the limit of 36.0 s") && err.contains("--max-cpu-hours"),
        "{err}"
    );
    let o = pliant(&["check", &cfg]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("of simulation on one core, 300087 trials"), "{}", stdout(&o));
    // 200 000 samples per trial (a 10 us period): about 180 MiB, refused under a 0.1 GiB limit.
    let cfg = broken(dir.path(), "period_s = 0.001", "period_s = 0.00001");
    let o = pliant(&["check", &cfg, "--max-memory-gib", "0.1"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("GiB of memory") && stderr(&o).contains("--max-memory-gib"), "{}", stderr(&o));
    let o =
        pliant(&["run", &cfg, "--quiet", "--max-memory-gib", "0.1", "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("GiB of memory"), "{}", stderr(&o));
}

#[test]
fn files_that_are_not_configs_or_tables_are_refused_without_quoting_them() {
    let dir = tempfile::tempdir().unwrap();
    // A device: refused before reading a byte.
    let o = pliant(&["run", "/dev/zero", "--quiet"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/dev/zero: cannot read: not a regular file"), "{}", stderr(&o));
    // A large file: refused by its size.
    let big = dir.path().join("big.toml");
    std::fs::write(&big, vec![b'#'; 5 << 20]).unwrap();
    let o = pliant(&["check", big.to_str().unwrap()]);
    assert!(stderr(&o).contains("larger than the 4 MiB"), "{}", stderr(&o));
    // A secret-looking text file as a config and as a table: the error names the line, never its
    // text.
    let secret = write(dir.path(), "secret.txt", "root:hunter2:0:0\nline two\n");
    let o = pliant(&["check", &secret]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("secret.txt, line 1"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("hunter2"), "the error quotes the file: {}", stderr(&o));
    let table = "references = [{ kind = \"table\", path = \"secret.txt\", column = \"q\" }]";
    let text = exp1();
    let line = text.lines().find(|l| l.starts_with("references = ")).unwrap();
    let cfg = write(dir.path(), "hostile.toml", &text.replacen(line, table, 1));
    let o = pliant(&["check", &cfg]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("secret.txt, line 1") && err.contains("no column `t_s`"), "{err}");
    assert!(!err.contains("hunter2"), "the error quotes the table: {err}");
    let cfg = write(dir.path(), "hostile.toml", &text.replacen(line, &table.replace("secret.txt", "/dev/zero"), 1));
    assert!(stderr(&pliant(&["check", &cfg])).contains("not a regular file"));
}

#[test]
fn names_are_identifiers_and_outputs_never_leave_out_or_replace_foreign_folders() {
    for (name, shown) in
        [("/some/dir", "`/some/dir` is not an identifier"), ("../../x", "`../../x` is not an identifier")]
    {
        let dir = tempfile::tempdir().unwrap();
        let cfg = broken(dir.path(), "name = \"exp1\"", &format!("name = \"{name}\""));
        refused(dir.path(), &cfg, shown);
    }
    // A folder that is not a run's output is not replaced by --out.
    let dir = tempfile::tempdir().unwrap();
    let precious = dir.path().join("thesis");
    std::fs::create_dir(&precious).unwrap();
    std::fs::write(precious.join("chapter1.tex"), "years of work").unwrap();
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let o = pliant(&["run", &cfg, "--quiet", "--out", precious.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not a Pliant output folder"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(precious.join("chapter1.tex")).unwrap(), "years of work");
    // A long case name still gives short file names.
    let long = "x".repeat(64);
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let cfg = write(dir.path(), "hostile.toml", &text.replacen("r = 1.0", &format!("r = 1.0\nname = \"{long}\""), 1));
    let out = dir.path().join("long");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("cases").join(&long).join("iterations.csv").is_file());
    let too_long = "y".repeat(65);
    let cfg =
        write(dir.path(), "hostile.toml", &text.replacen("r = 1.0", &format!("r = 1.0\nname = \"{too_long}\""), 1));
    refused(dir.path(), &cfg, "`cases[0].name`: must be 1 to 64 printable characters");
}

#[test]
fn leftovers_of_a_killed_run_are_removed_by_the_next() {
    let dir = tempfile::tempdir().unwrap();
    let dead = 4_194_305u32; // above the kernel's largest pid
    let partial = dir.path().join(format!(".out.partial-{dead}"));
    let old = dir.path().join(format!(".out.old-{dead}-0"));
    std::fs::create_dir_all(partial.join("cases")).unwrap();
    std::fs::create_dir_all(&old).unwrap();
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!partial.exists() && !old.exists());
    // Run again: the old folder is exchanged atomically; nothing is left beside it.
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}
