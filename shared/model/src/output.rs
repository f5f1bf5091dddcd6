//! Writing files so that a crash never leaves a half-written one taken for a whole one: the bytes
//! go to a temporary file in the target's folder (created new: a file or link planted at its name
//! is an error, never followed), which is synced, renamed onto the target, and the folder synced.
//! A reader sees the old file or the whole new one. The one atomic write of every crate (plans,
//! run outputs, credentials and the fleet's endpoints file).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Who may read a file written by [`write_atomic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// The process's umask decides (0666 masked): results, plans, logs.
    Default,
    /// Mode 0600 from the file's creation: keys, credentials, the endpoints of a running fleet.
    Private,
}

/// Temporary names of this process are told apart by this counter.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporary file for `path`: `.<name>.tmp-<pid>-<n>` beside it (a name that starts with a
/// dot and carries the writer's pid, so a leftover of a dead process is recognisable).
fn temporary(path: &Path) -> std::io::Result<(PathBuf, PathBuf)> {
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path has no file name to write to")
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut temp = std::ffi::OsString::from(".");
    temp.push(name);
    temp.push(format!(".tmp-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
    Ok((dir.join(temp), dir))
}

/// Writes `bytes` to `path` atomically (see the module docs). The folder must exist. On error
/// the temporary file is removed and the target is as it was.
pub fn write_atomic(path: &Path, bytes: &[u8], access: Access) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let (temp, dir) = temporary(path)?;
    let written = (|| {
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create_new(true);
        if access == Access::Private {
            options.mode(0o600);
        }
        let mut file = options.open(&temp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&temp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&temp);
        return Err(e);
    }
    // The rename itself is durable once the folder is synced.
    std::fs::File::open(&dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    fn names(dir: &Path) -> Vec<String> {
        let mut n: Vec<String> =
            std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        n.sort();
        n
    }

    #[test]
    fn writes_replaces_and_leaves_nothing_else() {
        let dir = std::env::temp_dir().join(format!("pliant-output-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.json");
        write_atomic(&path, b"1", Access::Default).unwrap();
        write_atomic(&path, b"22", Access::Private).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"22");
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(names(&dir), ["a.json"]);
        // A target that cannot be replaced (a non-empty folder): an error, the folder as it was.
        let busy = dir.join("busy");
        std::fs::create_dir(&busy).unwrap();
        std::fs::write(busy.join("inside"), b"x").unwrap();
        assert!(write_atomic(&busy, b"x", Access::Default).is_err());
        assert_eq!(names(&dir), ["a.json", "busy"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
