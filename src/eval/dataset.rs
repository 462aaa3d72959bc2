//! The Cornell copy as the evaluator reads it (`../shared/data/cornell`, see its README.md):
//! crop labels (`crops224/labels`), raw rectangle labels (`raw/pcdXXXXcpos.txt`), the split files
//! of `train/splits/` and the list of test images of a split.
//!
//! Every error names the file, and the line where there is one.

use std::collections::HashSet;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::Deserialize;
use thiserror::Error;

use crate::grasp::spatial::Intrinsics;
use crate::grasp::{GraspRectangle, Point, Roi};

/// The data folder, relative to the repository root.
pub const DEFAULT_DATA_DIR: &str = "../shared/data/cornell";

/// The folder of the split files, relative to the repository root.
pub const DEFAULT_SPLITS_DIR: &str = "train/splits";

/// The region of a raw 640x480 frame the network sees: the 321x321 square centred on the
/// 351x351 box at (145, 65) the crops were cut from. The crops show 321 raw pixels across their
/// 224 (README: pad, rotate, centred 321x321 window, resize), so this keeps objects at the scale
/// the network was trained on; the Python twin (`gnac.dataset.network_view`) frames raw images
/// the same way.
pub const RAW_ROI: Roi = Roi { x: 160, y: 80, w: 321, h: 321 };

/// The nominal intrinsics of Cornell's Kinect v1 at 640x480 (the data's README; the dataset
/// does not record them).
pub const CORNELL_INTRINSICS: Intrinsics =
    Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };

/// How much of a raw frame the network sees (`trigrasp eval --set raw --roi-policy`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum RoiPolicy {
    /// [`RAW_ROI`]: the crops' window, objects at the training scale.
    #[default]
    Window,
    /// The detector's default: the centred square of the whole frame (what a user who sends the
    /// frame gets; 480x480 of a 640x480 frame, objects at 321/480 = 0.67 of the training scale).
    Whole,
    /// Chosen from the frame's depth (`raw/pcdXXXXd.png`, millimetres) and
    /// [`CORNELL_INTRINSICS`] so the table lands at the training scale
    /// ([`crate::grasp::depth_roi::roi_from_depth`]), centred on the default square; [`Self::roi`]
    /// is that square, the region the table is looked for in.
    Depth,
    /// A square `scale` times the window's side around the window's centre ([`Roi::scaled`]:
    /// at most as large as the frame's shorter side, moved, not cut, to stay inside it).
    Scaled(f32),
}

/// The window scales `--roi-policy sweep` measures: 0.6x to 1.5x of the crops' window (1.5x is
/// the whole frame's height, the largest square that fits).
pub const SWEEP_SCALES: [f32; 7] = [0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5];

impl RoiPolicy {
    /// The region of interest in a frame of `width x height`.
    pub fn roi(self, width: u32, height: u32) -> Roi {
        match self {
            Self::Window => RAW_ROI,
            Self::Whole | Self::Depth => Roi::centered_square(width, height),
            Self::Scaled(scale) => RAW_ROI.scaled(scale, width, height),
        }
    }

    /// A short name for reports: `window`, `whole`, `x0.80`.
    pub fn name(self) -> String {
        match self {
            Self::Window => "window".into(),
            Self::Whole => "whole".into(),
            Self::Depth => "depth".into(),
            Self::Scaled(scale) => format!("x{scale:.2}"),
        }
    }
}

/// Why the data could not be read.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or folder could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A label file has a line that is not in its format.
    #[error("{path}:{line}: {message}")]
    Label {
        /// The label file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A split file is not the JSON the Python side writes, or is inconsistent.
    #[error("split file {path}: {message}")]
    Split {
        /// The split file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// No Cornell data where it was looked for.
    #[error("no Cornell data (crops224/ or raw/) under {path}; pass --data")]
    NoData {
        /// The folder looked at.
        path: PathBuf,
    },
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// A line-level parse failure, before the file is known.
#[derive(Debug, Clone, PartialEq)]
pub struct LineError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl LineError {
    fn new(line: usize, message: impl Into<String>) -> Self {
        Self { line, message: message.into() }
    }

    /// The error with the file it came from.
    pub fn in_file(self, path: &Path) -> DatasetError {
        DatasetError::Label { path: path.to_path_buf(), line: self.line, message: self.message }
    }
}

/// The non-blank lines of `text` with their 1-based numbers, whitespace-split (CRLF is fine).
fn fields(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split_whitespace().collect::<Vec<_>>()))
        .filter(|(_, f)| !f.is_empty())
}

fn number(field: &str, line: usize) -> Result<f32, LineError> {
    field.parse::<f32>().map_err(|_| LineError::new(line, format!("{field:?} is not a number")))
}

// ---------------------------------------------------------------------------------------------
// Labels

/// The angle of a crop label class: `theta_deg = (cls - 1) * 10 - 90` (README), in radians.
pub fn crop_class_angle(cls: u32) -> f32 {
    ((cls as f32 - 1.0) * 10.0 - 90.0).to_radians()
}

/// Parses a `crops224/labels` file: one `cls x_min y_min x_max y_max` line per rectangle (the
/// rectangle drawn un-rotated: centre = box centre, opening = `x_max - x_min`, jaw =
/// `y_max - y_min`, angle from `cls` by [`crop_class_angle`]). Blank lines are ignored; an empty
/// file has no rectangles.
pub fn parse_crop_labels(text: &str) -> Result<Vec<GraspRectangle>, LineError> {
    fields(text)
        .map(|(line, f)| {
            let [cls, x0, y0, x1, y1] = f[..] else {
                return Err(LineError::new(
                    line,
                    format!("expected `cls x_min y_min x_max y_max`, got {} fields", f.len()),
                ));
            };
            // The Python side reads the class as int(float(..)): accept "3" and "3.0".
            let cls_value = number(cls, line)?;
            if cls_value.fract() != 0.0 || !(1.0..=19.0).contains(&cls_value) {
                return Err(LineError::new(
                    line,
                    format!("class {cls:?} is not an integer in 1..19"),
                ));
            }
            let [x0, y0, x1, y1] = [x0, y0, x1, y1].map(|v| number(v, line));
            let (x0, y0, x1, y1) = (x0?, y0?, x1?, y1?);
            if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) {
                return Err(LineError::new(line, "coordinates must be finite"));
            }
            Ok(GraspRectangle {
                x: (x0 + x1) / 2.0,
                y: (y0 + y1) / 2.0,
                theta: crop_class_angle(cls_value as u32),
                opening: x1 - x0,
                jaw: y1 - y0,
            })
        })
        .collect()
}

/// The rectangles of a raw Cornell label file, and how many were dropped.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RawLabels {
    /// The usable rectangles, in file order.
    pub rectangles: Vec<GraspRectangle>,
    /// Rectangles dropped because a corner is `NaN` (or otherwise not finite).
    pub skipped_nan: usize,
}

/// Parses a `raw/pcdXXXXcpos.txt` file: four `x y` lines per rectangle, corners p1..p4 in
/// Cornell order ([`GraspRectangle::from_corners`]). Blank lines are ignored and CRLF endings are
/// fine; a rectangle with a `NaN` corner is skipped and counted.
pub fn parse_raw_labels(text: &str) -> Result<RawLabels, LineError> {
    let mut corners: Vec<(usize, Point)> = Vec::new();
    for (line, f) in fields(text) {
        let [x, y] = f[..] else {
            return Err(LineError::new(
                line,
                format!("expected a corner `x y`, got {} fields", f.len()),
            ));
        };
        corners.push((line, Point::new(number(x, line)?, number(y, line)?)));
    }
    if !corners.len().is_multiple_of(4) {
        let last = corners.last().map_or(0, |(line, _)| *line);
        return Err(LineError::new(
            last,
            format!("{} corner lines is not a multiple of 4", corners.len()),
        ));
    }
    let mut labels = RawLabels::default();
    for quad in corners.chunks_exact(4) {
        let c = [quad[0].1, quad[1].1, quad[2].1, quad[3].1];
        if c.iter().all(|p| p.x.is_finite() && p.y.is_finite()) {
            labels.rectangles.push(GraspRectangle::from_corners(c));
        } else {
            labels.skipped_nan += 1;
        }
    }
    Ok(labels)
}

fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(io_error(path))
}

/// Reads a crop label file (see [`parse_crop_labels`]).
pub fn read_crop_labels(path: &Path) -> Result<Vec<GraspRectangle>, DatasetError> {
    parse_crop_labels(&read_text(path)?).map_err(|e| e.in_file(path))
}

/// Reads a raw label file (see [`parse_raw_labels`]).
pub fn read_raw_labels(path: &Path) -> Result<RawLabels, DatasetError> {
    parse_raw_labels(&read_text(path)?).map_err(|e| e.in_file(path))
}

// ---------------------------------------------------------------------------------------------
// Splits

/// A name typed for one of a few choices (`--split`, `--set`) that is none of them.
#[derive(Debug, Error)]
#[error("unknown {what} {given:?}: use {}", .choices.join(" or "))]
pub struct UnknownChoice {
    /// What was being chosen.
    pub what: &'static str,
    /// What was typed.
    pub given: String,
    /// The names there are.
    pub choices: Vec<&'static str>,
}

/// `name()`, `Display` and case-insensitive `FromStr` for a `Copy + PartialEq` enum with a
/// `NAMES: [(&str, Self); N]` table.
macro_rules! named_choice {
    ($ty:ty, $what:literal) => {
        impl $ty {
            /// The name a user types for it.
            pub fn name(self) -> &'static str {
                Self::NAMES.iter().find(|(_, v)| *v == self).map_or("?", |(n, _)| n)
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl FromStr for $ty {
            type Err = UnknownChoice;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                let found =
                    Self::NAMES.iter().find(|(n, _)| n.eq_ignore_ascii_case(s)).map(|(_, v)| *v);
                found.ok_or_else(|| UnknownChoice {
                    what: $what,
                    given: s.chars().take(64).collect(),
                    choices: Self::NAMES.iter().map(|(n, _)| *n).collect(),
                })
            }
        }
    };
}

/// Which split: image-wise or object-wise (SPEC section 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitKind {
    /// Image-wise: random over image ids.
    Iw,
    /// Object-wise: over object ids, all images of an object on one side.
    Ow,
}

impl SplitKind {
    /// Every kind with its name.
    pub const NAMES: [(&'static str, SplitKind); 2] = [("iw", Self::Iw), ("ow", Self::Ow)];
}

named_choice!(SplitKind, "split");

/// A train/test split over 4-digit Cornell image ids, as `train/gnac/splits.py` writes it:
/// `{"seed": .., "kind": "iw"|"ow", "train": [..], "test": [..]}`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Split {
    /// Seed of the shuffle that made it.
    pub seed: u64,
    /// Image-wise or object-wise.
    pub kind: SplitKind,
    /// Training image ids.
    pub train: Vec<String>,
    /// Test image ids.
    pub test: Vec<String>,
}

impl Split {
    /// Parses and checks a split: every id is 4 digits, none appears twice, none on both sides.
    pub fn from_json(json: &str) -> Result<Self, String> {
        let split: Split = serde_json::from_str(json).map_err(|e| e.to_string())?;
        let mut seen = HashSet::new();
        for id in split.train.iter().chain(&split.test) {
            if id.len() != 4 || !id.bytes().all(|b| b.is_ascii_digit()) {
                return Err(format!("image id {id:?} is not 4 digits"));
            }
            if !seen.insert(id.as_str()) {
                let side = if split.train.contains(id) && split.test.contains(id) {
                    "on both sides"
                } else {
                    "twice"
                };
                return Err(format!("image id {id} appears {side}"));
            }
        }
        Ok(split)
    }

    /// Reads a split file (see [`Split::from_json`]).
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        Self::from_json(&read_text(path)?)
            .map_err(|message| DatasetError::Split { path: path.to_path_buf(), message })
    }

    /// Reads `{dir}/{kind}.json` and checks that it is the split of that kind.
    pub fn load(dir: &Path, kind: SplitKind) -> Result<Self, DatasetError> {
        let path = dir.join(format!("{kind}.json"));
        let split = Self::read(&path)?;
        if split.kind != kind {
            let message = format!("holds a {} split, not {kind}", split.kind);
            return Err(DatasetError::Split { path, message });
        }
        Ok(split)
    }
}

// ---------------------------------------------------------------------------------------------
// Locations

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

// ---------------------------------------------------------------------------------------------
// Evaluation images

/// Which images of the test ids are evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum EvalSet {
    /// `crops224/images/pcdXXXX_K.png` (both crops of every id), whole image as the ROI.
    #[default]
    Crops,
    /// `raw/pcdXXXXr.png` with `pcdXXXXcpos.txt`, [`RAW_ROI`] as the ROI.
    Raw,
}

impl EvalSet {
    /// Every set with its name.
    pub const NAMES: [(&'static str, EvalSet); 2] = [("crops", Self::Crops), ("raw", Self::Raw)];
}

named_choice!(EvalSet, "evaluation set");

/// One image to evaluate: where its pixels and labels are. Nothing is read until asked, so one
/// broken file fails one image, not the listing.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// File stem, e.g. `pcd0100_1` or `pcd0100r`.
    pub name: String,
    /// The 4-digit Cornell image id.
    pub image_id: String,
    /// The PNG.
    pub image: PathBuf,
    /// Its label file; `None` for a crop without one (no ground truth).
    pub labels: Option<PathBuf>,
    /// Crop or raw frame (label format and ROI).
    pub set: EvalSet,
    /// A raw frame's aligned depth (`pcdXXXXd.png`), where it exists.
    pub depth: Option<PathBuf>,
}

impl Sample {
    /// The ground-truth rectangles (in the image's pixels).
    pub fn read_labels(&self) -> Result<Vec<GraspRectangle>, DatasetError> {
        match (&self.labels, self.set) {
            (None, _) => Ok(Vec::new()),
            (Some(path), EvalSet::Crops) => read_crop_labels(path),
            (Some(path), EvalSet::Raw) => Ok(read_raw_labels(path)?.rectangles),
        }
    }

    /// The region of interest the network sees, for an image of `width x height`: a crop
    /// whole, a raw frame as `raw` says.
    pub fn roi(&self, width: u32, height: u32, raw: RoiPolicy) -> Roi {
        match self.set {
            EvalSet::Crops => Roi::full(width, height),
            EvalSet::Raw => raw.roi(width, height),
        }
    }
}

/// The image id of a file name `pcd{id}{suffix}` with a 4-digit id, e.g. `pcd0100_1.png`.
fn image_id(file_name: &str, suffix: impl Fn(&str) -> bool) -> Option<&str> {
    let rest = file_name.strip_prefix("pcd")?;
    let (id, tail) = rest.split_at_checked(4)?;
    (id.bytes().all(|b| b.is_ascii_digit()) && suffix(tail)).then_some(id)
}

fn is_crop_suffix(tail: &str) -> bool {
    tail.strip_prefix('_')
        .and_then(|t| t.strip_suffix(".png"))
        .is_some_and(|k| k.len() == 1 && k.bytes().all(|b| b.is_ascii_digit()))
}

/// The images of `set` under `root` whose image id is in `ids`, sorted by name. Crops list every
/// `pcdXXXX_K.png` (a missing label file means no ground truth); raw frames need their
/// `pcdXXXXcpos.txt`.
pub fn list_samples(
    root: &Path,
    set: EvalSet,
    ids: &[String],
) -> Result<Vec<Sample>, DatasetError> {
    let wanted: HashSet<&str> = ids.iter().map(String::as_str).collect();
    let folder = match set {
        EvalSet::Crops => root.join("crops224").join("images"),
        EvalSet::Raw => root.join("raw"),
    };
    let mut samples = Vec::new();
    for entry in std::fs::read_dir(&folder).map_err(io_error(&folder))? {
        let file_name = entry.map_err(io_error(&folder))?.file_name();
        let Some(file_name) = file_name.to_str() else { continue };
        let id = match set {
            EvalSet::Crops => image_id(file_name, is_crop_suffix),
            EvalSet::Raw => image_id(file_name, |t| t == "r.png"),
        };
        let Some(id) = id.filter(|id| wanted.contains(id)) else { continue };
        let name = file_name.trim_end_matches(".png").to_string();
        let labels = match set {
            EvalSet::Crops => {
                Some(root.join("crops224").join("labels").join(format!("{name}.txt")))
                    .filter(|p| p.exists())
            }
            EvalSet::Raw => {
                Some(root.join("raw").join(format!("pcd{id}cpos.txt"))).filter(|p| p.exists())
            }
        };
        if set == EvalSet::Raw && labels.is_none() {
            continue;
        }
        let depth = match set {
            EvalSet::Crops => None,
            EvalSet::Raw => Some(folder.join(format!("pcd{id}d.png"))).filter(|p| p.exists()),
        };
        samples.push(Sample {
            name,
            image_id: id.to_string(),
            image: folder.join(file_name),
            labels,
            set,
            depth,
        });
    }
    samples.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roi_policies_frame_a_raw_frame() {
        assert_eq!(RoiPolicy::Window.roi(640, 480), RAW_ROI);
        assert_eq!(RoiPolicy::Whole.roi(640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        assert_eq!(RoiPolicy::Scaled(1.0).roi(640, 480), RAW_ROI);
        // Centred on the window: (160 + 160.5, 80 + 160.5) = (320.5, 240.5).
        assert_eq!(RoiPolicy::Scaled(0.6).roi(640, 480), Roi { x: 224, y: 144, w: 193, h: 193 });
        // Larger than the frame's height: the largest square, moved inside.
        assert_eq!(RoiPolicy::Scaled(1.6).roi(640, 480), Roi { x: 80, y: 0, w: 480, h: 480 });
        assert_eq!(RoiPolicy::Scaled(0.8).name(), "x0.80");
    }
    use std::f32::consts::PI;

    #[test]
    fn crop_line_becomes_the_unrotated_rectangle() {
        let r = parse_crop_labels("3 10 20 50 30\n\n19 0 0 4 2.5\n").unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!((r[0].x, r[0].y, r[0].opening, r[0].jaw), (30.0, 25.0, 40.0, 10.0));
        assert!((r[0].theta - (-70f32).to_radians()).abs() < 1e-6);
        // cls 19 is +90 degrees, the same axis as cls 1 (-90).
        assert!((r[1].theta - PI / 2.0).abs() < 1e-6);
        assert!((crop_class_angle(1) + PI / 2.0).abs() < 1e-6);
        assert!(parse_crop_labels("").unwrap().is_empty());
        assert_eq!(parse_crop_labels("4.0 0 0 1 1").unwrap().len(), 1);
    }

    #[test]
    fn bad_crop_lines_name_their_line() {
        let e = parse_crop_labels("3 1 2 3 4\n3 1 2 3\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert_eq!(parse_crop_labels("0 1 2 3 4").unwrap_err().line, 1);
        assert_eq!(parse_crop_labels("20 1 2 3 4").unwrap_err().line, 1);
        assert_eq!(parse_crop_labels("\n2.5 1 2 3 4").unwrap_err().line, 2);
        assert!(parse_crop_labels("3 1 x 3 4").unwrap_err().message.contains("\"x\""));
        assert!(parse_crop_labels("3 1 NaN 3 4").is_err());
        let err = e.in_file(Path::new("a/b.txt")).to_string();
        assert!(err.starts_with("a/b.txt:2: "), "{err}");
    }

    #[test]
    fn raw_rectangles_skip_nan_and_accept_crlf() {
        let text = "0 0\r\n10 0\r\n10 4\r\n0 4\r\nNaN NaN \r\n1 1\r\n2 2\r\nNaN NaN\r\n";
        let labels = parse_raw_labels(text).unwrap();
        assert_eq!(labels.skipped_nan, 1);
        assert_eq!(labels.rectangles.len(), 1);
        let r = labels.rectangles[0];
        assert_eq!((r.x, r.y, r.opening, r.jaw, r.theta), (5.0, 2.0, 10.0, 4.0, 0.0));
        let e = parse_raw_labels("0 0\n1 1\n2 2\n3 3\n4 4\n").unwrap_err();
        assert_eq!(e.line, 5);
        assert_eq!(parse_raw_labels("0 0\n1 1 1\n").unwrap_err().line, 2);
    }

    #[test]
    fn split_json_is_checked() {
        let ok = Split::from_json(
            r#"{"seed": 7, "kind": "ow", "train": ["0100"], "test": ["0101", "0102"]}"#,
        )
        .unwrap();
        assert_eq!((ok.seed, ok.kind, ok.test.len()), (7, SplitKind::Ow, 2));
        let both =
            Split::from_json(r#"{"seed": 7, "kind": "iw", "train": ["0100"], "test": ["0100"]}"#)
                .unwrap_err();
        assert!(both.contains("both sides"), "{both}");
        let twice =
            Split::from_json(r#"{"seed": 7, "kind": "iw", "train": ["0100", "0100"], "test": []}"#)
                .unwrap_err();
        assert!(twice.contains("twice"), "{twice}");
        assert!(
            Split::from_json(r#"{"seed": 7, "kind": "iw", "train": ["100"], "test": []}"#).is_err()
        );
        assert!(Split::from_json(r#"{"seed": 7, "kind": "xw", "train": [], "test": []}"#).is_err());
        assert_eq!("IW".parse::<SplitKind>().unwrap(), SplitKind::Iw);
        assert_eq!(
            "both".parse::<SplitKind>().unwrap_err().to_string(),
            "unknown split \"both\": use iw or ow"
        );
        assert_eq!("Raw".parse::<EvalSet>().unwrap(), EvalSet::Raw);
        assert_eq!((SplitKind::Ow.to_string(), EvalSet::Crops.name()), ("ow".to_string(), "crops"));
    }

    #[test]
    fn file_names_give_image_ids() {
        assert_eq!(image_id("pcd0100_1.png", is_crop_suffix), Some("0100"));
        assert_eq!(image_id("pcd0100_12.png", is_crop_suffix), None);
        assert_eq!(image_id("pcd0100_1.txt", is_crop_suffix), None);
        assert_eq!(image_id("pcd01x0_1.png", is_crop_suffix), None);
        assert_eq!(image_id("pcd0100r.png", |t| t == "r.png"), Some("0100"));
        assert_eq!(image_id("pcd", |_| true), None);
    }
}
