//! Stage timings and correct-inlier counts of SG-IPM on the benchmark pair (1280×720 camera vs
//! 1024×1024 satellite, true G known): `cargo run --release -p traffic-calib --example sgipm_profile`.
use std::time::Instant;

use traffic_calib::Point2;
use traffic_calib::auto::{
    AsiftOptions, AutoCalibOptions, CameraInput, SiftOptions, asift, auto_calibrate_detailed, sift,
    to_grey,
};
use traffic_testkit::{CameraPose, ViewRenderer, grid_errors, satellite_texture};

fn main() {
    let satellite = satellite_texture(1024, 1024, 2024);
    let pose = CameraPose {
        position_px: [512.0, 1000.0],
        height_m: 10.0,
        heading_deg: 270.0,
        pitch_deg: 30.0,
        roll_deg: 1.5,
        focal_px: 1000.0,
    };
    let view = ViewRenderer::new(1280, 720, 0.1)
        .seed(11)
        .render(&satellite, &pose)
        .expect("render the benchmark view");
    let cam = to_grey(&view.image);
    let sat = to_grey(&satellite);
    let stage = |name: &str, f: &dyn Fn() -> usize| {
        let t = Instant::now();
        let n = f();
        println!("{name}: {:.3} s, {n}", t.elapsed().as_secs_f64());
    };
    stage("sift camera 1280x720 (keypoints)", &|| {
        sift(&cam, &SiftOptions::default()).map_or(0, |f| f.len())
    });
    stage("sift satellite 1024x1024 (keypoints)", &|| {
        sift(&sat, &SiftOptions::default()).map_or(0, |f| f.len())
    });
    let small = image::imageops::resize(&cam, 640, 360, image::imageops::FilterType::Triangle);
    stage("asift camera 640x360, 8 views (keypoints)", &|| {
        let a = AsiftOptions {
            max_rotation_deg: 20.0,
            ..AsiftOptions::default()
        };
        asift(&small, &a).map_or(0, |f| f.len())
    });
    let contrast: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(0.04);
    let upsample = std::env::args().nth(2).is_some_and(|a| a == "up");
    for (k, n) in [0.04, contrast].into_iter().enumerate() {
        stage(
            "sift satellite at the contrast threshold (keypoints)",
            &|| {
                let o = SiftOptions {
                    contrast_threshold: n,
                    upsample: k == 1 && upsample,
                    ..SiftOptions::default()
                };
                sift(&sat, &o).map_or(0, |f| f.len())
            },
        );
    }
    for passes in [0usize, 1, 2] {
        let opts = AutoCalibOptions::builder()
            .metres_per_pixel(0.1)
            .satellite_sift(SiftOptions {
                contrast_threshold: contrast,
                upsample,
                ..SiftOptions::default()
            })
            .ipm_passes(passes)
            .build()
            .expect("options");
        let t = Instant::now();
        let r = auto_calibrate_detailed(CameraInput::Background(&view.image), &satellite, &opts);
        let secs = t.elapsed().as_secs_f64();
        match r {
            Ok(r) => {
                let correct = r
                    .matches
                    .iter()
                    .filter(|m| m.inlier)
                    .filter(|m| {
                        view.camera_to_satellite
                            .apply(m.camera_undistorted)
                            .is_ok_and(|s: Point2<f64>| (s - m.satellite).norm() < 3.0)
                    })
                    .count();
                let mut e =
                    grid_errors(&view.calibration(), &r.calibration.camera_to_satellite, 16);
                e.sort_by(f64::total_cmp);
                println!(
                    "auto_calibrate ipm_passes={passes}: {secs:.3} s, correct inliers {correct}, grid median {:.3} max {:.3} px, {:?}",
                    e[e.len() / 2],
                    e[e.len() - 1],
                    r.report
                );
            }
            Err(e) => println!("auto_calibrate ipm_passes={passes}: {secs:.3} s, refused {e}"),
        }
    }
}
