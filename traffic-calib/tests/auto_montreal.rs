//! The automatic calibration on a real camera: `shared/data/calib/montreal_c103`, a rainy
//! barrel-distorted action-camera view of an intersection against a summer Google satellite
//! image (0.086 m per pixel), scored in metres at its 8 hand-picked pairs (which their own
//! homography fits to 0.46 m median, 1.0 m max: the truth is no better than that).
//!
//! Measured (closing note of issue 16): neither SIFT nor XFeat finds a first `G` on its own here
//! (5 and 8 inliers), so the right outcome is a refusal that says which hint helps; from four
//! hand-picked pairs as a start the refinement keeps the start's accuracy (it does not improve
//! it on this pair), and the other four pairs, held back, measure it.

use std::sync::Arc;

use traffic_calib::Homography;
use traffic_calib::auto::{
    AutoCalibError, AutoCalibOptions, CameraInput, FeatureMethod, ManualPair, XFeat,
    auto_calibrate_detailed,
};
use traffic_testkit::{
    MONTREAL_METRES_PER_PX, MontrealPair, montreal_dir, montreal_distortion, montreal_errors_m,
    montreal_pairs,
};

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/xfeat.onnx"
);

fn images() -> (image::RgbImage, image::RgbImage) {
    let dir = montreal_dir();
    let camera = image::open(dir.join("original.jpg")).expect("camera frame");
    let satellite = image::open(dir.join("C103.JPG")).expect("satellite image");
    (camera.to_rgb8(), satellite.to_rgb8())
}

fn auto_features() -> FeatureMethod {
    FeatureMethod::Auto(Arc::new(
        XFeat::load(MODEL.as_ref(), None).expect("the shared XFeat model"),
    ))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n.is_multiple_of(2) {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    } else {
        v[n / 2]
    }
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

#[test]
fn automatic_calibration_is_right_or_refused_with_the_hint_that_helps() {
    let (camera, satellite) = images();
    let pairs = montreal_pairs().expect("pairs");
    let options = AutoCalibOptions::builder()
        .features(auto_features())
        .distortion(montreal_distortion())
        .metres_per_pixel(MONTREAL_METRES_PER_PX)
        .ipm_passes(4)
        .build()
        .expect("options");
    match auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options) {
        Ok(r) => {
            let e = montreal_errors_m(
                &r.calibration.camera_to_satellite,
                &pairs,
                &[0, 1, 2, 3, 4, 5, 6, 7],
            );
            println!("accepted: errors at the 8 pairs {e:.2?} m; {:?}", r.report);
            assert!(
                median(e.clone()) <= 1.0 && max(&e) <= 3.0,
                "accepted a wrong G: {e:.2?} m"
            );
        }
        Err(e) => {
            println!("refused: {e}");
            assert!(
                matches!(
                    e,
                    AutoCalibError::GateFailed { .. } | AutoCalibError::TooFewMatches { .. }
                ),
                "refused for a reason that is not a gate: {e}"
            );
            if let AutoCalibError::GateFailed { .. } = e {
                assert!(e.to_string().contains("--hint-points"), "{e}");
            }
        }
    }
}

/// Four of the hand-picked pairs as the start, the four others held back to score.
fn hinted(pairs: &[MontrealPair], hints: [usize; 4]) -> (Vec<ManualPair>, Vec<usize>, Homography) {
    let d = montreal_distortion();
    let held = (0..8).filter(|i| !hints.contains(i)).collect();
    let manual = hints
        .iter()
        .map(|&i| ManualPair {
            camera: pairs[i].raw,
            satellite: pairs[i].satellite,
        })
        .collect();
    let (c, s): (Vec<_>, Vec<_>) = hints
        .iter()
        .map(|&i| (d.undistort(pairs[i].raw), pairs[i].satellite))
        .unzip();
    let start = Homography::from_correspondences(&c, &s).expect("four pairs");
    (manual, held, start)
}

#[test]
fn hint_pairs_start_the_refinement_and_held_back_pairs_measure_it() {
    let (camera, satellite) = images();
    let pairs = montreal_pairs().expect("pairs");
    let features = auto_features();
    let mut accepted = 0;
    for hints in [[0, 3, 4, 7], [1, 2, 3, 5], [1, 3, 4, 5]] {
        let (manual, held, start) = hinted(&pairs, hints);
        let start_e = montreal_errors_m(&start, &pairs, &held);
        let options = AutoCalibOptions::builder()
            .features(features.clone())
            .distortion(montreal_distortion())
            .metres_per_pixel(MONTREAL_METRES_PER_PX)
            .hint_pairs(manual)
            .ipm_passes(4)
            .ipm_search_radius_px(8.0)
            .build()
            .expect("options");
        match auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options) {
            Ok(r) => {
                accepted += 1;
                let e = montreal_errors_m(&r.calibration.camera_to_satellite, &pairs, &held);
                println!(
                    "hints {hints:?}: held-back errors {start_e:.2?} -> {e:.2?} m ({} inliers, hints within {:.1} px)",
                    r.report.final_inliers, r.report.manual_max_error_px
                );
                assert!(r.report.seeded_by_manual_pairs);
                // The hints are a start, not truth: the result is checked against them...
                assert!(r.report.manual_max_error_px <= options.gates().max_manual_error_px);
                // ... and must not lose the start's accuracy where nobody clicked.
                assert!(
                    median(e.clone()) <= median(start_e.clone()) + 0.5
                        && max(&e) <= max(&start_e) + 1.0,
                    "hints {hints:?}: refinement made it worse: {start_e:.2?} -> {e:.2?} m"
                );
                assert!(median(e.clone()) <= 2.0, "hints {hints:?}: {e:.2?} m");
            }
            Err(e) => {
                println!("hints {hints:?}: refused: {e}");
                assert!(matches!(e, AutoCalibError::GateFailed { .. }), "{e}");
            }
        }
    }
    assert!(accepted >= 1, "every hinted calibration was refused");
}

#[test]
fn fewer_than_four_hint_pairs_are_refused_when_built() {
    let pairs = montreal_pairs().expect("pairs");
    let three: Vec<ManualPair> = pairs[..3]
        .iter()
        .map(|p| ManualPair {
            camera: p.raw,
            satellite: p.satellite,
        })
        .collect();
    let e = AutoCalibOptions::builder()
        .hint_pairs(three)
        .build()
        .unwrap_err();
    assert!(e.to_string().contains("at least 4"), "{e}");
}
