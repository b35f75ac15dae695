//! `auto_calibrate` as a list of stages, each a function that takes the state the one before
//! left and refines it: prepared images → features → coarse fit (stage 1) → guided matching, IPM
//! passes and dense matches (stage 2) → quality gates → the [`Calibration`].

use image::{GrayImage, RgbImage};

use super::AutoCalibError;
use super::coarse::{self, MIN_KEYPOINTS};
use super::features::{Features, Keypoint, sift};
use super::gates::{self, check_image};
use super::options::{AutoCalibOptions, HistogramMatching, LearnedModel, Rect};
use super::prepare::{extract_background, histogram_matching_lut, to_grey};
use super::refine;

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
    let prepared = prepare(camera, satellite, options)?;
    let features = detect_features(&prepared, options)?;
    let coarse = coarse::fit(&prepared, features, options)?;
    let guided = refine::guided(coarse.fit.clone(), &coarse, &prepared, options)?;
    let refined = refine::ipm(guided, &coarse, &prepared, options)?;
    let refined = refine::dense(refined, &prepared, options)?;
    let report = gates::judge(&refined, &coarse, &prepared, options)?;
    calibration(prepared, refined.fit, report, options)
}

/// The inputs of every later stage, checked and prepared once.
pub(super) struct Prepared {
    /// The camera background, as returned to the caller (before histogram matching).
    pub background: RgbImage,
    /// The grey camera background after histogram matching: what the features see and what the
    /// IPM stage warps.
    pub camera: GrayImage,
    /// The grey satellite image.
    pub satellite: GrayImage,
    /// The camera's distortion (none unless the options give one).
    pub distortion: RadialDistortion,
    /// The manual pairs with the camera pixel undistorted, as `(camera, satellite)`.
    pub manual: Vec<(Point2<f64>, Point2<f64>)>,
    /// The RANSAC settings every fit uses.
    pub ransac: RansacConfig,
}

/// Stage 0: the background (extracted from frames if need be), grey images checked for size and
/// texture, histogram matching, the distortion, the undistorted manual pairs.
fn prepare(
    camera: CameraInput<'_>,
    satellite: &RgbImage,
    options: &AutoCalibOptions,
) -> Result<Prepared, AutoCalibError> {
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
    let camera = match options.histogram {
        HistogramMatching::Off => camera_grey,
        HistogramMatching::Grey => matched_to(camera_grey, &satellite_grey, options),
    };
    let manual = options
        .manual_pairs
        .iter()
        .map(|p| (distortion.undistort(p.camera), p.satellite))
        .collect();
    let ransac = RansacConfig::new()
        .threshold(options.ransac_threshold_px)
        .max_iterations(options.ransac_max_iterations)
        .seed(options.seed);
    Ok(Prepared {
        background,
        camera,
        satellite: satellite_grey,
        distortion,
        manual,
        ransac,
    })
}

/// The camera's grey levels mapped so that its histogram (inside the camera ROI) matches the
/// satellite's (inside the satellite ROI) [eq. histogram-eq].
fn matched_to(camera: GrayImage, satellite: &GrayImage, options: &AutoCalibOptions) -> GrayImage {
    let in_roi =
        |r: &Option<Rect>, x: u32, y: u32| r.is_none_or(|r| r.contains(f64::from(x), f64::from(y)));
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
        &hist(&camera, &options.camera_roi),
        &hist(satellite, &options.satellite_roi),
    );
    let mut out = camera;
    for v in out.iter_mut() {
        *v = lut[usize::from(*v)];
    }
    out
}

/// The keypoints stage 1 matches.
pub(super) struct StageFeatures {
    /// ASIFT of the (downscaled) camera view, in full-resolution camera pixels; no ROI applied.
    /// `None` when stage 1 does not need them (XFeat synthesises its own views; hint pairs
    /// skip stage 1).
    pub camera: Option<Features>,
    /// SIFT (or XFeat) of the satellite image, satellite ROI applied.
    pub satellite: Features,
    /// The learned model the satellite features are of (`None`: SIFT).
    pub learned: Option<LearnedModel>,
}

/// Stage 1's features: ASIFT of the camera and SIFT of the satellite image, side by side (or
/// XFeat of the satellite image).
fn detect_features(
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<StageFeatures, AutoCalibError> {
    let learned = options
        .features
        .learned_start(options.start_from_manual_pairs);
    let (camera, satellite) = match &learned {
        None => {
            let skip_camera = options.start_from_manual_pairs;
            let (camera, satellite) = rayon::join(
                || {
                    (!skip_camera).then(|| {
                        coarse::camera_asift(
                            &prepared.camera,
                            &options.asift,
                            options.coarse_max_side_px,
                        )
                    })
                },
                || satellite_sift(prepared, options),
            );
            (camera.transpose(), satellite)
        }
        #[cfg(feature = "xfeat")]
        Some(xfeat) => (
            Ok(None),
            super::views::satellite_features(xfeat, prepared, options),
        ),
        #[cfg(not(feature = "xfeat"))]
        Some(never) => match *never {},
    };
    let camera = camera.map_err(|e| rename(e, "camera background"))?;
    Ok(StageFeatures {
        camera,
        satellite: satellite?,
        learned,
    })
}

/// SIFT of the satellite image, ROI applied, refused when it has too few keypoints.
pub(super) fn satellite_sift(
    prepared: &Prepared,
    options: &AutoCalibOptions,
) -> Result<Features, AutoCalibError> {
    let satellite = sift(&prepared.satellite, &options.satellite_sift)
        .map_err(|e| rename(e, "satellite image"))?;
    satellite_roi(satellite, options)
}

/// The satellite features inside the satellite ROI; an error when fewer than
/// [`MIN_KEYPOINTS`] remain.
pub(super) fn satellite_roi(
    mut satellite: Features,
    options: &AutoCalibOptions,
) -> Result<Features, AutoCalibError> {
    if let Some(r) = options.satellite_roi {
        satellite.retain(|k| r.contains(k.x + 0.5, k.y + 0.5));
    }
    if satellite.len() < MIN_KEYPOINTS {
        return Err(AutoCalibError::TooFewFeatures {
            what: "satellite image",
            found: satellite.len(),
            min: MIN_KEYPOINTS,
        });
    }
    Ok(satellite)
}

/// The last stage: the accepted `G` with the distortion, scale and quality figures, as a
/// calibration of method [`CalibrationMethod::SgIpm`].
fn calibration(
    prepared: Prepared,
    fit: Fit,
    report: AutoReport,
    options: &AutoCalibOptions,
) -> Result<AutoCalibration, AutoCalibError> {
    let Fit { matches, result } = fit;
    let quality = CalibrationQuality::from_errors(&result.residuals, &result.inliers);
    let calibration = Calibration::new(
        result.model,
        prepared.distortion,
        options.metres_per_pixel,
        prepared.background.dimensions().into(),
        prepared.satellite.dimensions().into(),
        CalibrationMethod::SgIpm,
    )?
    .with_quality(quality);
    Ok(AutoCalibration {
        calibration,
        background: prepared.background,
        matches,
        report,
    })
}

/// Tentative matches and the RANSAC fit of `G` on them; each match carries its residual and
/// inlier flag under that fit. `G` is the RANSAC model.
#[derive(Debug, Clone)]
pub(super) struct Fit {
    /// The tentative matches, flagged.
    pub matches: Vec<PointMatch>,
    /// Their RANSAC.
    pub result: RansacResult<Homography>,
}

impl Fit {
    /// RANSAC over `matches`, which then carry their residuals and inlier flags.
    pub fn ransac(matches: Vec<PointMatch>, config: &RansacConfig) -> Result<Self, AutoCalibError> {
        let src: Vec<Point2<f64>> = matches.iter().map(|m| m.camera_undistorted).collect();
        let dst: Vec<Point2<f64>> = matches.iter().map(|m| m.satellite).collect();
        let result = ransac_homography(&src, &dst, config)?;
        let mut fit = Fit { matches, result };
        for (m, (&inl, &e)) in fit
            .matches
            .iter_mut()
            .zip(fit.result.inliers.iter().zip(&fit.result.residuals))
        {
            m.inlier = inl;
            m.error_px = e;
        }
        Ok(fit)
    }

    /// The fitted camera → satellite homography.
    pub fn g(&self) -> &Homography {
        &self.result.model
    }
}

/// A keypoint's position (pixel centres at integers, as SIFT reports them) in the continuous
/// pixel coordinates of `G` and the rest of the crate: pixel (i, j) covers [i, i+1) × [j, j+1).
pub(super) fn continuous(k: &Keypoint) -> Point2<f64> {
    Point2::new(k.x + 0.5, k.y + 0.5)
}

/// Names the image in a SIFT error.
pub(super) fn rename(e: AutoCalibError, what: &'static str) -> AutoCalibError {
    match e {
        AutoCalibError::Sift { message, .. } => AutoCalibError::Sift { what, message },
        other => other,
    }
}

/// Drops pairs whose camera and satellite points both repeat an earlier pair within 0.5 px.
pub(super) fn dedup_pairs(matches: &mut Vec<PointMatch>) {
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
