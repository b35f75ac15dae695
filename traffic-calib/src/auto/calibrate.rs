//! `auto_calibrate`: background → histogram matching → ASIFT → matching → RANSAC → quality gates.

use image::{GrayImage, RgbImage};

use super::features::{AsiftOptions, Features, SiftOptions, asift, sift};
use super::ipm;
use super::matching::{MatchOptions, match_features};
use super::prepare::{
    BackgroundOptions, extract_background, grey_std_dev, histogram_matching_lut, to_grey,
};
use super::{AutoCalibError, Gate};

use crate::{
    Calibration, CalibrationMethod, CalibrationQuality, Homography, Point2, RadialDistortion,
    RansacConfig, RansacResult, ransac_homography,
};

/// The camera side of [`auto_calibrate`]: raw frames (a background is extracted from them) or an
/// already extracted background.
#[derive(Debug, Clone, Copy)]
pub enum CameraInput<'a> {
    /// A frame sequence of the fixed camera.
    Frames(&'a [RgbImage]),
    /// A background image (no road users) of the camera.
    Background(&'a RgbImage),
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
    fn area(&self) -> f64 {
        (self.x1 - self.x0).max(0.0) * (self.y1 - self.y0).max(0.0)
    }
}

/// A hand-picked correspondence: an observed camera pixel and the satellite pixel it shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManualPair {
    /// Observed (distorted) camera pixel.
    pub camera: Point2<f64>,
    /// Satellite pixel.
    pub satellite: Point2<f64>,
}

/// Thresholds of the quality gates (see [`Gate`]).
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

/// Options of [`auto_calibrate`]; build with [`AutoCalibOptions::builder`].
#[derive(Debug, Clone, PartialEq)]
pub struct AutoCalibOptions {
    background: BackgroundOptions,
    histogram: HistogramMatching,
    asift: AsiftOptions,
    satellite_sift: SiftOptions,
    matching: MatchOptions,
    ransac_threshold_px: f64,
    ransac_max_iterations: usize,
    seed: u64,
    gates: QualityGates,
    distortion: Option<RadialDistortion>,
    metres_per_pixel: f64,
    camera_roi: Option<Rect>,
    satellite_roi: Option<Rect>,
    manual_pairs: Vec<ManualPair>,
    manual_seed_radius_px: f64,
    guided_matching: bool,
    coarse_max_side_px: u32,
    fallback_asift: Option<AsiftOptions>,
    ipm_passes: usize,
    ipm_search_radius_px: f64,
    dense_step_px: u32,
}

impl Default for AutoCalibOptions {
    fn default() -> Self {
        Self {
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
    /// Background extraction used for [`CameraInput::Frames`] (default: the paper's running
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
    /// validate the result (gate [`Gate::ManualPairs`]).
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

/// One tentative correspondence offered to RANSAC. Coordinates are continuous pixel
/// coordinates, those of `G`: pixel (i, j) covers [i, i+1) × [j, j+1), its centre is
/// (i + ½, j + ½) (SIFT keypoints, reported with centres at integers, are shifted by ½).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMatch {
    /// Observed camera pixel of the keypoint.
    pub camera: Point2<f64>,
    /// The same pixel with the distortion corrected (what `G` maps).
    pub camera_undistorted: Point2<f64>,
    /// Satellite pixel.
    pub satellite: Point2<f64>,
    /// Transfer error |G·camera_undistorted − satellite| under the result, satellite pixels.
    pub error_px: f64,
    /// Descriptor distance of the pair (NaN for a dense patch match, which has no descriptor).
    pub descriptor_distance: f32,
    /// Whether the final fit counts it as an inlier.
    pub inlier: bool,
}

/// Figures of one automatic calibration, for a report or a log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutoReport {
    /// Keypoints in the camera background (all ASIFT views, ROI applied).
    pub camera_keypoints: usize,
    /// Keypoints in the satellite image (ROI applied).
    pub satellite_keypoints: usize,
    /// Tentative matches after ratio test, mutual check and manual seeding.
    pub tentative_matches: usize,
    /// Distinct inlier pairs among the tentative matches (first RANSAC).
    pub inliers: usize,
    /// `inliers / tentative_matches`.
    pub inlier_ratio: f64,
    /// Inliers of the final fit, after the IPM stage or guided matching (equal to `inliers`
    /// without them).
    pub final_inliers: usize,
    /// Convex-hull area of the final inliers / area of the camera image (or ROI).
    pub spread: f64,
    /// Median inlier transfer error, satellite pixels.
    pub median_error_px: f64,
    /// Largest transfer error of the manual pairs (NaN without manual pairs).
    pub manual_max_error_px: f64,
    /// RANSAC iterations (of the final fit).
    pub ransac_iterations: usize,
    /// Tentative matches the IPM stage found in the warped camera view (0 without it).
    pub ipm_matches: usize,
    /// Tentative dense patch matches (ZNCC) in the final warp (0 without them).
    pub dense_matches: usize,
    /// Whether the cheap first ASIFT found too little and the fallback view set ran.
    pub used_fallback: bool,
    /// Whether the automatic stage 1 found too little and the manual pairs' homography was
    /// the first `G` the IPM stage refined.
    pub seeded_by_manual_pairs: bool,
}

/// The full result of [`auto_calibrate_detailed`].
#[derive(Debug, Clone)]
pub struct AutoCalibration {
    /// The calibration (method [`CalibrationMethod::SgIpm`]).
    pub calibration: Calibration,
    /// The camera background the features were taken from (before histogram matching).
    pub background: RgbImage,
    /// Every tentative match with its residual and inlier flag.
    pub matches: Vec<PointMatch>,
    /// Figures and gate measurements.
    pub report: AutoReport,
}

const MIN_SIDE: u32 = 48;
const MIN_STD_DEV: f64 = 2.0;
const MIN_KEYPOINTS: usize = 8;

fn check_image(what: &'static str, img: &GrayImage) -> Result<(), AutoCalibError> {
    if img.width() < MIN_SIDE || img.height() < MIN_SIDE {
        return Err(AutoCalibError::ImageTooSmall {
            what,
            width: img.width(),
            height: img.height(),
            min: MIN_SIDE,
        });
    }
    let std_dev = grey_std_dev(img);
    if std_dev < MIN_STD_DEV {
        return Err(AutoCalibError::NoTexture {
            what,
            std_dev,
            min: MIN_STD_DEV,
        });
    }
    Ok(())
}

/// Calibrates a camera against a satellite image of the same place (SG-IPM): returns the
/// camera → satellite homography `G` or an error that names the step or quality gate that
/// refused.
pub fn auto_calibrate(
    camera: CameraInput<'_>,
    satellite: &RgbImage,
    options: &AutoCalibOptions,
) -> Result<Calibration, AutoCalibError> {
    auto_calibrate_detailed(camera, satellite, options).map(|r| r.calibration)
}

/// [`auto_calibrate`] that also returns the background, every match and the report (for the
/// overlay image and for diagnostics).
pub fn auto_calibrate_detailed(
    camera: CameraInput<'_>,
    satellite: &RgbImage,
    options: &AutoCalibOptions,
) -> Result<AutoCalibration, AutoCalibError> {
    let background = match camera {
        CameraInput::Frames(frames) => extract_background(frames, &options.background)?,
        CameraInput::Background(b) => b.clone(),
    };
    let (cw, ch) = background.dimensions();
    let camera_grey = to_grey(&background);
    let satellite_grey = to_grey(satellite);
    check_image("camera background", &camera_grey)?;
    check_image("satellite image", &satellite_grey)?;
    let distortion = options
        .distortion
        .unwrap_or_else(|| RadialDistortion::none(cw, ch));

    let camera_prepared = match options.histogram {
        HistogramMatching::Off => camera_grey,
        HistogramMatching::Grey => {
            let in_roi = |r: &Option<Rect>, x: u32, y: u32| {
                r.is_none_or(|r| r.contains(f64::from(x), f64::from(y)))
            };
            let hist = |img: &GrayImage, roi: &Option<Rect>| {
                let mut h = [0u64; 256];
                for (x, y, p) in img.enumerate_pixels() {
                    if in_roi(roi, x, y) {
                        h[usize::from(p.0[0])] += 1;
                    }
                }
                h
            };
            let lut = histogram_matching_lut(
                &hist(&camera_grey, &options.camera_roi),
                &hist(&satellite_grey, &options.satellite_roi),
            );
            let mut out = camera_grey;
            for v in out.iter_mut() {
                *v = lut[usize::from(*v)];
            }
            out
        }
    };

    let (cam_features, sat_features) = rayon::join(
        || camera_asift(&camera_prepared, &options.asift, options.coarse_max_side_px),
        || sift(&satellite_grey, &options.satellite_sift),
    );
    let mut sat_features: Features = sat_features.map_err(|e| rename(e, "satellite image"))?;
    if let Some(r) = options.satellite_roi {
        sat_features.retain(|k| r.contains(k.x + 0.5, k.y + 0.5));
    }
    if sat_features.len() < MIN_KEYPOINTS {
        return Err(AutoCalibError::TooFewFeatures {
            what: "satellite image",
            found: sat_features.len(),
            min: MIN_KEYPOINTS,
        });
    }
    let manual_und: Vec<(Point2<f64>, Point2<f64>)> = options
        .manual_pairs
        .iter()
        .map(|p| (distortion.undistort(p.camera), p.satellite))
        .collect();
    let config = RansacConfig::new()
        .threshold(options.ransac_threshold_px)
        .max_iterations(options.ransac_max_iterations)
        .seed(options.seed);

    // Stage 1: ASIFT of the (downscaled) camera view against the satellite, only to find a
    // first G; the full view set at full resolution if the cheap one finds too little.
    let cam_features = cam_features.map_err(|e| rename(e, "camera background"))?;
    let mut used_fallback = false;
    let stage1 = match global_stage(
        cam_features,
        &sat_features,
        &distortion,
        &manual_und,
        &config,
        options,
    ) {
        Err(e) if is_weak_evidence(&e) && options.fallback_asift.is_some() => {
            used_fallback = true;
            let fallback = options.fallback_asift.as_ref().unwrap_or(&options.asift);
            let cam = camera_asift(&camera_prepared, fallback, 0)
                .map_err(|e| rename(e, "camera background"))?;
            global_stage(
                cam,
                &sat_features,
                &distortion,
                &manual_und,
                &config,
                options,
            )
        }
        other => other,
    };
    // Too little for a G of its own, but a person gave four or more pairs: their homography is
    // the first G, and the IPM stage refines it (judged by the min_inliers gate afterwards).
    let mut seeded = false;
    let (cam_features, global) = match stage1 {
        Ok(found) => found,
        Err(e) if is_weak_evidence(&e) && manual_und.len() >= 4 && options.ipm_passes > 0 => {
            seeded = true;
            (
                Features::default(),
                seed_stage(&manual_und, &options.manual_pairs)?,
            )
        }
        Err(e) => return Err(e),
    };
    let Global {
        matches: global_matches,
        result: first,
    } = global;
    let first_inliers = first.inlier_count;
    let tentative = global_matches.len();
    let first_ratio = first_inliers as f64 / tentative as f64;
    let mut g = first.model.clone();
    let mut result = first;
    let mut matches = global_matches.clone();
    if options.guided_matching && options.ipm_passes == 0 {
        let guided = guided_matches(
            &g,
            &matches,
            &cam_features,
            &sat_features,
            &distortion,
            options,
        );
        if guided.len() > matches.len() {
            let src: Vec<Point2<f64>> = guided.iter().map(|m| m.camera_undistorted).collect();
            let dst: Vec<Point2<f64>> = guided.iter().map(|m| m.satellite).collect();
            let second = ransac_homography(&src, &dst, &config)?;
            if second.inlier_count >= result.inlier_count {
                g = second.model.clone();
                matches = guided;
                result = second;
                set_flags(&mut matches, &result);
            }
        }
    }

    // Stage 2 (IPM): warp the camera into the satellite frame with the current G and match
    // nadir against nadir near G's predictions; repeat with the improved G.
    let warp_with = |g: &Homography, matches: &[PointMatch]| {
        // The side of G's horizon the ground lies on, from an inlier.
        let side = matches
            .iter()
            .find(|m| m.inlier)
            .map(|m| g.depth_sign(m.camera_undistorted))?;
        ipm::warp_to_satellite(
            &camera_prepared,
            g,
            &distortion,
            side,
            options.camera_roi,
            options.satellite_roi,
            satellite.width(),
            satellite.height(),
        )
    };
    // The warp of the last pass, kept while G is unchanged (the dense stage reuses it).
    let mut last_warp = None;
    let mut ipm_matches = 0;
    for pass in 0..options.ipm_passes {
        let radius = if pass == 0 && seeded {
            // The seed is only as good as the clicks: search as far as it is trusted.
            options
                .ipm_search_radius_px
                .max(options.manual_seed_radius_px)
        } else if pass == 0 {
            options.ipm_search_radius_px
        } else {
            options
                .ipm_search_radius_px
                .min(2.0 * options.ransac_threshold_px)
        };
        let Some(warp) = warp_with(&g, &matches) else {
            break;
        };
        let warped = ipm::warp_features(&warp, &options.satellite_sift)
            .map_err(|e| rename(e, "camera background warped to the satellite frame"))?;
        let local = ipm::local_matches(&warped, &sat_features, radius, options.matching.ratio);
        let mut candidates: Vec<PointMatch> = local
            .iter()
            .filter_map(|m| {
                let (camera, camera_undistorted) =
                    ipm::camera_point(&g, &distortion, &warped.keypoints()[m.query])?;
                if options
                    .camera_roi
                    .is_some_and(|r| !r.contains(camera.x, camera.y))
                {
                    return None;
                }
                let s = sat_features.keypoints()[m.train];
                Some(PointMatch {
                    camera,
                    camera_undistorted,
                    satellite: continuous(&s),
                    descriptor_distance: m.distance,
                    error_px: f64::INFINITY,
                    inlier: false,
                })
            })
            .collect();
        let found = candidates.len();
        // The global matches at satellite keypoints the warp did not match stay candidates.
        let key = |p: &Point2<f64>| ((p.x * 2.0).round() as i64, (p.y * 2.0).round() as i64);
        let taken: std::collections::HashSet<(i64, i64)> =
            candidates.iter().map(|m| key(&m.satellite)).collect();
        candidates.extend(
            global_matches
                .iter()
                .filter(|m| !taken.contains(&key(&m.satellite)))
                .copied(),
        );
        dedup_pairs(&mut candidates);
        if candidates.len() < MIN_MATCHES {
            last_warp = Some(warp);
            break;
        }
        let src: Vec<Point2<f64>> = candidates.iter().map(|m| m.camera_undistorted).collect();
        let dst: Vec<Point2<f64>> = candidates.iter().map(|m| m.satellite).collect();
        let refined = ransac_homography(&src, &dst, &config)?;
        if refined.inlier_count < result.inlier_count {
            last_warp = Some(warp);
            break;
        }
        g = refined.model.clone();
        matches = candidates;
        result = refined;
        set_flags(&mut matches, &result);
        ipm_matches = found;
    }

    // Dense patch matching in the final warp: a correspondence per textured satellite cell.
    let mut dense_count = 0;
    if options.dense_step_px > 0
        && let Some(warp) = last_warp.or_else(|| warp_with(&g, &matches))
    {
        let search = options.ransac_threshold_px.ceil() as u32 + 1;
        let dense = ipm::dense_matches(&satellite_grey, &warp, options.dense_step_px, search);
        let mut candidates: Vec<PointMatch> = dense
            .iter()
            .filter_map(|m| {
                let half = nalgebra::Vector2::new(0.5, 0.5);
                let camera_undistorted = g.apply_inverse(m.warp + half).ok()?;
                let camera = distortion.distort(camera_undistorted).ok()?;
                if options
                    .camera_roi
                    .is_some_and(|r| !r.contains(camera.x, camera.y))
                {
                    return None;
                }
                Some(PointMatch {
                    camera,
                    camera_undistorted,
                    satellite: m.satellite + nalgebra::Vector2::new(0.5, 0.5),
                    descriptor_distance: f32::NAN,
                    error_px: f64::INFINITY,
                    inlier: false,
                })
            })
            .collect();
        let found = candidates.len();
        candidates.extend(matches.iter().copied());
        dedup_pairs(&mut candidates);
        let src: Vec<Point2<f64>> = candidates.iter().map(|m| m.camera_undistorted).collect();
        let dst: Vec<Point2<f64>> = candidates.iter().map(|m| m.satellite).collect();
        let refined = ransac_homography(&src, &dst, &config)?;
        if refined.inlier_count >= result.inlier_count {
            g = refined.model.clone();
            matches = candidates;
            result = refined;
            set_flags(&mut matches, &result);
            dense_count = found;
        }
    }

    if seeded && result.inlier_count < options.gates.min_inliers {
        return Err(gate_error(
            Gate::MinInliers,
            result.inlier_count as f64,
            options.gates.min_inliers as f64,
            format!(
                "the automatic matching found too little on its own, and refining the {} manual \
                 pairs by inverse perspective mapping found only {} inliers, {} fewer than the {} \
                 required; the ground may be seen too obliquely to match",
                manual_und.len(),
                result.inlier_count,
                options.gates.min_inliers - result.inlier_count,
                options.gates.min_inliers
            ),
        ));
    }
    let roi_area = options
        .camera_roi
        .map(|r| {
            Rect::new(
                r.x0.max(0.0),
                r.y0.max(0.0),
                r.x1.min(f64::from(cw)),
                r.y1.min(f64::from(ch)),
            )
            .area()
        })
        .unwrap_or(f64::from(cw) * f64::from(ch));
    let inlier_pts: Vec<Point2<f64>> = matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.camera_undistorted)
        .collect();
    let hull = convex_hull(&inlier_pts);
    let spread = polygon_area(&hull) / roi_area.max(1.0);
    let mut inlier_errors: Vec<f64> = matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.error_px)
        .collect();
    inlier_errors.sort_by(f64::total_cmp);
    let median_error_px = if inlier_errors.is_empty() {
        f64::INFINITY
    } else {
        inlier_errors[inlier_errors.len() / 2]
    };
    let manual_max_error_px = manual_und
        .iter()
        .map(|(c, s)| g.transfer_error(*c, *s))
        .fold(f64::NAN, f64::max);
    let report = AutoReport {
        camera_keypoints: cam_features.len(),
        satellite_keypoints: sat_features.len(),
        tentative_matches: tentative,
        inliers: first_inliers,
        inlier_ratio: first_ratio,
        final_inliers: inlier_pts.len(),
        spread,
        median_error_px,
        manual_max_error_px,
        ransac_iterations: result.iterations,
        ipm_matches,
        dense_matches: dense_count,
        used_fallback,
        seeded_by_manual_pairs: seeded,
    };
    check_gates(
        &g,
        &hull,
        &inlier_pts,
        &report,
        &options.gates,
        !manual_und.is_empty(),
    )?;

    let quality = CalibrationQuality::from_errors(&result.residuals, &result.inliers);
    let calibration = Calibration::new(
        g,
        distortion,
        options.metres_per_pixel,
        [cw, ch],
        [satellite.width(), satellite.height()],
        CalibrationMethod::SgIpm,
    )?
    .with_quality(quality);
    Ok(AutoCalibration {
        calibration,
        background,
        matches,
        report,
    })
}

const MIN_MATCHES: usize = 8;

/// A keypoint's position (pixel centres at integers, as SIFT reports them) in the continuous
/// pixel coordinates of `G` and the rest of the crate: pixel (i, j) covers [i, i+1) × [j, j+1).
fn continuous(k: &super::features::Keypoint) -> Point2<f64> {
    Point2::new(k.x + 0.5, k.y + 0.5)
}

/// The stage-1 result: tentative matches (inlier flags and residuals set) and their RANSAC.
struct Global {
    matches: Vec<PointMatch>,
    result: RansacResult<Homography>,
}

fn set_flags(matches: &mut [PointMatch], result: &RansacResult<Homography>) {
    for (m, (&inl, &e)) in matches
        .iter_mut()
        .zip(result.inliers.iter().zip(&result.residuals))
    {
        m.inlier = inl;
        m.error_px = e;
    }
}

/// Camera views with a longer side below this are upsampled 2× for their features, pixels.
const SMALL_VIEW_PX: u32 = 640;

/// ASIFT of the camera image, on a copy downscaled to `max_side_px` on its longer side when it
/// is larger (0: full resolution); keypoints in the full image's pixels.
fn camera_asift(
    camera: &GrayImage,
    options: &AsiftOptions,
    max_side_px: u32,
) -> Result<Features, AutoCalibError> {
    let (w, h) = camera.dimensions();
    let long = w.max(h);
    // A small view (low-resolution video) is doubled first, as Lowe's SIFT does: its finest
    // octave then holds keypoints that the image alone is too coarse to give.
    let target = if long < SMALL_VIEW_PX {
        2 * long
    } else if max_side_px == 0 {
        long
    } else {
        long.min(max_side_px)
    };
    if target == long {
        return asift(camera, options);
    }
    let f = f64::from(target) / f64::from(long);
    let sw = ((f64::from(w) * f).round() as u32).max(1);
    let sh = ((f64::from(h) * f).round() as u32).max(1);
    let filter = if f > 1.0 {
        image::imageops::FilterType::CatmullRom
    } else {
        image::imageops::FilterType::Triangle
    };
    let small = image::imageops::resize(camera, sw, sh, filter);
    let mut features = asift(&small, options)?;
    features.scale_positions(f64::from(w) / f64::from(sw), f64::from(h) / f64::from(sh));
    Ok(features)
}

/// The manual pairs as stage 1: their homography and the pairs themselves (flagged inliers, so
/// the IPM stage knows which side of the horizon the ground is on; inlier count 0, so any
/// refinement replaces them).
fn seed_stage(
    manual_und: &[(Point2<f64>, Point2<f64>)],
    pairs: &[ManualPair],
) -> Result<Global, AutoCalibError> {
    let (src, dst): (Vec<_>, Vec<_>) = manual_und.iter().copied().unzip();
    let model = Homography::from_correspondences(&src, &dst)?;
    let residuals: Vec<f64> = manual_und
        .iter()
        .map(|(c, s)| model.transfer_error(*c, *s))
        .collect();
    let matches: Vec<PointMatch> = pairs
        .iter()
        .zip(manual_und)
        .zip(&residuals)
        .map(|((p, (c, s)), &e)| PointMatch {
            camera: p.camera,
            camera_undistorted: *c,
            satellite: *s,
            error_px: e,
            descriptor_distance: f32::NAN,
            inlier: true,
        })
        .collect();
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let n = matches.len();
    Ok(Global {
        matches,
        result: RansacResult {
            model,
            inliers: vec![true; n],
            rms_error: (sorted.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt(),
            median_error: sorted[n / 2],
            residuals,
            inlier_count: 0,
            inlier_ratio: 0.0,
            iterations: 0,
        },
    })
}

/// Whether an error only says the evidence was thin (worth a more thorough try).
fn is_weak_evidence(e: &AutoCalibError) -> bool {
    matches!(
        e,
        AutoCalibError::TooFewFeatures {
            what: "camera background",
            ..
        } | AutoCalibError::TooFewMatches { .. }
            | AutoCalibError::GateFailed {
                gate: Gate::MinInliers | Gate::InlierRatio,
                ..
            }
    )
}

/// Stage 1: global ratio-test + mutual matching of the camera features against the satellite,
/// manual seeding, RANSAC, and the evidence gates.
fn global_stage(
    mut cam_features: Features,
    sat_features: &Features,
    distortion: &RadialDistortion,
    manual_und: &[(Point2<f64>, Point2<f64>)],
    config: &RansacConfig,
    options: &AutoCalibOptions,
) -> Result<(Features, Global), AutoCalibError> {
    if let Some(r) = options.camera_roi {
        cam_features.retain(|k| r.contains(k.x + 0.5, k.y + 0.5));
    }
    if cam_features.len() < MIN_KEYPOINTS {
        return Err(AutoCalibError::TooFewFeatures {
            what: "camera background",
            found: cam_features.len(),
            min: MIN_KEYPOINTS,
        });
    }
    let raw = match_features(&cam_features, sat_features, &options.matching);
    let mut matches: Vec<PointMatch> = raw
        .iter()
        .map(|m| {
            let k = cam_features.keypoints()[m.query];
            let s = sat_features.keypoints()[m.train];
            let camera = continuous(&k);
            PointMatch {
                camera,
                camera_undistorted: distortion.undistort(camera),
                satellite: continuous(&s),
                descriptor_distance: m.distance,
                error_px: f64::INFINITY,
                inlier: false,
            }
        })
        .collect();
    // SIFT reports a keypoint once per dominant orientation: keep one pair per location.
    dedup_pairs(&mut matches);
    if manual_und.len() >= 4 {
        let (src, dst): (Vec<_>, Vec<_>) = manual_und.iter().copied().unzip();
        let seed = Homography::from_correspondences(&src, &dst)?;
        let r = options.manual_seed_radius_px;
        matches.retain(|m| seed.transfer_error(m.camera_undistorted, m.satellite) < r);
    }
    if matches.len() < MIN_MATCHES {
        return Err(AutoCalibError::TooFewMatches {
            found: matches.len(),
            min: MIN_MATCHES,
        });
    }
    let src: Vec<Point2<f64>> = matches.iter().map(|m| m.camera_undistorted).collect();
    let dst: Vec<Point2<f64>> = matches.iter().map(|m| m.satellite).collect();
    let result = ransac_homography(&src, &dst, config)?;
    set_flags(&mut matches, &result);
    let ratio = result.inlier_count as f64 / matches.len() as f64;
    // The evidence gates judge these unguided matches: later stages search near G's
    // predictions, so their matches agree with G by construction.
    check_evidence(result.inlier_count, matches.len(), ratio, &options.gates)?;
    Ok((cam_features, Global { matches, result }))
}

fn rename(e: AutoCalibError, what: &'static str) -> AutoCalibError {
    match e {
        AutoCalibError::Sift { message, .. } => AutoCalibError::Sift { what, message },
        other => other,
    }
}

/// Drops pairs whose camera and satellite points both repeat an earlier pair within 0.5 px.
fn dedup_pairs(matches: &mut Vec<PointMatch>) {
    let key = |m: &PointMatch| {
        (
            (m.camera.x * 2.0).round() as i64,
            (m.camera.y * 2.0).round() as i64,
            (m.satellite.x * 2.0).round() as i64,
            (m.satellite.y * 2.0).round() as i64,
        )
    };
    let mut seen = std::collections::HashSet::new();
    matches.retain(|m| seen.insert(key(m)));
}

fn gate_error(gate: Gate, measured: f64, required: f64, detail: String) -> AutoCalibError {
    AutoCalibError::GateFailed {
        gate,
        measured,
        required,
        detail,
    }
}

fn check_evidence(
    inliers: usize,
    tentative: usize,
    ratio: f64,
    gates: &QualityGates,
) -> Result<(), AutoCalibError> {
    if inliers < gates.min_inliers {
        return Err(gate_error(
            Gate::MinInliers,
            inliers as f64,
            gates.min_inliers as f64,
            format!(
                "{inliers} distinct inliers of {tentative} tentative matches, {} fewer than the {} required; \
                 the images may not show the same place, or try a camera/satellite ROI hint",
                gates.min_inliers - inliers,
                gates.min_inliers
            ),
        ));
    }
    if ratio < gates.min_inlier_ratio {
        return Err(gate_error(
            Gate::InlierRatio,
            ratio,
            gates.min_inlier_ratio,
            format!(
                "only {:.1}% of {tentative} tentative matches are inliers, {:.1} points below the {:.1}% required",
                100.0 * ratio,
                100.0 * (gates.min_inlier_ratio - ratio),
                100.0 * gates.min_inlier_ratio
            ),
        ));
    }
    Ok(())
}

/// Guided matching: with the first `G`, every camera keypoint looks for the satellite keypoint
/// near `G(camera)` (within 2τ) with the closest descriptor, accepted when that distance is no
/// worse than the 90th percentile of the first inliers' distances. Recovers the correct pairs the
/// global ratio test dropped (repetitive texture, strong foreshortening); one pair per satellite
/// keypoint, the tentative matches kept.
fn guided_matches(
    g: &Homography,
    matches: &[PointMatch],
    cam: &Features,
    sat: &Features,
    distortion: &RadialDistortion,
    options: &AutoCalibOptions,
) -> Vec<PointMatch> {
    let mut inlier_d: Vec<f32> = matches
        .iter()
        .filter(|m| m.inlier)
        .map(|m| m.descriptor_distance)
        .collect();
    if inlier_d.is_empty() {
        return matches.to_vec();
    }
    inlier_d.sort_by(f32::total_cmp);
    let max_d = inlier_d[(inlier_d.len() * 9 / 10).min(inlier_d.len() - 1)];
    let radius = 2.0 * options.ransac_threshold_px;
    let cell = radius.max(1.0);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> =
        std::collections::HashMap::new();
    for (j, k) in sat.keypoints().iter().enumerate() {
        grid.entry(((k.x / cell).floor() as i64, (k.y / cell).floor() as i64))
            .or_default()
            .push(j);
    }
    let ground_side = {
        let m = g.matrix();
        let c = matches
            .iter()
            .find(|m| m.inlier)
            .map(|m| m.camera_undistorted);
        c.map(|p| (m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)]).signum())
            .unwrap_or(1.0)
    };
    // best[j] = (descriptor distance, camera keypoint) for satellite keypoint j.
    let mut best: std::collections::HashMap<usize, (f32, usize)> = std::collections::HashMap::new();
    for (i, k) in cam.keypoints().iter().enumerate() {
        let q = distortion.undistort(continuous(k));
        if g.depth_sign(q) != ground_side {
            continue;
        }
        // Back to the keypoints' convention (centres at integers) for the grid.
        let Ok(s) = g.apply(q).map(|s| Point2::new(s.x - 0.5, s.y - 0.5)) else {
            continue;
        };
        let (cx, cy) = ((s.x / cell).floor() as i64, (s.y / cell).floor() as i64);
        let mut cand: Option<(f32, usize)> = None;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let Some(list) = grid.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &j in list {
                    let sk = sat.keypoints()[j];
                    if (sk.x - s.x).hypot(sk.y - s.y) > radius {
                        continue;
                    }
                    let d: f32 = cam
                        .descriptor(i)
                        .iter()
                        .zip(sat.descriptor(j))
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f32>()
                        .sqrt();
                    if cand.is_none_or(|c| d < c.0) {
                        cand = Some((d, j));
                    }
                }
            }
        }
        if let Some((d, j)) = cand
            && d <= max_d
        {
            let e = best.entry(j).or_insert((f32::MAX, usize::MAX));
            if d < e.0 {
                *e = (d, i);
            }
        }
    }
    let mut out = matches.to_vec();
    for (j, (d, i)) in best {
        let k = cam.keypoints()[i];
        let sk = sat.keypoints()[j];
        let camera = continuous(&k);
        out.push(PointMatch {
            camera,
            camera_undistorted: distortion.undistort(camera),
            satellite: continuous(&sk),
            descriptor_distance: d,
            error_px: f64::INFINITY,
            inlier: false,
        });
    }
    // Deterministic order whatever the hash map did, then one pair per location.
    let tail = &mut out[matches.len()..];
    tail.sort_by(|a, b| {
        (a.satellite.x, a.satellite.y, a.camera.x, a.camera.y)
            .partial_cmp(&(b.satellite.x, b.satellite.y, b.camera.x, b.camera.y))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    dedup_pairs(&mut out);
    out
}

fn check_gates(
    g: &Homography,
    hull: &[Point2<f64>],
    inliers: &[Point2<f64>],
    r: &AutoReport,
    gates: &QualityGates,
    has_manual: bool,
) -> Result<(), AutoCalibError> {
    let n = inliers.len() as f64;
    if r.spread < gates.min_spread {
        return Err(gate_error(
            Gate::Spread,
            r.spread,
            gates.min_spread,
            format!(
                "the inliers cover {:.1}% of the camera image, less than the {:.1}% required \
                 ({:.1}× too small); G is not constrained over the rest of the ground",
                100.0 * r.spread,
                100.0 * gates.min_spread,
                gates.min_spread / r.spread.max(1e-12)
            ),
        ));
    }
    // A camera above the ground never sees it mirrored: det J > 0 wherever it sees the ground,
    // and the horizon (w = 0) must not cross the inliers (that would fold the ground plane).
    let m = g.matrix();
    let w = |p: &Point2<f64>| m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)];
    let positive_w = inliers.iter().filter(|p| w(p) > 0.0).count();
    let folded = positive_w.min(inliers.len() - positive_w);
    let hull_sides = hull.iter().filter(|p| w(p) > 0.0).count();
    let hull_folded = hull_sides.min(hull.len() - hull_sides);
    if folded > 0 || hull_folded > 0 {
        return Err(gate_error(
            Gate::Folded,
            folded.max(hull_folded) as f64,
            0.0,
            format!(
                "the horizon of G runs through the inliers ({} of {} inliers lie beyond it); \
                 the ground plane would be folded",
                folded.max(hull_folded),
                inliers.len()
            ),
        ));
    }
    let centroid = Point2::from(
        inliers
            .iter()
            .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
            / n.max(1.0),
    );
    let det = g
        .jacobian(centroid)
        .map(|j| j.determinant())
        .unwrap_or(f64::NAN);
    if det.is_nan() || det <= 0.0 {
        return Err(gate_error(
            Gate::Orientation,
            det,
            0.0,
            format!(
                "G mirrors the image (Jacobian determinant {det:.3e} at the inliers' centroid, \
                 must be > 0); a camera above the ground cannot see it mirrored"
            ),
        ));
    }
    if r.median_error_px > gates.max_median_error_px {
        return Err(gate_error(
            Gate::Reprojection,
            r.median_error_px,
            gates.max_median_error_px,
            format!(
                "median inlier error {:.2} px exceeds {:.2} px by {:.2} px",
                r.median_error_px,
                gates.max_median_error_px,
                r.median_error_px - gates.max_median_error_px
            ),
        ));
    }
    if has_manual
        && (r.manual_max_error_px.is_nan() || r.manual_max_error_px > gates.max_manual_error_px)
    {
        return Err(gate_error(
            Gate::ManualPairs,
            r.manual_max_error_px,
            gates.max_manual_error_px,
            format!(
                "a manual pair is {:.1} px from where G maps it, {:.1} px more than the {:.1} px allowed",
                r.manual_max_error_px,
                r.manual_max_error_px - gates.max_manual_error_px,
                gates.max_manual_error_px
            ),
        ));
    }
    Ok(())
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up sense.
pub(crate) fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut p: Vec<Point2<f64>> = points.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// Area of a simple polygon (shoelace).
pub(crate) fn polygon_area(poly: &[Point2<f64>]) -> f64 {
    if poly.len() < 3 {
        return 0.0;
    }
    let mut a = 0.0;
    for i in 0..poly.len() {
        let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a.abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_and_area_of_a_square_with_interior_points() {
        let pts: Vec<Point2<f64>> = [
            (0.0, 0.0),
            (4.0, 0.0),
            (4.0, 2.0),
            (0.0, 2.0),
            (1.0, 1.0),
            (2.0, 0.5),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4);
        assert!((polygon_area(&h) - 8.0).abs() < 1e-12);
        assert_eq!(polygon_area(&convex_hull(&pts[..2])), 0.0);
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
