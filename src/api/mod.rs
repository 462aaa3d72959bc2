//! Every JSON wire format of trigrasp: the HTTP service's answers and `trigrasp predict --json`.
//! Each is its own serde type, built from the inner types (which know nothing of the wire), so
//! that a change inside cannot change what clients read without a change here. The server and
//! the CLI serialise only these types.
//!
//! | module | wire type | where |
//! |---|---|---|
//! | [`detection`] | [`DetectionJson`] | `POST /v1/grasps`, `trigrasp predict --json` |
//! | [`model_info`] | [`ModelJson`] | `GET /v1/model` |
//! | [`health`] | [`HealthJson`] | `GET /health/live`, `GET /health/ready` |
//! | [`latency`] | [`LatencyJson`] | `GET /v1/latency` |
//! | [`error`] | [`ErrorJson`] | every error answer of the service |
//! | [`spatial`] | [`SpatialJson`] | a grasp's `spatial` object, when depth was given |
//! | [`kserve`] | `V2*Json` | the KServe v2 / Open Inference Protocol's `/v2` bodies |

pub mod detection;
pub mod error;
pub mod health;
pub mod kserve;
pub mod latency;
pub mod model_info;
pub mod spatial;

pub use detection::{DetectionJson, GraspJson, ImageJson, TimingsJson};
pub use error::{ErrorDetailJson, ErrorJson};
pub use health::HealthJson;
pub use latency::{LatencyJson, StageLatencyJson};
pub use model_info::{
    AdapterJson, AutoChoiceJson, BackboneJson, CandidateTimingJson, ModelConfigJson, ModelJson,
};
pub use spatial::{FlagsJson, FrameJson, PoseJson, SpatialJson};
