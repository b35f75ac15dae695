use thiserror::Error;

/// Everything that can go wrong while building or running a simulation.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum SimError {
    /// The scene description is inconsistent; the message names the field and the fix.
    #[error("invalid scene: {0}")]
    InvalidConfig(String),
    /// A frame index past the end of the clip.
    #[error("frame {frame} is out of range: the clip has {count} frames (duration_s × fps)")]
    FrameOutOfRange {
        /// The requested frame.
        frame: u64,
        /// Frames in the clip.
        count: u64,
    },
    /// An image buffer of the wrong size was passed in.
    #[error("image buffer is {got_w}×{got_h} but the camera renders {want_w}×{want_h}")]
    BufferSize {
        /// Width of the given buffer.
        got_w: u32,
        /// Height of the given buffer.
        got_h: u32,
        /// Required width.
        want_w: u32,
        /// Required height.
        want_h: u32,
    },
    /// The camera geometry is degenerate (e.g. it does not see the ground plane).
    #[error("camera geometry: {0}")]
    Calib(#[from] traffic_calib::CalibError),
}
