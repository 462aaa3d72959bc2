//! The `trigrasp` binary end to end: `predict` on a real Cornell frame with the shipped
//! weights prints grasps inside the image, and `--overlay` draws them.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn unlabelled_frame() -> PathBuf {
    let dir = repo().join("../shared/data/cornell/unlabelled");
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    frames.sort();
    frames.into_iter().next().expect("an unlabelled frame")
}

fn trigrasp(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trigrasp"))
        .current_dir(repo())
        .args(args)
        .output()
        .expect("the binary runs")
}

#[test]
fn predict_json_gives_grasps_inside_the_image_and_draws_them() {
    let frame = unlabelled_frame();
    let overlay =
        std::env::temp_dir().join(format!("trigrasp-cli-test-{}.png", std::process::id()));
    let out = trigrasp(&[
        "predict",
        frame.to_str().unwrap(),
        "--json",
        "--top-k",
        "3",
        "--min-confidence",
        "0",
        "--backend",
        "cpu",
        "--overlay",
        overlay.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "predict failed: {}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let (w, h) =
        (json["image"]["width"].as_f64().unwrap(), json["image"]["height"].as_f64().unwrap());
    assert_eq!((w, h), (640.0, 480.0));
    let grasps = json["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty() && grasps.len() <= 3);
    for g in grasps {
        let (x, y, theta) =
            (g["x"].as_f64().unwrap(), g["y"].as_f64().unwrap(), g["theta"].as_f64().unwrap());
        assert!(
            (0.0..w).contains(&x) && (0.0..h).contains(&y),
            "grasp at ({x}, {y}) outside the image"
        );
        assert!((0.0..std::f64::consts::TAU).contains(&theta), "theta {theta}");
        assert!((g["theta_deg"].as_f64().unwrap() - theta.to_degrees()).abs() < 1e-3);
        // The opening is clamped at 0: background peaks (asked for by --min-confidence 0) may
        // have a negative width regression.
        assert!(g["w"].as_f64().unwrap() >= 0.0 && g["d"].as_f64().unwrap() > 0.0);
        assert_eq!(g["fingers"].as_array().unwrap().len(), 2);
    }
    assert!(grasps[0]["w"].as_f64().unwrap() > 0.0, "the best grasp has an opening");
    let confidences: Vec<f64> = grasps.iter().map(|g| g["confidence"].as_f64().unwrap()).collect();
    assert!(confidences.windows(2).all(|p| p[0] >= p[1]), "best first: {confidences:?}");
    for key in ["decode", "preprocess", "inference", "postprocess", "total"] {
        assert!(json["timings_ms"][key].as_f64().unwrap() >= 0.0, "{key}");
    }

    let original = image::open(&frame).unwrap().to_rgb8();
    let drawn = image::open(&overlay).unwrap().to_rgb8();
    std::fs::remove_file(&overlay).ok();
    assert_eq!(drawn.dimensions(), original.dimensions());
    let changed = original.pixels().zip(drawn.pixels()).filter(|(a, b)| a != b).count();
    assert!(changed > 100, "the overlay changed only {changed} pixels");
}

#[test]
fn predict_refuses_bad_input_with_a_message() {
    let not_an_image = repo().join("Cargo.toml");
    let out = trigrasp(&["predict", not_an_image.to_str().unwrap(), "--backend", "cpu"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unsupported image format") || err.contains("PNG or JPEG"), "{err}");
    let frame = unlabelled_frame();
    let out = trigrasp(&[
        "predict",
        frame.to_str().unwrap(),
        "--roi",
        "600,400,100,100",
        "--backend",
        "cpu",
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("does not fit inside"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A precision the backend lacks is refused with the reason, before any weights run; every
/// command's `--help` names the precisions on the flag's own line.
#[test]
fn precisions_a_backend_lacks_are_refused_and_the_help_names_them() {
    let frame = unlabelled_frame();
    let frame = frame.to_str().unwrap();
    for (backend, precision, says) in [
        ("cpu", "f16", "the cpu backend does not run f16"),
        ("cpu-reference", "bf16", "the cpu-reference backend does not run bf16"),
        ("cpu", "f8", "unknown precision"),
    ] {
        let out = trigrasp(&["predict", frame, "--backend", backend, "--precision", precision]);
        assert!(!out.status.success(), "{backend} {precision} must be refused");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{backend} {precision}: {err}");
    }
    for command in
        [&["predict"][..], &["eval"], &["serve"], &["bench", "model"], &["bench", "scales"]]
    {
        let out = trigrasp(&[command, &["--help"]].concat());
        let help = String::from_utf8_lossy(&out.stdout);
        let line = help.lines().find(|l| l.contains("--precision")).expect("a --precision flag");
        assert!(line.contains("f16") && line.contains("bf16"), "{command:?}: {line}");
    }
}

/// `predict --depth --camera` on a Cornell frame, its depth and the nominal Kinect intrinsics:
/// every grasp carries metric fingers and a pose, its base d is the gripper's 4 cm projected at
/// its depth, and the colour-only answer has no `spatial` field.
#[test]
fn predict_with_depth_gives_grasps_in_metres() {
    let raw = repo().join("../shared/data/cornell/raw");
    let camera = Path::new(env!("CARGO_TARGET_TMPDIR")).join("kinect.json");
    std::fs::write(
        &camera,
        r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}, "depth_scale": 0.001}"#,
    )
    .unwrap();
    let (image, depth) = (raw.join("pcd0100r.png"), raw.join("pcd0100d.png"));
    let args = ["predict", image.to_str().unwrap(), "--json", "--top-k", "3", "--backend", "cpu"];
    let out = trigrasp(
        &[&args[..], &["--depth", depth.to_str().unwrap(), "--camera", camera.to_str().unwrap()]]
            .concat(),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let answer: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let grasps = answer["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty());
    for g in grasps {
        let s = &g["spatial"];
        let z = s["depth_m"].as_f64().unwrap();
        assert!((0.5..2.1).contains(&z), "{s}");
        let opening = s["opening_m"].as_f64().unwrap();
        assert!((0.003..0.25).contains(&opening), "{s}");
        // Base-fixed in metres: 4 cm at depth z with f = 525 px.
        let d = g["d"].as_f64().unwrap();
        assert!((d - 0.04 * 525.0 / z).abs() < 0.5, "d {d} at {z} m");
        let q: Vec<f64> = s["camera"]["pose"]["quaternion"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-4, "{q:?}");
        assert_eq!(s["camera"]["fingers"].as_array().unwrap().len(), 2);
    }
    let colour_only = trigrasp(&args);
    let answer: serde_json::Value = serde_json::from_slice(&colour_only.stdout).unwrap();
    assert!(answer["grasps"].as_array().unwrap().iter().all(|g| g.get("spatial").is_none()));
    // Depth of another size than the image is refused with the reason.
    let other = trigrasp(
        &[
            &args[..],
            &[
                "--depth",
                depth.to_str().unwrap(),
                "--depth-size",
                "4x4",
                "--camera",
                camera.to_str().unwrap(),
            ],
        ]
        .concat(),
    );
    assert!(!other.status.success());
    assert!(
        String::from_utf8_lossy(&other.stderr).contains("bytes"),
        "{}",
        String::from_utf8_lossy(&other.stderr)
    );
}

/// The worked example of docs/spatial.md (a Cornell frame, its depth, the nominal Kinect
/// intrinsics and its gripper, shipped weights): its top grasp's figures in metres; the same
/// depth as a float TIFF in metres gives the same answer; `--overlay` with a gripper too small
/// for every grasp draws them dashed in the infeasible colour, and without depth it is the
/// plain drawing.
#[test]
fn predict_reproduces_the_readme_example_from_png_or_float_tiff_depth() {
    let raw = repo().join("../shared/data/cornell/raw");
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let camera = tmp.join("readme-camera.json");
    let setup = r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}, "depth_scale": 0.001,
 "gripper": {"base_m": 0.04, "opening_min_m": 0.01, "opening_max_m": 0.12, "clearance_m": 0.01}}"#;
    std::fs::write(&camera, setup).unwrap();
    let (image, depth) = (raw.join("pcd0100r.png"), raw.join("pcd0100d.png"));
    let run = |depth: &Path, extra: &[&str]| {
        let args = [
            "predict",
            image.to_str().unwrap(),
            "--json",
            "--top-k",
            "1",
            "--backend",
            "cpu",
            "--depth",
            depth.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
        ];
        let out = trigrasp(&[&args[..], extra].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let answer = run(&depth, &[]);
    let g = &answer["grasps"][0];
    let s = &g["spatial"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap();
    // docs/spatial.md's numbers: 1.016 m, 0.101 m open, d 20.7 px, approach [-0.05, 0.69, 0.72].
    assert_eq!(num(&s["depth_m"]) as f32, 1.016, "{s}");
    assert!((num(&s["opening_m"]) - 0.1009).abs() < 0.002, "{s}");
    assert!((num(&g["d"]) - 20.67).abs() < 0.01, "{g}");
    let approach: Vec<f64> = s["camera"]["approach"].as_array().unwrap().iter().map(num).collect();
    for (a, want) in approach.iter().zip([-0.05, 0.69, 0.72]) {
        assert!((a - want).abs() < 0.02, "{approach:?}");
    }
    assert_eq!(s["feasible"], true, "{s}");

    // The same depth in float metres, as a TIFF.
    let mm = image::open(&depth).unwrap().into_luma16();
    let (w, h) = mm.dimensions();
    let metres: Vec<f32> = mm.into_raw().into_iter().map(|v| f32::from(v) * 0.001).collect();
    let tiff_path = tmp.join("pcd0100d-metres.tiff");
    let mut file = std::fs::File::create(&tiff_path).unwrap();
    tiff::encoder::TiffEncoder::new(&mut file)
        .unwrap()
        .write_image::<tiff::encoder::colortype::Gray32Float>(w, h, &metres)
        .unwrap();
    drop(file);
    let from_tiff = run(&tiff_path, &[]);
    assert_eq!(from_tiff["grasps"], answer["grasps"]);

    // The overlay with every grasp failing opening_out_of_range, and without depth.
    let small = tmp.join("small-gripper.json");
    std::fs::write(&small, setup.replace("\"opening_max_m\": 0.12", "\"opening_max_m\": 0.02"))
        .unwrap();
    let drawn = tmp.join("predict-depth-overlay.png");
    let args = [
        "predict",
        image.to_str().unwrap(),
        "--top-k",
        "3",
        "--backend",
        "cpu",
        "--depth",
        depth.to_str().unwrap(),
        "--camera",
        small.to_str().unwrap(),
        "--overlay",
        drawn.to_str().unwrap(),
    ];
    let out = trigrasp(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let red = image::open(&drawn)
        .unwrap()
        .into_rgb8()
        .pixels()
        .filter(|p| **p == trigrasp::grasp::INFEASIBLE_COLOUR)
        .count();
    assert!(red > 200, "{red} pixels in the infeasible colour");
    let plain = tmp.join("predict-plain-overlay.png");
    let out = trigrasp(&[&args[..6], &["--overlay", plain.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let plain = image::open(&plain).unwrap().into_rgb8();
    assert!(!plain.pixels().any(|p| *p == trigrasp::grasp::INFEASIBLE_COLOUR));
}

/// `predict --roi auto-depth` sizes the region from the depth (Cornell's table: the crops'
/// 321-pixel window), `--scales auto` runs 1 and 0.67; without depth, or with bad values, the
/// command fails saying why.
#[test]
fn predict_roi_from_depth_and_auto_scales() {
    let raw = repo().join("../shared/data/cornell/raw");
    let camera = Path::new(env!("CARGO_TARGET_TMPDIR")).join("kinect-roi.json");
    std::fs::write(&camera, r#"{"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}}"#)
        .unwrap();
    let (image, depth) = (raw.join("pcd0100r.png"), raw.join("pcd0100d.png"));
    let image = image.to_str().unwrap();
    let depth_args = ["--depth", depth.to_str().unwrap(), "--camera", camera.to_str().unwrap()];
    let base = ["predict", image, "--json", "--backend", "cpu", "--min-confidence", "0"];
    let out =
        trigrasp(&[&base[..], &depth_args, &["--roi", "auto-depth", "--scales", "auto"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let answer: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let roi: Vec<u64> =
        answer["roi"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert!((315..=330).contains(&roi[2]) && roi[2] == roi[3], "{roi:?}");
    let grasps = answer["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty());
    assert!(grasps.iter().all(|g| [1.0, 0.67].contains(&(g["scale"].as_f64().unwrap() as f32))));
    // auto-depth without depth.
    let out = trigrasp(&[&base[..], &["--roi", "auto-depth"]].concat());
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--depth"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Bad scales and regions.
    for (flag, value, says) in [
        ("--scales", "automatic", "\"auto\""),
        ("--scales", "1,9", "[0.25, 4]"),
        ("--roi", "auto", "x,y,w,h"),
    ] {
        let out = trigrasp(&[&base[..], &[flag, value]].concat());
        assert!(!out.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
}

/// `eval --camera-distance` is for raw frames and takes 0.5 to 3; anything else is refused
/// before any image is run.
#[test]
fn eval_camera_distance_is_checked() {
    let eval = ["eval", "--split", "iw", "--backend", "cpu", "--limit", "1"];
    for (extra, says) in [
        (&["--set", "raw", "--camera-distance", "9"][..], "[0.5, 3]"),
        (&["--set", "crops", "--camera-distance", "1.5"][..], "--set raw"),
    ] {
        let out = trigrasp(&[&eval[..], extra].concat());
        assert!(!out.status.success(), "{extra:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{extra:?}: {err}");
    }
}

#[test]
fn devices_names_the_cpu_and_the_kernel_row_and_the_variable_narrows_it() {
    let run = |simd: Option<&str>| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_trigrasp"));
        command.current_dir(repo()).args(["devices", "--adapter", "software"]);
        match simd {
            Some(value) => command.env("TRIGRASP_SIMD", value),
            None => command.env_remove("TRIGRASP_SIMD"),
        };
        let out = command.output().expect("the binary runs");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    // The CPU line comes first, whether or not an adapter opens after it.
    let best = run(None);
    let cpu = best.lines().next().unwrap_or_default();
    assert!(cpu.starts_with("cpu: ") && cpu.contains(": kernels "), "{best}");
    let portable = run(Some("portable"));
    assert!(
        portable.lines().next().unwrap_or_default().contains("kernels portable ("),
        "{portable}"
    );
    let unknown = run(Some("avx1024"));
    assert!(unknown.contains("\"avx1024\" ignored"), "{unknown}");
}
