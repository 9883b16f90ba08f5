//! Index snapshots on disk: `NAME-SEQ.faiss` beside a sidecar `NAME.json` that records
//! the store state the snapshot covers and the snapshot file's size and checksum.
//!
//! Both files are written aside (`.tmp`), fsynced and renamed into place, and the folder
//! is fsynced; the snapshot gets a new name each time and the old one is deleted only
//! after the new sidecar is in place. A crash at any point therefore leaves the sidecar
//! naming an intact snapshot, old or new: the last good one is what an open finds.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::MapError;
use super::index::{IndexSpec, VectorIndex};
use super::store::Coverage;
use crate::fsutil::IoError;

/// The sidecar format this build writes and reads.
const FORMAT: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Sidecar {
    format: u32,
    covers: Coverage,
    /// The snapshot's file name in the same folder.
    file: String,
    seq: u64,
    bytes: u64,
    crc32: u32,
}

pub(crate) struct Snapshots {
    dir: PathBuf,
}

impl Snapshots {
    pub fn open(dir: PathBuf) -> Result<Self, MapError> {
        std::fs::create_dir_all(&dir).map_err(IoError::at(&dir))?;
        Ok(Self { dir })
    }

    fn sidecar_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    fn sidecar(&self, name: &str) -> Result<Sidecar, String> {
        let path = self.sidecar_path(name);
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let sidecar: Sidecar =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        if sidecar.format != FORMAT {
            return Err(format!(
                "{}: format {}, this build reads {FORMAT}",
                path.display(),
                sidecar.format
            ));
        }
        Ok(sidecar)
    }

    /// Writes a snapshot of `index`, which holds exactly the scans `covers` describes.
    pub fn write(&self, name: &str, index: &VectorIndex, covers: Coverage) -> Result<(), MapError> {
        let previous = self.sidecar(name).ok();
        let seq = previous.as_ref().map_or(1, |p| p.seq + 1);
        let file = format!("{name}-{seq}.faiss");
        let path = self.dir.join(&file);
        let aside = aside(&path);
        index.write(&aside).map_err(|cause| MapError::Index {
            map: name.to_owned(),
            operation: "write snapshot",
            cause,
        })?;
        let (bytes, crc32) = checksum(&aside).map_err(IoError::at(&aside))?;
        sync_file(&aside)?;
        std::fs::rename(&aside, &path).map_err(IoError::at(&path))?;
        // The snapshot's name is on disk before a sidecar names it.
        sync_file(&self.dir)?;
        let sidecar = Sidecar {
            format: FORMAT,
            covers,
            file,
            seq,
            bytes,
            crc32,
        };
        let json = serde_json::to_vec_pretty(&sidecar).map_err(|e| IoError {
            path: self.sidecar_path(name),
            source: e.into(),
        })?;
        write_atomically(&self.sidecar_path(name), &json)?;
        sync_file(&self.dir)?;
        if let Some(previous) = previous.filter(|p| p.file != sidecar.file) {
            let old = self.dir.join(previous.file);
            if let Err(e) = std::fs::remove_file(&old) {
                tracing::warn!(file = %old.display(), error = %e, "old snapshot left behind");
            }
        }
        Ok(())
    }

    /// The snapshot of `name` if it covers exactly `covers` and is intact; otherwise why
    /// it cannot be used (missing, stale, corrupt).
    pub fn load(
        &self,
        name: &str,
        spec: &IndexSpec,
        dim: usize,
        covers: &Coverage,
    ) -> Result<VectorIndex, String> {
        let sidecar = self.sidecar(name)?;
        if sidecar.covers != *covers {
            return Err(format!(
                "stale: the snapshot covers {:?}, the store is at {covers:?}",
                sidecar.covers
            ));
        }
        let path = self.dir.join(&sidecar.file);
        let (bytes, crc32) = checksum(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        if bytes != sidecar.bytes || crc32 != sidecar.crc32 {
            return Err(format!(
                "corrupt: {} has {bytes} bytes with checksum {crc32:08x}, the sidecar says {} \
                 bytes with {:08x}",
                path.display(),
                sidecar.bytes,
                sidecar.crc32
            ));
        }
        let index = VectorIndex::read(&path, spec)
            .map_err(|e| format!("faiss cannot read {}: {e}", path.display()))?;
        if index.len() as u64 != covers.count || index.dim() != dim {
            return Err(format!(
                "{} holds {} vectors of {} values, the store {} of {dim}",
                path.display(),
                index.len(),
                index.dim(),
                covers.count
            ));
        }
        Ok(index)
    }

    /// Deletes a map's sidecar and snapshot.
    pub fn remove(&self, name: &str) {
        let sidecar = self.sidecar(name).ok();
        let files = sidecar
            .map(|s| self.dir.join(s.file))
            .into_iter()
            .chain([self.sidecar_path(name)]);
        for file in files {
            if let Err(e) = std::fs::remove_file(&file) {
                tracing::warn!(file = %file.display(), error = %e, "could not delete");
            }
        }
    }

    /// Deletes what crashes and deleted maps left behind: `.tmp` files, snapshots no
    /// sidecar names, sidecars of maps not in `live`.
    pub fn clean(&self, live: &[&str]) -> Result<(), MapError> {
        let mut keep = Vec::new();
        for name in live {
            keep.push(format!("{name}.json"));
            if let Ok(sidecar) = self.sidecar(name) {
                keep.push(sidecar.file);
            }
        }
        for entry in std::fs::read_dir(&self.dir).map_err(IoError::at(&self.dir))? {
            let path = entry.map_err(IoError::at(&self.dir))?.path();
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default();
            if !keep.iter().any(|k| k == name) {
                tracing::info!(file = %path.display(), "deleting a leftover snapshot file");
                std::fs::remove_file(&path).map_err(IoError::at(&path))?;
            }
        }
        Ok(())
    }
}

/// A file's size and CRC-32, read in blocks.
fn checksum(path: &Path) -> std::io::Result<(u64, u32)> {
    let mut file = File::open(path)?;
    let mut crc = crc32fast::Hasher::new();
    let mut block = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        match file.read(&mut block)? {
            0 => return Ok((bytes, crc.finalize())),
            n => {
                crc.update(&block[..n]);
                bytes += n as u64;
            }
        }
    }
}

fn aside(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

/// fsyncs a file or a folder (a folder's entry for a renamed file).
fn sync_file(path: &Path) -> Result<(), MapError> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(IoError::at(path))?;
    Ok(())
}

/// Replaces `path` with `bytes` through a fsynced file beside it and a rename.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), MapError> {
    let aside = aside(path);
    File::create(&aside)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        })
        .map_err(IoError::at(&aside))?;
    std::fs::rename(&aside, path).map_err(IoError::at(path))?;
    Ok(())
}
