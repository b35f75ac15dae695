//! The options of [`auto_calibrate`](super::auto_calibrate): hints (ROIs, manual pairs, a known
//! distortion), the settings of each stage and the quality-gate thresholds, checked once by
//! [`AutoCalibOptionsBuilder::build`].

use super::AutoCalibError;
use super::features::{AsiftOptions, SiftOptions};
use super::matching::MatchOptions;
use super::prepare::BackgroundOptions;
use crate::{Point2, RadialDistortion};

/// Which local features the automatic calibration detects and matches.
#[derive(Debug, Clone, Default)]
#[non_exhaustive]
pub enum FeatureMethod {
    /// SIFT (ASIFT on the camera in stage 1): exact on rendered and same-season imagery, but its
    /// gradients do not survive a season, wet roads or a different sensor.
    #[default]
    Sift,
    /// XFeat learned features (view synthesis in stage 1, the IPM warp in stage 2): matchable
    /// across season and weather.
    #[cfg(feature = "xfeat")]
    XFeat(std::sync::Arc<super::XFeat>),
    /// SIFT first (the cheap ASIFT views of stage 1); when they find too little, XFeat's view
    /// synthesis instead of SIFT's full view set, and stage 2 with the features that found the
    /// first `G`. Keeps SIFT's precision and speed where it works and XFeat's reach where it
    /// does not.
    #[cfg(feature = "xfeat")]
    Auto(std::sync::Arc<super::XFeat>),
}

/// The learned-feature model a stage runs with (uninhabited without the `xfeat` feature).
#[cfg(feature = "xfeat")]
pub(super) type LearnedModel = std::sync::Arc<super::XFeat>;
/// The learned-feature model a stage runs with (uninhabited without the `xfeat` feature).
#[cfg(not(feature = "xfeat"))]
pub(super) type LearnedModel = std::convert::Infallible;

impl FeatureMethod {
    /// The model stage 1 starts with: XFeat, or the automatic choice when hint pairs skip the
    /// SIFT views; `None` when stage 1 starts with SIFT.
    #[cfg_attr(not(feature = "xfeat"), allow(unused_variables))]
    pub(super) fn learned_start(&self, hints: bool) -> Option<LearnedModel> {
        match self {
            FeatureMethod::Sift => None,
            #[cfg(feature = "xfeat")]
            FeatureMethod::XFeat(x) => Some(x.clone()),
            #[cfg(feature = "xfeat")]
            FeatureMethod::Auto(x) => hints.then(|| x.clone()),
        }
    }
    /// The model stage 1 falls back to when the SIFT views find too little.
    pub(super) fn learned_fallback(&self) -> Option<LearnedModel> {
        match self {
            FeatureMethod::Sift => None,
            #[cfg(feature = "xfeat")]
            FeatureMethod::XFeat(_) => None,
            #[cfg(feature = "xfeat")]
            FeatureMethod::Auto(x) => Some(x.clone()),
        }
    }
}

impl PartialEq for FeatureMethod {
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (FeatureMethod::Sift, FeatureMethod::Sift) => true,
            #[cfg(feature = "xfeat")]
            (FeatureMethod::XFeat(a), FeatureMethod::XFeat(b))
            | (FeatureMethod::Auto(a), FeatureMethod::Auto(b)) => std::sync::Arc::ptr_eq(a, b),
            #[cfg(feature = "xfeat")]
            _ => false,
        }
    }
}

/// How the camera background's grey levels are brought to the satellite image's [eq. histogram-eq].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HistogramMatching {
    /// Leave the camera image as it is.
    Off,
    /// Match the grey-level histogram (what the features see).
    Grey,
}

/// An axis-aligned pixel rectangle `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Left edge, pixels.
    pub x0: f64,
    /// Top edge, pixels.
    pub y0: f64,
    /// Right edge (exclusive), pixels.
    pub x1: f64,
    /// Bottom edge (exclusive), pixels.
    pub y1: f64,
}

impl Rect {
    /// A rectangle from its corners.
    pub fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Self { x0, y0, x1, y1 }
    }
    /// Whether `(x, y)` lies inside.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }
    pub(super) fn area(&self) -> f64 {
        (self.x1 - self.x0).max(0.0) * (self.y1 - self.y0).max(0.0)
    }

    /// The satellite rectangle a camera standing at `at` (satellite pixels) can see: the ground
    /// up to `range_px` away, in the ±[`VIEW_HALF_ANGLE_DEG`] sector about `facing_deg`
    /// (degrees clockwise from the image's up, i.e. from north on a north-up image) when it is
    /// known, all around otherwise; with a tenth of the range as margin, clipped to the image.
    /// `None` when nothing of it lies in the image, or for non-finite or non-positive input.
    pub fn ground_ahead(
        at: Point2<f64>,
        facing_deg: Option<f64>,
        range_px: f64,
        satellite_size: [u32; 2],
    ) -> Option<Self> {
        if !(at.x.is_finite() && at.y.is_finite() && range_px.is_finite() && range_px > 0.0)
            || facing_deg.is_some_and(|f| !f.is_finite())
        {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (at.x, at.y, at.x, at.y);
        let mut take = |deg: f64| {
            let a = deg.to_radians();
            let (x, y) = (at.x + range_px * a.sin(), at.y - range_px * a.cos());
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        };
        match facing_deg {
            Some(f) => {
                let steps = 20;
                for i in 0..=steps {
                    take(
                        f - VIEW_HALF_ANGLE_DEG
                            + 2.0 * VIEW_HALF_ANGLE_DEG * f64::from(i) / f64::from(steps),
                    );
                }
            }
            None => (0..4).for_each(|q| take(90.0 * f64::from(q))),
        }
        let m = 0.1 * range_px;
        let r = Self::new(
            (x0 - m).max(0.0),
            (y0 - m).max(0.0),
            (x1 + m).min(f64::from(satellite_size[0])),
            (y1 + m).min(f64::from(satellite_size[1])),
        );
        (r.x1 > r.x0 && r.y1 > r.y0).then_some(r)
    }
}

/// Half the horizontal field of view [`Rect::ground_ahead`] allows a camera, degrees: wider
/// than almost any traffic camera's lens (a 100° lens sees ±50°), so a rough heading is enough.
pub const VIEW_HALF_ANGLE_DEG: f64 = 60.0;

/// A hand-picked correspondence: an observed camera pixel and the satellite pixel it shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManualPair {
    /// Observed (distorted) camera pixel.
    pub camera: Point2<f64>,
    /// Satellite pixel.
    pub satellite: Point2<f64>,
}

/// Thresholds of the quality gates (see [`Gate`](super::Gate)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityGates {
    /// Minimum number of distinct inlier pairs.
    pub min_inliers: usize,
    /// Minimum share of tentative matches that are inliers.
    pub min_inlier_ratio: f64,
    /// Minimum area of the inliers' convex hull as a share of the camera image (or ROI).
    pub min_spread: f64,
    /// Largest acceptable median inlier transfer error, satellite pixels.
    pub max_median_error_px: f64,
    /// Largest acceptable transfer error of a manual pair (hint), satellite pixels.
    pub max_manual_error_px: f64,
}

impl Default for QualityGates {
    fn default() -> Self {
        Self {
            min_inliers: 15,
            min_inlier_ratio: 0.10,
            min_spread: 0.05,
            max_median_error_px: 2.0,
            max_manual_error_px: 30.0,
        }
    }
}

/// Options of [`auto_calibrate`](super::auto_calibrate); build with [`AutoCalibOptions::builder`].
#[derive(Debug, Clone, PartialEq)]
pub struct AutoCalibOptions {
    pub(super) features: FeatureMethod,
    pub(super) xfeat_min_cosine: f32,
    pub(super) start_from_manual_pairs: bool,
    pub(super) background: BackgroundOptions,
    pub(super) histogram: HistogramMatching,
    pub(super) asift: AsiftOptions,
    pub(super) satellite_sift: SiftOptions,
    pub(super) matching: MatchOptions,
    pub(super) ransac_threshold_px: f64,
    pub(super) ransac_max_iterations: usize,
    pub(super) seed: u64,
    pub(super) gates: QualityGates,
    pub(super) distortion: Option<RadialDistortion>,
    pub(super) metres_per_pixel: f64,
    pub(super) camera_roi: Option<Rect>,
    pub(super) satellite_roi: Option<Rect>,
    pub(super) manual_pairs: Vec<ManualPair>,
    pub(super) manual_seed_radius_px: f64,
    pub(super) guided_matching: bool,
    pub(super) coarse_max_side_px: u32,
    pub(super) fallback_asift: Option<AsiftOptions>,
    pub(super) ipm_passes: usize,
    pub(super) ipm_search_radius_px: f64,
    pub(super) dense_step_px: u32,
}

impl Default for AutoCalibOptions {
    fn default() -> Self {
        Self {
            features: FeatureMethod::Sift,
            xfeat_min_cosine: 0.6,
            start_from_manual_pairs: false,
            background: BackgroundOptions::default(),
            histogram: HistogramMatching::Grey,
            // A roadside camera sees the ground foreshortened along the image's vertical:
            // compressing horizontally (rotations near 0°) undoes it, so the cheap first stage
            // simulates only those views (8 instead of 28).
            asift: AsiftOptions {
                max_rotation_deg: 20.0,
                ..AsiftOptions::default()
            },
            // The satellite image is often coarser than the camera's near field: upsampling finds
            // the small-scale keypoints the camera resolves.
            satellite_sift: SiftOptions::default(),
            matching: MatchOptions::default(),
            ransac_threshold_px: 3.0,
            ransac_max_iterations: 20_000,
            seed: 0,
            gates: QualityGates::default(),
            distortion: None,
            metres_per_pixel: 1.0,
            camera_roi: None,
            satellite_roi: None,
            manual_pairs: Vec::new(),
            manual_seed_radius_px: 40.0,
            guided_matching: true,
            coarse_max_side_px: 640,
            fallback_asift: Some(AsiftOptions::default()),
            ipm_passes: 1,
            ipm_search_radius_px: 12.0,
            dense_step_px: 6,
        }
    }
}

impl AutoCalibOptions {
    /// A builder starting from the defaults.
    pub fn builder() -> AutoCalibOptionsBuilder {
        AutoCalibOptionsBuilder(Self::default())
    }
    /// The quality gates.
    pub fn gates(&self) -> &QualityGates {
        &self.gates
    }
}

/// Builder of [`AutoCalibOptions`].
#[derive(Debug, Clone)]
pub struct AutoCalibOptionsBuilder(AutoCalibOptions);

impl AutoCalibOptionsBuilder {
    /// The local features detected and matched (default SIFT).
    pub fn features(mut self, f: FeatureMethod) -> Self {
        self.0.features = f;
        self
    }
    /// Smallest descriptor cosine of an XFeat match in the IPM warp (default 0.6: across a
    /// season the right partner of a road-marking keypoint often scores 0.6–0.8, and the
    /// search near `G`'s prediction keeps the wrong ones out).
    pub fn xfeat_min_cosine(mut self, c: f32) -> Self {
        self.0.xfeat_min_cosine = c;
        self
    }
    /// Hint: rough hand-picked pairs (four or more) as the *start*: their homography is the
    /// first `G`, stage 1 is skipped, and stage 2 refines it on image evidence alone; the
    /// result must stay within the manual-pairs gate of them. The pairs are not treated as
    /// truth (a click a metre off does not pull the fit).
    ///
    /// Fewer than four are refused: measured on montreal_c103, a start from two or three
    /// pairs (a similarity or an affine map, SIFT or XFeat) was accepted in 11 of 24 tries,
    /// every one 8.5–25 m off at the pairs held back: two or three pairs cannot check a
    /// homography.
    pub fn hint_pairs(mut self, pairs: Vec<ManualPair>) -> Self {
        self.0.manual_pairs = pairs;
        self.0.start_from_manual_pairs = true;
        self
    }
    /// Background extraction used for [`CameraInput::Frames`](super::CameraInput::Frames) (default: the paper's running
    /// average, α = 0.01, n_t = 70).
    pub fn background(mut self, b: BackgroundOptions) -> Self {
        self.0.background = b;
        self
    }
    /// Histogram matching of the camera background to the satellite image (default grey).
    pub fn histogram_matching(mut self, h: HistogramMatching) -> Self {
        self.0.histogram = h;
        self
    }
    /// ASIFT settings of the camera image.
    pub fn asift(mut self, a: AsiftOptions) -> Self {
        self.0.asift = a;
        self
    }
    /// SIFT settings of the satellite image (seen from above: no view simulation needed).
    pub fn satellite_sift(mut self, s: SiftOptions) -> Self {
        self.0.satellite_sift = s;
        self
    }
    /// Ratio test and mutual check.
    pub fn matching(mut self, m: MatchOptions) -> Self {
        self.0.matching = m;
        self
    }
    /// RANSAC inlier threshold τ_z in satellite pixels (default 3).
    pub fn ransac_threshold_px(mut self, t: f64) -> Self {
        self.0.ransac_threshold_px = t;
        self
    }
    /// Upper bound on RANSAC iterations (default 20 000).
    pub fn ransac_max_iterations(mut self, n: usize) -> Self {
        self.0.ransac_max_iterations = n;
        self
    }
    /// Seed of RANSAC's sampler (default 0).
    pub fn seed(mut self, seed: u64) -> Self {
        self.0.seed = seed;
        self
    }
    /// The quality-gate thresholds.
    pub fn gates(mut self, g: QualityGates) -> Self {
        self.0.gates = g;
        self
    }
    /// The camera's known radial distortion (e.g. fitted on trajectories); keypoints are
    /// corrected with it before the homography is fitted. Default: none.
    pub fn distortion(mut self, d: RadialDistortion) -> Self {
        self.0.distortion = Some(d);
        self
    }
    /// ι, metres per satellite pixel, stored in the calibration (default 1.0, i.e. "metres" are
    /// satellite pixels until the scale is known).
    pub fn metres_per_pixel(mut self, m: f64) -> Self {
        self.0.metres_per_pixel = m;
        self
    }
    /// Hint: only camera keypoints inside this rectangle are used (e.g. the road, no sky).
    pub fn camera_roi(mut self, r: Rect) -> Self {
        self.0.camera_roi = Some(r);
        self
    }
    /// Hint: only satellite keypoints inside this rectangle are used (the area the camera sees).
    pub fn satellite_roi(mut self, r: Rect) -> Self {
        self.0.satellite_roi = Some(r);
        self
    }
    /// Hint: a few hand-picked pairs. With four or more, their homography seeds the matching
    /// (matches farther than `seed_radius_px` from it are dropped); with any number they
    /// validate the result (gate [`Gate::ManualPairs`](super::Gate::ManualPairs)).
    pub fn manual_pairs(mut self, pairs: Vec<ManualPair>, seed_radius_px: f64) -> Self {
        self.0.manual_pairs = pairs;
        self.0.manual_seed_radius_px = seed_radius_px;
        self
    }
    /// Guided matching after the first fit when the IPM stage is off (default on).
    pub fn guided_matching(mut self, on: bool) -> Self {
        self.0.guided_matching = on;
        self
    }
    /// Stage 1 runs ASIFT on the camera image downscaled to this many pixels on its longer
    /// side (default 640; 0 = full resolution). It only has to find a first `G`: the IPM stage
    /// then works at full resolution.
    pub fn coarse_max_side_px(mut self, px: u32) -> Self {
        self.0.coarse_max_side_px = px;
        self
    }
    /// The ASIFT views tried at full resolution when stage 1 finds too few inliers (default:
    /// all 28 views of tilts up to 4; `None`: no second try).
    pub fn fallback_asift(mut self, a: Option<AsiftOptions>) -> Self {
        self.0.fallback_asift = a;
        self
    }
    /// Passes of the IPM stage (default 1, 0 = off): the camera background warped into the
    /// satellite frame with the current `G`, SIFT matched near `G`'s predictions, `G` refitted.
    pub fn ipm_passes(mut self, n: usize) -> Self {
        self.0.ipm_passes = n;
        self
    }
    /// Dense patch matching in the final IPM warp (default 6): in every `step_px` × `step_px`
    /// cell of the satellite image the camera sees, its most corner-like pixel is located in
    /// the warped camera view by normalised cross-correlation (15×15 patch, ZNCC ≥ 0.8). 0 = off.
    pub fn dense_step_px(mut self, step_px: u32) -> Self {
        self.0.dense_step_px = step_px;
        self
    }
    /// How far from where the current `G` puts it the first IPM pass looks for a keypoint's
    /// partner, satellite pixels (default 12; later passes use at most 2 τ_z).
    pub fn ipm_search_radius_px(mut self, r: f64) -> Self {
        self.0.ipm_search_radius_px = r;
        self
    }
    /// Checks the options.
    pub fn build(self) -> Result<AutoCalibOptions, AutoCalibError> {
        let o = &self.0;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(AutoCalibError::InvalidOption(format!(
                    "{name} must be a positive number, got {v}"
                )))
            }
        };
        positive("ransac_threshold_px", o.ransac_threshold_px)?;
        positive("metres_per_pixel", o.metres_per_pixel)?;
        positive("manual seed_radius_px", o.manual_seed_radius_px)?;
        positive("ipm_search_radius_px", o.ipm_search_radius_px)?;
        if !(o.xfeat_min_cosine > -1.0 && o.xfeat_min_cosine < 1.0) {
            return Err(AutoCalibError::InvalidOption(format!(
                "xfeat_min_cosine must be in (-1, 1), got {}",
                o.xfeat_min_cosine
            )));
        }
        if o.start_from_manual_pairs && o.manual_pairs.len() < 4 {
            return Err(AutoCalibError::InvalidOption(format!(
                "hint pairs: {} given, at least 4 are needed for a first homography (give 4 or more rough camera ↔ satellite pairs, or none)",
                o.manual_pairs.len()
            )));
        }
        if let Some(f) = &o.fallback_asift {
            f.views()?;
        }
        if !(o.matching.ratio > 0.0 && o.matching.ratio <= 1.0) {
            return Err(AutoCalibError::InvalidOption(format!(
                "matching ratio must be in (0, 1], got {}",
                o.matching.ratio
            )));
        }
        o.asift.views()?;
        if let Some(d) = &o.distortion {
            d.validate()?;
        }
        for (name, r) in [
            ("camera_roi", o.camera_roi),
            ("satellite_roi", o.satellite_roi),
        ] {
            if let Some(r) = r
                && r.area() <= 0.0
            {
                return Err(AutoCalibError::InvalidOption(format!(
                    "{name} {r:?} is empty"
                )));
            }
        }
        if o.gates.min_inliers < 4 {
            return Err(AutoCalibError::InvalidOption(format!(
                "gate min_inliers must be at least 4 (a homography needs 4 pairs), got {}",
                o.gates.min_inliers
            )));
        }
        Ok(self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ground_ahead_of_a_camera_is_the_sector_it_faces() {
        let at = Point2::new(500.0, 500.0);
        // Facing north (up): the ground above the camera, 400 px deep.
        let up = Rect::ground_ahead(at, Some(0.0), 400.0, [1000, 1000]).unwrap();
        assert!(up.contains(500.0, 150.0) && up.contains(500.0, 510.0));
        assert!(!up.contains(500.0, 700.0));
        assert!((up.y0 - 60.0).abs() < 1e-9, "{up:?}");
        // Facing east (90°): to the right.
        let east = Rect::ground_ahead(at, Some(90.0), 400.0, [1000, 1000]).unwrap();
        assert!(east.contains(850.0, 500.0) && !east.contains(200.0, 500.0));
        // No heading: all around, clipped to the image.
        let all = Rect::ground_ahead(at, None, 800.0, [1000, 1000]).unwrap();
        assert_eq!((all.x0, all.y0, all.x1, all.y1), (0.0, 0.0, 1000.0, 1000.0));
        // Off the image and facing away: nothing.
        assert!(
            Rect::ground_ahead(Point2::new(-900.0, 500.0), Some(270.0), 400.0, [1000, 1000])
                .is_none()
        );
        assert!(Rect::ground_ahead(at, Some(f64::NAN), 400.0, [1000, 1000]).is_none());
    }

    #[test]
    fn options_are_validated() {
        assert!(
            AutoCalibOptions::builder()
                .ransac_threshold_px(0.0)
                .build()
                .is_err()
        );
        assert!(
            AutoCalibOptions::builder()
                .metres_per_pixel(-1.0)
                .build()
                .is_err()
        );
        assert!(
            AutoCalibOptions::builder()
                .camera_roi(Rect::new(5.0, 5.0, 5.0, 9.0))
                .build()
                .is_err()
        );
        let g = QualityGates {
            min_inliers: 3,
            ..QualityGates::default()
        };
        assert!(AutoCalibOptions::builder().gates(g).build().is_err());
        assert!(AutoCalibOptions::builder().build().is_ok());
    }
}
