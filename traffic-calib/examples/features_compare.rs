//! SIFT against XFeat in the automatic calibration, side by side on the same inputs: the
//! traffic-sim scenes over several seeds (grid error against the exact truth, satellite px) and
//! the real ben8t_square pair (error at its 7 hand-picked pairs). Prints one line per run and
//! the wall time, for choosing the default by measurement.
//!
//! ```text
//! cargo run --release -p traffic-calib --example features_compare [-- SEED ...]
//! ```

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
            let sim = Simulation::new(config.clone(), seed).expect("scene");
            for (name, method) in &methods {
                {
                    let passes = 4;
                    let options = AutoCalibOptions::builder()
                        .features(method.clone())
                        .distortion(sim.distortion())
                        .metres_per_pixel(sim.metres_per_pixel())
                        .ipm_passes(passes)
                        .build()
                        .expect("options");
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
