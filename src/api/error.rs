//! The body of every error answer of the service: `{"error": {"code": "...", "message": "..."}}`
//! (the codes and their statuses: `server::error`).

use serde::Serialize;

/// The JSON body of an error.
#[derive(Debug, Serialize)]
pub struct ErrorJson {
    /// The error.
    pub error: ErrorDetailJson,
}

/// Code and message of an error.
#[derive(Debug, Serialize)]
pub struct ErrorDetailJson {
    /// Stable machine-readable code.
    pub code: &'static str,
    /// For people.
    pub message: String,
}

impl ErrorJson {
    /// The body of an error with `code` and `message`.
    pub fn new(code: &'static str, message: String) -> Self {
        Self { error: ErrorDetailJson { code, message } }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_error_body_shape() {
        let json = serde_json::to_string(&ErrorJson::new("queue_full", "busy".into())).unwrap();
        assert_eq!(json, r#"{"error":{"code":"queue_full","message":"busy"}}"#);
    }
}
