//! Files: writing them so that a crash never leaves a half-written one where a reader
//! looks, and the one I/O error shape every module's `Io` variant holds.

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// An I/O failure on a file: the path, and the operating system's cause as the error's
/// [`source`](std::error::Error::source), so that an error chain reaches it.
#[derive(Debug, Error)]
#[error("{path}: {source}")]
pub struct IoError {
    /// The file or folder.
    pub path: PathBuf,
    /// The cause.
    #[source]
    pub source: std::io::Error,
}

impl IoError {
    /// A `map_err` adapter: `std::fs::read(path).map_err(IoError::at(path))`.
    pub fn at(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self { path, source }
    }
}

/// Writes `bytes` to `path` atomically: to a temporary file beside it, fsync, rename over
/// `path`, fsync the folder. A reader sees the old file or the new one, never a mix.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name")
    })?;
    let tmp = dir.join(format!(".{}.tmp", name.to_string_lossy()));
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(&tmp, path)?;
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn io_error_names_the_path_and_chains_to_the_cause() {
        use std::error::Error as _;
        let err = std::fs::read("/no/such/file")
            .map_err(IoError::at("/no/such/file"))
            .unwrap_err();
        assert!(err.to_string().starts_with("/no/such/file: "), "{err}");
        let source = err.source().expect("the cause is the source");
        assert!(source.downcast_ref::<std::io::Error>().is_some());
    }

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
