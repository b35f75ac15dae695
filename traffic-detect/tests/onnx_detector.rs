//! The ONNX detector against the Python onnxruntime + OpenCV reference detections, and its typed
//! errors on bad inputs. ONNX Runtime comes from `ORT_DYLIB_PATH` (set by `.cargo/config.toml`).
#![cfg(feature = "onnx")]

use std::path::{Path, PathBuf};

use serde_json::Value;
use traffic_detect::{
    BBox, DetectError, LabelMap, ModelDetection, OnnxDetector, OutputLayout, RgbImage,
    RoadUserClass,
};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn shared(rel: &str) -> PathBuf {
    Path::new(SHARED).join(rel)
}

fn model() -> PathBuf {
    shared("models/yolox_nano.onnx")
}

fn load(path: &Path) -> RgbImage {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

fn reference(name: &str) -> Value {
    let text = std::fs::read_to_string(shared(&format!("data/detect/{name}"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Reference detections of one image: (class id, score, box).
fn reference_detections(doc: &Value, image: &str) -> Vec<(usize, f32, BBox)> {
    doc["images"][image]["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            let b: Vec<f64> = d["box_xyxy"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            (
                d["class_id"].as_u64().unwrap() as usize,
                d["score"].as_f64().unwrap() as f32,
                BBox::new(b[0], b[1], b[2], b[3]),
            )
        })
        .collect()
}

fn image_path(name: &str) -> PathBuf {
    let direct = shared(&format!("data/images/{name}"));
    if direct.exists() {
        return direct;
    }
    for split in ["train", "val"] {
        let p = shared(&format!("data/images/coco8/images/{split}/{name}"));
        if p.exists() {
            return p;
        }
    }
    panic!("reference image {name} not found under {SHARED}/data/images");
}

#[test]
fn letterboxed_input_reproduces_reference_exactly() {
    let doc = reference("yolox_nano_reference_letterboxed.json");
    let expected = reference_detections(&doc, "bus_letterboxed_416.png");
    let mut detector = OnnxDetector::new(model()).unwrap();
    assert_eq!(detector.layout(), OutputLayout::Yolox);
    assert_eq!(detector.input_size(), (416, 416));
    let image = load(&shared("data/detect/bus_letterboxed_416.png"));
    let got = detector.detect_all(&image).unwrap();
    assert_eq!(got.len(), expected.len(), "{got:#?}");
    for (g, (class_id, score, bbox)) in got.iter().zip(&expected) {
        assert_eq!(g.class_id, *class_id);
        // The reference is rounded to 1e-5 (score) and 1e-3 px (box).
        assert!(
            (g.score - score).abs() < 1e-3,
            "score {} vs {score}",
            g.score
        );
        for (a, b) in g.bbox.to_xyxy().iter().zip(bbox.to_xyxy()) {
            assert!((a - b).abs() < 1e-3, "box {:?} vs {bbox:?}", g.bbox);
        }
    }
}

/// Every reference detection ≥ 0.5 found (same class, IoU ≥ 0.9, score within 0.03), no extra ≥ 0.5.
fn check_against_reference(name: &str, got: &[ModelDetection], expected: &[(usize, f32, BBox)]) {
    for (class_id, score, bbox) in expected.iter().filter(|e| e.1 >= 0.5) {
        let best = got
            .iter()
            .filter(|g| g.class_id == *class_id)
            .max_by(|a, b| a.bbox.iou(bbox).total_cmp(&b.bbox.iou(bbox)));
        let Some(best) = best else {
            panic!("{name}: reference class {class_id} {score} {bbox:?} not found in {got:#?}");
        };
        let iou = best.bbox.iou(bbox);
        assert!(
            iou >= 0.9,
            "{name}: class {class_id} IoU {iou} ({:?} vs {bbox:?})",
            best.bbox
        );
        assert!(
            (best.score - score).abs() <= 0.03,
            "{name}: class {class_id} score {} vs {score}",
            best.score
        );
    }
    for g in got.iter().filter(|g| g.score >= 0.5) {
        let matched = expected.iter().any(|(c, s, b)| {
            *c == g.class_id && g.bbox.iou(b) >= 0.5 && (g.score - s).abs() <= 0.03
        });
        assert!(matched, "{name}: extra detection {g:?}");
    }
}

#[test]
fn full_images_match_the_python_reference() {
    let doc = reference("yolox_nano_reference.json");
    let mut detector = OnnxDetector::new(model()).unwrap();
    let names: Vec<String> = doc["images"].as_object().unwrap().keys().cloned().collect();
    assert_eq!(names.len(), 11);
    for name in &names {
        let image = load(&image_path(name));
        assert_eq!(
            u64::from(image.width()),
            doc["images"][name]["width"].as_u64().unwrap()
        );
        let got = detector.detect_all(&image).unwrap();
        check_against_reference(name, &got, &reference_detections(&doc, name));
    }
}

#[test]
fn batch_equals_single_frames_and_maps_to_road_users() {
    let mut detector = OnnxDetector::new(model()).unwrap();
    let bus = load(&image_path("bus.jpg"));
    let dog = load(&image_path("dog.jpg"));
    let batch = detector.detect_batch(&[&bus, &dog, &bus]).unwrap();
    assert_eq!(batch.len(), 3);
    assert_eq!(batch[0], detector.detect(&bus).unwrap());
    assert_eq!(batch[1], detector.detect(&dog).unwrap());
    assert_eq!(batch[0], batch[2]);
    // bus.jpg: one bus and three pedestrians (COCO person) in the reference.
    let classes: Vec<RoadUserClass> = batch[0].iter().map(|d| d.class).collect();
    assert_eq!(
        classes,
        [
            RoadUserClass::Bus,
            RoadUserClass::Pedestrian,
            RoadUserClass::Pedestrian,
            RoadUserClass::Pedestrian
        ]
    );
    let bus_det = &batch[0][0];
    assert_eq!(
        bus_det.class_scores[RoadUserClass::Bus.index()],
        bus_det.score
    );
    assert!(bus_det.ground_point()[1] > 700.0);
    // dog.jpg: the dog is no road user; bicycle, car, and COCO truck -> single-unit truck remain.
    let classes: Vec<RoadUserClass> = batch[1].iter().map(|d| d.class).collect();
    assert_eq!(
        classes,
        [
            RoadUserClass::Bicycle,
            RoadUserClass::Car,
            RoadUserClass::SingleUnitTruck
        ]
    );
    for d in batch.iter().flatten() {
        assert_eq!(d.class_scores[d.class.index()], d.score, "{d:?}");
    }
    // The truck is the car seen a second time (another cell, another class): class-aware NMS
    // keeps both although they overlap almost completely.
    let (car, truck) = (&batch[1][1], &batch[1][2]);
    assert!(car.bbox.iou(&truck.bbox) > 0.9, "{car:?} {truck:?}");
    assert!(detector.detect_batch(&[]).unwrap().is_empty());
}

#[test]
fn missing_model_is_a_typed_error() {
    let err = OnnxDetector::new("/nonexistent/model.onnx").unwrap_err();
    assert!(matches!(err, DetectError::ModelNotFound { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/model.onnx"));
}

#[test]
fn non_onnx_file_is_a_typed_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not_a_model.onnx");
    std::fs::write(&path, b"this is a text file, not a protobuf model").unwrap();
    let err = OnnxDetector::new(&path).unwrap_err();
    assert!(matches!(err, DetectError::InvalidModel { .. }), "{err}");
    assert!(err.to_string().contains("not_a_model.onnx"), "{err}");
}

#[test]
fn wrong_label_map_class_count_is_a_typed_error() {
    let labels = LabelMap::from_text("car\nbus\ntruck\n").unwrap();
    let err = OnnxDetector::builder(model())
        .label_map(labels)
        .build()
        .unwrap_err();
    assert!(
        matches!(
            err,
            DetectError::LabelMapClassCount {
                label_map_classes: 3,
                model_classes: 80
            }
        ),
        "{err}"
    );
}

#[test]
fn empty_image_is_a_typed_error() {
    let mut detector = OnnxDetector::new(model()).unwrap();
    let bus = load(&image_path("bus.jpg"));
    let err = detector
        .detect_batch(&[&bus, &RgbImage::new(0, 0)])
        .unwrap_err();
    assert!(
        matches!(
            err,
            DetectError::EmptyImage {
                index: 1,
                width: 0,
                height: 0
            }
        ),
        "{err}"
    );
    let err = detector.detect(&RgbImage::new(640, 0)).unwrap_err();
    assert!(matches!(err, DetectError::EmptyImage { .. }), "{err}");
}

#[test]
fn bad_thresholds_and_input_size_are_config_errors() {
    let err = OnnxDetector::builder(model())
        .score_threshold(2.0)
        .build()
        .unwrap_err();
    assert!(matches!(err, DetectError::Config { .. }), "{err}");
    let err = OnnxDetector::builder(model())
        .input_size(640, 640)
        .build()
        .unwrap_err();
    assert!(matches!(err, DetectError::Config { .. }), "{err}");
}

/// Minimal protobuf writer for hand-made ONNX models (no binary files in the repository).
mod onnx_proto {
    fn varint(mut v: u64, out: &mut Vec<u8>) {
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(byte);
                return;
            }
            out.push(byte | 0x80);
        }
    }
    pub fn int(field: u64, v: u64, out: &mut Vec<u8>) {
        varint(field << 3, out);
        varint(v, out);
    }
    pub fn bytes(field: u64, data: &[u8], out: &mut Vec<u8>) {
        varint((field << 3) | 2, out);
        varint(data.len() as u64, out);
        out.extend_from_slice(data);
    }
    /// ValueInfoProto of a float tensor.
    pub fn value_info(name: &str, dims: &[u64]) -> Vec<u8> {
        let mut shape = Vec::new();
        for &d in dims {
            let mut dim = Vec::new();
            int(1, d, &mut dim); // dim_value
            bytes(1, &dim, &mut shape);
        }
        let mut tensor = Vec::new();
        int(1, 1, &mut tensor); // elem_type FLOAT
        bytes(2, &shape, &mut tensor);
        let mut ty = Vec::new();
        bytes(1, &tensor, &mut ty); // tensor_type
        let mut vi = Vec::new();
        bytes(1, name.as_bytes(), &mut vi);
        bytes(2, &ty, &mut vi);
        vi
    }
    /// A model with an `images` input and the given nodes and output.
    pub fn model(input_dims: &[u64], nodes: &[Vec<u8>], output_dims: &[u64]) -> Vec<u8> {
        let mut graph = Vec::new();
        for n in nodes {
            bytes(1, n, &mut graph);
        }
        bytes(2, b"test", &mut graph);
        bytes(11, &value_info("images", input_dims), &mut graph);
        bytes(12, &value_info("output", output_dims), &mut graph);
        let mut opset = Vec::new();
        bytes(1, b"", &mut opset);
        int(2, 13, &mut opset);
        let mut m = Vec::new();
        int(1, 7, &mut m); // ir_version
        bytes(2, b"traffic-detect-test", &mut m);
        bytes(7, &graph, &mut m);
        bytes(8, &opset, &mut m);
        m
    }
    pub fn identity_node() -> Vec<u8> {
        let mut n = Vec::new();
        bytes(1, b"images", &mut n);
        bytes(2, b"output", &mut n);
        bytes(4, b"Identity", &mut n);
        n
    }
    /// A Constant node producing a float tensor `output` of shape `dims` filled with `values`.
    pub fn constant_node(dims: &[u64], values: &[f32]) -> Vec<u8> {
        let mut t = Vec::new();
        for &d in dims {
            int(1, d, &mut t);
        }
        int(2, 1, &mut t); // FLOAT
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        bytes(9, &raw, &mut t);
        let mut attr = Vec::new();
        bytes(1, b"value", &mut attr);
        bytes(5, &t, &mut attr);
        int(20, 4, &mut attr); // AttributeType TENSOR
        let mut n = Vec::new();
        bytes(2, b"output", &mut n);
        bytes(4, b"Constant", &mut n);
        bytes(5, &attr, &mut n);
        n
    }
}

fn write_model(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn output_shape_fitting_no_layout_is_a_typed_error() {
    let dir = tempfile::tempdir().unwrap();
    // Rank 4 output (an image-to-image model).
    let identity = onnx_proto::model(
        &[1, 3, 32, 32],
        &[onnx_proto::identity_node()],
        &[1, 3, 32, 32],
    );
    let err = OnnxDetector::new(write_model(dir.path(), "identity.onnx", &identity)).unwrap_err();
    assert!(
        matches!(&err, DetectError::UnsupportedOutput { shape, .. } if shape == &[1, 3, 32, 32]),
        "{err}"
    );
    // Rank 3 but 7 rows of 9 for a 32x32 input (21 grid cells): neither YOLOX, v5 nor v8.
    let constant = onnx_proto::model(
        &[1, 3, 32, 32],
        &[onnx_proto::constant_node(&[1, 7, 9], &[0.0; 63])],
        &[1, 7, 9],
    );
    let err = OnnxDetector::new(write_model(dir.path(), "constant.onnx", &constant)).unwrap_err();
    assert!(
        matches!(err, DetectError::UnsupportedOutput { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("21"), "{err}");
}

#[test]
fn synthetic_yolox_model_decodes_through_onnx_runtime() {
    // A 32x32 YOLOX-layout model (4x4 + 2x2 + 1x1 = 21 cells, one class) whose output is a
    // constant with a single confident cell: stride 16, cell (1, 0), offsets (0.5, 0.5),
    // size exp(0) * 16 = 16 -> input box (16, 0, 32, 16) at centre (24, 8).
    let mut values = vec![0.0f32; 21 * 6];
    let row = 16 + 1;
    values[row * 6..row * 6 + 6].copy_from_slice(&[0.5, 0.5, 0.0, 0.0, 0.9, 0.8]);
    let bytes = onnx_proto::model(
        &[1, 3, 32, 32],
        &[onnx_proto::constant_node(&[1, 21, 6], &values)],
        &[1, 21, 6],
    );
    let dir = tempfile::tempdir().unwrap();
    let path = write_model(dir.path(), "fake_yolox.onnx", &bytes);
    let mut detector = OnnxDetector::builder(&path)
        .label_map(LabelMap::from_text("van: work_van\n").unwrap())
        .build()
        .unwrap();
    assert_eq!(detector.layout(), OutputLayout::Yolox);
    // A 64x48 image: r = min(32/48, 32/64) = 0.5, so boxes double.
    let dets = detector.detect(&RgbImage::new(64, 48)).unwrap();
    assert_eq!(dets.len(), 1);
    assert_eq!(dets[0].class, RoadUserClass::WorkVan);
    assert!((dets[0].score - 0.72).abs() < 1e-6);
    assert_eq!(dets[0].bbox, BBox::new(32.0, 0.0, 64.0, 32.0));
}
