//! The automatic calibration on a real camera: `shared/data/calib/montreal_c103` (a rainy
//! action-camera view of an intersection against a summer Google satellite image), scored in
//! metres on its 8 hand-picked pairs. Runs SIFT and XFeat, automatic and from hint pairs (every
//! 4-of-8 subset as the hint, scored on the 4 held back), and prints the spread.
//!
//! ```text
//! cargo run --release -p traffic-calib --example montreal_c103 [-- quick] [-- hints]
//! ```
//! `RADIUS=r` sets the first IPM search radius (satellite px, default 12). `CAMERA_AT=x,y`
//! (satellite px), `FACING=deg` and `RANGE=m` (default 150) give the automatic runs the
//! camera-position hint (`calibrate --camera-at --facing --view-range`); with `-- pose`, each
//! pinhole pose at that spot and heading (a grid of focal length, height and tilt) is tried as
//! the start instead (an experiment, scored on all 8 pairs).

use std::sync::Arc;
use std::time::Instant;

use traffic_calib::auto::{
    AutoCalibOptions, CameraInput, FeatureMethod, ManualPair, XFeat, auto_calibrate_detailed,
};
use traffic_testkit::{
    MONTREAL_METRES_PER_PX, montreal_dir, montreal_distortion, montreal_errors_m, montreal_pairs,
};

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/xfeat.onnx"
);

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 0 => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        n => v[n / 2],
    }
}

fn p90(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[(v.len() * 9 / 10).min(v.len() - 1)]
    }
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let hints_only = std::env::args().any(|a| a == "hints");
    let radius: f64 = std::env::var("RADIUS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(12.0);
    let dir = montreal_dir();
    let camera = image::open(dir.join("original.jpg"))
        .expect("camera frame")
        .to_rgb8();
    let satellite = image::open(dir.join("C103.JPG"))
        .expect("satellite")
        .to_rgb8();
    let pairs = montreal_pairs().expect("pairs");
    let d = montreal_distortion();
    println!("lens as k1 {:.4} k2 {:.4} (f-normalised)", d.k1, d.k2);
    let xfeat = Arc::new(XFeat::load(MODEL.as_ref(), None).expect("XFeat model"));
    let methods = [
        ("sift", FeatureMethod::Sift),
        ("xfeat", FeatureMethod::XFeat(xfeat)),
    ];
    let all: Vec<usize> = (0..8).collect();
    let camera_at = std::env::var("CAMERA_AT").ok().and_then(|v| {
        let xy: Vec<f64> = v.split(',').filter_map(|t| t.trim().parse().ok()).collect();
        (xy.len() == 2).then(|| traffic_calib::Point2::new(xy[0], xy[1]))
    });
    let facing: Option<f64> = std::env::var("FACING").ok().and_then(|v| v.parse().ok());
    let range_m: f64 = std::env::var("RANGE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(150.0);
    let roi = camera_at.and_then(|at| {
        traffic_calib::auto::Rect::ground_ahead(
            at,
            facing,
            range_m / MONTREAL_METRES_PER_PX,
            [satellite.width(), satellite.height()],
        )
    });
    if let Some(r) = roi {
        println!("camera-position hint: satellite ROI {r:?}");
    }
    if let (Some(at), Some(facing)) = (camera_at, facing)
        && std::env::args().any(|a| a == "pose")
    {
        pose_starts(&camera, &satellite, &pairs, &methods, at, facing);
        return;
    }
    for (name, method) in methods.iter().filter(|_| !hints_only) {
        let mut builder = AutoCalibOptions::builder()
            .features(method.clone())
            .distortion(d)
            .metres_per_pixel(MONTREAL_METRES_PER_PX)
            .ipm_passes(4);
        if let Some(r) = roi {
            builder = builder.satellite_roi(r);
        }
        let options = builder.build().expect("options");
        let t = Instant::now();
        match auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options) {
            Ok(r) => {
                let e = montreal_errors_m(&r.calibration.camera_to_satellite, &pairs, &all);
                println!(
                    "{name} automatic: ACCEPTED median {:.2} m max {:.2} m ({:.1} s) {:?}",
                    median(e.clone()),
                    max(&e),
                    t.elapsed().as_secs_f64(),
                    r.report
                );
            }
            Err(e) => println!(
                "{name} automatic: refused ({:.1} s): {e}",
                t.elapsed().as_secs_f64()
            ),
        }
    }
    if roi.is_some() {
        return;
    }
    let mut subsets = Vec::new();
    for a in 0..8 {
        for b in a + 1..8 {
            for c in b + 1..8 {
                for e in c + 1..8 {
                    subsets.push([a, b, c, e]);
                }
            }
        }
    }
    if quick {
        subsets = subsets.into_iter().step_by(9).collect();
    }
    for (name, method) in &methods {
        for (label, dense) in [("ipm", 0u32), ("ipm+dense", 6)] {
            let mut rows = Vec::new();
            let t = Instant::now();
            for s in &subsets {
                let held: Vec<usize> = all.iter().copied().filter(|i| !s.contains(i)).collect();
                let hints: Vec<ManualPair> = s
                    .iter()
                    .map(|&i| ManualPair {
                        camera: pairs[i].raw,
                        satellite: pairs[i].satellite,
                    })
                    .collect();
                let (c, sat): (Vec<_>, Vec<_>) = s
                    .iter()
                    .map(|&i| (d.undistort(pairs[i].raw), pairs[i].satellite))
                    .unzip();
                let start =
                    traffic_calib::Homography::from_correspondences(&c, &sat).expect("4 pairs");
                let start_e = montreal_errors_m(&start, &pairs, &held);
                let options = AutoCalibOptions::builder()
                    .features(method.clone())
                    .distortion(d)
                    .metres_per_pixel(MONTREAL_METRES_PER_PX)
                    .hint_pairs(hints)
                    .ipm_passes(4)
                    .dense_step_px(dense)
                    .ipm_search_radius_px(radius)
                    .build()
                    .expect("options");
                match auto_calibrate_detailed(
                    CameraInput::Background(&camera),
                    &satellite,
                    &options,
                ) {
                    Err(e) => println!("  hints {s:?}: refused: {e}"),
                    Ok(r) => {
                        let e =
                            montreal_errors_m(&r.calibration.camera_to_satellite, &pairs, &held);
                        println!(
                            "  hints {s:?}: held-out median/max {:.2}/{:.2} -> {:.2}/{:.2} m; {} ipm, {} dense, {} inliers, median {:.2} px",
                            median(start_e.clone()),
                            max(&start_e),
                            median(e.clone()),
                            max(&e),
                            r.report.ipm_matches,
                            r.report.dense_matches,
                            r.report.final_inliers,
                            r.report.median_error_px
                        );
                        rows.push((
                            median(start_e.clone()),
                            max(&start_e),
                            median(e.clone()),
                            max(&e),
                        ));
                    }
                }
            }
            let n = subsets.len();
            println!(
                "{name} hints {label}: {}/{n} accepted ({:.1} s each); held-out median: start {:.2} -> {:.2} m (p90 {:.2} -> {:.2}); held-out max: start {:.2} -> {:.2} m (p90 {:.2} -> {:.2}); max improved in {}/{}",
                rows.len(),
                t.elapsed().as_secs_f64() / n as f64,
                median(rows.iter().map(|r| r.0).collect()),
                median(rows.iter().map(|r| r.2).collect()),
                p90(rows.iter().map(|r| r.0).collect()),
                p90(rows.iter().map(|r| r.2).collect()),
                median(rows.iter().map(|r| r.1).collect()),
                median(rows.iter().map(|r| r.3).collect()),
                p90(rows.iter().map(|r| r.1).collect()),
                p90(rows.iter().map(|r| r.3).collect()),
                rows.iter().filter(|r| r.3 < r.1).count(),
                rows.len()
            );
        }
    }
}

/// Satellite pixel → undistorted camera pixel of a pinhole camera standing at `at` (satellite
/// px), `height_m` up, looking `facing_deg` clockwise from the image's up, `tilt_deg` down.
fn pose_g(
    at: traffic_calib::Point2<f64>,
    facing_deg: f64,
    height_m: f64,
    tilt_deg: f64,
    focal_px: f64,
    size: [u32; 2],
) -> Option<traffic_calib::Homography> {
    use nalgebra::{Matrix3, Vector3};
    let iota = MONTREAL_METRES_PER_PX;
    let (t, a) = (tilt_deg.to_radians(), facing_deg.to_radians());
    let d = Vector3::new(a.sin(), -a.cos(), 0.0);
    let right = Vector3::new(a.cos(), a.sin(), 0.0);
    let up = Vector3::new(0.0, 0.0, 1.0);
    let z = d * t.cos() - up * t.sin();
    let x = right;
    let y = x.cross(&z);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let c = Vector3::new(at.x * iota, at.y * iota, height_m);
    let k = Matrix3::new(
        focal_px,
        0.0,
        f64::from(size[0]) / 2.0,
        0.0,
        focal_px,
        f64::from(size[1]) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    let m = Matrix3::from_columns(&[r.column(0) * iota, r.column(1) * iota, -(r * c)]);
    let ground_to_camera = traffic_calib::Homography::from_matrix(k * m).ok()?;
    Some(ground_to_camera.inverse())
}

/// Every pose of the grid as the start (as four virtual hint pairs), the one with the most
/// inliers kept; all scored on the 8 pairs.
fn pose_starts(
    camera: &image::RgbImage,
    satellite: &image::RgbImage,
    pairs: &[traffic_testkit::MontrealPair],
    methods: &[(&str, FeatureMethod)],
    at: traffic_calib::Point2<f64>,
    facing: f64,
) {
    let d = montreal_distortion();
    let all: Vec<usize> = (0..8).collect();
    let size = [camera.width(), camera.height()];
    let (w, h) = (f64::from(size[0]), f64::from(size[1]));
    let anchors = [(0.3, 0.6), (0.7, 0.6), (0.15, 0.9), (0.85, 0.9)];
    for (name, method) in methods {
        let t = Instant::now();
        let mut best: Option<(usize, Vec<f64>, String)> = None;
        for focal in [0.6 * w, 0.9 * w, 1.3 * w] {
            for height in [5.0, 8.0, 12.0] {
                for tilt in [15.0, 25.0, 40.0] {
                    let Some(g) = pose_g(at, facing, height, tilt, focal, size) else {
                        continue;
                    };
                    let start_e = montreal_errors_m(&g, pairs, &all);
                    let hints: Option<Vec<ManualPair>> = anchors
                        .iter()
                        .map(|&(u, v)| {
                            let raw = traffic_calib::Point2::new(u * w, v * h);
                            g.apply(d.undistort(raw)).ok().map(|satellite| ManualPair {
                                camera: raw,
                                satellite,
                            })
                        })
                        .collect();
                    let Some(hints) = hints else { continue };
                    // The virtual pairs are the pose's guess, not clicks: no manual-pairs gate.
                    let mut gates = *AutoCalibOptions::builder()
                        .build()
                        .expect("defaults")
                        .gates();
                    gates.max_manual_error_px = 1e9;
                    let options = AutoCalibOptions::builder()
                        .features(method.clone())
                        .distortion(d)
                        .metres_per_pixel(MONTREAL_METRES_PER_PX)
                        .hint_pairs(hints)
                        .gates(gates)
                        .ipm_passes(4)
                        .build()
                        .expect("options");
                    let label = format!("f {focal:.0} h {height} tilt {tilt}");
                    match auto_calibrate_detailed(
                        CameraInput::Background(camera),
                        satellite,
                        &options,
                    ) {
                        Ok(r) => {
                            let e =
                                montreal_errors_m(&r.calibration.camera_to_satellite, pairs, &all);
                            let n = r.report.final_inliers;
                            println!(
                                "  {name} {label}: start median {:.1} m -> ACCEPTED {n} inliers, median {:.2} m max {:.2} m",
                                median(start_e.clone()),
                                median(e.clone()),
                                max(&e)
                            );
                            if best.as_ref().is_none_or(|(b, _, _)| n > *b) {
                                best = Some((n, e, label));
                            }
                        }
                        Err(e) => println!(
                            "  {name} {label}: start median {:.1} m -> refused: {}",
                            median(start_e),
                            e.to_string().chars().take(90).collect::<String>()
                        ),
                    }
                }
            }
        }
        match best {
            Some((n, e, label)) => println!(
                "{name} pose starts: best by inliers {label} ({n}): median {:.2} m max {:.2} m ({:.0} s)",
                median(e.clone()),
                max(&e),
                t.elapsed().as_secs_f64()
            ),
            None => println!(
                "{name} pose starts: none accepted ({:.0} s)",
                t.elapsed().as_secs_f64()
            ),
        }
    }
}
