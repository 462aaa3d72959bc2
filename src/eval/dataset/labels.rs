//! Label files: crop labels (`crops224/labels`, one `cls x_min y_min x_max y_max` line per
//! rectangle) and raw rectangle labels (`raw/pcdXXXXcpos.txt`, four corner lines each).

use std::path::Path;

use super::error::{read_text, DatasetError, LineError};
use crate::grasp::{GraspRectangle, Point};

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

/// Reads a crop label file (see [`parse_crop_labels`]).
pub fn read_crop_labels(path: &Path) -> Result<Vec<GraspRectangle>, DatasetError> {
    parse_crop_labels(&read_text(path)?).map_err(|e| e.in_file(path))
}

/// Reads a raw label file (see [`parse_raw_labels`]).
pub fn read_raw_labels(path: &Path) -> Result<RawLabels, DatasetError> {
    parse_raw_labels(&read_text(path)?).map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;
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
}
