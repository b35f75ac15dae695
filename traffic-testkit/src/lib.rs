//! Test support for the Traffic-Net crates, in one place: the synthetic worlds the tests build
//! and the chain they measure. A satellite texture with a traffic-sim camera over it renders a
//! view whose `G` is exact (the SG-IPM tests); a traffic-sim scene runs through the simulated
//! detector, the tracker and the BEV analyser frame by frame (the accuracy tests), with the
//! scores those tests share.
//!
//! A calibration pair with known truth:
//!
//! ```
//! use traffic_testkit::{CameraPose, ViewRenderer, grid_errors, satellite_texture};
//! let satellite = satellite_texture(256, 256, 7);
//! let pose = CameraPose {
//!     position_px: [128.0, 20.0],
//!     height_m: 10.0,
//!     heading_deg: 90.0,
//!     pitch_deg: 45.0,
//!     roll_deg: 0.0,
//!     focal_px: 200.0,
//! };
//! let view = ViewRenderer::new(240, 160, 0.2).seed(1).render(&satellite, &pose)?;
//! let truth = view.calibration();
//! // The truth scores itself perfectly.
//! let errs = grid_errors(&truth, &truth.camera_to_satellite, 16);
//! assert!(!errs.is_empty() && errs.iter().all(|&e| e < 1e-6));
//! # Ok::<(), traffic_testkit::TestkitError>(())
//! ```
//!
//! The chain over a short clip (no rendering: the simulated detector reads the truth):
//!
//! ```
//! use traffic_sim::SceneConfig;
//! use traffic_testkit::SimChain;
//! let mut scene = SceneConfig::urban_straight();
//! scene.duration_s = 2.0;
//! let mut moving = 0;
//! for frame in SimChain::scene(scene, 11)?.build()? {
//!     moving += frame?.states.iter().filter(|s| s.speed.is_some()).count();
//! }
//! assert!(moving > 0);
//! # Ok::<(), traffic_testkit::TestkitError>(())
//! ```

#![deny(missing_docs)]

mod chain;
mod error;
mod grid;
mod montreal;
mod pyramid;
mod scoring;
pub mod shared;
mod texture;
mod view;

pub use chain::{
    ChainFrame, SimChain, SimChainBuilder, exact_mapper, scene_states, sim_size_priors,
};
pub use error::TestkitError;
pub use grid::grid_errors;
pub use montreal::{
    MONTREAL_METRES_PER_PX, MontrealPair, montreal_dir, montreal_distortion, montreal_errors_m,
    montreal_pairs,
};
pub use scoring::{IdentityVotes, best_truth_match, mean, percentile};
pub use texture::satellite_texture;
pub use view::{CameraPose, CameraView, Degradation, ViewRenderer};
