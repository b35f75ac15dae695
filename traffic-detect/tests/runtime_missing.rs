//! A missing ONNX Runtime library is an error that says how to install it, not a panic. Its own
//! test binary: the library is loaded once per process, so no other test may load it first.
#![cfg(feature = "onnx")]

use traffic_detect::{DetectError, OnnxDetector};

#[test]
fn missing_runtime_library_is_a_typed_error() {
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/models/yolox_nano.onnx"
    );
    let err = OnnxDetector::builder(model)
        .runtime_library("/nonexistent/libonnxruntime.so.1.31.1")
        .build()
        .unwrap_err();
    assert!(matches!(err, DetectError::Runtime { .. }), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("/nonexistent/libonnxruntime.so.1.31.1"),
        "{message}"
    );
    assert!(
        message.contains("pip install onnxruntime==1.31.1"),
        "{message}"
    );
    // A text file posing as the library is refused the same way.
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so");
    std::fs::write(&fake, "not a shared library").unwrap();
    let err = OnnxDetector::builder(model)
        .runtime_library(&fake)
        .build()
        .unwrap_err();
    assert!(matches!(err, DetectError::Runtime { .. }), "{err}");
}
