//! API keys: random 256-bit tokens, stored only as their sha256 with a name and scopes.
//!
//! A fast hash suffices because the keys are random, not chosen by people: there is no
//! dictionary to try. Keys never reach the log; the log names a key by its `name`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::fsutil::IoError;
use crate::model::manifest::sha256_hex;

/// What a key may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    /// Query maps and read them.
    Read,
    /// Create and delete maps, upload and remove scans.
    Write,
}

/// One stored key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyRecord {
    /// A name for people and logs.
    pub name: String,
    /// Hex sha256 of the key.
    pub sha256: String,
    /// What the key may do.
    pub scopes: Vec<Scope>,
}

/// Why the key file could not be used.
#[derive(Debug, Error)]
pub enum KeyError {
    /// Reading or writing the key file (or the random source) failed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// The key file is not valid.
    #[error("{path}: {reason}")]
    Invalid {
        /// The key file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The keys a server accepts (`keys.json` in its data folder).
#[derive(Clone, Debug, Default)]
pub struct KeyStore {
    keys: Vec<KeyRecord>,
}

impl KeyStore {
    /// Reads the key file; a missing file is an empty store.
    pub fn read(path: &Path) -> Result<Self, KeyError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(cause) => return Err(IoError::at(path)(cause).into()),
        };
        let keys: Vec<KeyRecord> = serde_json::from_str(&text).map_err(|e| KeyError::Invalid {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        Ok(Self { keys })
    }

    /// Adds a new random key with `name` and `scopes`, writes the file atomically, and
    /// returns the key: the only time it is ever shown.
    pub fn create(path: &Path, name: &str, scopes: &[Scope]) -> Result<String, KeyError> {
        let mut store = Self::read(path)?;
        if store.keys.iter().any(|k| k.name == name) {
            return Err(KeyError::Invalid {
                path: path.to_owned(),
                reason: format!("a key named '{name}' exists already"),
            });
        }
        let key = random_key().map_err(IoError::at("/dev/urandom"))?;
        store.keys.push(KeyRecord {
            name: name.to_owned(),
            sha256: sha256_hex(key.as_bytes()),
            scopes: scopes.to_vec(),
        });
        let json = serde_json::to_string_pretty(&store.keys).expect("keys serialise");
        crate::fsutil::write_private(path, json.as_bytes()).map_err(IoError::at(path))?;
        Ok(key)
    }

    /// The record of a presented key, if it is one of ours.
    pub fn find(&self, key: &str) -> Option<&KeyRecord> {
        let digest = sha256_hex(key.as_bytes());
        self.keys.iter().find(|k| k.sha256 == digest)
    }

    /// Whether any key exists (without keys, reads are open and writes are refused).
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

/// 32 random bytes from the OS as `itd_` + hex.
fn random_key() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(format!(
        "itd_{}",
        bytes.iter().map(|b| format!("{b:02x}")).collect::<String>()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn created_key_is_found_and_only_its_hash_is_stored() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let key = KeyStore::create(&path, "fleet", &[Scope::Read]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains(&key), "the key itself is never stored");
        let store = KeyStore::read(&path).unwrap();
        let record = store.find(&key).unwrap();
        assert_eq!(
            (record.name.as_str(), record.scopes.as_slice()),
            ("fleet", &[Scope::Read][..])
        );
        assert!(store.find("itd_not-a-key").is_none());
    }

    #[test]
    fn duplicate_name_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        KeyStore::create(&path, "ops", &[Scope::Write]).unwrap();
        let err = KeyStore::create(&path, "ops", &[Scope::Read]).unwrap_err();
        assert!(err.to_string().contains("exists already"));
    }

    #[test]
    fn corrupt_key_file_is_refused_with_its_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        std::fs::write(&path, "{not json").unwrap();
        assert!(
            KeyStore::read(&path)
                .unwrap_err()
                .to_string()
                .contains("keys.json")
        );
    }
}
