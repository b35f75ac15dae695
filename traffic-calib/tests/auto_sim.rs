//! SG-IPM on the traffic-sim scenes: the rendered camera background (road users absent) against
//! the scene's satellite image, truth from `Simulation::calibration()`. These views are oblique
//! (ground at 22°–30° below the horizon, 8–10 m high cameras) and have repetitive road
//! texture, where plain SIFT finds few matches.

use traffic_calib::auto::{AutoCalibError, AutoCalibOptions, CameraInput, auto_calibrate_detailed};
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
/// dashes over grass. Stage 1 finds too few consistent matches there (4 of 9 at the time of
/// writing, even with all 28 views at full resolution), so the right outcome is a clear refusal
/// — or, if matching improves, a G within the bars; never a wrong G accepted.
#[test]
fn motorway_is_calibrated_right_or_refused_by_a_gate() {
    let sim = Simulation::new(SceneConfig::motorway(), 7).unwrap();
    let options = AutoCalibOptions::builder()
        .distortion(sim.distortion())
        .metres_per_pixel(sim.metres_per_pixel())
        .build()
        .unwrap();
    match auto_calibrate_detailed(
        CameraInput::Background(sim.background_image()),
        sim.satellite_image(),
        &options,
    ) {
        Ok(r) => {
            let mut e = grid_errors(&sim.calibration(), &r.calibration.camera_to_satellite, 10);
            e.sort_by(f64::total_cmp);
            let (median, max) = (e[e.len() / 2], e[e.len() - 1]);
            println!("motorway: accepted, grid median {median:.3} px max {max:.3} px");
            assert!(
                median <= 1.0 && max <= 3.0,
                "accepted a wrong G: median {median:.2} max {max:.2}"
            );
        }
        Err(e) => {
            println!("motorway: refused: {e}");
            assert!(
                matches!(
                    e,
                    AutoCalibError::GateFailed { .. } | AutoCalibError::TooFewMatches { .. }
                ),
                "refused for a reason that is not a gate: {e}"
            );
        }
    }
}
