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
    write_atomic_with_mode(path, bytes, 0o666)
}

/// [`write_atomic`] for a file only its owner may read or write (0600): key files.
pub fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with_mode(path, bytes, 0o600)
}

/// Creates a folder (and its parents) that only its owner may enter (0700); an existing
/// one is left as it is.
pub fn create_private_dir(path: &Path) -> std::io::Result<()> {
    let mut builder = std::fs::DirBuilder::new();
    builder.recursive(true);
    #[cfg(unix)]
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    builder.create(path)
}

/// Whether `a` and `b` name one existing file or folder (through links and `..`): a
/// command that writes `b` from `a` would destroy its own input.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

fn write_atomic_with_mode(path: &Path, bytes: &[u8], mode: u32) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name")
    })?;
    let tmp = dir.join(format!(".{}.tmp", name.to_string_lossy()));
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, mode);
    #[cfg(not(unix))]
    let _ = mode;
    let mut file = options.open(&tmp)?;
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
    fn same_file_sees_through_dot_dot_and_is_false_for_a_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("scan.bin");
        std::fs::write(&file, b"x").unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        assert!(same_file(&file, &dir.path().join("sub/../scan.bin")));
        assert!(!same_file(&file, &dir.path().join("other.bin")));
    }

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

    #[cfg(unix)]
    #[test]
    fn private_files_and_folders_are_the_owners_only() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("data/inner");
        create_private_dir(&folder).unwrap();
        let file = folder.join("keys.json");
        write_private(&file, b"[]").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&folder), 0o700);
        assert_eq!(mode(&file), 0o600);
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
