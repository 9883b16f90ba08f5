//! Reading what a request's body carries (its content type, JSON, multipart batches)
//! into typed values, every refusal in the service's error shape with the field it is
//! about. axum's own extractors answer in plain text; these do not.

use axum::body::{Body, Bytes};
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{HeaderMap, StatusCode, header};
use serde::de::DeserializeOwned;

use super::encoding::Encoding;
use super::error::ApiError;
use super::pipeline::blocking;
use crate::lidar::points::Format;

/// What a body is, by its Content-Type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    /// One scan in this format.
    Scan(Format),
    /// A multipart batch.
    Multipart,
    /// JSON.
    Json,
}

/// The body's kind, if its Content-Type is one of `accepted`; 415 otherwise.
pub fn body_kind(headers: &HeaderMap, accepted: &[BodyKind]) -> Result<BodyKind, ApiError> {
    let names = |k: &BodyKind| match k {
        BodyKind::Scan(Format::Pcd) => "application/x-pcd",
        BodyKind::Scan(Format::Npy) => "application/x-npy",
        BodyKind::Scan(Format::Ply) => "application/x-ply",
        BodyKind::Scan(Format::PointCloud2) => "application/x-ros2-pointcloud2",
        BodyKind::Scan(_) => "application/octet-stream",
        BodyKind::Multipart => "multipart/form-data",
        BodyKind::Json => "application/json",
    };
    let expected = accepted.iter().map(names).collect::<Vec<_>>().join(", ");
    let refuse = |got: &str| {
        ApiError::unsupported_media_type(format!(
            "Content-Type {got}: this endpoint takes {expected}"
        ))
        .with_field("content-type")
    };
    let Some(value) = headers.get(header::CONTENT_TYPE) else {
        return Err(refuse("missing"));
    };
    let essence = value
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    accepted
        .iter()
        .find(|k| names(k) == essence)
        .copied()
        .ok_or_else(|| refuse(&format!("'{essence}'")))
}

/// An axum rejection (body too large, a broken stream) in the service's error shape.
fn rejection(status: StatusCode, text: String, field: &str) -> ApiError {
    match status {
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::too_large(text),
        _ => ApiError::bad_request(text),
    }
    .with_field(field)
}

/// Marks a request whose body may come gzip- or zstd-encoded (the scan routes' guard sets
/// it), and the size it may inflate to.
#[derive(Clone, Copy, Debug)]
pub struct Inflate {
    /// Bytes the body may inflate to (413 past them).
    pub limit: usize,
}

/// The whole body, within the route's body limit (413 past it), inflated when it is
/// encoded on a route that takes encoded bodies ([`Inflate`]); any other route takes its
/// body unencoded (415).
pub async fn bytes(request: Request) -> Result<Bytes, ApiError> {
    let encoding = Encoding::of(request.headers())?;
    let inflate = request.extensions().get::<Inflate>().copied();
    let limit = match (encoding, inflate) {
        (Encoding::Identity, _) => None,
        (_, Some(Inflate { limit })) => Some(limit),
        (_, None) => {
            return Err(ApiError::unsupported_media_type(
                "this endpoint takes its body without a Content-Encoding (the scan routes read gzip and zstd)",
            )
            .with_field("content-encoding"));
        }
    };
    let body = Bytes::from_request(request, &())
        .await
        .map_err(|r| rejection(r.status(), r.body_text(), "body"))?;
    match limit {
        None => Ok(body),
        Some(limit) => blocking(move || encoding.decode(body, limit)).await,
    }
}

/// The body as JSON of `T`: 400 for text that is not JSON, 422 for JSON of the wrong
/// shape, naming the field (`index`, `[3].pose`). As JSON Schema reads the contract, a
/// number with a zero fraction (`50.0`) is an integer, and a field is either given or left
/// out: a null in its place is refused, naming it.
pub fn json<T: DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let mut value: serde_json::Value = serde_json::from_slice(body)
        .map_err(|e| ApiError::bad_request(format!("not JSON: {e}")).with_field("body"))?;
    // The text itself first: its refusals (a duplicate or unknown field) in its own order.
    let read = serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(body))
        .or_else(|first| match whole_numbers_as_integers(&mut value) {
            true => serde_path_to_error::deserialize(&value).map_err(|_| first),
            false => Err(first),
        })
        .map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "body".to_owned() } else { path };
            ApiError::unprocessable(e.into_inner().to_string()).with_field(field)
        })?;
    refuse_nulls(&value, &mut String::new())?;
    Ok(read)
}

/// Makes every number with a zero fraction an integer; whether there was one. Past i64's
/// and u64's ranges it stays a float, for the field to refuse.
fn whole_numbers_as_integers(value: &mut serde_json::Value) -> bool {
    match value {
        serde_json::Value::Number(n) => {
            let Some(x) = n.as_f64().filter(|x| n.is_f64() && x.fract() == 0.0) else {
                return false;
            };
            if x >= 0.0 && x < u64::MAX as f64 {
                *n = (x as u64).into();
            } else if x < 0.0 && x >= i64::MIN as f64 {
                *n = (x as i64).into();
            } else {
                return false;
            }
            true
        }
        // Every item visited: no short circuit.
        serde_json::Value::Array(items) => items
            .iter_mut()
            .map(whole_numbers_as_integers)
            .fold(false, |any, changed| any | changed),
        serde_json::Value::Object(fields) => fields
            .values_mut()
            .map(whole_numbers_as_integers)
            .fold(false, |any, changed| any | changed),
        _ => false,
    }
}

/// A null anywhere inside `value`, refused by where it lies (`path`, in
/// serde_path_to_error's notation).
fn refuse_nulls(value: &serde_json::Value, path: &mut String) -> Result<(), ApiError> {
    let at = path.len();
    let items: Vec<(String, &serde_json::Value)> = match value {
        serde_json::Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, item)| (format!("[{i}]"), item))
            .collect(),
        serde_json::Value::Object(fields) => fields
            .iter()
            .map(|(key, item)| (format!("{}{key}", if at == 0 { "" } else { "." }), item))
            .collect(),
        _ => return Ok(()),
    };
    for (step, item) in items {
        path.push_str(&step);
        if item.is_null() {
            return Err(ApiError::unprocessable(format!(
                "{path} is null: give a value or leave the field out"
            ))
            .with_field(path.clone()));
        }
        refuse_nulls(item, path)?;
        path.truncate(at);
    }
    Ok(())
}

/// One part of a multipart body.
pub struct Part {
    /// The part's name (`manifest`, or anything for a scan).
    pub name: String,
    /// Its bytes.
    pub bytes: Bytes,
}

/// Every part of a multipart body, in order, at most `max_parts` (413 past it) and
/// within the route's body limit.
pub async fn multipart(request: Request, max_parts: usize) -> Result<Vec<Part>, ApiError> {
    let request = match Encoding::of(request.headers())? {
        Encoding::Identity => request,
        _ => {
            let (mut parts, body) = request.into_parts();
            let inflated = bytes(Request::from_parts(parts.clone(), body)).await?;
            parts.headers.remove(header::CONTENT_ENCODING);
            parts
                .headers
                .insert(header::CONTENT_LENGTH, inflated.len().into());
            Request::from_parts(parts, Body::from(inflated))
        }
    };
    let mut form = Multipart::from_request(request, &())
        .await
        .map_err(|r| rejection(r.status(), r.body_text(), "body"))?;
    let mut parts = Vec::new();
    loop {
        let field = form
            .next_field()
            .await
            .map_err(|e| rejection(e.status(), e.body_text(), "body"))?;
        let Some(field) = field else { break };
        if parts.len() == max_parts {
            return Err(
                ApiError::too_large(format!("more than {max_parts} parts in one upload"))
                    .with_field("body"),
            );
        }
        let name = field.name().unwrap_or("").to_owned();
        let bytes = field
            .bytes()
            .await
            .map_err(|e| rejection(e.status(), e.body_text(), &name))?;
        parts.push(Part { name, bytes });
    }
    Ok(parts)
}
