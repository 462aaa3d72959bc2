//! The OpenAPI 3.1 description of the service (`openapi.json`), served at `GET /openapi.json`.
//! It lists exactly the endpoints of `routes::ENDPOINTS` (a test checks).

use axum::http::header;
use axum::response::IntoResponse;

/// The document.
pub const OPENAPI_JSON: &str = include_str!("openapi.json");

/// `GET /openapi.json`.
pub async fn document() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI_JSON)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::routes::ENDPOINTS;

    #[test]
    fn the_document_describes_every_endpoint_and_no_other() {
        let doc: serde_json::Value = serde_json::from_str(OPENAPI_JSON).unwrap();
        let paths = doc["paths"].as_object().unwrap();
        let mut described: Vec<(String, String)> = paths
            .iter()
            .flat_map(|(path, ops)| {
                ops.as_object().unwrap().keys().map(move |m| (m.clone(), path.clone()))
            })
            .collect();
        let mut served: Vec<(String, String)> =
            ENDPOINTS.iter().map(|(m, p)| (m.to_string(), p.to_string())).collect();
        described.sort();
        served.sort();
        assert_eq!(described, served);
    }
}
