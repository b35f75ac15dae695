//! Detector benchmarks: letterbox of a 1920×1080 frame, decode + class-aware NMS of the YOLOX-Nano
//! output, raw inference, and end-to-end `detect()` on `bus.jpg`.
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

use criterion::{Criterion, criterion_group, criterion_main};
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

criterion_group!(detect, benches);
criterion_main!(detect);
