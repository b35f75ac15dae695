//! SG-IPM on a real pair: a ground-level photo of a square and a satellite image of it
//! (`shared/data/calib/ben8t_square`, 7 hand-picked pairs with 10–45 px click error; their own
//! homography misses them by 4–103 px: a panorama is no pinhole view). The thresholds are the
//! library defaults, not tuned to this image: the tests check that the gates either accept a
//! result that agrees with the hand-picked pairs, or refuse with a message that names the gate
//! and the numbers, and that what they refuse is indeed wrong at the hand-picked pairs (the
//! ground is seen almost edge-on from 2–3 m: the automatic G misses them by 71–486 px).

use image::imageops::FilterType;
use traffic_calib::Point2;
use traffic_calib::auto::{
    AutoCalibError, AutoCalibOptions, CameraInput, ManualPair, QualityGates,
    auto_calibrate_detailed,
};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/ben8t_square"
);
/// The street view is 2818×1074; a third of it keeps the debug-build test short.
const SCALE: f64 = 0.35;

fn pairs() -> Vec<ManualPair> {
    let text = std::fs::read_to_string(format!("{DIR}/points.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let street = v["street_view_points"].as_array().unwrap();
    let sat = v["satellite_points"].as_array().unwrap();
    street
        .iter()
        .zip(sat)
        .map(|(a, b)| ManualPair {
            camera: Point2::new(
                a[0].as_f64().unwrap() * SCALE,
                a[1].as_f64().unwrap() * SCALE,
            ),
            satellite: Point2::new(b[0].as_f64().unwrap(), b[1].as_f64().unwrap()),
        })
        .collect()
}

fn images() -> (image::RgbImage, image::RgbImage) {
    let street = image::open(format!("{DIR}/street_view.png"))
        .unwrap()
        .to_rgb8();
    let (w, h) = street.dimensions();
    let street = image::imageops::resize(
        &street,
        (f64::from(w) * SCALE) as u32,
        (f64::from(h) * SCALE) as u32,
        FilterType::Triangle,
    );
    let sat = image::open(format!("{DIR}/satellite.png"))
        .unwrap()
        .to_rgb8();
    (street, sat)
}

fn judge(label: &str, options: &AutoCalibOptions) {
    let (street, sat) = images();
    let pairs = pairs();
    match auto_calibrate_detailed(CameraInput::Background(&street), &sat, options) {
        Ok(r) => {
            let g = &r.calibration.camera_to_satellite;
            let mut res: Vec<f64> = pairs
                .iter()
                .map(|p| g.transfer_error(p.camera, p.satellite))
                .collect();
            println!(
                "{label}: accepted {:?}; residuals at the 7 pairs (px): {res:.1?}",
                r.report
            );
            res.sort_by(f64::total_cmp);
            // Accepting is only right if G agrees with the hand-picked pairs within their own
            // click error (10–45 px).
            assert!(
                res[3] <= 45.0,
                "{label}: accepted a G that misses the hand-picked pairs: {res:.1?}"
            );
        }
        Err(e) => {
            println!("{label}: refused: {e}");
            match &e {
                AutoCalibError::GateFailed {
                    gate,
                    measured,
                    required,
                    detail,
                } => {
                    assert!(e.to_string().contains(gate.name()));
                    assert!(measured.is_finite() && required.is_finite(), "{detail}");
                }
                AutoCalibError::TooFewMatches { found, min } => assert!(found < min),
                other => panic!("{label}: refused for a reason that is not a gate: {other}"),
            }
        }
    }
}

/// ι of the satellite image, estimated by hand from its zebra crossing (1 m stripe period ≈ 13 px)
/// and parking bays (≈ 2.4 m ≈ 35 px): about 0.07 m per pixel (±15 %). Only used to express
/// residuals in metres.
const METRES_PER_PX_ESTIMATE: f64 = 0.07;

/// With the gates switched off, what does the automatic method find? Its G against the 7
/// hand-picked pairs (independent truth) shows whether refusing it is right.
#[test]
fn the_refused_result_is_indeed_wrong_at_the_hand_picked_pairs() {
    let (street, sat) = images();
    let open = QualityGates {
        min_inliers: 4,
        min_inlier_ratio: 0.0,
        min_spread: 0.0,
        max_median_error_px: f64::INFINITY,
        max_manual_error_px: f64::INFINITY,
    };
    let options = AutoCalibOptions::builder().gates(open).build().unwrap();
    let r = match auto_calibrate_detailed(CameraInput::Background(&street), &sat, &options) {
        Ok(r) => r,
        // Nothing to judge: a G that cannot even be formed is refused all the more.
        Err(e) => {
            println!("no G at all without gates: {e}");
            return;
        }
    };
    let g = &r.calibration.camera_to_satellite;
    let mut res: Vec<f64> = pairs()
        .iter()
        .map(|p| g.transfer_error(p.camera, p.satellite))
        .collect();
    println!(
        "ungated: {:?}\n  residuals at the 7 pairs: {res:.0?} px = {:.1?} m",
        r.report,
        res.iter()
            .map(|e| e * METRES_PER_PX_ESTIMATE)
            .collect::<Vec<_>>()
    );
    res.sort_by(f64::total_cmp);
    // The hand-picked pairs' own homography fits them within 10–45 px; a G that misses the
    // median pair by far more than that is wrong, and the default gates must refuse it.
    assert!(
        res[3] > 100.0,
        "the ungated G agrees with the hand-picked pairs ({res:.0?}): should the gates accept it?"
    );
    // The same, seeded by the hand-picked pairs (what the IPM refinement makes of them).
    let seeded = AutoCalibOptions::builder()
        .gates(open)
        .manual_pairs(pairs(), 60.0)
        .build()
        .unwrap();
    if let Ok(r) = auto_calibrate_detailed(CameraInput::Background(&street), &sat, &seeded) {
        let g = &r.calibration.camera_to_satellite;
        let res: Vec<f64> = pairs()
            .iter()
            .map(|p| g.transfer_error(p.camera, p.satellite))
            .collect();
        let own = traffic_calib::Homography::from_correspondences(
            &pairs().iter().map(|p| p.camera).collect::<Vec<_>>(),
            &pairs().iter().map(|p| p.satellite).collect::<Vec<_>>(),
        )
        .unwrap();
        let own_res: Vec<f64> = pairs()
            .iter()
            .map(|p| own.transfer_error(p.camera, p.satellite))
            .collect();
        println!(
            "ungated, seeded: {:?}\n  residuals at the 7 pairs: {res:.0?} px (their own fit: {own_res:.0?} px)",
            r.report
        );
        // The refinement latches onto a small patch (it has to: the ground is seen almost
        // edge-on) and misses some hand-picked pair by far more than their own fit does, so
        // the default manual-pairs gate (30 px) would refuse it even with enough inliers.
        let worst = res.iter().copied().fold(0.0, f64::max);
        let own_worst = own_res.iter().copied().fold(0.0, f64::max);
        assert!(
            worst > 2.0 * own_worst && worst > QualityGates::default().max_manual_error_px,
            "seeded refinement {res:.0?} vs the pairs' own fit {own_res:.0?}"
        );
    }
}

#[test]
fn automatic_only_is_accepted_if_right_or_refused_clearly() {
    judge("automatic", &AutoCalibOptions::builder().build().unwrap());
}

#[test]
fn with_the_hand_picked_pairs_as_seed_and_validation() {
    let options = AutoCalibOptions::builder()
        .manual_pairs(pairs(), 60.0)
        .build()
        .unwrap();
    judge("seeded", &options);
}
