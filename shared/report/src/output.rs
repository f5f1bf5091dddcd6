//! Crash-safe output: whole run folders and single files that appear under
//! their final name only once completely written.

use std::collections::HashSet;
use std::ffi::OsString;
use std::fs::{self, File};
use std::io::Write as _;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use crate::ReportError;

/// Temp folders owned by live [`OutputDir`]s of this process.
static ACTIVE: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);

/// Makes temp file names unique within this process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

fn active() -> MutexGuard<'static, Option<HashSet<PathBuf>>> {
    // A panic while holding the lock leaves the set itself consistent.
    ACTIVE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A run's output folder being written under a temporary sibling name.
///
/// Write into [`path`](Self::path) (or with [`write_file`](Self::write_file)),
/// then [`commit`](Self::commit) to move it under its final name. Dropping it
/// uncommitted removes the temporary folder.
#[derive(Debug)]
pub struct OutputDir {
    temp: PathBuf,
    final_path: PathBuf,
    committed: bool,
}

impl OutputDir {
    /// Starts writing a run's folder: creates a sibling temp folder
    /// `.<name>.partial-<pid>` next to `final_path` (creating parents as needed).
    ///
    /// A leftover folder of that name from a dead process (same pid reused) is
    /// removed; if another live `OutputDir` of this process already uses the
    /// name, a `-<n>` suffix is added.
    pub fn create(final_path: &Path) -> Result<Self, ReportError> {
        let (parent, name) = split_final(final_path)?;
        fs::create_dir_all(&parent).map_err(|e| ReportError::io(&parent, e))?;
        remove_dead_leftovers(&parent, &name);

        let mut guard = active();
        let set = guard.get_or_insert_with(HashSet::new);
        let pid = std::process::id();
        let mut attempt = 0u64;
        loop {
            let mut temp_name = OsString::from(".");
            temp_name.push(&name);
            temp_name.push(format!(".partial-{pid}"));
            if attempt > 0 {
                temp_name.push(format!("-{attempt}"));
            }
            let temp = parent.join(temp_name);
            attempt += 1;
            if set.contains(&temp) {
                continue;
            }
            match fs::create_dir(&temp) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    // Not ours in this process, and no other live process has our
                    // pid: a stale leftover from a crash. Clear it and reuse it.
                    remove_any(&temp)?;
                    fs::create_dir(&temp).map_err(|e| ReportError::io(&temp, e))?;
                }
                Err(e) => return Err(ReportError::io(&temp, e)),
            }
            set.insert(temp.clone());
            return Ok(Self { temp, final_path: parent.join(name), committed: false });
        }
    }

    /// The temporary folder, to write into.
    pub fn path(&self) -> &Path {
        &self.temp
    }

    /// Where the folder will be after [`commit`](Self::commit).
    pub fn final_path(&self) -> &Path {
        &self.final_path
    }

    /// Writes `bytes` to `rel` inside the temp folder, creating subfolders of
    /// `rel`, and fsyncs the file. `rel` must be relative and free of `..`.
    pub fn write_file(&self, rel: &str, bytes: &[u8]) -> Result<(), ReportError> {
        let rel_path = Path::new(rel);
        let plain = !rel.is_empty()
            && rel_path.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
            && rel_path.file_name().is_some();
        if !plain {
            return Err(ReportError::InvalidPath {
                path: rel_path.to_path_buf(),
                reason: "must be a relative file path without `..`",
            });
        }
        let path = self.temp.join(rel_path);
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(|e| ReportError::io(parent, e))?;
        }
        let mut file = File::create(&path).map_err(|e| ReportError::io(&path, e))?;
        file.write_all(bytes).and_then(|()| file.sync_all()).map_err(|e| ReportError::io(&path, e))
    }

    /// Moves the temp folder onto `final_path`. If `final_path` exists, the two
    /// are exchanged in one atomic step (Linux `renameat2(RENAME_EXCHANGE)`) and
    /// the old copy, now under the temp name, is removed: at every instant
    /// `final_path` holds either the old folder or the complete new one. Where
    /// the exchange is not supported (another OS, a file system without it), the
    /// old folder is first renamed aside (`.<name>.old-<pid>-<n>`), which leaves
    /// a window between two renames; a later run removes the aside copy of a
    /// process that died in it.
    ///
    /// All folders are fsynced before the rename. Failing to remove the old
    /// copy after a successful swap is not an error (the next run removes it).
    /// Returns the final path.
    pub fn commit(mut self) -> Result<PathBuf, ReportError> {
        sync_tree(&self.temp)?;
        let (parent, name) = split_final(&self.final_path)?;

        match fs::symlink_metadata(&self.final_path) {
            Ok(_) if exchange(&self.temp, &self.final_path) => {
                self.mark_committed();
                sync_dir(&parent)?;
                // The old copy now sits under the temp name.
                let _ = remove_any(&self.temp);
            }
            Ok(_) => {
                let mut aside_name = OsString::from(".");
                aside_name.push(&name);
                aside_name.push(format!(".old-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
                let aside = parent.join(aside_name);
                if fs::symlink_metadata(&aside).is_ok() {
                    remove_any(&aside)?;
                }
                fs::rename(&self.final_path, &aside).map_err(|e| ReportError::io(&self.final_path, e))?;
                if let Err(e) = fs::rename(&self.temp, &self.final_path) {
                    // Put the previous version back; the temp folder is removed on drop.
                    let _ = fs::rename(&aside, &self.final_path);
                    return Err(ReportError::io(&self.temp, e));
                }
                self.mark_committed();
                sync_dir(&parent)?;
                let _ = remove_any(&aside);
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                fs::rename(&self.temp, &self.final_path).map_err(|e| ReportError::io(&self.temp, e))?;
                self.mark_committed();
            }
            Err(e) => return Err(ReportError::io(&self.final_path, e)),
        }
        sync_dir(&parent)?;
        Ok(self.final_path.clone())
    }

    fn mark_committed(&mut self) {
        self.committed = true;
        if let Some(set) = active().as_mut() {
            set.remove(&self.temp);
        }
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.temp);
            if let Some(set) = active().as_mut() {
                set.remove(&self.temp);
            }
        }
    }
}

/// Exchanges `a` and `b` atomically; false where the system cannot (then nothing changed).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn exchange(a: &Path, b: &Path) -> bool {
    nix::fcntl::renameat2(None, a, None, b, nix::fcntl::RenameFlags::RENAME_EXCHANGE).is_ok()
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn exchange(_a: &Path, _b: &Path) -> bool {
    false
}

/// Removes `.<name>.partial-<pid>[-n]` and `.<name>.old-<pid>-<n>` siblings left in `parent`
/// by processes that are gone (no `/proc/<pid>`; on systems without `/proc`, nothing is removed).
fn remove_dead_leftovers(parent: &Path, name: &std::ffi::OsStr) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Some(name) = name.to_str() else { return };
    let Ok(entries) = fs::read_dir(parent) else { return };
    let me = std::process::id();
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(file) = file_name.to_str() else { continue };
        let Some(rest) = file.strip_prefix('.').and_then(|f| f.strip_prefix(name)) else { continue };
        let Some(tail) = rest.strip_prefix(".partial-").or_else(|| rest.strip_prefix(".old-")) else { continue };
        let Ok(pid) = tail.split('-').next().unwrap_or("").parse::<u32>() else { continue };
        if pid != me && !Path::new(&format!("/proc/{pid}")).exists() {
            let path = entry.path();
            if remove_any(&path).is_ok() {
                tracing::info!(path = %path.display(), pid, "removed the leftover of a dead run");
            }
        }
    }
}

/// Writes one file atomically ([`pliant_model::output::write_atomic`]): readers see either the
/// old file or the complete new one, never a partial write. Parent folders are created as needed.
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let (parent, _) = split_final(path)?;
    fs::create_dir_all(&parent).map_err(|e| ReportError::io(&parent, e))?;
    pliant_model::output::write_atomic(path, bytes, pliant_model::output::Access::Default)
        .map_err(|e| ReportError::io(path, e))
}

/// Splits a target path into its (non-empty) parent folder and file name.
fn split_final(path: &Path) -> Result<(PathBuf, OsString), ReportError> {
    let name = match path.components().next_back() {
        Some(Component::Normal(name)) => name.to_os_string(),
        _ => {
            return Err(ReportError::InvalidPath {
                path: path.to_path_buf(),
                reason: "must end in a file or folder name",
            })
        }
    };
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

/// Removes a file, symlink or folder tree.
fn remove_any(path: &Path) -> Result<(), ReportError> {
    let meta = fs::symlink_metadata(path).map_err(|e| ReportError::io(path, e))?;
    let result = if meta.is_dir() { fs::remove_dir_all(path) } else { fs::remove_file(path) };
    result.map_err(|e| ReportError::io(path, e))
}

/// Fsyncs every folder under (and including) `dir`, so the entries of files
/// written into it are durable. Files themselves are synced when written.
fn sync_tree(dir: &Path) -> Result<(), ReportError> {
    for entry in fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))? {
        let entry = entry.map_err(|e| ReportError::io(dir, e))?;
        let file_type = entry.file_type().map_err(|e| ReportError::io(entry.path(), e))?;
        if file_type.is_dir() {
            sync_tree(&entry.path())?;
        }
    }
    sync_dir(dir)
}

/// Fsyncs a folder's entries (a no-op where folders cannot be opened, e.g. Windows).
fn sync_dir(dir: &Path) -> Result<(), ReportError> {
    #[cfg(unix)]
    {
        File::open(dir).and_then(|d| d.sync_all()).map_err(|e| ReportError::io(dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> =
            fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    }

    #[test]
    fn commit_creates_final_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("runs").join("r1");
        let out = OutputDir::create(&final_path).unwrap();
        assert!(out.path().is_dir());
        assert_eq!(out.final_path(), final_path);
        let temp_name = out.path().file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(temp_name, format!(".r1.partial-{}", std::process::id()));
        assert!(!final_path.exists());
        out.write_file("a.txt", b"hello").unwrap();
        out.write_file("sub/dir/b.txt", b"deep").unwrap();
        let got = out.commit().unwrap();
        assert_eq!(got, final_path);
        assert_eq!(fs::read(final_path.join("a.txt")).unwrap(), b"hello");
        assert_eq!(fs::read(final_path.join("sub/dir/b.txt")).unwrap(), b"deep");
        assert_eq!(names(&tmp.path().join("runs")), vec!["r1"]);
    }

    #[test]
    fn commit_replaces_existing_folder_and_leaves_no_temp() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("run");
        fs::create_dir_all(final_path.join("old_sub")).unwrap();
        fs::write(final_path.join("old.txt"), b"old").unwrap();
        fs::write(final_path.join("shared.txt"), b"old").unwrap();

        let out = OutputDir::create(&final_path).unwrap();
        out.write_file("shared.txt", b"new").unwrap();
        // Old contents stay visible until commit.
        assert_eq!(fs::read(final_path.join("shared.txt")).unwrap(), b"old");
        out.commit().unwrap();

        assert_eq!(names(&final_path), vec!["shared.txt"]);
        assert_eq!(fs::read(final_path.join("shared.txt")).unwrap(), b"new");
        assert_eq!(names(tmp.path()), vec!["run"]);
    }

    #[test]
    fn commit_replaces_existing_file() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("run");
        fs::write(&final_path, b"a file in the way").unwrap();
        let out = OutputDir::create(&final_path).unwrap();
        out.write_file("x", b"1").unwrap();
        out.commit().unwrap();
        assert!(final_path.is_dir());
        assert_eq!(names(tmp.path()), vec!["run"]);
    }

    #[test]
    fn dropped_uncommitted_leaves_nothing() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("run");
        {
            let out = OutputDir::create(&final_path).unwrap();
            out.write_file("partial/data.bin", &[1, 2, 3]).unwrap();
            assert!(out.path().join("partial/data.bin").is_file());
        }
        assert!(names(tmp.path()).is_empty());
    }

    #[test]
    fn dropped_uncommitted_keeps_existing_final() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("run");
        fs::create_dir(&final_path).unwrap();
        fs::write(final_path.join("keep.txt"), b"keep").unwrap();
        drop(OutputDir::create(&final_path).unwrap());
        assert_eq!(names(tmp.path()), vec!["run"]);
        assert_eq!(fs::read(final_path.join("keep.txt")).unwrap(), b"keep");
    }

    #[test]
    fn two_live_output_dirs_for_same_target_do_not_collide() {
        let tmp = tempfile::tempdir().unwrap();
        let final_path = tmp.path().join("run");
        let a = OutputDir::create(&final_path).unwrap();
        let b = OutputDir::create(&final_path).unwrap();
        assert_ne!(a.path(), b.path());
        a.write_file("who", b"a").unwrap();
        b.write_file("who", b"b").unwrap();
        a.commit().unwrap();
        b.commit().unwrap();
        assert_eq!(fs::read(final_path.join("who")).unwrap(), b"b");
        assert_eq!(names(tmp.path()), vec!["run"]);
    }

    #[test]
    fn stale_temp_folder_is_reused() {
        let tmp = tempfile::tempdir().unwrap();
        let stale = tmp.path().join(format!(".run.partial-{}", std::process::id()));
        fs::create_dir(&stale).unwrap();
        fs::write(stale.join("junk"), b"junk").unwrap();
        let out = OutputDir::create(&tmp.path().join("run")).unwrap();
        assert_eq!(out.path(), stale);
        assert!(names(out.path()).is_empty());
        out.commit().unwrap();
        assert_eq!(names(tmp.path()), vec!["run"]);
    }

    #[test]
    fn leftovers_of_dead_processes_are_removed_and_live_ones_kept() {
        let tmp = tempfile::tempdir().unwrap();
        // Above the kernel's largest pid (2^22): never a live process.
        let dead = 4_194_305u32;
        for name in [format!(".run.partial-{dead}"), format!(".run.old-{dead}-3"), format!(".run.partial-{dead}-1")] {
            fs::create_dir(tmp.path().join(name)).unwrap();
        }
        // pid 1 is alive; another output's leftovers are not this one's.
        fs::create_dir(tmp.path().join(".run.partial-1")).unwrap();
        fs::create_dir(tmp.path().join(format!(".other.partial-{dead}"))).unwrap();
        let out = OutputDir::create(&tmp.path().join("run")).unwrap();
        out.commit().unwrap();
        assert_eq!(names(tmp.path()), vec![".other.partial-4194305", ".run.partial-1", "run"]);
    }

    #[test]
    fn write_file_rejects_escaping_paths() {
        let tmp = tempfile::tempdir().unwrap();
        let out = OutputDir::create(&tmp.path().join("run")).unwrap();
        for bad in ["", "../x", "a/../../x", "/etc/x", "."] {
            let err = out.write_file(bad, b"x").unwrap_err();
            assert!(matches!(err, ReportError::InvalidPath { .. }), "{bad}: {err}");
        }
        out.write_file("./ok.txt", b"x").unwrap();
    }

    #[test]
    fn write_file_atomic_writes_and_replaces() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("nested").join("summary.json");
        write_file_atomic(&path, b"{\"v\":1}").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"{\"v\":1}");
        write_file_atomic(&path, b"{\"v\":2}").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"{\"v\":2}");
        assert_eq!(names(&tmp.path().join("nested")), vec!["summary.json"]);
    }

    #[test]
    fn write_file_atomic_error_names_path_and_cleans_up() {
        let tmp = tempfile::tempdir().unwrap();
        // The target is an existing non-empty folder: the rename must fail.
        let path = tmp.path().join("busy");
        fs::create_dir(&path).unwrap();
        fs::write(path.join("inside"), b"x").unwrap();
        let err = write_file_atomic(&path, b"data").unwrap_err();
        assert!(err.to_string().contains("busy"), "{err}");
        assert_eq!(names(tmp.path()), vec!["busy"]);
    }
}
