//! The handlers' prologue as axum extractors: who calls and whether they may
//! ([`Authorized`]), which map ([`MapId`]), what the query string says ([`Params`]).
//! Each refuses in the service's error shape with the field it is about. axum runs them
//! in argument order, so a handler lists them in the order the checks answer: 503 while
//! loading, 401 or 403, 404, then 400 or 422.

use std::marker::PhantomData;
use std::sync::Arc;

use axum::extract::{FromRequestParts, Path};
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use serde::de::DeserializeOwned;

use super::auth::Caller;
use super::error::ApiError;
use super::keys::Scope;
use super::pipeline::blocking;
use super::state::{AppState, Core};

/// A scope an endpoint needs, as a type.
pub trait Needs {
    /// The scope.
    const SCOPE: Scope;
}

/// The read scope.
pub struct Read;

/// The write scope (which includes reading).
pub struct Write;

impl Needs for Read {
    const SCOPE: Scope = Scope::Read;
}

impl Needs for Write {
    const SCOPE: Scope = Scope::Write;
}

/// A request whose key holds scope `S`, on a loaded server: its maps, keys and graphs.
pub struct Authorized<S> {
    /// What loading made.
    pub core: Arc<Core>,
    scope: PhantomData<S>,
}

impl<S: Needs> FromRequestParts<AppState> for Authorized<S> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        // A heavy route's guard checked the key already, for its route's scope.
        let core = match parts.extensions.get::<Checked>() {
            Some(checked) if checked.scope == S::SCOPE => checked.core.clone(),
            _ => authorize(state, &parts.headers, S::SCOPE).await?,
        };
        Ok(Self {
            core,
            scope: PhantomData,
        })
    }
}

/// A request extension: the key was checked for `scope` ([`authorize`]), and this is the
/// server it was checked on.
#[derive(Clone)]
pub struct Checked {
    /// The loaded server.
    pub core: Arc<Core>,
    /// The scope the key holds.
    pub scope: Scope,
}

/// The loaded server, if the request's key holds `need` (401, 403 or 503 otherwise); the
/// key's name goes into the request's log span.
pub async fn authorize(
    state: &AppState,
    headers: &HeaderMap,
    need: Scope,
) -> Result<Arc<Core>, ApiError> {
    let core = state.core()?.clone();
    let mut presented = HeaderMap::new();
    if let Some(value) = headers.get(header::AUTHORIZATION) {
        presented.insert(header::AUTHORIZATION, value.clone());
    }
    // The key file is checked for changes on each request: file system work, off the
    // async runtime.
    let caller = {
        let core = core.clone();
        blocking(move || core.keys.authorize(&presented, need)).await?
    };
    if let Caller::Key(name) = &caller {
        tracing::Span::current().record("key", name.as_str());
    }
    Ok(core)
}

/// The map id of the path; one that cannot name a map is a 404 like any absent map.
pub struct MapId(pub String);

impl<S: Send + Sync> FromRequestParts<S> for MapId {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match path_param(parts, state, "id").await {
            Some(id) if crate::map::valid_name(&id) => Ok(Self(id)),
            _ => Err(ApiError::not_found("no such map").with_field("id")),
        }
    }
}

/// The frame id of a scan's path (`/v1/maps/{id}/scans/{frame_id}`, percent-decoded, so
/// a frame id with a `/` is sent as `%2F`).
pub struct FrameId(pub String);

impl<S: Send + Sync> FromRequestParts<S> for FrameId {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match path_param(parts, state, "frame_id").await {
            Some(id) if !id.is_empty() => Ok(Self(id)),
            _ => Err(ApiError::not_found("no such scan").with_field("frame_id")),
        }
    }
}

/// The path parameter `name`, if the route has it and it decodes.
async fn path_param<S: Send + Sync>(parts: &mut Parts, state: &S, name: &str) -> Option<String> {
    let Path(params) = Path::<Vec<(String, String)>>::from_request_parts(parts, state)
        .await
        .ok()?;
    params.into_iter().find(|(k, _)| k == name).map(|(_, v)| v)
}

/// The query string as `T` (a struct with `#[serde(deny_unknown_fields)]`): an unknown or
/// repeated parameter is a 400 naming it (a typo such as `?K=3` would otherwise pass
/// silently), a value that does not parse a 422 naming it.
pub struct Params<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for Params<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        parse(parts.uri.query()).map(Self)
    }
}

/// [`Params`] of a raw query string.
pub fn parse<T: DeserializeOwned>(raw: Option<&str>) -> Result<T, ApiError> {
    let raw = raw.unwrap_or("").as_bytes();
    refuse_invalid_utf8(raw)?;
    let pairs: Vec<_> = form_urlencoded::parse(raw).collect();
    // serde names the field of a repeated parameter in its message only.
    for (i, (name, _)) in pairs.iter().enumerate() {
        if pairs[..i].iter().any(|(seen, _)| seen == name) {
            return Err(
                ApiError::bad_request(format!("query parameter '{name}' is given twice"))
                    .with_field(name.as_ref()),
            );
        }
    }
    let query = serde_urlencoded::Deserializer::new(form_urlencoded::parse(raw));
    serde_path_to_error::deserialize(query).map_err(|e| {
        let name = e.path().to_string();
        let why = e.into_inner().to_string();
        // serde's own words for a name the struct does not have.
        if why.starts_with("unknown field") {
            return ApiError::bad_request(format!("unknown query parameter '{name}': {why}"))
                .with_field(name);
        }
        let value = pairs
            .iter()
            .find(|(n, _)| *n == name)
            .map_or_else(String::new, |(_, v)| v.to_string());
        ApiError::unprocessable(format!("query parameter {name}='{value}': {why}")).with_field(name)
    })
}

/// 400 for a percent-encoded name or value that is not UTF-8: decoded lossily, two
/// different frame ids would become one.
fn refuse_invalid_utf8(raw: &[u8]) -> Result<(), ApiError> {
    for pair in raw.split(|b| *b == b'&') {
        let (name, value) = match pair.iter().position(|b| *b == b'=') {
            Some(at) => (&pair[..at], &pair[at + 1..]),
            None => (pair, &[][..]),
        };
        let decoded = |part: &[u8]| percent_encoding::percent_decode(part).collect::<Vec<u8>>();
        let (name, value) = (decoded(name), decoded(value));
        if std::str::from_utf8(&name).is_err() || std::str::from_utf8(&value).is_err() {
            let name = String::from_utf8_lossy(&name).into_owned();
            return Err(ApiError::bad_request(format!(
                "query parameter '{name}' is not valid UTF-8 once percent-decoded"
            ))
            .with_field(name));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Query {
        k: Option<usize>,
        name: Option<String>,
    }

    fn refused(raw: &str) -> (u16, String) {
        let e = parse::<Query>(Some(raw)).unwrap_err();
        (e.status().as_u16(), e.field().unwrap_or("").to_owned())
    }

    #[test]
    fn parameters_parse_into_their_types_and_absent_ones_are_none() {
        let q: Query = parse(Some("k=3&name=a%20b")).unwrap();
        assert_eq!(
            q,
            Query {
                k: Some(3),
                name: Some("a b".into())
            }
        );
        assert_eq!(
            parse::<Query>(None).unwrap(),
            Query {
                k: None,
                name: None
            }
        );
    }

    #[test]
    fn unknown_and_repeated_parameters_are_400_and_bad_values_422_naming_the_field() {
        assert_eq!(refused("K=3"), (400, "K".into()));
        assert_eq!(refused("k=1&k=2"), (400, "k".into()));
        assert_eq!(refused("k=abc"), (422, "k".into()));
        assert_eq!(refused("k=-1"), (422, "k".into()));
        assert_eq!(refused("name=%FF%FE"), (400, "name".into()));
    }
}
