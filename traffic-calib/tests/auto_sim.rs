//! SG-IPM on the traffic-sim scenes: the rendered camera background (road users absent) against
//! the scene's satellite image, truth from `Simulation::calibration()`. These views are oblique
//! (ground at 22°–30° below the horizon, 8–10 m high cameras) and have repetitive road
//! texture, where plain SIFT finds few matches.

use traffic_calib::auto::{
    AutoCalibError, AutoCalibOptions, CameraInput, FeatureMethod, XFeat, auto_calibrate_detailed,
};
use traffic_sim::{SceneConfig, Simulation};
use traffic_testkit::grid_errors;

fn check_scene(name: &str, config: SceneConfig) {
    let sim = Simulation::new(config, 7).unwrap();
    let truth = sim.calibration();
    let options = AutoCalibOptions::builder()
        .distortion(sim.distortion())
        .metres_per_pixel(sim.metres_per_pixel())
        .build()
        .unwrap();
    let result = auto_calibrate_detailed(
        CameraInput::Background(sim.background_image()),
        sim.satellite_image(),
        &options,
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut errs = grid_errors(&truth, &result.calibration.camera_to_satellite, 10);
    assert!(errs.len() >= 30, "{name}: only {} grid points", errs.len());
    errs.sort_by(f64::total_cmp);
    let (median, max) = (errs[errs.len() / 2], errs[errs.len() - 1]);
    let r = &result.report;
    println!(
        "{name}: grid {} pts median {median:.3} px max {max:.3} px | kp cam {} sat {} | matches {} inliers {} ({:.0}%) fallback {} | ipm {} dense {} final {} spread {:.2} med.err {:.2}",
        errs.len(),
        r.camera_keypoints,
        r.satellite_keypoints,
        r.tentative_matches,
        r.inliers,
        100.0 * r.inlier_ratio,
        r.used_fallback,
        r.ipm_matches,
        r.dense_matches,
        r.final_inliers,
        r.spread,
        r.median_error_px
    );
    assert!(
        median <= 1.0,
        "{name}: median grid error {median:.3} px > 1 px"
    );
    assert!(max <= 3.0, "{name}: max grid error {max:.3} px > 3 px");
}

#[test]
fn urban_straight() {
    check_scene("urban_straight", SceneConfig::urban_straight());
}

#[test]
fn intersection() {
    check_scene("intersection", SceneConfig::intersection());
}

#[test]
fn curved_with_barrel_distortion() {
    check_scene("curved", SceneConfig::curved());
}

/// The motorway is the hardest view: hazy, a 14 m camera looking along six lanes of repetitive
/// dashes over grass. SIFT's views find too few consistent matches there (4 of 9), so SIFT alone
/// refuses it; the automatic choice falls back to XFeat's view synthesis, which calibrates it
/// (grid median 0.08–0.13 px over seeds 7 and 23 when measured).
#[test]
fn motorway_is_refused_by_sift_and_calibrated_by_the_xfeat_fallback() {
    let sim = Simulation::new(SceneConfig::motorway(), 7).unwrap();
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/models/xfeat.onnx"
    );
    let xfeat =
        std::sync::Arc::new(XFeat::load(model.as_ref(), None).expect("the shared XFeat model"));
    let options = |features: FeatureMethod| {
        AutoCalibOptions::builder()
            .features(features)
            .distortion(sim.distortion())
            .metres_per_pixel(sim.metres_per_pixel())
            .build()
            .unwrap()
    };
    let run = |o: &AutoCalibOptions| {
        auto_calibrate_detailed(
            CameraInput::Background(sim.background_image()),
            sim.satellite_image(),
            o,
        )
    };
    match run(&options(FeatureMethod::Sift)) {
        Ok(r) => {
            // If SIFT ever calibrates it, it must be right.
            let mut e = grid_errors(&sim.calibration(), &r.calibration.camera_to_satellite, 10);
            e.sort_by(f64::total_cmp);
            assert!(
                e[e.len() / 2] <= 1.0 && e[e.len() - 1] <= 3.0,
                "SIFT accepted a wrong G"
            );
        }
        Err(e) => {
            println!("motorway, SIFT: refused: {e}");
            assert!(
                matches!(
                    e,
                    AutoCalibError::GateFailed { .. } | AutoCalibError::TooFewMatches { .. }
                ),
                "refused for a reason that is not a gate: {e}"
            );
        }
    }
    let r =
        run(&options(FeatureMethod::Auto(xfeat))).unwrap_or_else(|e| panic!("motorway, auto: {e}"));
    let mut e = grid_errors(&sim.calibration(), &r.calibration.camera_to_satellite, 10);
    e.sort_by(f64::total_cmp);
    let (median, max) = (e[e.len() / 2], e[e.len() - 1]);
    println!(
        "motorway, auto: grid median {median:.3} px max {max:.3} px, fallback {} ({} inliers)",
        r.report.used_fallback, r.report.final_inliers
    );
    assert!(
        r.report.used_fallback,
        "the SIFT views were expected to find too little"
    );
    assert!(
        median <= 1.0 && max <= 3.0,
        "median {median:.2} max {max:.2}"
    );
}
