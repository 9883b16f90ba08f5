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

impl Scope {
    /// The name in key files, flags and messages.
    pub fn name(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
        }
    }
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
    /// When it was made, Unix seconds (absent in key files older than the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created: Option<u64>,
    /// When it stops working, Unix seconds; never when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expires: Option<u64>,
    /// When it was revoked, Unix seconds. A revoked key stays in the file, so that the
    /// file records it and never empties by a revocation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub revoked: Option<u64>,
}

/// Whether a key works at a moment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyState {
    /// It works.
    Active,
    /// Its expiry (Unix seconds) has passed.
    Expired(u64),
    /// It was revoked (Unix seconds).
    Revoked(u64),
}

impl KeyRecord {
    /// The key's state at `now` (Unix seconds): revoked before expired.
    pub fn state(&self, now: u64) -> KeyState {
        match (self.revoked, self.expires) {
            (Some(at), _) => KeyState::Revoked(at),
            (None, Some(at)) if at <= now => KeyState::Expired(at),
            _ => KeyState::Active,
        }
    }
}

impl std::fmt::Display for KeyState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeyState::Active => write!(f, "active"),
            KeyState::Expired(at) => write!(f, "expired at {}", utc(*at)),
            KeyState::Revoked(at) => write!(f, "revoked at {}", utc(*at)),
        }
    }
}

/// Unix seconds now.
pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Unix seconds as an RFC 3339 UTC time, `2026-12-22T07:41:18Z`.
pub fn utc(unix: u64) -> String {
    // Days to the civil date (proleptic Gregorian), after Howard Hinnant's algorithm.
    let (days, secs) = ((unix / 86_400) as i64, unix % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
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

/// The longest key name, in characters.
const MAX_NAME: usize = 64;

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
        let keys: Vec<KeyRecord> =
            serde_json::from_str(&text).map_err(|e| invalid(path, e.to_string()))?;
        Ok(Self { keys })
    }

    /// Adds a new random key with `name` and `scopes`, working until `expires` (Unix
    /// seconds) if given, writes the file atomically, and returns the key: the only time
    /// it is ever shown.
    pub fn create(
        path: &Path,
        name: &str,
        scopes: &[Scope],
        expires: Option<u64>,
    ) -> Result<String, KeyError> {
        Self::update(path, |store| store.add(path, name, scopes, expires))
    }

    fn add(
        &mut self,
        path: &Path,
        name: &str,
        scopes: &[Scope],
        expires: Option<u64>,
    ) -> Result<String, KeyError> {
        // Names are listed one a line, tab-separated (`itdnet keys list`).
        if name.is_empty() || name.chars().count() > MAX_NAME || name.chars().any(char::is_control)
        {
            return Err(invalid(
                path,
                format!(
                    "key name {name:?}: 1 to {MAX_NAME} characters, none of them a control \
                     character (tab, newline)"
                ),
            ));
        }
        if let Some(old) = self.keys.iter().find(|k| k.name == name) {
            let state = match old.state(unix_now()) {
                KeyState::Active => String::new(),
                other => format!(" ({other})"),
            };
            return Err(invalid(
                path,
                format!("a key named '{name}' exists already{state}"),
            ));
        }
        let key = random_key().map_err(IoError::at("/dev/urandom"))?;
        self.keys.push(KeyRecord {
            name: name.to_owned(),
            sha256: sha256_hex(key.as_bytes()),
            scopes: scopes.to_vec(),
            created: Some(unix_now()),
            expires,
            revoked: None,
        });
        Ok(key)
    }

    /// Revokes the key named `name`: it stops working at once in a running server (which
    /// reads the file again when it changes) and stays listed as revoked.
    pub fn revoke(path: &Path, name: &str) -> Result<(), KeyError> {
        Self::update(path, |store| store.mark_revoked(path, name))
    }

    fn mark_revoked(&mut self, path: &Path, name: &str) -> Result<(), KeyError> {
        let names = self.names();
        let record = self
            .keys
            .iter_mut()
            .find(|k| k.name == name)
            .ok_or_else(|| invalid(path, format!("no key is named '{name}' (keys: {names})")))?;
        if let Some(at) = record.revoked {
            return Err(invalid(
                path,
                format!("the key '{name}' was revoked at {}", utc(at)),
            ));
        }
        record.revoked = Some(unix_now());
        Ok(())
    }

    /// Reads the file, applies `change` and writes the file back if it succeeds, holding
    /// an exclusive lock on `PATH.lock` throughout, so that two `itdnet keys` commands at
    /// once never lose each other's change.
    fn update<T>(
        path: &Path,
        change: impl FnOnce(&mut Self) -> Result<T, KeyError>,
    ) -> Result<T, KeyError> {
        let mut lock_path = path.as_os_str().to_owned();
        lock_path.push(".lock");
        let lock_path = PathBuf::from(lock_path);
        let lock = match std::fs::File::create(&lock_path) {
            // No folder, so no keys: `change` says what is missing (no such key) or
            // writing says the folder is.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            opened => Some(opened.map_err(IoError::at(&lock_path))?),
        };
        if let Some(lock) = &lock {
            lock.lock().map_err(IoError::at(&lock_path))?;
        }
        let mut store = Self::read(path)?;
        let changed = change(&mut store)?;
        store.write(path)?;
        Ok(changed)
    }

    /// Every key, revoked and expired ones included, in the order they were made.
    pub fn records(&self) -> &[KeyRecord] {
        &self.keys
    }

    fn names(&self) -> String {
        match self.keys.is_empty() {
            true => "none".into(),
            false => self
                .keys
                .iter()
                .map(|k| k.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        }
    }

    fn write(&self, path: &Path) -> Result<(), KeyError> {
        let json = serde_json::to_string_pretty(&self.keys).expect("keys serialise");
        crate::fsutil::write_private(path, json.as_bytes()).map_err(IoError::at(path))?;
        Ok(())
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

fn invalid(path: &Path, reason: String) -> KeyError {
    KeyError::Invalid {
        path: path.to_owned(),
        reason,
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
        let key = KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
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
    fn keys_created_and_revoked_at_once_are_all_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        KeyStore::create(&path, "old", &[Scope::Read], None).unwrap();
        std::thread::scope(|scope| {
            for writer in 0..4 {
                let path = &path;
                scope.spawn(move || {
                    for n in 0..10 {
                        KeyStore::create(path, &format!("k{writer}-{n}"), &[Scope::Read], None)
                            .unwrap();
                    }
                });
            }
            scope.spawn(|| KeyStore::revoke(&path, "old").unwrap());
        });
        let store = KeyStore::read(&path).unwrap();
        assert_eq!(store.records().len(), 41);
        assert!(store.records()[0].revoked.is_some());
    }

    #[test]
    fn an_empty_long_or_control_character_name_is_refused_and_nothing_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        for name in ["", "x\ty", "x\ny", &"k".repeat(65)] {
            let err = KeyStore::create(&path, name, &[Scope::Read], None).unwrap_err();
            assert!(err.to_string().contains("1 to 64 characters"), "{err}");
        }
        assert!(KeyStore::read(&path).unwrap().records().is_empty());
        KeyStore::create(&path, &"k".repeat(64), &[Scope::Read], None).unwrap();
    }

    #[test]
    fn duplicate_name_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        KeyStore::create(&path, "ops", &[Scope::Write], None).unwrap();
        let err = KeyStore::create(&path, "ops", &[Scope::Read], None).unwrap_err();
        assert!(err.to_string().contains("exists already"));
    }

    #[test]
    fn a_revoked_key_stays_listed_and_its_name_cannot_be_revoked_twice_or_reused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
        KeyStore::revoke(&path, "fleet").unwrap();
        let store = KeyStore::read(&path).unwrap();
        assert!(matches!(
            store.records()[0].state(unix_now()),
            KeyState::Revoked(_)
        ));
        let twice = KeyStore::revoke(&path, "fleet").unwrap_err().to_string();
        assert!(twice.contains("was revoked at"), "{twice}");
        let unknown = KeyStore::revoke(&path, "ops").unwrap_err().to_string();
        assert!(
            unknown.contains("no key is named 'ops' (keys: fleet)"),
            "{unknown}"
        );
        let reused = KeyStore::create(&path, "fleet", &[Scope::Read], None)
            .unwrap_err()
            .to_string();
        assert!(reused.contains("exists already (revoked at"), "{reused}");
    }

    #[test]
    fn a_key_expires_at_its_time_and_a_key_file_without_the_fields_still_reads() {
        let record: KeyRecord =
            serde_json::from_str(r#"{"name":"old","sha256":"ab","scopes":["read"]}"#).unwrap();
        assert_eq!(record.state(u64::MAX), KeyState::Active);
        let expiring = KeyRecord {
            expires: Some(100),
            ..record
        };
        assert_eq!(expiring.state(99), KeyState::Active);
        assert_eq!(expiring.state(100), KeyState::Expired(100));
    }

    #[test]
    fn utc_writes_rfc3339() {
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc(1_797_925_278), "2026-12-22T07:41:18Z");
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
