//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while configuring or running detection.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DetectError {
    /// A file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A name is not one of the 11 road-user classes.
    #[error(
        "'{name}' is not a road-user class (expected pedestrian, bicycle, bus, car, motorcycle, motorised_vehicle, non_motorised_vehicle, pickup_truck, articulated_truck, single_unit_truck or work_van)"
    )]
    UnknownClass {
        /// The name given.
        name: String,
    },
    /// A label file could not be parsed.
    #[error("invalid label map: {reason}")]
    LabelMap {
        /// What was wrong, with the file name where known.
        reason: String,
    },
    /// The label map and the model disagree on the number of classes.
    #[error(
        "the label map has {label_map_classes} classes but the model outputs {model_classes}; give a label file with one line per model class"
    )]
    LabelMapClassCount {
        /// Entries in the label map.
        label_map_classes: usize,
        /// Classes the model's output has.
        model_classes: usize,
    },
    /// The model file does not exist.
    #[error("model file {} not found; pass an ONNX detector with --model or set TRAFFIC_NET_MODEL", path.display())]
    ModelNotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The model file exists but ONNX Runtime cannot load it.
    #[error("cannot load {} as an ONNX model: {reason}", path.display())]
    InvalidModel {
        /// The model file.
        path: PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// The model's output shape matches none of the supported layouts.
    #[error(
        "unsupported detector output shape {shape:?}: {reason}; supported are YOLOX [1, N, 5+C] (grid-decoded), YOLOv5 [1, N, 5+C] and YOLOv8/11 [1, 4+C, N]"
    )]
    UnsupportedOutput {
        /// The output shape (−1 for dynamic dimensions).
        shape: Vec<i64>,
        /// Why it fits no layout.
        reason: String,
    },
    /// An input image has no pixels.
    #[error("image {index} is empty ({width}x{height} pixels); the detector needs at least 1x1")]
    EmptyImage {
        /// Position of the image in the batch.
        index: usize,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The ONNX Runtime shared library could not be found or loaded.
    #[error(
        "cannot load the ONNX Runtime library: {reason}. Install ONNX Runtime 1.31 (e.g. run .ci/install, or `pip install onnxruntime==1.31.1` and point ORT_DYLIB_PATH at site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1)"
    )]
    Runtime {
        /// What was tried and what failed.
        reason: String,
    },
    /// Running the model failed.
    #[error("inference failed: {reason}")]
    Inference {
        /// ONNX Runtime's message.
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("invalid detector configuration: {reason}")]
    Config {
        /// Which value and why.
        reason: String,
    },
}
