//! The body of the health endpoints (`GET /health/live`, `GET /health/ready`).

use serde::Serialize;

/// `{"status": "..."}`, with a `reason` when there is one.
#[derive(Debug, Serialize)]
pub struct HealthJson {
    /// `alive`, or the service's phase: `loading`, `ready`, `failed`, `draining`.
    pub status: &'static str,
    /// Why not ready, when there is a reason.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

impl HealthJson {
    /// The answer of `/health/live`.
    pub fn alive() -> Self {
        Self { status: "alive", reason: None }
    }

    /// The answer of `/health/ready` in the phase named `status`.
    pub fn phase(status: &'static str, reason: Option<String>) -> Self {
        Self { status, reason }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reason_is_shown_only_when_there_is_one() {
        let json = |h: &HealthJson| serde_json::to_string(h).unwrap();
        assert_eq!(json(&HealthJson::alive()), r#"{"status":"alive"}"#);
        assert_eq!(
            json(&HealthJson::phase("failed", Some("no weights".into()))),
            r#"{"status":"failed","reason":"no weights"}"#
        );
    }
}
