//! Grasps in metres (`grasp::spatial`): synthetic scenes with exact answers (a plane at a known
//! distance and tilt, boxes on a table), real Cornell frames with their aligned depth, and the
//! bad inputs, each refused with its reason.

use std::path::{Path, PathBuf};

use trigrasp::eval::dataset::read_raw_labels;
use trigrasp::grasp::spatial::{
    lift, DepthImage, Gripper, Intrinsics, RigidTransform, SpatialConfig, SpatialError,
};
use trigrasp::grasp::Grasp;

const KINECT: Intrinsics = Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };
const W: u32 = 640;
const H: u32 = 480;

/// The depth image of a scene: `z(u, v)` in metres per pixel.
fn scene(z: impl Fn(f32, f32) -> f32) -> DepthImage {
    let metres =
        (0..H).flat_map(|v| (0..W).map(move |u| (u, v))).map(|(u, v)| z(u as f32, v as f32));
    DepthImage::new(W, H, metres.collect()).unwrap()
}

/// A plane through (0, 0, `d`) with unit normal `n`: the depth where each pixel's ray meets it.
fn plane(n: [f32; 3], d: f32) -> DepthImage {
    scene(|u, v| {
        let r = [(u - KINECT.cx) / KINECT.fx, (v - KINECT.cy) / KINECT.fy, 1.0];
        n[2] * d / (n[0] * r[0] + n[1] * r[1] + n[2] * r[2])
    })
}

fn close(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= tol)
}

fn lift_default(g: &Grasp, depth: &DepthImage) -> trigrasp::grasp::spatial::Grasp3d {
    lift(g, depth, &KINECT, &Gripper::default(), None, &SpatialConfig::default()).unwrap().0
}

#[test]
fn a_plane_facing_the_camera_gives_exact_metres_and_an_identity_pose() {
    let depth = plane([0.0, 0.0, -1.0], 1.0);
    // 52.5 px at 1 m with f = 525 is 10 cm.
    let g = Grasp::new(319.5, 239.5, 0.0, 52.5, 30.0, 0.9);
    let (s, adjusted) =
        lift(&g, &depth, &KINECT, &Gripper::default(), None, &SpatialConfig::default()).unwrap();
    assert!((s.depth_m - 1.0).abs() < 1e-5);
    assert!((s.opening_m - 0.1).abs() < 1e-4, "{}", s.opening_m);
    // Base-fixed: 4 cm at 1 m is 21 px, and the triangle returned carries it.
    assert!((s.base_px - 21.0).abs() < 1e-3 && (adjusted.base - 21.0).abs() < 1e-3);
    let c = s.camera;
    assert!(close(c.center, [0.0, 0.0, 1.0], 1e-5));
    assert!(close(c.apex, [-0.05, 0.0, 1.0], 1e-4));
    // The base fingers: 5 cm to the right, 2 cm either side (n = (sin 0, cos 0) = image +y).
    assert!(close(c.fingers[0], [0.05, 0.02, 1.0], 1e-4), "{:?}", c.fingers);
    assert!(close(c.fingers[1], [0.05, -0.02, 1.0], 1e-4), "{:?}", c.fingers);
    assert!(close(c.normal, [0.0, 0.0, -1.0], 1e-4) && close(c.approach, [0.0, 0.0, 1.0], 1e-4));
    assert!(close(c.pose.position, c.center, 0.0));
    let q = c.pose.quaternion;
    assert!(close([q[0], q[1], q[2]], [0.0, 0.0, 0.0], 1e-4) && (q[3] - 1.0).abs() < 1e-4);
    assert!(s.depth_spread_m < 1e-4 && s.holes == 0.0);
    assert!(!s.feasibility.any(), "{:?}", s.feasibility);
}

#[test]
fn a_tilted_plane_gives_its_normal_and_a_pose_that_approaches_along_it() {
    let t = 30f32.to_radians();
    let n = [0.0, -t.sin(), -t.cos()]; // tilted about x, still facing the camera
    let depth = plane(n, 0.8);
    let g = Grasp::new(330.0, 250.0, 0.7, 40.0, 30.0, 0.9);
    let s = lift_default(&g, &depth);
    let c = s.camera;
    assert!(close(c.normal, n, 2e-3), "{:?} vs {n:?}", c.normal);
    let r = c.pose.rotation;
    let z_axis = [r[0][2], r[1][2], r[2][2]];
    assert!(close(z_axis, c.approach, 1e-6) && close(c.approach, n.map(|v| -v), 2e-3));
    // The frame is orthonormal and right-handed; the base fingers lie at +-y of the midpoint.
    let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for i in 0..3 {
        for j in 0..3 {
            assert!((dot(col(i), col(j)) - f32::from(u8::from(i == j))).abs() < 1e-4);
        }
    }
    let between = [0, 1, 2].map(|k| c.fingers[0][k] - c.fingers[1][k]);
    assert!(dot(between, col(0)).abs() < 0.003, "fingers differ along y, not x");
    assert!(s.depth_spread_m < 1e-3, "{}", s.depth_spread_m);
}

/// A table at 1 m with a box whose top is at `top` m over pixels `[x0, x1) x [y0, y1)`.
fn table_with_boxes(boxes: &[(f32, f32, f32, f32, f32)]) -> DepthImage {
    scene(|u, v| {
        boxes
            .iter()
            .filter(|&&(x0, x1, y0, y1, _)| u >= x0 && u < x1 && v >= y0 && v < y1)
            .map(|b| b.4)
            .fold(1.0, f32::min)
    })
}

#[test]
fn a_box_on_a_table_gives_its_top_its_width_and_the_finger_checks() {
    let boxed = table_with_boxes(&[(300.0, 340.0, 220.0, 260.0, 0.9)]);
    // Across the 40 px box, 60 px wide: the fingers land on the table beside it.
    let g = Grasp::new(320.0, 240.0, 0.0, 60.0, 30.0, 0.9);
    let s = lift_default(&g, &boxed);
    assert!((s.depth_m - 0.9).abs() < 1e-5);
    assert!((s.opening_m - 60.0 * 0.9 / 525.0).abs() < 1e-4);
    assert!(!s.feasibility.finger_collision, "fingers beside the box, on the table");
    // A taller box where a base finger goes: the finger would hit it.
    let tall =
        table_with_boxes(&[(300.0, 340.0, 220.0, 260.0, 0.9), (345.0, 360.0, 248.0, 262.0, 0.8)]);
    let s = lift_default(&g, &tall);
    assert!(s.feasibility.finger_collision);
    // A gripper that opens 5 cm at most cannot take a 10 cm opening.
    let small = Gripper { opening_max_m: 0.05, ..Gripper::default() };
    let (s, _) = lift(&g, &boxed, &KINECT, &small, None, &SpatialConfig::default()).unwrap();
    assert!(s.feasibility.opening_out_of_range);
}

#[test]
fn holes_make_the_depth_unreliable_and_none_at_the_point_gives_no_grasp() {
    let holes = scene(|u, v| if (u as u32 + v as u32).is_multiple_of(2) { 1.0 } else { 0.0 });
    let g = Grasp::new(320.0, 240.0, 0.0, 40.0, 30.0, 0.9);
    assert!(lift_default(&g, &holes).feasibility.depth_unreliable, "half the readings missing");
    let hole =
        scene(|u, v| if (u - 320.0).abs() < 6.0 && (v - 240.0).abs() < 6.0 { 0.0 } else { 1.0 });
    assert!(
        lift(&g, &hole, &KINECT, &Gripper::default(), None, &SpatialConfig::default()).is_none()
    );
}

#[test]
fn the_base_frame_follows_the_camera_pose() {
    let depth = plane([0.0, 0.0, -1.0], 1.0);
    let g = Grasp::new(319.5, 239.5, 0.0, 52.5, 30.0, 0.9);
    // The camera 1.5 m above the base, looking straight down: camera z = base -z, x = base x.
    let m =
        [[1.0, 0.0, 0.0, 0.2], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.5], [0.0, 0.0, 0.0, 1.0]];
    let pose = RigidTransform::from_matrix(m).unwrap();
    let (s, _) =
        lift(&g, &depth, &KINECT, &Gripper::default(), Some(&pose), &SpatialConfig::default())
            .unwrap();
    let b = s.base_frame.unwrap();
    assert!(close(b.center, [0.2, 0.0, 0.5], 1e-5), "{:?}", b.center);
    assert!(close(b.approach, [0.0, 0.0, -1.0], 1e-4), "approach downwards in the base frame");
    // The same pose from a translation and a quaternion (180 degrees about x).
    let q = RigidTransform::from_quaternion([0.2, 0.0, 1.5], [1.0, 0.0, 0.0, 0.0]).unwrap();
    assert!(close(q.point([0.0, 0.0, 1.0]), [0.2, 0.0, 0.5], 1e-6));
}

#[test]
fn bad_inputs_are_refused_with_their_reason() {
    let depth = plane([0.0, 0.0, -1.0], 1.0);
    assert!(matches!(depth.check_aligned(320, 240), Err(SpatialError::DepthSize { .. })));
    assert_eq!(DepthImage::new(2, 2, vec![0.0; 4]), Err(SpatialError::DepthEmpty));
    assert_eq!(DepthImage::new(2, 2, vec![f32::NAN; 4]), Err(SpatialError::DepthEmpty));
    assert!(matches!(
        DepthImage::from_f32_le(&[0u8; 10], 2, 2),
        Err(SpatialError::DepthLength { .. })
    ));
    // An 8-bit PNG is not a depth image.
    let mut png = Vec::new();
    image::GrayImage::from_pixel(4, 4, image::Luma([9]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    assert!(matches!(DepthImage::from_png(&png, 0.001), Err(SpatialError::DepthBitDepth(_))));
    assert!(matches!(DepthImage::from_png(b"not a png", 0.001), Err(SpatialError::DepthFormat(_))));
    for bad in [
        Intrinsics { fx: 0.0, ..KINECT },
        Intrinsics { fy: f32::NAN, ..KINECT },
        Intrinsics { cx: f32::INFINITY, ..KINECT },
    ] {
        assert!(matches!(bad.validate(), Err(SpatialError::Intrinsics(_))), "{bad:?}");
    }
    let scaled =
        [[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let mirrored =
        [[-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let projective =
        [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 1.0]];
    for m in [scaled, mirrored, projective] {
        assert!(matches!(RigidTransform::from_matrix(m), Err(SpatialError::Pose(_))), "{m:?}");
    }
    assert!(RigidTransform::from_quaternion([0.0; 3], [0.0; 4]).is_err());
    let bad = Gripper { opening_min_m: 0.2, opening_max_m: 0.1, ..Gripper::default() };
    assert!(matches!(bad.validate(), Err(SpatialError::Gripper(_))));
    assert!(Gripper::default().validate().is_ok() && KINECT.validate().is_ok());
}

fn raw(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cornell/raw").join(name)
}

#[test]
fn cornell_frames_give_a_table_plane_objects_above_it_and_hand_sized_openings() {
    let ids = ["0100", "0101", "0103", "0104", "0106"];
    let mut openings = Vec::new();
    for id in ids {
        let depth =
            DepthImage::from_png(&std::fs::read(raw(&format!("pcd{id}d.png"))).unwrap(), 0.001)
                .unwrap();
        assert_eq!(depth.size(), (W, H));
        // The table: empty patches along the bottom of the frame face the camera (the Kinect
        // looked down at the table at an angle), agree with each other within the curvature the
        // depth shows under the nominal intrinsics (about 20 degrees across the frame), and are
        // smooth.
        let patch = |x: f32| lift_default(&Grasp::new(x, 420.0, 0.0, 80.0, 20.0, 1.0), &depth);
        let (table, left, right) = (patch(320.0), patch(200.0), patch(440.0));
        let n = table.camera.normal;
        assert!(n[2] < -0.5, "pcd{id}: table normal {n:?}");
        for other in [left, right] {
            let agree: f32 = n.iter().zip(&other.camera.normal).map(|(a, b)| a * b).sum();
            assert!(agree > 0.9, "pcd{id}: table normals {n:?} and {:?}", other.camera.normal);
        }
        assert!(table.depth_spread_m < 0.01, "pcd{id}: table spread {}", table.depth_spread_m);
        let labels = read_raw_labels(&raw(&format!("pcd{id}cpos.txt"))).unwrap().rectangles;
        assert!(!labels.is_empty());
        let mut above = 0;
        for r in &labels {
            let [g, _] = r.to_triangles(r.jaw);
            let s = lift_default(&g, &depth);
            assert!((0.5..2.1).contains(&s.depth_m), "pcd{id}: depth {}", s.depth_m);
            // The object stands above (closer to the camera than) the table around it: the
            // far three quarters of a ring of 80 px around the grasp.
            let mut ring: Vec<f32> = (0..24)
                .filter_map(|k| {
                    let a = k as f32 * std::f32::consts::TAU / 24.0;
                    depth.at((g.x + 80.0 * a.cos()) as i64, (g.y + 80.0 * a.sin()) as i64)
                })
                .collect();
            ring.sort_by(f32::total_cmp);
            let table_around = ring[ring.len() * 3 / 4];
            above += usize::from(s.depth_m < table_around - 0.005);
            openings.push(s.opening_m);
        }
        assert!(
            above * 2 >= labels.len(),
            "pcd{id}: {above} of {} grasps above the table",
            labels.len()
        );
    }
    // Labelled openings of hand-held objects: a few millimetres to about 20 cm.
    openings.sort_by(f32::total_cmp);
    let (lo, mid, hi) = (openings[0], openings[openings.len() / 2], openings[openings.len() - 1]);
    assert!(lo > 0.003 && hi < 0.25 && (0.02..0.12).contains(&mid), "{lo} {mid} {hi}");
}

#[test]
fn a_cell_describes_its_camera_and_gripper_in_json() {
    use trigrasp::grasp::spatial::CameraSetup;
    let setup = CameraSetup::from_json(
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5},
            "camera_pose": {"translation": [0.2, 0, 1.5], "quaternion": [1, 0, 0, 0]},
            "gripper": {"base_m": 0.05, "opening_min_m": 0.0, "opening_max_m": 0.1, "clearance_m": 0.02}}"#,
    )
    .unwrap();
    assert_eq!(setup.intrinsics, KINECT);
    assert_eq!(setup.depth_scale, 0.001);
    assert_eq!(setup.gripper.base_m, 0.05);
    let pose = setup.pose().unwrap().unwrap();
    assert!(close(pose.point([0.0, 0.0, 1.0]), [0.2, 0.0, 0.5], 1e-6));
    let matrix = CameraSetup::from_json(
        r#"{"intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240},
            "camera_pose": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#,
    )
    .unwrap();
    assert_eq!(matrix.gripper, Gripper::default());
    assert!(matrix.pose().unwrap().is_some());
    for bad in [
        r#"{"intrinsics": {"fx": -1, "fy": 525, "cx": 319.5, "cy": 239.5}}"#,
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5}}"#,
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 1, "cy": 1}, "depth_scale": 0}"#,
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 1, "cy": 1}, "camera_pose": {"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#,
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 1, "cy": 1}, "lens": "fisheye"}"#,
        "not json",
    ] {
        assert!(CameraSetup::from_json(bad).is_err(), "{bad}");
    }
}

/// A single-channel TIFF of `values` (row by row, `w x h`) written with the `tiff` crate.
fn tiff_of<C: tiff::encoder::colortype::ColorType>(w: u32, h: u32, values: &[C::Inner]) -> Vec<u8>
where
    [C::Inner]: tiff::encoder::TiffValue,
{
    let mut bytes = std::io::Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut bytes).unwrap().write_image::<C>(w, h, values).unwrap();
    bytes.into_inner()
}

#[test]
fn float_and_16_bit_tiffs_are_read_by_their_magic_bytes() {
    use tiff::encoder::colortype::{Gray16, Gray32Float, Gray8, RGB32Float};
    // A tilted plane in float metres: the same lift as from the f32 values themselves.
    let tilted = plane([0.0, 0.34, -0.94], 0.8);
    let metres: Vec<f32> = (0..H)
        .flat_map(|v| (0..W).map(move |u| (u, v)))
        .map(|(u, v)| tilted.at(u.into(), v.into()).unwrap())
        .collect();
    let float = tiff_of::<Gray32Float>(W, H, &metres);
    assert!(float.starts_with(b"II*\0"));
    let read = DepthImage::from_file_bytes(&float, 0.001).unwrap();
    assert_eq!(read, tilted, "float TIFF metres are read as they were written");
    let g = Grasp::new(300.0, 250.0, 0.5, 60.0, 20.0, 0.9);
    assert_eq!(lift_default(&g, &read), lift_default(&g, &tilted));
    // 16-bit TIFF in millimetres, like the 16-bit PNG, and a PNG through the same entry point.
    let mm: Vec<u16> = vec![1000; 6];
    let read = DepthImage::from_file_bytes(&tiff_of::<Gray16>(3, 2, &mm), 0.001).unwrap();
    assert_eq!(read.size(), (3, 2));
    assert!((read.at(2, 1).unwrap() - 1.0).abs() < 1e-6);
    let mut png = Vec::new();
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(3, 2, image::Luma([1000u16]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    assert_eq!(DepthImage::from_file_bytes(&png, 0.001).unwrap(), read);
    // Refused: colour and 8-bit TIFFs, all-NaN and all-zero floats, a truncated file, bytes
    // that are neither PNG nor TIFF.
    let rgb = tiff_of::<RGB32Float>(2, 2, &[1.0; 12]);
    assert!(matches!(
        DepthImage::from_file_bytes(&rgb, 0.001),
        Err(SpatialError::DepthBitDepth(_))
    ));
    let grey8 = tiff_of::<Gray8>(2, 2, &[7; 4]);
    assert!(matches!(
        DepthImage::from_file_bytes(&grey8, 0.001),
        Err(SpatialError::DepthBitDepth(_))
    ));
    for empty in [[f32::NAN; 4], [0.0; 4], [-1.0; 4]] {
        let t = tiff_of::<Gray32Float>(2, 2, &empty);
        assert_eq!(DepthImage::from_file_bytes(&t, 0.001), Err(SpatialError::DepthEmpty));
    }
    assert!(matches!(
        DepthImage::from_file_bytes(&float[..float.len() / 2], 0.001),
        Err(SpatialError::DepthFormat(_))
    ));
    for junk in [&b"II*\0 not really"[..], b"GIF89a", b""] {
        assert!(
            matches!(DepthImage::from_file_bytes(junk, 0.001), Err(SpatialError::DepthFormat(_))),
            "{junk:?}"
        );
    }
}
