//! Detector benchmarks: letterbox of a 1920×1080 frame, decode + class-aware NMS of the YOLOX-Nano
//! output, raw inference, and end-to-end `detect()` on `bus.jpg`; then, per real image, the share
//! of preprocessing (letterbox) and postprocessing (decode + NMS) in inference time (issue 15:
//! at most 5 % together), timed stage after stage in the same loop so load on the machine hits
//! all three alike.
//!
//! The Python peer (onnxruntime + OpenCV preprocessing + numpy decode/NMS) is timed on the same
//! image by `benches/scripts/detect_python.py`; run both in the same session:
//!
//! ```sh
//! cargo bench -p benches --bench detect -- --warm-up-time 1 --measurement-time 3
//! .cache/venv/bin/python benches/scripts/detect_python.py
//! ```

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group};
use traffic_detect::decode::Letterbox;
use traffic_detect::letterbox::Letterboxer;
use traffic_detect::{OnnxDetector, RgbImage};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn load(rel: &str) -> RgbImage {
    let path = Path::new(SHARED).join(rel);
    image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

/// A 1920×1080 frame with texture everywhere (bus.jpg tiled), so the resize does real work.
fn full_hd_frame(bus: &RgbImage) -> RgbImage {
    RgbImage::from_fn(1920, 1080, |x, y| {
        *bus.get_pixel(x % bus.width(), y % bus.height())
    })
}

fn benches(c: &mut Criterion) {
    let bus = load("data/images/bus.jpg");
    let frame = full_hd_frame(&bus);
    let mut detector = OnnxDetector::builder(Path::new(SHARED).join("models/yolox_nano.onnx"))
        .build()
        .expect("yolox_nano.onnx and ONNX Runtime (ORT_DYLIB_PATH) are needed");
    let (w, h) = detector.input_size();
    let preprocess = detector.preprocess();
    let mut letterboxer = Letterboxer::new();
    let mut input = vec![0.0f32; 3 * w as usize * h as usize];

    c.bench_function("detect/letterbox_1920x1080", |b| {
        b.iter(|| {
            letterboxer
                .letterbox_into(black_box(&frame), w, h, preprocess, &mut input)
                .unwrap()
        })
    });
    c.bench_function("detect/letterbox_bus_810x1080", |b| {
        b.iter(|| {
            letterboxer
                .letterbox_into(black_box(&bus), w, h, preprocess, &mut input)
                .unwrap()
        })
    });

    // Already at the letterbox's resized size: no resize, only the pixel -> tensor conversion.
    let crop = RgbImage::from_fn(311, 416, |x, y| *bus.get_pixel(x, y));
    c.bench_function("detect/letterbox_convert_only_311x416", |b| {
        b.iter(|| {
            letterboxer
                .letterbox_into(black_box(&crop), w, h, preprocess, &mut input)
                .unwrap()
        })
    });

    let lb: Letterbox = letterboxer
        .letterbox_into(&bus, w, h, preprocess, &mut input)
        .unwrap();
    let raw = detector.infer_raw(&input).unwrap();
    c.bench_function("detect/decode_nms_yolox_bus", |b| {
        b.iter(|| detector.decode_raw(black_box(&raw), &lb).unwrap())
    });
    c.bench_function("detect/inference_yolox_nano_416", |b| {
        b.iter(|| detector.infer_raw(black_box(&input)).unwrap())
    });
    c.bench_function("detect/detect_end_to_end_bus", |b| {
        b.iter(|| detector.detect(black_box(&bus)).unwrap())
    });
}

/// Median of `times`.
fn median(times: &mut [Duration]) -> Duration {
    times.sort();
    times[times.len() / 2]
}

/// Prints, per real image, the median preprocessing, inference and postprocessing times of the
/// default model and the pre + post share of inference.
fn stage_shares() {
    const RUNS: usize = 40;
    let mut detector = OnnxDetector::builder(Path::new(SHARED).join("models/yolox_nano.onnx"))
        .build()
        .expect("yolox_nano.onnx and ONNX Runtime (ORT_DYLIB_PATH) are needed");
    let (w, h) = detector.input_size();
    let preprocess = detector.preprocess();
    let mut letterboxer = Letterboxer::new();
    let mut input = vec![0.0f32; 3 * w as usize * h as usize];
    println!("\nstage shares, yolox_nano {w}x{h}, median of {RUNS} runs:");
    for name in ["bus.jpg", "zidane.jpg", "dog.jpg"] {
        let image = load(&format!("data/images/{name}"));
        let (mut pre, mut infer, mut post) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..RUNS {
            let t = Instant::now();
            let lb = letterboxer
                .letterbox_into(black_box(&image), w, h, preprocess, &mut input)
                .unwrap();
            pre.push(t.elapsed());
            let t = Instant::now();
            let raw = detector.infer_raw(black_box(&input)).unwrap();
            infer.push(t.elapsed());
            let t = Instant::now();
            black_box(detector.decode_raw(&raw, &lb).unwrap());
            post.push(t.elapsed());
        }
        let (pre, infer, post) = (median(&mut pre), median(&mut infer), median(&mut post));
        let share = |d: Duration| 100.0 * d.as_secs_f64() / infer.as_secs_f64();
        println!(
            "  {name:<11} {}x{}: pre {:>7.1} us ({:.2} %), inference {:>8.1} us, post {:>6.1} us ({:.2} %), pre+post {:.2} %",
            image.width(),
            image.height(),
            pre.as_secs_f64() * 1e6,
            share(pre),
            infer.as_secs_f64() * 1e6,
            post.as_secs_f64() * 1e6,
            share(post),
            share(pre + post),
        );
    }
}

criterion_group!(detect, benches);

fn main() {
    detect();
    stage_shares();
    Criterion::default().configure_from_args().final_summary();
}
