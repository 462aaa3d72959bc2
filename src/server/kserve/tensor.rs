//! Tensor bytes as the protocol lays them out: the HTTP binary tensor extension (a JSON header
//! of `Inference-Header-Content-Length` bytes, then each binary tensor's bytes in order, sized
//! by its `binary_data_size`), the raw form of gRPC's `raw_input_contents` /
//! `raw_output_contents`, and the element layout both share: little-endian numbers, and BYTES
//! elements each as a 4-byte little-endian length followed by its bytes.

use axum::body::Bytes;

use super::error::KserveError;

/// The header of the binary extension: how many leading bytes of the body are the JSON part.
pub const HEADER_CONTENT_LENGTH: &str = "inference-header-content-length";

/// Splits a binary-extension body into its JSON header (`json_len` bytes) and binary part.
pub fn split_body(body: Bytes, json_len: usize) -> Result<(Bytes, Bytes), KserveError> {
    if json_len > body.len() {
        return Err(KserveError::invalid(format!(
            "Inference-Header-Content-Length is {json_len} but the body has only {} bytes",
            body.len()
        )));
    }
    let mut json = body;
    let binary = json.split_off(json_len);
    Ok((json, binary))
}

/// Parses the value of [`HEADER_CONTENT_LENGTH`].
pub fn header_length(value: &[u8]) -> Result<usize, KserveError> {
    std::str::from_utf8(value).ok().and_then(|v| v.trim().parse().ok()).ok_or_else(|| {
        KserveError::invalid(format!(
            "Inference-Header-Content-Length must be a byte count, not {:?}",
            String::from_utf8_lossy(&value[..value.len().min(32)])
        ))
    })
}

/// The elements of a BYTES tensor in its raw form (each a 4-byte little-endian length, then
/// that many bytes); `what` names the tensor in errors.
pub fn bytes_elements(raw: &Bytes, what: &str) -> Result<Vec<Bytes>, KserveError> {
    let mut elements = Vec::new();
    let mut at = 0usize;
    while at < raw.len() {
        let Some(prefix) = raw.get(at..at + 4) else {
            return Err(KserveError::invalid(format!(
                "{what}: the BYTES data is truncated: {} byte(s) left where a 4-byte element length was expected",
                raw.len() - at
            )));
        };
        let len = u32::from_le_bytes([prefix[0], prefix[1], prefix[2], prefix[3]]) as usize;
        at += 4;
        if raw.len() - at < len {
            return Err(KserveError::invalid(format!(
                "{what}: the BYTES data is truncated: an element of {len} bytes has only {} left",
                raw.len() - at
            )));
        }
        elements.push(raw.slice(at..at + len));
        at += len;
    }
    Ok(elements)
}

/// The raw form of BYTES elements.
pub fn encode_bytes_elements(elements: &[Vec<u8>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(elements.iter().map(|e| e.len() + 4).sum());
    for e in elements {
        out.extend_from_slice(&(e.len() as u32).to_le_bytes());
        out.extend_from_slice(e);
    }
    out
}

/// The raw form of FP32 elements (little-endian).
pub fn encode_fp32(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_elements_round_trip_and_truncation_is_refused() {
        let raw = Bytes::from(encode_bytes_elements(&[b"abc".to_vec(), Vec::new(), vec![7; 300]]));
        let back = bytes_elements(&raw, "t").unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!((&back[0][..], back[1].len(), back[2].len()), (&b"abc"[..], 0, 300));
        for cut in [1, 3, 5, raw.len() - 1] {
            let e = bytes_elements(&raw.slice(..cut), "t").unwrap_err();
            assert!(e.to_string().contains("truncated"), "{cut}: {e}");
        }
        assert!(bytes_elements(&Bytes::new(), "t").unwrap().is_empty());
    }

    #[test]
    fn the_body_splits_at_the_header_length() {
        let (json, binary) = split_body(Bytes::from_static(b"{}abc"), 2).unwrap();
        assert_eq!((&json[..], &binary[..]), (&b"{}"[..], &b"abc"[..]));
        assert!(split_body(Bytes::from_static(b"{}"), 3).is_err());
        assert_eq!(header_length(b" 12 ").unwrap(), 12);
        assert!(header_length(b"-1").is_err());
        assert_eq!(encode_fp32(&[1.0]), 1.0f32.to_le_bytes().to_vec());
    }
}
