//! The documentation's commands, run as a reader would type them: every fenced ```sh block of
//! README.md, ARCHITECTURE.md and docs/*.md is one bash script (`set -euo pipefail`), run in a
//! fresh folder holding a copy of `configs/`, with `pliant` on PATH (docs/README.md, "Commands in
//! these pages", states the convention for writers):
//!
//! - `cargo run --release -- ARGS` runs `pliant ARGS`; any other `cargo` command (the test suite,
//!   `cargo install`, `cargo bench`) is not run here (CI runs the suite itself) and is listed;
//! - `PLIANT_MAX_ITERATIONS` (docs/configs.md) shortens every learning run to
//!   [`DOC_TEST_ITERATIONS`] trials;
//! - what a block starts with `&` is ended with the block (its process group is killed);
//! - a block whose first line is `# doc-test: skip (REASON)` is not run and is listed with its
//!   reason (the commands that need real hardware);
//! - a block after the line `<!-- doc-test: run-by cli::MODULE::TEST -->` (invisible on the page)
//!   is not run here: that test of `tests/cli/MODULE.rs` runs the same sequence and checks what it
//!   gives (the authenticated teaching sequence, the fleet of eight), and running it twice would
//!   cost minutes of the machine alone; [`blocks_run_by_a_test_name_one_that_runs_their_commands`]
//!   checks that the test exists and that every subcommand and flag of the block is in its file;
//! - a block after the line `<!-- doc-test: alone -->` (invisible on the page) runs alone on the
//!   machine: the fleets on the wall clock and the real-time benches.
//!   They run in [`real_time_commands_of_the_docs_run`], which nextest runs alone
//!   (.config/nextest.toml); the rest in [`every_command_of_the_docs_runs`], beside other tests.
//!   As in every real-time test, their configs admit trials with the looser bounds of
//!   `real_time_admission` (appended to the scratch copies: these check the commands and the
//!   machinery on the wall clock, not this machine's timing), and a block that still fails
//!   because the admission refused its late ticks while the host took more than 2 % of the
//!   machine's CPU is inconclusive, said (`tests/wall_clock.rs`).

use super::support::{real_time_admission, root, HostSteal, MAX_HOST_STEAL, REFUSED_FOR_LATE_TICKS};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Learning trials per case in the doc test (`PLIANT_MAX_ITERATIONS`).
const DOC_TEST_ITERATIONS: &str = "1";

/// Longest a block may take.
const BLOCK_TIMEOUT: Duration = Duration::from_secs(600);

/// One fenced ```sh block.
#[derive(Debug, PartialEq)]
struct Block {
    /// The file, relative to the repository.
    file: String,
    /// The line of its opening fence (1-based).
    line: usize,
    text: String,
    /// `# doc-test: skip (REASON)`: the reason.
    skip: Option<String>,
    /// After `<!-- doc-test: alone -->`: runs alone on the machine.
    alone: bool,
    /// After `<!-- doc-test: run-by TEST -->`: the test that runs it instead.
    run_by: Option<String>,
}

/// The line before a fence that makes its block run alone.
const ALONE: &str = "<!-- doc-test: alone -->";

/// The start of the line before a fence that names the test that runs the block.
const RUN_BY: &str = "<!-- doc-test: run-by ";

/// The ```sh blocks of `text` (the file `file`), in order.
fn sh_blocks(file: &str, text: &str) -> Vec<Block> {
    let mut blocks = Vec::new();
    /// A fence opened: its line, whether it is `sh`, its markers and the lines so far.
    struct Open<'a> {
        start: usize,
        is_sh: bool,
        alone: bool,
        run_by: Option<String>,
        lines: Vec<&'a str>,
    }
    let mut open: Option<Open<'_>> = None;
    let mut previous = "";
    for (k, line) in text.lines().enumerate() {
        let fence = line.trim_start();
        match open.take() {
            None => {
                if let Some(info) = fence.strip_prefix("```") {
                    let lang = info.split_whitespace().next().unwrap_or("");
                    let run_by = previous
                        .trim()
                        .strip_prefix(RUN_BY)
                        .and_then(|r| r.strip_suffix("-->"))
                        .map(|r| r.trim().to_string());
                    open = Some(Open {
                        start: k + 1,
                        is_sh: lang == "sh",
                        alone: previous.trim() == ALONE,
                        run_by,
                        lines: Vec::new(),
                    });
                }
            }
            Some(mut o) => {
                if fence.starts_with("```") {
                    if o.is_sh {
                        let skip = o
                            .lines
                            .first()
                            .and_then(|l| l.trim().strip_prefix("# doc-test: skip ("))
                            .map(|r| r.trim_end_matches(')').to_string());
                        let text = o.lines.join("\n");
                        let (line, alone, run_by) = (o.start, o.alone, o.run_by);
                        blocks.push(Block { file: file.into(), line, text, skip, alone, run_by });
                    }
                } else {
                    o.lines.push(line);
                    open = Some(o);
                }
            }
        }
        previous = line;
    }
    assert!(open.is_none(), "{file}: a fence opened and never closed");
    blocks
}

/// README.md, ARCHITECTURE.md and docs/*.md (sorted), as (relative path, text).
fn pages() -> Vec<(String, String)> {
    let root = root();
    let mut files: Vec<PathBuf> = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
        .into_iter()
        .filter(|p| p.exists())
        .map(|p| {
            let name = p.strip_prefix(&root).unwrap().display().to_string();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// What the script runs first: strict bash, and `cargo` as the docs mean it.
const PRELUDE: &str = r#"set -euo pipefail
cargo() {
  if [ "${1:-}" = run ]; then
    while [ $# -gt 0 ] && [ "$1" != "--" ]; do shift; done
    [ $# -gt 0 ] && shift
    pliant "$@"
  else
    echo "doc test: not run here: cargo $*" >&2
  fi
}
"#;

/// Appends the real-time tests' admission ([`real_time_admission`]) to every experiment config
/// under `dir` that has none of its own.
fn loosen_admission(dir: &Path) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            loosen_admission(&path);
        } else if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let experiment = text.starts_with("[timing]") || text.contains("\n[timing]");
            if experiment && !text.contains("[admission]") {
                std::fs::write(&path, text + &real_time_admission()).unwrap();
            }
        }
    }
}

/// Runs `block` in a fresh folder; `Err` with its output when it fails or hangs. With
/// `wall_clock`, its copy of the configs admits trials as the real-time tests do.
fn run_block(block: &Block, bin_dir: &Path, wall_clock: bool) -> Result<Duration, String> {
    use std::os::unix::process::CommandExt;
    let scratch = tempfile::tempdir().unwrap();
    copy_dir(&root().join("configs"), &scratch.path().join("configs"));
    if wall_clock {
        loosen_admission(&scratch.path().join("configs"));
    }
    let (out_path, err_path) = (scratch.path().join(".stdout"), scratch.path().join(".stderr"));
    let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap_or_default());
    let started = Instant::now();
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(format!("{PRELUDE}{}\n", block.text))
        .current_dir(scratch.path())
        .env("PATH", path)
        .env("PLIANT_MAX_ITERATIONS", DOC_TEST_ITERATIONS)
        // A fleet's endpoint files go to the scratch folder, not this machine's runtime folder.
        .env("XDG_RUNTIME_DIR", scratch.path())
        .env("RUST_BACKTRACE", "0")
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .process_group(0)
        .spawn()
        .unwrap();
    let pgid = nix::unistd::Pid::from_raw(-(child.id() as i32));
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if started.elapsed() > BLOCK_TIMEOUT {
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let took = started.elapsed();
    // What the block left running ends with it.
    let _ = nix::sys::signal::kill(pgid, nix::sys::signal::Signal::SIGTERM);
    std::thread::sleep(Duration::from_millis(500));
    let _ = nix::sys::signal::kill(pgid, nix::sys::signal::Signal::SIGKILL);
    let _ = child.wait();
    let output = || {
        let tail = |p: &Path| {
            let text = std::fs::read_to_string(p).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(40)..].join("\n")
        };
        format!("--- stdout (last 40 lines)\n{}\n--- stderr (last 40 lines)\n{}", tail(&out_path), tail(&err_path))
    };
    match status {
        Some(s) if s.success() => Ok(took),
        Some(s) => Err(format!("exited with {s} after {:.1} s\n{}", took.as_secs_f64(), output())),
        None => Err(format!("still running after {} s\n{}", BLOCK_TIMEOUT.as_secs(), output())),
    }
}

/// Runs the blocks that `which` selects, in order; panics listing every failure. With
/// `wall_clock`, a failure of the admission refusing late ticks while the host stole CPU time is
/// inconclusive (said), not a failure.
fn run_blocks(which: impl Fn(&Block) -> bool, wall_clock: bool) {
    let blocks: Vec<Block> = pages().iter().flat_map(|(name, text)| sh_blocks(name, text)).collect();
    // The pages show dozens of command sequences: fewer found is the parser's failure.
    assert!(blocks.len() >= 10, "only {} ```sh blocks found: {blocks:#?}", blocks.len());
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_pliant")).parent().unwrap().to_path_buf();
    let mine: Vec<&Block> = blocks.iter().filter(|b| which(b)).collect();
    assert!(!mine.is_empty(), "no blocks selected");
    let (mut failures, mut inconclusive) = (Vec::new(), 0);
    for block in &mine {
        let place = format!("{}:{}", block.file, block.line);
        if let Some(reason) = &block.skip {
            eprintln!("{place}: not run ({reason})");
            continue;
        }
        if let Some(test) = &block.run_by {
            eprintln!("{place}: run by {test}");
            continue;
        }
        let steal = HostSteal::start();
        match run_block(block, &bin_dir, wall_clock) {
            Ok(took) => eprintln!("{place}: ran in {:.1} s", took.as_secs_f64()),
            Err(why)
                if wall_clock
                    && why.contains(REFUSED_FOR_LATE_TICKS)
                    && steal.share().is_some_and(|s| s > MAX_HOST_STEAL) =>
            {
                inconclusive += 1;
                eprintln!(
                    "{place}: INCONCLUSIVE: the admission refused the fleet's late ticks while the host took more than \
                     {:.0} % of this machine's CPU ({}):\n{why}",
                    100.0 * MAX_HOST_STEAL,
                    steal.since()
                );
            }
            Err(why) => {
                eprintln!("{place}: FAILED");
                failures.push(format!("{place}:\n{}\n{why}", block.text));
            }
        }
    }
    let skipped = mine.iter().filter(|b| b.skip.is_some()).count();
    let run_by = mine.iter().filter(|b| b.run_by.is_some()).count();
    eprintln!(
        "{} blocks: {} ran ({inconclusive} inconclusive), {skipped} not run (hardware), {run_by} run by other tests",
        mine.len(),
        mine.len() - skipped - run_by
    );
    assert!(failures.is_empty(), "{} of {} blocks failed:\n\n{}", failures.len(), mine.len(), failures.join("\n\n"));
}

#[test]
fn every_command_of_the_docs_runs() {
    run_blocks(|b| !b.alone, false);
}

#[test]
fn real_time_commands_of_the_docs_run() {
    run_blocks(|b| b.alone, true);
}

#[test]
fn the_blocks_are_found_with_their_lines_and_skips() {
    let text = "# T\n```sh\npliant check configs/exp1.toml\n```\n\n```text\nnot run\n```\n<!-- doc-test: alone -->\n  \
                ```sh\n# doc-test: skip (needs a qbmove bus)\npliant qbmove scan --port /dev/ttyUSB0\n  ```\n";
    let blocks = sh_blocks("x.md", text);
    assert_eq!(
        blocks,
        [
            Block {
                file: "x.md".into(),
                line: 2,
                text: "pliant check configs/exp1.toml".into(),
                skip: None,
                alone: false,
                run_by: None,
            },
            Block {
                file: "x.md".into(),
                line: 10,
                text: "# doc-test: skip (needs a qbmove bus)\npliant qbmove scan --port /dev/ttyUSB0".into(),
                skip: Some("needs a qbmove bus".into()),
                alone: true,
                run_by: None,
            },
        ]
    );
}

/// The words a block's `pliant` commands are made of that a test would spell as string literals:
/// the subcommands (the words after `pliant` up to the first argument that is not a plain word)
/// and every `--flag`.
fn command_words(block: &str) -> Vec<String> {
    let mut words = Vec::new();
    for line in block.lines().map(str::trim) {
        // `for ...; do pliant ...` and `x=$(pliant ...)`: from the word `pliant` on.
        let Some(at) = line.find("pliant ") else { continue };
        if line.starts_with('#') || (at > 0 && !line[..at].ends_with([' ', '(', ';'])) {
            continue;
        }
        let mut parts = line[at + "pliant ".len()..].split_whitespace();
        for w in parts.by_ref() {
            if !w.chars().all(|c| c.is_ascii_lowercase() || c == '-') || w.starts_with('-') {
                if w.starts_with("--") {
                    words.push(w.split('=').next().unwrap().to_string());
                }
                break;
            }
            words.push(w.to_string());
        }
        words.extend(parts.filter(|w| w.starts_with("--")).map(|w| w.split('=').next().unwrap().to_string()));
    }
    words.sort();
    words.dedup();
    words
}

#[test]
fn blocks_run_by_a_test_name_one_that_runs_their_commands() {
    let blocks: Vec<Block> = pages().iter().flat_map(|(name, text)| sh_blocks(name, text)).collect();
    let mut named = 0;
    for block in blocks.iter().filter(|b| b.run_by.is_some()) {
        let test = block.run_by.as_deref().unwrap();
        let place = format!("{}:{}", block.file, block.line);
        let parts: Vec<&str> = test.split("::").collect();
        let ["cli", module, name] = parts[..] else {
            panic!("{place}: run-by `{test}` is not `cli::MODULE::TEST`");
        };
        let source = std::fs::read_to_string(root().join(format!("tests/cli/{module}.rs")))
            .unwrap_or_else(|e| panic!("{place}: run-by `{test}`: tests/cli/{module}.rs: {e}"));
        assert!(source.contains(&format!("fn {name}()")), "{place}: no test `{name}` in tests/cli/{module}.rs");
        let support = std::fs::read_to_string(root().join("tests/cli/support.rs")).unwrap();
        let words = command_words(&block.text);
        assert!(!words.is_empty(), "{place}: no pliant command found");
        for w in words {
            let literal = format!("\"{w}\"");
            assert!(
                source.contains(&literal) || support.contains(&literal),
                "{place}: `{w}` of the block is nowhere in tests/cli/{module}.rs: does {test} still run what the page shows?"
            );
        }
        named += 1;
    }
    assert!(named >= 2, "the teaching sequence and the fleet of eight are run by their tests ({named} found)");
}

#[test]
fn a_run_by_line_names_the_test_and_an_alone_line_does_not() {
    let text = "<!-- doc-test: run-by cli::fleet::eight -->\n```sh\npliant fleet up f.toml\n```\n\
                <!-- doc-test: alone -->\n```sh\npliant bench --qbmove\n```\n";
    let blocks = sh_blocks("x.md", text);
    assert_eq!(blocks[0].run_by.as_deref(), Some("cli::fleet::eight"));
    assert!(!blocks[0].alone);
    assert_eq!(blocks[1].run_by, None);
    assert!(blocks[1].alone);
}

#[test]
fn command_words_are_the_subcommands_and_flags() {
    let block = "pliant secure init --fleet lab --robot robot0=3 --out creds\n\
                 for i in 0 1; do pliant agent configs/teach.toml --joint $i --fleet lab & done\n\
                 # pliant not-this\nrecorder=$!\npliant fleet up plan/learn.toml --fleet=lab-learn";
    assert_eq!(
        command_words(block),
        ["--fleet", "--joint", "--out", "--robot", "agent", "fleet", "init", "secure", "up"]
    );
}

#[test]
fn the_prelude_runs_cargo_run_as_pliant_and_no_other_cargo_command() {
    let bin = tempfile::tempdir().unwrap();
    let fake = bin.path().join("pliant");
    std::fs::write(&fake, "#!/bin/sh\necho \"pliant $*\"\n").unwrap();
    let mut perms = std::fs::metadata(&fake).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut perms, 0o755);
    std::fs::set_permissions(&fake, perms).unwrap();
    let script = format!(
        "{PRELUDE}cargo run --release -- run configs/exp1.toml\ncargo nextest run --workspace\ncargo run --release\n"
    );
    let o = Command::new("bash")
        .arg("-c")
        .arg(script)
        .env("PATH", format!("{}:{}", bin.path().display(), std::env::var("PATH").unwrap()))
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(String::from_utf8_lossy(&o.stdout), "pliant run configs/exp1.toml\npliant \n");
    assert!(String::from_utf8_lossy(&o.stderr).contains("not run here: cargo nextest run --workspace"));
}
