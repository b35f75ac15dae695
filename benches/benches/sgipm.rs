//! SG-IPM benchmarks: SIFT on 1280×720 and on the 1024×1024 satellite image, the coarse ASIFT
//! of stage 1, ASIFT matching of a 1280×720 camera view against a 1024×1024 satellite image,
//! descriptor NN search, and the whole `auto_calibrate` (stage 1 + IPM + dense; XFeat on the
//! motorway preset at 1920×1080 and on montreal_c103). Before timing,
//! one run prints its inlier figures and writes the image pair and its true G (continuous pixel
//! coordinates) to `target/sgipm_bench/` for `benches/scripts/sgipm_opencv.py` (the OpenCV
//! AffineFeature + USAC_MAGSAC side-by-side).

use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use traffic_calib::Point2;
use traffic_calib::auto::{
    AsiftOptions, AutoCalibOptions, CameraInput, MatchOptions, SiftOptions, asift,
    auto_calibrate_detailed, match_features, sift, to_grey,
};
use traffic_testkit::{CameraPose, CameraView, ViewRenderer, satellite_texture};

const SAT: u32 = 1024;
const CAM_W: u32 = 1280;
const CAM_H: u32 = 720;
const METRES_PER_PX: f64 = 0.1;

struct Pair {
    satellite: image::RgbImage,
    view: CameraView,
}

fn scene() -> Pair {
    let satellite = satellite_texture(SAT, SAT, 2024);
    let pose = CameraPose {
        position_px: [512.0, 1000.0],
        height_m: 10.0,
        heading_deg: 270.0,
        pitch_deg: 30.0,
        roll_deg: 1.5,
        focal_px: 1000.0,
    };
    let view = ViewRenderer::new(CAM_W, CAM_H, METRES_PER_PX)
        .seed(11)
        .render(&satellite, &pose)
        .expect("render the benchmark view");
    Pair { satellite, view }
}

fn write_pair(p: &Pair) -> std::path::PathBuf {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/sgipm_bench");
    std::fs::create_dir_all(&dir).expect("create target/sgipm_bench");
    p.view
        .image
        .save(dir.join("camera.png"))
        .expect("write camera.png");
    p.satellite
        .save(dir.join("satellite.png"))
        .expect("write satellite.png");
    let m = p.view.camera_to_satellite.matrix_h33().expect("h33");
    let rows: Vec<String> = (0..3)
        .map(|r| {
            format!(
                "[{:.12e}, {:.12e}, {:.12e}]",
                m[(r, 0)],
                m[(r, 1)],
                m[(r, 2)]
            )
        })
        .collect();
    std::fs::write(
        dir.join("truth.json"),
        format!("{{\"camera_to_satellite\": [{}]}}\n", rows.join(", ")),
    )
    .expect("write truth.json");
    dir
}

/// Distinct inliers whose true transfer error is below 3 px.
fn correct_inliers(p: &Pair, matches: &[traffic_calib::auto::PointMatch]) -> usize {
    matches
        .iter()
        .filter(|m| m.inlier)
        .filter(|m| {
            p.view
                .camera_to_satellite
                .apply(m.camera_undistorted)
                .is_ok_and(|s: Point2<f64>| (s - m.satellite).norm() < 3.0)
        })
        .count()
}

fn one_shot(p: &Pair) {
    let dir = write_pair(p);
    let options = AutoCalibOptions::builder()
        .metres_per_pixel(METRES_PER_PX)
        .build()
        .expect("options");
    let t = Instant::now();
    let r = auto_calibrate_detailed(
        CameraInput::Background(&p.view.image),
        &p.satellite,
        &options,
    );
    let secs = t.elapsed().as_secs_f64();
    match r {
        Ok(r) => {
            let rep = &r.report;
            println!(
                "sgipm one-shot: {secs:.2} s, camera kp {} (stage 1), satellite kp {}, stage-1 tentative {}, inliers {} ({:.1}%), fallback {}, IPM SIFT matches {}, dense matches {}, final inliers {}, correct inliers {}, median err {:.2} px, pair written to {}",
                rep.camera_keypoints,
                rep.satellite_keypoints,
                rep.tentative_matches,
                rep.inliers,
                100.0 * rep.inlier_ratio,
                rep.used_fallback,
                rep.ipm_matches,
                rep.dense_matches,
                rep.final_inliers,
                correct_inliers(p, &r.matches),
                rep.median_error_px,
                dir.display()
            );
        }
        Err(e) => println!("sgipm one-shot: {secs:.2} s, refused: {e}"),
    }
}

fn benches(c: &mut Criterion) {
    let p = scene();
    one_shot(&p);
    let cam = to_grey(&p.view.image);
    let sat = to_grey(&p.satellite);
    let sift_opts = SiftOptions::default();
    // Stage 1 of auto_calibrate: the 8 views near rotation 0° on the camera downscaled to 640.
    let coarse = AsiftOptions {
        max_rotation_deg: 20.0,
        ..AsiftOptions::default()
    };
    let cam_small = image::imageops::resize(&cam, 640, 360, image::imageops::FilterType::Triangle);

    let mut g = c.benchmark_group("sgipm");
    g.sample_size(10);
    g.bench_function("sift_1280x720", |b| {
        b.iter(|| sift(&cam, &sift_opts).expect("sift"))
    });
    g.bench_function("sift_satellite_1024x1024", |b| {
        b.iter(|| sift(&sat, &sift_opts).expect("sift"))
    });
    g.bench_function("asift_coarse_640x360_8_views", |b| {
        b.iter(|| asift(&cam_small, &coarse).expect("asift"))
    });
    let cf = asift(&cam_small, &coarse).expect("asift");
    let sf = sift(&sat, &sift_opts).expect("sift");
    println!(
        "descriptors: camera {} (ASIFT, 8 views at 640x360), satellite {} (SIFT)",
        cf.len(),
        sf.len()
    );
    g.bench_function("match_product_form", |b| {
        b.iter(|| match_features(&cf, &sf, &MatchOptions::default()))
    });
    g.bench_function("asift_match_1280x720_vs_1024x1024", |b| {
        b.iter(|| {
            let small =
                image::imageops::resize(&cam, 640, 360, image::imageops::FilterType::Triangle);
            let cf = asift(&small, &coarse).expect("asift");
            let sf = sift(&sat, &sift_opts).expect("sift");
            match_features(&cf, &sf, &MatchOptions::default())
        })
    });
    let options = AutoCalibOptions::builder()
        .metres_per_pixel(METRES_PER_PX)
        .build()
        .expect("options");
    g.bench_function("auto_calibrate_1280x720_vs_1024x1024", |b| {
        b.iter(|| {
            auto_calibrate_detailed(
                CameraInput::Background(&p.view.image),
                &p.satellite,
                &options,
            )
        })
    });
    g.finish();
}

/// XFeat through ONNX Runtime at two camera sizes, and the whole automatic calibration of the
/// real 1920×1080 montreal_c103 camera (SIFT, XFeat and the default), side by side.
fn learned(c: &mut Criterion) {
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/models/xfeat.onnx"
    );
    let xfeat = std::sync::Arc::new(
        traffic_calib::auto::XFeat::load(model.as_ref(), None).expect("the shared XFeat model"),
    );
    let p = scene();
    let cam = to_grey(&p.view.image);
    let cam_small = image::imageops::resize(&cam, 640, 360, image::imageops::FilterType::Triangle);
    let mut g = c.benchmark_group("xfeat");
    g.sample_size(10);
    g.bench_function("xfeat_640x360", |b| {
        b.iter(|| xfeat.detect_grey(&cam_small, 4096).expect("xfeat"))
    });
    g.bench_function("xfeat_1280x720", |b| {
        b.iter(|| xfeat.detect_grey(&cam, 4096).expect("xfeat"))
    });
    // The budget (10 s on 2 cores at 1920×1080) on a pair that calibrates: the motorway
    // preset, where SIFT finds too little and `auto` falls back to XFeat's view synthesis; the
    // passes as `calibrate` makes them.
    let mut motorway = traffic_sim::SceneConfig::motorway();
    motorway.camera.image_size = [1920, 1080];
    let sim = traffic_sim::Simulation::new(motorway, 7).expect("motorway scene");
    let options = AutoCalibOptions::builder()
        .features(traffic_calib::auto::FeatureMethod::Auto(xfeat.clone()))
        .distortion(sim.distortion())
        .metres_per_pixel(sim.metres_per_pixel())
        .ipm_passes(8)
        .build()
        .expect("options");
    g.bench_function("auto_calibrate_motorway_1920x1080_auto", |b| {
        b.iter(|| {
            auto_calibrate_detailed(
                CameraInput::Background(sim.background_image()),
                sim.satellite_image(),
                &options,
            )
            .expect("the motorway calibrates")
        })
    });
    let dir = traffic_testkit::montreal_dir();
    let camera = image::open(dir.join("original.jpg"))
        .expect("montreal frame")
        .to_rgb8();
    let satellite = image::open(dir.join("C103.JPG"))
        .expect("montreal satellite")
        .to_rgb8();
    for (name, method) in [
        ("sift", traffic_calib::auto::FeatureMethod::Sift),
        (
            "xfeat",
            traffic_calib::auto::FeatureMethod::XFeat(xfeat.clone()),
        ),
        (
            "auto",
            traffic_calib::auto::FeatureMethod::Auto(xfeat.clone()),
        ),
    ] {
        let options = AutoCalibOptions::builder()
            .features(method)
            .distortion(traffic_testkit::montreal_distortion())
            .metres_per_pixel(traffic_testkit::MONTREAL_METRES_PER_PX)
            .build()
            .expect("options");
        g.bench_function(format!("auto_calibrate_montreal_1920x1080_{name}"), |b| {
            b.iter(|| {
                auto_calibrate_detailed(CameraInput::Background(&camera), &satellite, &options)
            })
        });
    }
    g.finish();
}

criterion_group!(sgipm, benches, learned);
criterion_main!(sgipm);
