//! The images of a split to evaluate: which set ([`EvalSet`]: crops or raw frames), one image with
//! its labels and depth ([`Sample`]), and the listing of a folder ([`list_samples`]).

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use super::choice::named_choice;
use super::error::{io_error, DatasetError};
use super::labels::{read_crop_labels, read_raw_labels};
use super::raw_frame::RoiPolicy;
use crate::grasp::{GraspRectangle, Roi};

/// Which images of the test ids are evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum EvalSet {
    /// `crops224/images/pcdXXXX_K.png` (both crops of every id), whole image as the ROI.
    #[default]
    Crops,
    /// `raw/pcdXXXXr.png` with `pcdXXXXcpos.txt`, [`RAW_ROI`](super::RAW_ROI) as the ROI.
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
    fn eval_set_names_parse() {
        assert_eq!("Raw".parse::<EvalSet>().unwrap(), EvalSet::Raw);
        assert_eq!(EvalSet::Crops.name(), "crops");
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
