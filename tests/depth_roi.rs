//! The region of interest chosen from depth (`grasp::depth_roi`): synthetic tables at known
//! distances and tilts with exact sides, objects standing on the table, the camera too close,
//! Cornell's frames (which give back the training window, and measure the constant), and bad
//! inputs refused with their reasons.

use std::path::Path;

use trigrasp::grasp::depth_roi::{
    fit_table_plane, roi_from_depth, DepthRoiConfig, DepthRoiError, CORNELL_TABLE_DEPTH_M,
    TRAINING_WINDOW_M, TRAINING_WINDOW_PX,
};
use trigrasp::grasp::spatial::{DepthImage, Intrinsics, SpatialError};
use trigrasp::grasp::Roi;

const KINECT: Intrinsics = Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };
const W: u32 = 640;
const H: u32 = 480;
const DEFAULT: Roi = Roi::centered_square(W, H);

fn scene(z: impl Fn(f32, f32) -> f32) -> DepthImage {
    let metres =
        (0..H).flat_map(|v| (0..W).map(move |u| (u, v))).map(|(u, v)| z(u as f32, v as f32));
    DepthImage::new(W, H, metres.collect()).unwrap()
}

/// A plane through (0, 0, `d`) with normal `n`: the depth where each pixel's ray meets it.
fn plane(n: [f32; 3], d: f32, k: &Intrinsics) -> impl Fn(f32, f32) -> f32 + '_ {
    move |u, v| {
        let r = [(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0];
        n[2] * d / (n[0] * r[0] + n[1] * r[1] + n[2] * r[2])
    }
}

fn chosen(depth: &DepthImage, k: &Intrinsics) -> trigrasp::grasp::depth_roi::DepthRoi {
    roi_from_depth(depth, k, &DEFAULT, &DepthRoiConfig::default()).unwrap()
}

#[test]
fn a_table_facing_the_camera_gives_the_window_in_metres() {
    for (distance, fx) in
        [(CORNELL_TABLE_DEPTH_M, 525.0), (0.8, 525.0), (2.0, 525.0), (2.0, 1050.0)]
    {
        let k = Intrinsics { fx, fy: fx, ..KINECT };
        let depth = scene(plane([0.0, 0.0, 1.0], distance, &k));
        let c = chosen(&depth, &k);
        assert!((c.table_depth_m - distance).abs() < 1e-4, "{distance}: {}", c.table_depth_m);
        let want = TRAINING_WINDOW_M * fx / distance;
        assert!(
            (c.wanted_w - want).abs() < 0.05,
            "{distance} m, fx {fx}: {} vs {want}",
            c.wanted_w
        );
        assert!((c.roi.w as f32 - want).abs() <= 0.5 && c.roi.w == c.roi.h, "{:?}", c.roi);
        // Centred on the default square's centre (320, 240).
        assert!((c.roi.x as f32 + c.roi.w as f32 / 2.0 - 320.0).abs() <= 1.0, "{:?}", c.roi);
        assert!((c.roi.y as f32 + c.roi.h as f32 / 2.0 - 240.0).abs() <= 1.0, "{:?}", c.roi);
        assert!(c.roi.check(W, H).is_ok());
    }
    // At Cornell's table depth and focal length: the crops' 321-pixel window.
    let depth = scene(plane([0.0, 0.0, 1.0], CORNELL_TABLE_DEPTH_M, &KINECT));
    assert_eq!(chosen(&depth, &KINECT).roi.w, TRAINING_WINDOW_PX as u32);
}

#[test]
fn a_tilted_table_is_measured_at_the_region_centre() {
    // Tilted 30 degrees about the x axis (the camera looks down at the table at an angle).
    let (s, c) = (30f32.to_radians().sin(), 30f32.to_radians().cos());
    let depth = scene(plane([0.0, -s, c], 1.0, &KINECT));
    let chosen = chosen(&depth, &KINECT);
    let at_centre = plane([0.0, -s, c], 1.0, &KINECT)(319.5, 239.5);
    assert!(
        (chosen.table_depth_m - at_centre).abs() < 1e-4,
        "{} vs {at_centre}",
        chosen.table_depth_m
    );
    assert!(chosen.plane.inliers > 0.99);
    // Around another region: the plane's depth at that region's centre.
    let corner = Roi { x: 300, y: 200, w: 300, h: 260 };
    let there = roi_from_depth(&depth, &KINECT, &corner, &DepthRoiConfig::default()).unwrap();
    let want = plane([0.0, -s, c], 1.0, &KINECT)(449.5, 329.5);
    assert!((there.table_depth_m - want).abs() < 1e-4, "{} vs {want}", there.table_depth_m);
    assert!(there.roi.check(W, H).is_ok());
}

#[test]
fn objects_on_the_table_and_a_wall_behind_it_do_not_move_the_table() {
    let table = plane([0.0, 0.0, 1.0], 1.2, &KINECT);
    // Boxes 5-15 cm tall over a third of the region, and a far wall over the top rows.
    let depth = scene(|u, v| {
        if v < 60.0 {
            3.0
        } else if (200.0..330.0).contains(&u) && (150.0..330.0).contains(&v) {
            1.2 - 0.15
        } else if (380.0..450.0).contains(&u) && (200.0..260.0).contains(&v) {
            1.2 - 0.05
        } else {
            table(u, v)
        }
    });
    let c = chosen(&depth, &KINECT);
    assert!((c.table_depth_m - 1.2).abs() < 2e-3, "{}", c.table_depth_m);
    assert!(c.plane.inliers < 0.85, "the boxes and the wall were dropped: {}", c.plane.inliers);
}

#[test]
fn a_camera_too_close_gets_the_largest_region_that_fits() {
    let depth = scene(plane([0.0, 0.0, 1.0], 0.5, &KINECT));
    let c = chosen(&depth, &KINECT);
    assert!(c.wanted_w > 700.0, "{}", c.wanted_w);
    assert_eq!(c.roi, Roi { x: 80, y: 0, w: 480, h: 480 });
    // Far away: a small region, still inside the image.
    let far = chosen(&scene(plane([0.0, 0.0, 1.0], 20.0, &KINECT)), &KINECT);
    assert_eq!(far.roi.w, (TRAINING_WINDOW_M * 525.0 / 20.0).round() as u32);
}

#[test]
fn bad_depth_and_cameras_are_refused_with_their_reason() {
    let config = DepthRoiConfig::default();
    // No reading inside the region (readings only in the frame's left margin).
    let margin = scene(|u, _| if u < 80.0 { 1.0 } else { 0.0 });
    let err = roi_from_depth(&margin, &KINECT, &DEFAULT, &config).unwrap_err();
    assert!(matches!(err, DepthRoiError::TooFewReadings { valid: 0, .. }), "{err:?}");
    assert!(err.to_string().contains("valid readings"), "{err}");
    // Readings on one row only: no plane.
    let row = scene(|_, v| if v == 240.0 { 1.0 } else { 0.0 });
    let grid = DepthRoiConfig { grid: 480, min_samples: 16, ..config };
    let err = roi_from_depth(&row, &KINECT, &DEFAULT, &grid).unwrap_err();
    assert!(matches!(err, DepthRoiError::NoTable { .. }), "{err:?}");
    assert!(err.to_string().contains("no table plane"), "{err}");
    // Bad intrinsics.
    let flat = scene(|_, _| 1.0);
    let bad = Intrinsics { fx: 0.0, ..KINECT };
    let err = roi_from_depth(&flat, &bad, &DEFAULT, &config).unwrap_err();
    assert!(matches!(err, DepthRoiError::Camera(SpatialError::Intrinsics(_))), "{err:?}");
    // A region outside the depth image.
    let outside = Roi { x: 600, y: 0, w: 100, h: 100 };
    let err = fit_table_plane(&flat, &outside, &config).unwrap_err();
    assert!(err.to_string().contains("does not fit"), "{err}");
    // A window width that is not positive.
    let zero = DepthRoiConfig { window_m: 0.0, ..config };
    assert!(matches!(
        roi_from_depth(&flat, &KINECT, &DEFAULT, &zero),
        Err(DepthRoiError::NoTable { .. })
    ));
}

/// Every raw Cornell depth frame of the data copy with the nominal intrinsics: the table depth
/// at the default region's centre is [`CORNELL_TABLE_DEPTH_M`] (its median is how the constant
/// was measured), and the regions come out at the training window's 321 pixels.
#[test]
fn cornell_frames_give_the_training_window() {
    let raw = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw");
    let mut depths = Vec::new();
    let mut sides = Vec::new();
    let mut names: Vec<_> = std::fs::read_dir(&raw)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("pcd") && n.ends_with("d.png"))
        .collect();
    names.sort();
    for name in &names {
        let depth = DepthImage::from_png(&std::fs::read(raw.join(name)).unwrap(), 0.001).unwrap();
        let c = chosen(&depth, &KINECT);
        depths.push(c.table_depth_m);
        sides.push(c.roi.w);
    }
    assert!(names.len() >= 60, "{} depth frames", names.len());
    depths.sort_by(f32::total_cmp);
    sides.sort_unstable();
    let median = depths[depths.len() / 2];
    assert!((median - CORNELL_TABLE_DEPTH_M).abs() < 1e-3, "median table depth {median}");
    assert!(sides.iter().all(|s| (315..=330).contains(s)), "sides {sides:?}");
    assert!((sides[sides.len() / 2] as i64 - 321).abs() <= 1, "sides {sides:?}");
    eprintln!(
        "cornell: {} frames, table depth {:.4}..{:.4} m (median {median:.4}), sides {}..{} px",
        names.len(),
        depths[0],
        depths[depths.len() - 1],
        sides[0],
        sides[sides.len() - 1]
    );
}
