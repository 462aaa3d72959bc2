//! The split files of `train/splits/` ([`Split`], checked as they are read) and the split kinds
//! ([`SplitKind`]: image-wise, object-wise).

use std::collections::HashSet;
use std::path::Path;

use serde::Deserialize;

use super::choice::named_choice;
use super::error::{read_text, DatasetError};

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

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(SplitKind::Ow.to_string(), "ow");
    }
}
