//! Reading what a request's body carries (its content type, JSON, multipart batches)
//! into typed values, every refusal in the service's error shape with the field it is
//! about. axum's own extractors answer in plain text; these do not.

use axum::body::{Body, Bytes};
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{HeaderMap, StatusCode, header};
use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer};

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
        BodyKind::Scan(Format::BoreasBin) => "application/x-boreas",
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
/// shape, naming the field (`index`, `[3].pose`). Optional fields are read with [`given`]
/// and integers with [`whole_u32`], as the contract's JSON Schema reads them.
pub fn json<T: DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let field = if path == "." { "body".to_owned() } else { path };
        match inner.classify() {
            serde_json::error::Category::Data => {
                ApiError::unprocessable(inner.to_string()).with_field(field)
            }
            _ => ApiError::bad_request(format!("not JSON: {inner}")).with_field("body"),
        }
    })?;
    de.end()
        .map_err(|e| ApiError::bad_request(format!("not JSON: {e}")).with_field("body"))?;
    Ok(value)
}

/// An optional field (`#[serde(default, deserialize_with = "given")]`): left out it is
/// `None`; given, it is a value, and a `null` in its place is refused, as the contract's
/// schemas refuse it.
pub fn given<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// An integer field: to JSON Schema `50.0` is the integer 50, so a number with a zero
/// fraction is taken.
pub fn whole_u32<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let x = f64::deserialize(d)?;
    match x.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&x) {
        true => Ok(x as u32),
        false => Err(D::Error::custom(format!(
            "{x} is not a whole number in 0..={}",
            u32::MAX
        ))),
    }
}

/// An optional integer field: [`given`] and [`whole_u32`].
pub fn given_whole_u32<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    whole_u32(d).map(Some)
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
