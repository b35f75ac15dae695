//! The shared real data and models the command-line tests run on (`../shared` beside the
//! repository, as in CI), and the small helpers those tests all need.

/// The real street video (640×352, 905 frames at 24 fps).
pub const STREET_VIDEO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/video/street_pole_640x352.mp4"
);

/// The default detector model (YOLOX-Nano).
pub const YOLOX_NANO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/yolox_nano.onnx"
);

/// A command's output bytes as text, for messages and assertions.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}
