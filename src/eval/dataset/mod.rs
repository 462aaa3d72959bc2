//! The Cornell copy as the evaluator reads it (`../shared/data/cornell`, see its README.md):
//! crop labels (`crops224/labels`), raw rectangle labels (`raw/pcdXXXXcpos.txt`), the split files
//! of `train/splits/` and the list of test images of a split.
//!
//! Every error names the file, and the line where there is one.
//!
//! One file per concept, each re-exported here:
//! - `error`: [`DatasetError`] (every error names its file) and [`LineError`].
//! - `choice`: [`UnknownChoice`] and the `named_choice!` names of `--split` and `--set`.
//! - `labels`: crop and raw label files ([`parse_crop_labels`], [`parse_raw_labels`]).
//! - `splits`: the split files ([`Split`], [`SplitKind`]).
//! - `locations`: where the data and the splits are ([`data_root`], [`splits_dir`]).
//! - `raw_frame`: what the network sees of a raw frame ([`RAW_ROI`], [`RoiPolicy`]) and its
//!   camera ([`CORNELL_INTRINSICS`]).
//! - `samples`: the images of a split to evaluate ([`EvalSet`], [`Sample`], [`list_samples`]).

mod choice;
mod error;
mod labels;
mod locations;
mod raw_frame;
mod samples;
mod splits;

pub use choice::UnknownChoice;
pub use error::{DatasetError, LineError};
pub use labels::{
    crop_class_angle, parse_crop_labels, parse_raw_labels, read_crop_labels, read_raw_labels,
    RawLabels,
};
pub use locations::{data_root, locate, splits_dir, DEFAULT_DATA_DIR, DEFAULT_SPLITS_DIR};
pub use raw_frame::{RoiPolicy, CORNELL_INTRINSICS, RAW_ROI, SWEEP_SCALES};
pub use samples::{list_samples, EvalSet, Sample};
pub use splits::{Split, SplitKind};
