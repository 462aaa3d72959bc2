//! The API keys a server accepts (`--api-key-file`): read and checked once at start-up, each
//! bearer token then compared in constant time. The middleware that asks for them is
//! `super::auth`.

use std::path::Path;

use subtle::ConstantTimeEq;
use thiserror::Error;

/// Why an API key file cannot be used.
#[derive(Debug, Error, PartialEq, Eq)]
#[error("API key file {path}: {reason}")]
pub struct KeyFileError {
    /// The file.
    pub path: String,
    /// Why (unreadable, a short or unprintable key, no key at all).
    pub reason: String,
}

/// Shortest key accepted from the key file (a guessable key is a configuration error).
pub const MIN_KEY_LEN: usize = 16;

/// The accepted bearer tokens.
#[derive(Clone)]
pub struct ApiKeys(Vec<Vec<u8>>);

impl std::fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.0.len())
    }
}

impl ApiKeys {
    /// Keys from text: one per line; blank lines and lines starting with `#` are skipped.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut keys = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let key = line.trim();
            if key.is_empty() || key.starts_with('#') {
                continue;
            }
            if key.len() < MIN_KEY_LEN {
                return Err(format!(
                    "line {}: a key must have at least {MIN_KEY_LEN} characters",
                    n + 1
                ));
            }
            if !key.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(format!(
                    "line {}: a key must be printable ASCII without spaces",
                    n + 1
                ));
            }
            keys.push(key.as_bytes().to_vec());
        }
        if keys.is_empty() {
            return Err("the file holds no key".into());
        }
        Ok(Self(keys))
    }

    /// Reads a key file.
    pub fn read(path: &Path) -> Result<Self, KeyFileError> {
        let failed = |reason: String| KeyFileError { path: path.display().to_string(), reason };
        let text = std::fs::read_to_string(path).map_err(|e| failed(e.to_string()))?;
        Self::parse(&text).map_err(failed)
    }

    /// Whether `token` is one of the keys; every key is compared, in time independent of
    /// where the bytes differ.
    pub fn accepts(&self, token: &[u8]) -> bool {
        self.0.iter().fold(0u8, |found, key| found | key.as_slice().ct_eq(token).unwrap_u8()) == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_files_are_parsed_and_checked() {
        let keys =
            ApiKeys::parse("# cell 4\n\n  0123456789abcdef  \nfedcba9876543210-x\n").unwrap();
        assert!(keys.accepts(b"0123456789abcdef"));
        assert!(keys.accepts(b"fedcba9876543210-x"));
        assert!(!keys.accepts(b"0123456789abcdeF"));
        assert!(!keys.accepts(b"0123456789abcde"));
        assert!(!keys.accepts(b""));
        assert!(ApiKeys::parse("# nothing\n").unwrap_err().contains("no key"));
        assert!(ApiKeys::parse("short\n").unwrap_err().contains("at least 16"));
        assert!(ApiKeys::parse("0123456789 abcdef\n").unwrap_err().contains("line 1"));
        assert_eq!(format!("{keys:?}"), "ApiKeys(2 keys)");
    }
}
