//! Detects the road users in one photo with the default model (YOLOX-nano, COCO classes mapped
//! to road-user classes) and prints them, best first:
//! `ORT_DYLIB_PATH=.../libonnxruntime.so cargo run -p traffic-detect --example detect_image --release -- [image]`
//! (default: `shared/data/images/bus.jpg`).

use traffic_detect::OnnxDetector;

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/yolox_nano.onnx"
);
const IMAGE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/images/bus.jpg"
);

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| IMAGE.to_string());
    let image = image::open(&path)
        .map_err(|e| format!("cannot read the image {path}: {e}"))?
        .to_rgb8();
    let mut detector = OnnxDetector::new(MODEL)?;
    let detections = detector.detect(&image)?;
    println!(
        "{path}: {}×{}, {} road users",
        image.width(),
        image.height(),
        detections.len()
    );
    for d in &detections {
        let b = d.bbox;
        println!(
            "  {:<12} {:.2}  [{:.0}, {:.0}, {:.0}, {:.0}]",
            d.class.name(),
            d.score,
            b.x1,
            b.y1,
            b.x2,
            b.y2
        );
    }
    Ok(())
}
