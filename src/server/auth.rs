//! Who may do what: the bearer key of a request checked against the key file.
//!
//! The key file is read again when it changes (its size or modification time), so a key
//! made with `itdnet keys create` while the server runs works at once, and one revoked
//! with `itdnet keys revoke` (or past its expiry) stops working at once. Every read needs a
//! key with the read scope, and every write one with the write scope (which includes
//! reading), unless the server was started with open reads (`--open-reads`): then reads
//! need no key. A fresh server is readable and writable by no one until a key exists.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::SystemTime;

use axum::http::{HeaderMap, header};

use super::error::ApiError;
use super::keys::{KeyError, KeyState, KeyStore, Scope, unix_now};

/// The accepted keys, kept in step with the key file.
pub struct Keys {
    path: PathBuf,
    open_reads: bool,
    current: RwLock<(Option<Stamp>, Arc<KeyStore>)>,
}

/// What tells a changed key file apart.
type Stamp = (u64, SystemTime);

fn stamp(path: &Path) -> Option<Stamp> {
    let meta = std::fs::metadata(path).ok()?;
    Some((meta.len(), meta.modified().ok()?))
}

/// Who made a request, for the log (by the key's name, never the key).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Caller {
    /// No key was presented, and none was needed (open reads).
    Anonymous,
    /// A key of this name.
    Key(String),
}

/// The token of an `Authorization` value whose scheme is Bearer, in any case (RFC 9110:
/// schemes are case-insensitive).
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then_some(token)
}

impl Keys {
    /// Whether reads need no key (`--open-reads`).
    pub fn open_reads(&self) -> bool {
        self.open_reads
    }

    /// Reads the key file (a missing one is no keys); a malformed one is refused. With
    /// `open_reads`, reads need no key.
    pub fn open(path: &Path, open_reads: bool) -> Result<Self, KeyError> {
        let stamp = stamp(path);
        let store = KeyStore::read(path)?;
        Ok(Self {
            path: path.to_owned(),
            open_reads,
            current: RwLock::new((stamp, Arc::new(store))),
        })
    }

    /// The keys as the file holds them now. A file that became unreadable or malformed,
    /// or one that was removed or emptied once keys existed, keeps the last good keys (and
    /// says so in the log) rather than opening the server: there is no way to revoke every
    /// key by accident, only `itdnet keys` changes them.
    fn store(&self) -> Arc<KeyStore> {
        let now = stamp(&self.path);
        {
            let current = self.current.read().unwrap_or_else(|e| e.into_inner());
            if current.0 == now {
                return current.1.clone();
            }
        }
        let mut current = self.current.write().unwrap_or_else(|e| e.into_inner());
        match KeyStore::read(&self.path) {
            Ok(store) if store.is_empty() && !current.1.is_empty() => {
                tracing::error!(
                    path = %self.path.display(),
                    "key file removed or emptied; keeping the keys read before"
                );
                current.0 = now;
            }
            Ok(store) => {
                tracing::info!(path = %self.path.display(), "key file reloaded");
                *current = (now, Arc::new(store));
            }
            Err(e) => {
                tracing::error!(error = %e, "key file unusable; keeping the keys read before");
                current.0 = now;
            }
        }
        current.1.clone()
    }

    /// Checks a request's `Authorization: Bearer <key>` for `need`: 401 without a valid
    /// key where one is needed, 403 for a key without the scope.
    pub fn authorize(&self, headers: &HeaderMap, need: Scope) -> Result<Caller, ApiError> {
        let store = self.store();
        let presented = match headers.get(header::AUTHORIZATION) {
            None => None,
            Some(value) => {
                let key = value
                    .to_str()
                    .ok()
                    .and_then(bearer_token)
                    .map(str::trim)
                    .filter(|k| !k.is_empty());
                match key {
                    Some(key) => Some(key),
                    None => {
                        return Err(ApiError::unauthorized(
                            "the Authorization header is not 'Bearer <key>'",
                        )
                        .with_field("authorization"));
                    }
                }
            }
        };
        let Some(key) = presented else {
            if need == Scope::Read && self.open_reads {
                return Ok(Caller::Anonymous);
            }
            let scope = need.name();
            let hint = if store.is_empty() {
                " (no key exists yet: make one with `itdnet keys create`)"
            } else {
                ""
            };
            return Err(ApiError::unauthorized(format!(
                "this endpoint needs a key with the {scope} scope (Authorization: Bearer <key>){hint}"
            ))
            .with_field("authorization"));
        };
        let Some(record) = store.find(key) else {
            return Err(ApiError::unauthorized("unknown key").with_field("authorization"));
        };
        if let state @ (KeyState::Expired(_) | KeyState::Revoked(_)) = record.state(unix_now()) {
            return Err(ApiError::unauthorized(format!(
                "the key '{}' no longer works: {state}",
                record.name
            ))
            .with_field("authorization"));
        }
        let allowed = record.scopes.contains(&need)
            || (need == Scope::Read && record.scopes.contains(&Scope::Write));
        if !allowed {
            return Err(ApiError::forbidden(format!(
                "the key '{}' lacks the {} scope",
                record.name,
                need.name()
            ))
            .with_field("authorization"));
        }
        Ok(Caller::Key(record.name.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn bearer(key: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_str(&format!("Bearer {key}")).unwrap(),
        );
        h
    }

    #[test]
    fn scopes_and_reloads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let keys = Keys::open(&path, false).unwrap();
        let none = HeaderMap::new();
        // No key yet: nothing is open.
        for scope in [Scope::Read, Scope::Write] {
            let refused = keys.authorize(&none, scope).unwrap_err();
            assert_eq!(refused.status(), 401);
            assert!(
                refused.to_string().contains("itdnet keys create"),
                "{refused}"
            );
        }

        let reader = KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
        let writer = KeyStore::create(&path, "mapper", &[Scope::Write], None).unwrap();
        // The file changed: the new keys count without a restart.
        assert_eq!(
            keys.authorize(&none, Scope::Read).unwrap_err().status(),
            401
        );
        assert_eq!(
            keys.authorize(&bearer(&reader), Scope::Read).unwrap(),
            Caller::Key("fleet".into())
        );
        assert_eq!(
            keys.authorize(&bearer(&reader), Scope::Write)
                .unwrap_err()
                .status(),
            403
        );
        assert!(keys.authorize(&bearer(&writer), Scope::Read).is_ok());
        assert!(keys.authorize(&bearer(&writer), Scope::Write).is_ok());
        assert_eq!(
            keys.authorize(&bearer("itd_nope"), Scope::Read)
                .unwrap_err()
                .status(),
            401
        );
    }

    #[test]
    fn a_revoked_or_expired_key_is_refused_with_when() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let fleet = KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
        let old = KeyStore::create(&path, "old", &[Scope::Read], Some(unix_now() - 1)).unwrap();
        let keys = Keys::open(&path, false).unwrap();
        assert!(keys.authorize(&bearer(&fleet), Scope::Read).is_ok());
        let expired = keys.authorize(&bearer(&old), Scope::Read).unwrap_err();
        assert_eq!(expired.status(), 401);
        assert!(
            expired
                .to_string()
                .contains("the key 'old' no longer works: expired at 20"),
            "{expired}"
        );
        KeyStore::revoke(&path, "fleet").unwrap();
        let revoked = keys.authorize(&bearer(&fleet), Scope::Read).unwrap_err();
        assert_eq!(revoked.status(), 401);
        assert!(
            revoked.to_string().contains("no longer works: revoked at"),
            "{revoked}"
        );
    }

    #[test]
    fn open_reads_need_no_key_and_writes_still_do() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let keys = Keys::open(&path, true).unwrap();
        let none = HeaderMap::new();
        assert_eq!(
            keys.authorize(&none, Scope::Read).unwrap(),
            Caller::Anonymous
        );
        assert_eq!(
            keys.authorize(&none, Scope::Write).unwrap_err().status(),
            401
        );
        let writer = KeyStore::create(&path, "mapper", &[Scope::Write], None).unwrap();
        assert_eq!(
            keys.authorize(&none, Scope::Read).unwrap(),
            Caller::Anonymous
        );
        assert!(keys.authorize(&bearer(&writer), Scope::Write).is_ok());
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let key = KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
        let keys = Keys::open(&path, false).unwrap();
        for scheme in ["Bearer", "bearer", "BEARER"] {
            let mut h = HeaderMap::new();
            h.insert(
                header::AUTHORIZATION,
                HeaderValue::from_str(&format!("{scheme} {key}")).unwrap(),
            );
            assert!(keys.authorize(&h, Scope::Read).is_ok(), "{scheme}");
        }
    }

    #[test]
    fn a_removed_or_emptied_key_file_keeps_the_last_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.json");
        let key = KeyStore::create(&path, "fleet", &[Scope::Read], None).unwrap();
        let keys = Keys::open(&path, false).unwrap();
        let none = HeaderMap::new();
        for change in ["[]", "", "remove"] {
            match change {
                "remove" => std::fs::remove_file(&path).unwrap(),
                text => std::fs::write(&path, text).unwrap(),
            }
            assert_eq!(
                keys.authorize(&none, Scope::Read).unwrap_err().status(),
                401,
                "{change:?} opened reads"
            );
            assert!(
                keys.authorize(&bearer(&key), Scope::Read).is_ok(),
                "{change:?}"
            );
        }
    }
}
