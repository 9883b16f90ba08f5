//! Compressed request bodies, `Content-Encoding: gzip` or `zstd`: a KITTI scan is 1.9 MB of
//! float32, 0.77 of that gzip-compressed (level 1, the four real scans), which counts on a
//! vehicle's cellular link. The
//! guard reads a body as sent, within its route's limit; [`Encoding::decode`] inflates it
//! to at most that limit again, so a small body that inflates past it is refused (413) as
//! a large one is.

use std::io::Read;

use axum::body::Bytes;
use axum::http::{HeaderMap, header};

use super::error::ApiError;

/// How a request body is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// As is.
    Identity,
    /// gzip (RFC 1952), one member or several.
    Gzip,
    /// Zstandard (RFC 8878).
    Zstd,
}

impl Encoding {
    /// The encoding a request declares in `Content-Encoding` (identity without one); 415,
    /// naming the header, for one the server cannot read.
    pub fn of(headers: &HeaderMap) -> Result<Self, ApiError> {
        let Some(value) = headers.get(header::CONTENT_ENCODING) else {
            return Ok(Self::Identity);
        };
        let name = value.to_str().unwrap_or("").trim().to_ascii_lowercase();
        match name.as_str() {
            "identity" => Ok(Self::Identity),
            "gzip" | "x-gzip" => Ok(Self::Gzip),
            "zstd" => Ok(Self::Zstd),
            other => Err(ApiError::unsupported_media_type(format!(
                "Content-Encoding '{other}': the server reads gzip, zstd or identity"
            ))
            .with_field("content-encoding")),
        }
    }

    /// `body` inflated to at most `limit` bytes: 413 past it, 400 for bytes that are not
    /// of the encoding.
    pub fn decode(self, body: Bytes, limit: usize) -> Result<Bytes, ApiError> {
        let (name, reader): (&str, Box<dyn Read + '_>) = match self {
            Self::Identity => return Ok(body),
            Self::Gzip => (
                "gzip",
                Box::new(flate2::read::MultiGzDecoder::new(&body[..])),
            ),
            Self::Zstd => (
                "zstd",
                Box::new(
                    zstd::stream::read::Decoder::new(&body[..]).map_err(|e| corrupt("zstd", e))?,
                ),
            ),
        };
        let mut inflated = Vec::new();
        reader
            .take(limit as u64 + 1)
            .read_to_end(&mut inflated)
            .map_err(|e| corrupt(name, e))?;
        if inflated.len() > limit {
            return Err(ApiError::too_large(format!(
                "the {name} body inflates past {limit} bytes, this endpoint's limit"
            ))
            .with_field("body"));
        }
        Ok(Bytes::from(inflated))
    }
}

fn corrupt(name: &str, e: std::io::Error) -> ApiError {
    ApiError::bad_request(format!("the body is not valid {name}: {e}")).with_field("body")
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use axum::http::HeaderValue;

    use super::*;

    fn headers(encoding: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(
            header::CONTENT_ENCODING,
            HeaderValue::from_str(encoding).unwrap(),
        );
        h
    }

    fn gzip(bytes: &[u8]) -> Bytes {
        let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        encoder.write_all(bytes).unwrap();
        Bytes::from(encoder.finish().unwrap())
    }

    #[test]
    fn gzip_and_zstd_bodies_inflate_to_what_was_sent() {
        let scan: Vec<u8> = (0..40_000u32)
            .flat_map(|i| (i as f32).to_le_bytes())
            .collect();
        let zstd = Bytes::from(zstd::encode_all(&scan[..], 3).unwrap());
        for (name, body) in [("gzip", gzip(&scan)), ("ZSTD", zstd)] {
            let encoding = Encoding::of(&headers(name)).unwrap();
            assert!(body.len() < scan.len());
            assert_eq!(
                encoding.decode(body, scan.len()).unwrap(),
                Bytes::from(scan.clone())
            );
        }
        assert_eq!(Encoding::of(&HeaderMap::new()).unwrap(), Encoding::Identity);
    }

    #[test]
    fn a_body_that_inflates_past_the_limit_is_413_and_a_corrupt_one_400() {
        let zeros = gzip(&vec![0; 1 << 20]);
        let err = Encoding::Gzip.decode(zeros, 1000).unwrap_err();
        assert_eq!(err.status(), 413, "{err}");
        let err = Encoding::Zstd
            .decode(Bytes::from_static(b"not zstd"), 1000)
            .unwrap_err();
        assert_eq!(err.status(), 400, "{err}");
        assert!(err.to_string().contains("not valid zstd"), "{err}");
    }

    #[test]
    fn an_unknown_encoding_is_415_naming_the_header() {
        let err = Encoding::of(&headers("br")).unwrap_err();
        assert_eq!(err.status(), 415);
        assert!(err.to_string().contains("'br'"), "{err}");
    }
}
