//! SIFT against XFeat in the automatic calibration, side by side on the same inputs: the
//! traffic-sim scenes over several seeds (grid error against the exact truth, satellite px) and
//! the real ben8t_square pair (error at its 7 hand-picked pairs). Prints one line per run and
//! the wall time, for choosing the default by measurement.
//!
//! ```text
//! cargo run --release -p traffic-calib --example features_compare [-- SEED ...]
//! ```
//! `METHOD=sift|xfeat|auto` runs one method only, `FULLHD=1` renders the cameras at
//! 1920×1080, `PASSES=n` sets the IPM passes (8, as `calibrate`). `HINT=camera`: `auto` alone, with the camera-position hint (`calibrate --camera-at
//! --facing`, 120 m) taken from the truth: the camera's spot and the heading from the image's
//! bottom centre to its centre on the ground, both rounded.

use std::sync::Arc;
use std::time::Instant;

use traffic_calib::auto::{
    AutoCalibOptions, CameraInput, FeatureMethod, XFeat, auto_calibrate_detailed,
};
use traffic_sim::{SceneConfig, Simulation};
use traffic_testkit::grid_errors;

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/xfeat.onnx"
);

fn main() {
    let only: Option<String> = std::env::var("SCENE").ok();
    let seeds: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let seeds = if seeds.is_empty() {
        vec![7, 11, 23]
    } else {
        seeds
    };
    let xfeat = Arc::new(XFeat::load(MODEL.as_ref(), None).expect("XFeat model"));
    let methods = [
        ("sift", FeatureMethod::Sift),
        ("xfeat", FeatureMethod::XFeat(xfeat.clone())),
        ("auto", FeatureMethod::Auto(xfeat)),
    ];
    let scenes = [
        ("urban_straight", SceneConfig::urban_straight()),
        ("intersection", SceneConfig::intersection()),
        ("curved", SceneConfig::curved()),
        ("motorway", SceneConfig::motorway()),
    ];
    for (scene, config) in scenes
        .iter()
        .filter(|s| only.as_deref().is_none_or(|o| o == s.0))
    {
        for &seed in &seeds {
            let mut config = config.clone();
            if std::env::var("FULLHD").is_ok() {
                config.camera.image_size = [1920, 1080];
            }
            let sim = Simulation::new(config, seed).expect("scene");
            let hint = std::env::var("HINT").is_ok_and(|h| h == "camera");
            for (name, method) in methods
                .iter()
                .filter(|m| !hint || m.0 == "auto")
                .filter(|m| std::env::var("METHOD").map_or(true, |x| x == m.0))
            {
                {
                    let passes = std::env::var("PASSES")
                        .ok()
                        .and_then(|v| v.parse().ok())
                        .unwrap_or(8);
                    let mut builder = AutoCalibOptions::builder()
                        .features(method.clone())
                        .distortion(sim.distortion())
                        .metres_per_pixel(sim.metres_per_pixel())
                        .ipm_passes(passes);
                    if hint {
                        builder = builder.satellite_roi(camera_hint(&sim).expect("hint"));
                    }
                    let options = builder.build().expect("options");
                    let t = Instant::now();
                    let r = auto_calibrate_detailed(
                        CameraInput::Background(sim.background_image()),
                        sim.satellite_image(),
                        &options,
                    );
                    let secs = t.elapsed().as_secs_f64();
                    match r {
                        Ok(r) => {
                            let mut e = grid_errors(
                                &sim.calibration(),
                                &r.calibration.camera_to_satellite,
                                10,
                            );
                            e.sort_by(f64::total_cmp);
                            println!(
                                "{scene} seed {seed} {name} passes {passes}: grid median {:.3} px max {:.3} px, {} inliers ({secs:.1} s)",
                                e[e.len() / 2],
                                e[e.len() - 1],
                                r.report.final_inliers
                            );
                        }
                        Err(e) => println!(
                            "{scene} seed {seed} {name} passes {passes}: refused ({secs:.1} s): {e}"
                        ),
                    }
                }
            }
        }
    }
}

/// The camera-position hint a user would give for `sim`, as the satellite ROI it becomes.
fn camera_hint(sim: &Simulation) -> Option<traffic_calib::auto::Rect> {
    let iota = sim.metres_per_pixel();
    let [x, y] = sim.config().camera.position_m.map(|m| (m / iota).round());
    let truth = sim.calibration();
    let [w, h] = sim.camera_size().map(f64::from);
    let near = truth
        .camera_px_to_satellite_px(traffic_calib::Point2::new(w / 2.0, 0.97 * h))
        .ok()?;
    let far = truth
        .camera_px_to_satellite_px(traffic_calib::Point2::new(w / 2.0, 0.55 * h))
        .ok()?;
    let facing = (far.x - near.x).atan2(near.y - far.y).to_degrees().round();
    let s = sim.satellite_image();
    traffic_calib::auto::Rect::ground_ahead(
        traffic_calib::Point2::new(x, y),
        Some(facing),
        120.0 / iota,
        [s.width(), s.height()],
    )
}
