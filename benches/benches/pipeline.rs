//! End-to-end pipeline benchmarks on the street video: `run` with YOLOX-Nano (decode → detect →
//! track → BEV → heat maps → outputs, videos included) next to the detector's inference-only
//! rate measured inside the same run, and the analytics cost per frame without a model.
//!
//! Run: `cargo bench -p benches --bench pipeline -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use traffic_calib::Calibration;
use traffic_net::pipeline::{FnDetector, OnnxFrameDetector, Pipeline, Progress};
use traffic_net::video::{self, VideoOptions};

const STREET: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/video/street_pole_640x352.mp4"
);
const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/yolox_nano.onnx"
);
const FRAMES: u64 = 48;

/// The hand-made street calibration of the traffic-net tests and README (kerb and centre line;
/// `traffic-net calibrate --points` of the points file beside it).
fn calibration() -> Calibration {
    Calibration::from_json_str(include_str!(
        "../../traffic-net/tests/data/street_pole_640x352.calib.json"
    ))
    .expect("the committed street calibration parses")
}

fn options() -> VideoOptions {
    VideoOptions {
        start_s: 3.0,
        max_frames: Some(FRAMES),
        ..Default::default()
    }
}

fn run_once(with_outputs: bool) -> traffic_net::RunSummary {
    let source = video::open(STREET, &options()).expect("street video");
    let detector = traffic_detect::OnnxDetector::builder(MODEL)
        .max_batch(4)
        .build()
        .expect("YOLOX-Nano loads");
    let mut b = Pipeline::builder(
        source,
        Box::new(OnnxFrameDetector::new(detector, "yolox_nano", 4)),
    )
    .calibration(calibration())
    .progress(Progress::Quiet);
    let dir = tempfile::tempdir().expect("temp dir");
    if with_outputs {
        b = b.output_dir(dir.path());
    }
    b.build().expect("pipeline").run().expect("run")
}

fn bench_pipeline(c: &mut Criterion) {
    // One reported run: end-to-end next to inference-only in the same run.
    let s = run_once(true);
    eprintln!(
        "street video, {} frames: end-to-end {:.1} fps, detector alone {:.1} fps (ratio {:.2}), analytics {:.3} ms/frame, drawing {:.3} ms/frame",
        s.frames,
        s.end_to_end_fps,
        s.detector_fps,
        s.end_to_end_fps / s.detector_fps,
        s.analytics_ms_per_frame,
        s.render_ms_per_frame
    );
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10);
    g.bench_function("run_street_48_frames_all_outputs", |b| {
        b.iter(|| black_box(run_once(true)))
    });
    g.bench_function("run_street_48_frames_no_outputs", |b| {
        b.iter(|| black_box(run_once(false)))
    });
    // Analytics without a model: decode + track + BEV + heat maps on fixed synthetic detections.
    g.bench_function("decode_track_bev_48_frames_no_model", |b| {
        b.iter(|| {
            let source = video::open(STREET, &options()).expect("street video");
            let cars: Vec<traffic_detect::Detection> = (0..10)
                .map(|i| {
                    let x = 200.0 + 30.0 * f64::from(i);
                    traffic_detect::Detection::new(
                        traffic_detect::BBox::new(x, 200.0, x + 25.0, 230.0),
                        0.9,
                        traffic_detect::RoadUserClass::Car,
                    )
                })
                .collect();
            let detector = FnDetector::new("fixed", move |_f| Ok(cars.clone()));
            let s = Pipeline::builder(source, Box::new(detector))
                .calibration(calibration())
                .progress(Progress::Quiet)
                .build()
                .expect("pipeline")
                .run()
                .expect("run");
            black_box(s)
        })
    });
    g.finish();
}

criterion_group!(benches, bench_pipeline);
criterion_main!(benches);
