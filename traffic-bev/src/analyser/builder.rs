//! The analyser's configuration: a builder with defaults, checked once into [`Settings`].

use traffic_calib::CameraModel;

use super::BevAnalyser;
use crate::box_fit::BevCamera;
use crate::cuboid::CuboidBuilder;
use crate::error::{check_non_negative, check_positive};
use crate::motion::MotionConfig;
use crate::road::RoadMask;
use crate::states::StateConfig;
use crate::{BevError, BevMapper};

/// Configuration of [`BevAnalyser`]; build with [`BevAnalyser::builder`].
#[derive(Debug, Clone)]
pub struct BevAnalyserBuilder {
    mapper: BevMapper,
    fps: f64,
    motion: Option<MotionConfig>,
    states: StateConfig,
    cuboids: CuboidBuilder,
    road: Option<RoadMask>,
    pixel_sigma: f64,
    speed_warmup_frames: u32,
    max_speed_sigma_kmh: f64,
    min_heading_speed_mps: f64,
    tangent_radius_m: f64,
    max_road_seeds: usize,
    image_size: Option<[u32; 2]>,
    border_margin_px: f64,
    camera: CameraSetting,
    box_outlier_px: f64,
}

/// Whether the analyser reads boxes through a 3D camera model.
#[derive(Debug, Clone)]
enum CameraSetting {
    /// Recovered from the mapper's `G` when possible.
    Auto,
    Given(Box<CameraModel>),
    Off,
}

/// The checked configuration the per-frame stage reads (never changed after `build`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct Settings {
    pub(super) mapper: BevMapper,
    pub(super) fps: f64,
    pub(super) motion: MotionConfig,
    pub(super) states: StateConfig,
    pub(super) cuboids: CuboidBuilder,
    pub(super) pixel_sigma: f64,
    pub(super) speed_warmup_frames: u32,
    pub(super) max_speed_sigma_kmh: f64,
    pub(super) min_heading_speed_mps: f64,
    pub(super) tangent_radius_m: f64,
    pub(super) max_road_seeds: usize,
    pub(super) image_size: Option<[u32; 2]>,
    pub(super) border_margin_px: f64,
    pub(super) camera: Option<CameraModel>,
    pub(super) box_outlier_px: f64,
}

impl Settings {
    /// The image less its border margin (observed pixels `[x1, y1, x2, y2]`), when the image
    /// size is known.
    pub(super) fn image_region(&self) -> Option<[f64; 4]> {
        self.image_size.map(|[w, h]| {
            let m = self.border_margin_px;
            [m, m, f64::from(w) - m, f64::from(h) - m]
        })
    }
}

impl BevAnalyserBuilder {
    /// A builder with the defaults around a camera→BEV mapper.
    pub(super) fn new(mapper: BevMapper) -> Self {
        Self {
            mapper,
            fps: 25.0,
            motion: None,
            states: StateConfig::default(),
            cuboids: CuboidBuilder::default(),
            road: None,
            pixel_sigma: 1.5,
            speed_warmup_frames: 10,
            max_speed_sigma_kmh: 3.0,
            min_heading_speed_mps: 1.0,
            tangent_radius_m: 1.5,
            max_road_seeds: 200_000,
            image_size: None,
            border_margin_px: 2.0,
            camera: CameraSetting::Auto,
            box_outlier_px: 4.0,
        }
    }

    /// The camera behind the calibration, used to read each 2D box as a projected cuboid and so
    /// solve for the footprint centre (see [`BevCamera::fit_box`]). By default it is recovered
    /// from the mapper with [`BevCamera::from_mapper`] when `G` allows; `None` turns the 3D
    /// reading off (then the bottom centre of the box is the reference point, as in the paper).
    pub fn camera_model(mut self, camera: Option<CameraModel>) -> Self {
        self.camera = match camera {
            Some(c) => CameraSetting::Given(Box::new(c)),
            None => CameraSetting::Off,
        };
        self
    }
    /// Residual above which one box edge counts as an outlier (occluded by something not
    /// tracked) and is left out of the cuboid fit, pixels (default 4).
    pub fn box_outlier_px(mut self, outlier_px: f64) -> Self {
        self.box_outlier_px = outlier_px;
        self
    }
    /// Size of the camera image. With it, a box cut by the left, right or bottom image edge
    /// (within `border_margin_px`) is not used as a position: its bottom centre is not where the
    /// road user stands, and a vehicle entering the view would otherwise seem to crawl and then
    /// race. Such frames are predicted instead, and a track starts only once fully in view.
    pub fn image_size(mut self, width: u32, height: u32) -> Self {
        self.image_size = Some([width, height]);
        self
    }
    /// Distance from the image edge within which a box counts as cut, pixels (default 2).
    pub fn border_margin_px(mut self, margin_px: f64) -> Self {
        self.border_margin_px = margin_px;
        self
    }
    /// Frame rate of the video (default 25).
    pub fn fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }
    /// Motion-filter tuning; its `dt_s` is replaced by `1/fps`.
    pub fn motion(mut self, motion: MotionConfig) -> Self {
        self.motion = Some(motion);
        self
    }
    /// State thresholds.
    pub fn states(mut self, states: StateConfig) -> Self {
        self.states = states;
        self
    }
    /// Cuboid size priors and roof factor.
    pub fn cuboids(mut self, cuboids: CuboidBuilder) -> Self {
        self.cuboids = cuboids;
        self
    }
    /// A road mask on the satellite image (for reference headings and parking).
    pub fn road(mut self, road: RoadMask) -> Self {
        self.road = Some(road);
        self
    }
    /// One-sigma noise of the ground point in the camera image, pixels (default 1.5); carried
    /// into the BEV through the local Jacobian of the mapping, so far road users count as noisier.
    pub fn pixel_sigma(mut self, sigma_px: f64) -> Self {
        self.pixel_sigma = sigma_px;
        self
    }
    /// Updates before a speed is reported (default 10).
    pub fn speed_warmup_frames(mut self, frames: u32) -> Self {
        self.speed_warmup_frames = frames;
        self
    }
    /// Uncertainty (one sigma, km/h) a speed must be within before it is reported (default 3):
    /// a road user far away, or just seen, has no speed until the motion filter has measured it
    /// that well; `f64::INFINITY` reports every speed after the warm-up. Once reported, the speed
    /// goes again as soon as its uncertainty is above the bar (far away, or predicted
    /// through missed detections): every reported speed is within it.
    pub fn max_speed_sigma_kmh(mut self, sigma_kmh: f64) -> Self {
        self.max_speed_sigma_kmh = sigma_kmh;
        self
    }
    /// Speed above which the heading follows the motion (default 1 m/s); slower road users keep
    /// their last heading, or take the road boundary's tangent when they have none.
    pub fn min_heading_speed_mps(mut self, speed_mps: f64) -> Self {
        self.min_heading_speed_mps = speed_mps;
        self
    }
    /// Radius around the nearest boundary point used for its tangent, metres (default 1.5).
    pub fn tangent_radius_m(mut self, radius_m: f64) -> Self {
        self.tangent_radius_m = radius_m;
        self
    }
    /// Builds the analyser after checking every value.
    pub fn build(self) -> Result<BevAnalyser, BevError> {
        check_positive("fps", self.fps)?;
        check_positive("pixel_sigma", self.pixel_sigma)?;
        if self.max_speed_sigma_kmh.is_nan() || self.max_speed_sigma_kmh <= 0.0 {
            return Err(BevError::InvalidConfig {
                name: "max_speed_sigma_kmh",
                value: self.max_speed_sigma_kmh,
                reason: "must be > 0 (infinite reports every speed)",
            });
        }
        check_non_negative("min_heading_speed_mps", self.min_heading_speed_mps)?;
        check_positive("tangent_radius_m", self.tangent_radius_m)?;
        check_non_negative("border_margin_px", self.border_margin_px)?;
        check_positive("box_outlier_px", self.box_outlier_px)?;
        self.states.validate()?;
        let camera = match self.camera {
            CameraSetting::Auto => CameraModel::from_mapper(&self.mapper).ok(),
            CameraSetting::Given(c) => Some(*c),
            CameraSetting::Off => None,
        };
        let motion = MotionConfig {
            dt_s: 1.0 / self.fps,
            ..self.motion.unwrap_or_default()
        };
        motion.validate()?;
        let settings = Settings {
            mapper: self.mapper,
            fps: self.fps,
            motion,
            states: self.states,
            cuboids: self.cuboids,
            pixel_sigma: self.pixel_sigma,
            speed_warmup_frames: self.speed_warmup_frames,
            max_speed_sigma_kmh: self.max_speed_sigma_kmh,
            min_heading_speed_mps: self.min_heading_speed_mps,
            tangent_radius_m: self.tangent_radius_m,
            max_road_seeds: self.max_road_seeds,
            image_size: self.image_size,
            border_margin_px: self.border_margin_px,
            camera,
            box_outlier_px: self.box_outlier_px,
        };
        Ok(BevAnalyser::new(settings, self.road))
    }
}
