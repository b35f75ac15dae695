//! The automatic calibration on a real camera: `shared/data/calib/montreal_c103` (a rainy
//! action-camera view of an intersection against a summer Google satellite image), scored in
//! metres on its 8 hand-picked pairs. Runs SIFT and XFeat, automatic and from hint pairs (every
//! 4-of-8 subset as the hint, scored on the 4 held back), and prints the spread.
//!
//! ```text
//! cargo run --release -p traffic-calib --example montreal_c103 [-- quick]
//! ```

use std::sync::Arc;
use std::time::Instant;

use traffic_calib::auto::{
    AutoCalibOptions, CameraInput, FeatureMethod, ManualPair, XFeat, auto_calibrate_detailed,
};
use traffic_calib::{Point2, RadialDistortion};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/montreal_c103"
);
const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/xfeat.onnx"
);
/// Metres per C103 pixel (PROVENANCE.md).
const MPP: f64 = 0.086206;

/// The upstream lens (x_raw = x_ideal (1 + k r_ideal²), normalised by K) as this crate's model
/// (ideal = c + (raw − c)(1 + k1 r² + k2 r⁴), r = |raw − c| / f): a linear least-squares fit.
fn distortion() -> RadialDistortion {
    let (fx, fy, cx, cy, k): (f64, f64, f64, f64, f64) =
        (1005.976, 1018.470, 903.086, 534.825, -0.14);
    let f: f64 = (fx * fy).sqrt();
    let (mut ata, mut atb) = (
        nalgebra::Matrix2::<f64>::zeros(),
        nalgebra::Vector2::zeros(),
    );
    for i in 0..=40 {
        for j in 0..=24 {
            let (u, v) = (f64::from(i) * 48.0, f64::from(j) * 45.0);
            // The ideal point of pixel (u, v) and its raw pixel.
            let (xi, yi) = ((u - cx) / fx, (v - cy) / fy);
            let s = 1.0 + k * (xi * xi + yi * yi);
            let (rx, ry) = (xi * s * fx, yi * s * fy);
            let r2 = (rx * rx + ry * ry) / (f * f);
            for (raw, ideal) in [(rx, u - cx), (ry, v - cy)] {
                let a = nalgebra::Vector2::new(raw * r2, raw * r2 * r2);
                ata += a * a.transpose();
                atb += a * (ideal - raw);
            }
        }
    }
    let Some(inv) = ata.try_inverse() else {
        unreachable!("the grid spans the image")
    };
    let kk = inv * atb;
    RadialDistortion {
        centre: [cx, cy],
        k1: kk[0],
        k2: kk[1],
        diagonal: f,
    }
}

struct Pair {
    raw: Point2<f64>,
    satellite: Point2<f64>,
}

fn pairs() -> Vec<Pair> {
    let text = std::fs::read_to_string(format!("{DIR}/correspondences_pixels.csv"))
        .expect("montreal_c103 pairs");
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
            Pair {
                raw: Point2::new(v[9], v[10]),
                satellite: Point2::new(v[3], v[4]),
            }
        })
        .collect()
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let hints_only = std::env::args().any(|a| a == "hints");
    let camera = image::open(format!("{DIR}/original.jpg"))
        .expect("camera frame")
        .to_rgb8();
    let satellite = image::open(format!("{DIR}/C103.JPG"))
        .expect("satellite")
        .to_rgb8();
    let pairs = pairs();
    let d = distortion();
    println!("lens as k1 {:.4} k2 {:.4} (f-normalised)", d.k1, d.k2);
    let xfeat = Arc::new(XFeat::load(MODEL.as_ref(), None).expect("XFeat model"));
    let methods = [
        ("sift", FeatureMethod::Sift),
        ("xfeat", FeatureMethod::XFeat(xfeat)),
    ];
    let score = |g: &traffic_calib::Homography, idx: &[usize]| -> (f64, f64) {
        let mut e: Vec<f64> = idx
            .iter()
            .map(|&i| {
                let p = &pairs[i];
                g.apply(d.undistort(p.raw))
                    .map(|s| (s - p.satellite).norm() * MPP)
                    .unwrap_or(f64::INFINITY)
            })
            .collect();
        e.sort_by(f64::total_cmp);
        let med = if e.len().is_multiple_of(2) {
            0.5 * (e[e.len() / 2 - 1] + e[e.len() / 2])
        } else {
            e[e.len() / 2]
        };
        (med, e[e.len() - 1])
    };
    let all: Vec<usize> = (0..8).collect();
    for (name, method) in methods.iter().filter(|_| !hints_only) {
        let options = AutoCalibOptions::builder()
            .features(method.clone())
            .distortion(d)
            .metres_per_pixel(MPP)
            .ipm_passes(4)
            .build()
            .expect("options");
        let t = Instant::now();
        match auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options) {
            Ok(r) => {
                let (m, x) = score(&r.calibration.camera_to_satellite, &all);
                println!(
                    "{name} automatic: ACCEPTED median {m:.2} m max {x:.2} m ({:.1} s) {:?}",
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
    // Hints: every 4-of-8 subset (quick: 8 of them), scored on the 4 held back.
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
        let radius: f64 = std::env::var("RADIUS")
            .ok()
            .and_then(|r| r.parse().ok())
            .unwrap_or(12.0);
        for (label, dense, passes) in [("ipm", 0u32, 4usize), ("ipm+dense", 6, 4)] {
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
                let start = {
                    let (c, sat): (Vec<_>, Vec<_>) = s
                        .iter()
                        .map(|&i| (d.undistort(pairs[i].raw), pairs[i].satellite))
                        .unzip();
                    traffic_calib::Homography::from_correspondences(&c, &sat).expect("4 pairs")
                };
                let options = AutoCalibOptions::builder()
                    .features(method.clone())
                    .distortion(d)
                    .metres_per_pixel(MPP)
                    .hint_pairs(hints)
                    .ipm_passes(passes)
                    .dense_step_px(dense)
                    .ipm_search_radius_px(radius)
                    .build()
                    .expect("options");
                let start_score = score(&start, &held);
                let result =
                    auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options);
                let got = result
                    .as_ref()
                    .map(|r| score(&r.calibration.camera_to_satellite, &held));
                match &result {
                    Err(e) => println!("  hints {s:?}: refused: {e}"),
                    Ok(r) => println!(
                        "  hints {s:?}: held-out {:.2?} -> {:.2?} m; {} ipm, {} dense, {} inliers, median {:.2} px",
                        start_score,
                        got.as_ref().ok(),
                        r.report.ipm_matches,
                        r.report.dense_matches,
                        r.report.final_inliers,
                        r.report.median_error_px
                    ),
                }
                rows.push((start_score, got.ok()));
            }
            let n = rows.len();
            let accepted: Vec<_> = rows.iter().filter_map(|r| r.1.map(|g| (r.0, g))).collect();
            let med = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                if v.is_empty() {
                    f64::NAN
                } else {
                    v[v.len() / 2]
                }
            };
            let p90 = |mut v: Vec<f64>| {
                v.sort_by(f64::total_cmp);
                if v.is_empty() {
                    f64::NAN
                } else {
                    v[(v.len() * 9 / 10).min(v.len() - 1)]
                }
            };
            println!(
                "{name} hints {label}: {}/{n} accepted ({:.1} s each); held-out median error: start {:.2} m -> {:.2} m (p90 {:.2} -> {:.2}); held-out max: start {:.2} -> {:.2} m (p90 {:.2} -> {:.2}); improved max in {}/{}",
                accepted.len(),
                t.elapsed().as_secs_f64() / n as f64,
                med(accepted.iter().map(|a| a.0.0).collect()),
                med(accepted.iter().map(|a| a.1.0).collect()),
                p90(accepted.iter().map(|a| a.0.0).collect()),
                p90(accepted.iter().map(|a| a.1.0).collect()),
                med(accepted.iter().map(|a| a.0.1).collect()),
                med(accepted.iter().map(|a| a.1.1).collect()),
                p90(accepted.iter().map(|a| a.0.1).collect()),
                p90(accepted.iter().map(|a| a.1.1).collect()),
                accepted.iter().filter(|a| a.1.1 < a.0.1).count(),
                accepted.len()
            );
        }
    }
}
