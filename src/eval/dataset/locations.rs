//! Where the data and the split files are: the default folders, found from the working directory
//! or the source tree ([`locate`], [`data_root`], [`splits_dir`]).

use std::path::{Path, PathBuf};

use super::error::DatasetError;

/// The data folder, relative to the repository root.
pub const DEFAULT_DATA_DIR: &str = "../shared/data/cornell";

/// The folder of the split files, relative to the repository root.
pub const DEFAULT_SPLITS_DIR: &str = "train/splits";

/// `relative` under the working directory when it exists there, else under the source tree this
/// binary was built from (so `cargo run` works from the repository root or any folder of it),
/// else as given (for the error message).
pub fn locate(relative: &str) -> PathBuf {
    let local = PathBuf::from(relative);
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join(relative);
    if !local.exists() && built.exists() {
        built
    } else {
        local
    }
}

/// The data folder: `given`, else [`DEFAULT_DATA_DIR`] found by [`locate`]. It must hold
/// `crops224/` or `raw/`.
pub fn data_root(given: Option<&Path>) -> Result<PathBuf, DatasetError> {
    let root = given.map_or_else(|| locate(DEFAULT_DATA_DIR), Path::to_path_buf);
    if root.join("crops224").is_dir() || root.join("raw").is_dir() {
        Ok(root)
    } else {
        Err(DatasetError::NoData { path: root })
    }
}

/// The split folder: `given`, else [`DEFAULT_SPLITS_DIR`] found by [`locate`].
pub fn splits_dir(given: Option<&Path>) -> PathBuf {
    given.map_or_else(|| locate(DEFAULT_SPLITS_DIR), Path::to_path_buf)
}
