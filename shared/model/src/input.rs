//! Reading input files (configs, robot files, tables, demonstrations) with a size cap: a path to
//! `/dev/zero`, a FIFO or a multi-gigabyte file is refused with an error naming the file, before
//! anything is allocated from it.

use std::io::Read as _;
use std::path::Path;

/// Largest config or robot file read, bytes (4 MiB: the shipped configs are under 10 kB).
pub const MAX_CONFIG_BYTES: u64 = 4 << 20;

/// Largest table, demonstration or plan file read, bytes (256 MiB: an hour at 1 kHz of a
/// 10-column CSV is about 200 MB).
pub const MAX_TABLE_BYTES: u64 = 256 << 20;

/// Reads `path` as UTF-8 text if it is a regular file of at most `cap` bytes; an
/// [`std::io::Error`] of kind `InvalidData` (or `InvalidInput`) says why not. Only the file's
/// size and kind appear in the error, never its contents.
pub fn read_text(path: &Path, cap: u64) -> std::io::Result<String> {
    let file = std::fs::File::open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a device, FIFO or folder cannot be an input file)",
        ));
    }
    if meta.len() > cap {
        return Err(too_large(meta.len(), cap));
    }
    // The size may change while reading: read at most one byte past the cap.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap {
        return Err(too_large(bytes.len() as u64, cap));
    }
    String::from_utf8(bytes).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text (invalid byte at offset {})", e.utf8_error().valid_up_to()),
        )
    })
}

fn too_large(len: u64, cap: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!("{len} bytes or more: larger than the {} MiB an input file of this kind may have", cap >> 20),
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn refuses_devices_large_files_and_binary() {
        let err = read_text(Path::new("/dev/zero"), MAX_CONFIG_BYTES).unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
        let dir = std::env::temp_dir().join(format!("pliant-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; 2000]).unwrap();
        let err = read_text(&big, 1000).unwrap_err();
        assert!(err.to_string().contains("2000 bytes"), "{err}");
        let bin = dir.join("bin.toml");
        std::fs::write(&bin, [b'a', 0xff, b'b']).unwrap();
        let err = read_text(&bin, 1000).unwrap_err();
        assert!(err.to_string().contains("offset 1"), "{err}");
        std::fs::write(&bin, "name = 'x'").unwrap();
        assert_eq!(read_text(&bin, 1000).unwrap(), "name = 'x'");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
