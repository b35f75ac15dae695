//! The calibration file: everything needed to turn an observed camera pixel into metres on the
//! ground and back.

use std::path::Path;

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};

use crate::{CalibError, Homography, Point2, RadialDistortion};

/// The newest calibration format version this build writes and reads.
pub const CALIBRATION_VERSION: u32 = 1;

/// How a calibration was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum CalibrationMethod {
    /// Hand-picked camera pixel ↔ satellite pixel pairs.
    Manual,
    /// Hand-picked camera pixel ↔ (latitude, longitude) pairs.
    Gps,
    /// Automatic satellite–ground inverse perspective mapping (background, histogram matching,
    /// ASIFT, RANSAC).
    SgIpm,
    /// Exact, from a synthetic scene's known camera.
    Synthetic,
    /// A homography supplied directly by the user.
    Given,
    /// Vanishing points of lane lines and lines across the road, scaled by known distances,
    /// onto a synthesised top view (no satellite image).
    LaneLines,
}

/// Where a calibration's lens distortion came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum DistortionSource {
    /// Not known: the stored distortion is whatever the fit assumed (none, unless given).
    #[default]
    Unknown,
    /// Given by the user (e.g. `--k1`, or the lens's data sheet) and taken as true.
    Given,
    /// Estimated from the video (the trajectory-based fit of [`fit_radial_distortion`](crate::fit_radial_distortion)).
    Estimated,
    /// Assumed to be none (a pinhole camera); nothing measured it.
    AssumedNone,
}

/// Quality figures of a fitted calibration, in satellite pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CalibrationQuality {
    /// Correspondences offered to the fit.
    pub correspondences: usize,
    /// Correspondences the fit kept (all of them for a plain least-squares fit).
    pub inliers: usize,
    /// `inliers / correspondences`.
    pub inlier_ratio: f64,
    /// Root-mean-square transfer error of the inliers, satellite pixels.
    pub rms_error_px: f64,
    /// Median transfer error of the inliers, satellite pixels.
    pub median_error_px: f64,
    /// Largest transfer error of the inliers, satellite pixels.
    pub max_error_px: f64,
}

impl CalibrationQuality {
    /// Quality figures from the per-correspondence transfer errors and the inlier mask.
    pub fn from_errors(errors_px: &[f64], inliers: &[bool]) -> Self {
        let mut kept: Vec<f64> = errors_px
            .iter()
            .zip(inliers)
            .filter(|(_, keep)| **keep)
            .map(|(e, _)| *e)
            .collect();
        kept.sort_by(f64::total_cmp);
        let n = kept.len();
        let rms = if n == 0 {
            f64::NAN
        } else {
            (kept.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt()
        };
        Self {
            correspondences: errors_px.len(),
            inliers: n,
            inlier_ratio: if errors_px.is_empty() {
                0.0
            } else {
                n as f64 / errors_px.len() as f64
            },
            rms_error_px: rms,
            median_error_px: median_sorted(&kept),
            max_error_px: kept.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// Median of an ascending slice (NaN when empty).
pub(crate) fn median_sorted(v: &[f64]) -> f64 {
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// A camera calibration against a satellite (top-down) image: observed camera pixel → undistorted
/// pixel (radial distortion) → satellite pixel (`camera_to_satellite`, the paper's G) → metres
/// (`metres_per_pixel`, the paper's ι). Metres use the satellite image's axes: x right, y down.
///
/// Stored as versioned JSON ([`Calibration::save`], [`Calibration::load`]); loading rejects
/// missing fields, a singular G, non-finite values and files from a newer version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CalibrationRecord")]
pub struct Calibration {
    /// Format version ([`CALIBRATION_VERSION`]).
    pub version: u32,
    /// G: undistorted camera pixels → satellite pixels (serialised as 3×3 rows with h33 = 1).
    pub camera_to_satellite: Homography,
    /// The camera's radial distortion.
    pub distortion: RadialDistortion,
    /// ι: metres per satellite pixel.
    pub metres_per_pixel: f64,
    /// Camera image `[width, height]`, pixels.
    pub camera_size: [u32; 2],
    /// Satellite image `[width, height]`, pixels.
    pub satellite_size: [u32; 2],
    /// How the calibration was obtained.
    pub method: CalibrationMethod,
    /// Fit quality, when the calibration was fitted to correspondences.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<CalibrationQuality>,
    /// Where `distortion` came from (files without it: unknown).
    #[serde(default)]
    pub distortion_source: DistortionSource,
}

/// The serialised shape, validated into a [`Calibration`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationRecord {
    version: u32,
    camera_to_satellite: Homography,
    distortion: RadialDistortion,
    metres_per_pixel: f64,
    camera_size: [u32; 2],
    satellite_size: [u32; 2],
    method: CalibrationMethod,
    #[serde(default)]
    quality: Option<CalibrationQuality>,
    #[serde(default)]
    distortion_source: DistortionSource,
}

impl TryFrom<CalibrationRecord> for Calibration {
    type Error = CalibError;
    fn try_from(r: CalibrationRecord) -> Result<Self, CalibError> {
        let c = Calibration {
            version: r.version,
            camera_to_satellite: r.camera_to_satellite,
            distortion: r.distortion,
            metres_per_pixel: r.metres_per_pixel,
            camera_size: r.camera_size,
            satellite_size: r.satellite_size,
            method: r.method,
            quality: r.quality,
            distortion_source: r.distortion_source,
        };
        c.validate()?;
        Ok(c)
    }
}

fn invalid(message: impl Into<String>) -> CalibError {
    CalibError::InvalidCalibration {
        source_name: None,
        message: message.into(),
    }
}

/// The finest ground resolution a calibration may state, metres per satellite pixel.
const MIN_METRES_PER_PIXEL: f64 = 1e-4;
/// The coarsest, metres per satellite pixel.
const MAX_METRES_PER_PIXEL: f64 = 1e4;

impl Calibration {
    /// A validated calibration of the current version without quality figures.
    pub fn new(
        camera_to_satellite: Homography,
        distortion: RadialDistortion,
        metres_per_pixel: f64,
        camera_size: [u32; 2],
        satellite_size: [u32; 2],
        method: CalibrationMethod,
    ) -> Result<Self, CalibError> {
        let c = Self {
            version: CALIBRATION_VERSION,
            camera_to_satellite,
            distortion,
            metres_per_pixel,
            camera_size,
            satellite_size,
            method,
            quality: None,
            // A distortion handed in was given by someone; an estimate says so with
            // `with_distortion_source`.
            distortion_source: if distortion.is_identity() {
                DistortionSource::AssumedNone
            } else {
                DistortionSource::Given
            },
        };
        c.validate()?;
        Ok(c)
    }

    /// The same calibration, saying where its distortion came from.
    pub fn with_distortion_source(mut self, source: DistortionSource) -> Self {
        self.distortion_source = source;
        self
    }

    /// The same calibration with quality figures attached.
    pub fn with_quality(mut self, quality: CalibrationQuality) -> Self {
        self.quality = Some(quality);
        self
    }

    /// Checks every invariant: supported version, finite positive scale, non-empty image sizes,
    /// valid distortion (G is valid by construction).
    pub fn validate(&self) -> Result<(), CalibError> {
        if self.version > CALIBRATION_VERSION {
            return Err(CalibError::UnsupportedVersion {
                source_name: None,
                found: u64::from(self.version),
                supported: CALIBRATION_VERSION,
            });
        }
        if self.version == 0 {
            return Err(invalid("version 0 does not exist; versions start at 1"));
        }
        // Satellite and aerial images are a few centimetres to tens of metres a pixel; far
        // outside that the number is a typo (and 1e308 made every position infinite).
        if !(self.metres_per_pixel.is_finite()
            && (MIN_METRES_PER_PIXEL..=MAX_METRES_PER_PIXEL).contains(&self.metres_per_pixel))
        {
            return Err(invalid(format!(
                "metres_per_pixel must be between {MIN_METRES_PER_PIXEL} and {MAX_METRES_PER_PIXEL} m, got {}",
                self.metres_per_pixel
            )));
        }
        for (name, size) in [
            ("camera_size", self.camera_size),
            ("satellite_size", self.satellite_size),
        ] {
            if size[0] == 0 || size[1] == 0 {
                return Err(invalid(format!(
                    "{name} must be [width, height] with both positive, got {size:?}"
                )));
            }
        }
        self.distortion
            .validate()
            .map_err(|e| invalid(format!("distortion: {e}")))?;
        if let Some(q) = &self.quality {
            let figures = [
                q.inlier_ratio,
                q.rms_error_px,
                q.median_error_px,
                q.max_error_px,
            ];
            if figures.iter().any(|v| v.is_nan() || *v < 0.0) || q.inliers > q.correspondences {
                return Err(invalid(format!("inconsistent quality figures {q:?}")));
            }
        }
        Ok(())
    }

    /// Observed (distorted) camera pixel → satellite pixel.
    pub fn camera_px_to_satellite_px(&self, p: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        self.camera_to_satellite.apply(self.distortion.undistort(p))
    }

    /// Satellite pixel → observed (distorted) camera pixel.
    pub fn satellite_px_to_camera_px(&self, s: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        self.distortion
            .distort(self.camera_to_satellite.apply_inverse(s)?)
    }

    /// Observed camera pixel → metres on the ground (satellite axes: x right, y down).
    pub fn camera_to_metres(&self, p: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        Ok(self.camera_px_to_satellite_px(p)? * self.metres_per_pixel)
    }

    /// Metres on the ground → observed camera pixel (undoes the distortion too).
    pub fn metres_to_camera(&self, m: Point2<f64>) -> Result<Point2<f64>, CalibError> {
        self.satellite_px_to_camera_px(m / self.metres_per_pixel)
    }

    /// ∂metres/∂pixel at an observed camera pixel (2×2, distortion included): propagates pixel
    /// uncertainty of a ground point to metres.
    pub fn camera_to_metres_jacobian(&self, p: Point2<f64>) -> Result<Matrix2<f64>, CalibError> {
        let u = self.distortion.undistort(p);
        let jg = self.camera_to_satellite.jacobian(u)?;
        Ok(jg * self.distortion.undistort_jacobian(p) * self.metres_per_pixel)
    }

    /// Parses and validates a calibration from JSON.
    pub fn from_json_str(json: &str) -> Result<Self, CalibError> {
        Self::parse(json, None)
    }

    fn parse(json: &str, source_name: Option<&str>) -> Result<Self, CalibError> {
        let named = |e: CalibError| match e {
            CalibError::InvalidCalibration { message, .. } => CalibError::InvalidCalibration {
                source_name: source_name.map(str::to_owned),
                message,
            },
            CalibError::UnsupportedVersion {
                found, supported, ..
            } => CalibError::UnsupportedVersion {
                source_name: source_name.map(str::to_owned),
                found,
                supported,
            },
            other => other,
        };
        let value: serde_json::Value = serde_json::from_str(json)
            .map_err(|e| named(invalid(format!("not valid JSON: {e}"))))?;
        // The version decides how to read the rest, so check it before anything else.
        match value.get("version").map(|v| (v, v.as_u64())) {
            None => return Err(named(invalid("missing field `version`"))),
            Some((_, Some(v))) if v > u64::from(CALIBRATION_VERSION) => {
                return Err(named(CalibError::UnsupportedVersion {
                    source_name: None,
                    found: v,
                    supported: CALIBRATION_VERSION,
                }));
            }
            Some((v, None)) => {
                return Err(named(invalid(format!(
                    "`version` must be a whole number, got {v}"
                ))));
            }
            Some(_) => {}
        }
        serde_json::from_value::<Calibration>(value).map_err(|e| {
            let mut message = e.to_string();
            if message.contains("null") {
                // serde_json writes NaN and infinities as null.
                message.push_str(" (a null number usually means NaN or infinity was written)");
            }
            named(invalid(message))
        })
    }

    /// Pretty JSON; fails if the calibration does not validate (so nothing invalid is written).
    pub fn to_json_string(&self) -> Result<String, CalibError> {
        self.validate()?;
        serde_json::to_string_pretty(self).map_err(|e| invalid(format!("cannot serialise: {e}")))
    }

    /// Reads and validates a calibration file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CalibError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io {
            action: "reading calibration",
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, Some(&path.display().to_string()))
    }

    /// Writes the calibration as JSON, atomically (a temporary file in the same folder, then
    /// rename), so a reader never sees half a file.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CalibError> {
        let path = path.as_ref();
        let json = self.to_json_string()?;
        let io = |source| CalibError::Io {
            action: "writing calibration",
            path: path.to_owned(),
            source,
        };
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        // The workspace's one way of writing a file atomically: a `tempfile` beside the target
        // (the mode of any new file, 0666 less the umask; deleted if anything fails), then `persist`.
        let mut builder = tempfile::Builder::new();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let mut tmp = builder.tempfile_in(dir).map_err(io)?;
        std::io::Write::write_all(&mut tmp, json.as_bytes()).map_err(io)?;
        tmp.as_file().sync_all().map_err(io)?;
        tmp.persist(path).map_err(|e| io(e.error))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Matrix3;

    fn example() -> Calibration {
        let g = Homography::from_matrix(Matrix3::new(
            0.8, -0.2, 100.0, 0.05, 1.1, 20.0, 1e-5, 9e-4, 1.0,
        ))
        .unwrap();
        Calibration::new(
            g,
            RadialDistortion::centred(1280, 720, -0.2, 0.03),
            0.125,
            [1280, 720],
            [900, 700],
            CalibrationMethod::Manual,
        )
        .unwrap()
        .with_quality(CalibrationQuality::from_errors(
            &[1.0, 2.0, 3.0, 50.0],
            &[true, true, true, false],
        ))
    }

    #[test]
    fn json_round_trip_keeps_everything() {
        let c = example();
        let json = c.to_json_string().unwrap();
        assert!(json.contains("\"camera_to_satellite\""));
        assert!(json.contains("\"method\": \"manual\""));
        let back = Calibration::from_json_str(&json).unwrap();
        assert_eq!(back.camera_size, [1280, 720]);
        assert_relative_eq!(
            back.camera_to_satellite.matrix(),
            c.camera_to_satellite.matrix(),
            epsilon = 1e-12
        );
        let q = back.quality.unwrap();
        assert_eq!((q.correspondences, q.inliers), (4, 3));
        assert_relative_eq!(q.median_error_px, 2.0);
        assert_relative_eq!(q.rms_error_px, (14.0f64 / 3.0).sqrt(), epsilon = 1e-12);
    }

    #[test]
    fn the_file_says_where_the_distortion_came_from() {
        let c = example();
        let expected = if c.distortion.is_identity() {
            DistortionSource::AssumedNone
        } else {
            DistortionSource::Given
        };
        assert_eq!(c.distortion_source, expected);
        let estimated = c
            .clone()
            .with_distortion_source(DistortionSource::Estimated);
        let json = estimated.to_json_string().unwrap();
        assert!(
            json.contains("\"distortion_source\": \"estimated\""),
            "{json}"
        );
        assert_eq!(
            Calibration::from_json_str(&json).unwrap().distortion_source,
            DistortionSource::Estimated
        );
        // Files written before the field existed read as "unknown".
        let mut old: serde_json::Value = serde_json::from_str(&json).unwrap();
        old.as_object_mut().unwrap().remove("distortion_source");
        let back = Calibration::from_json_str(&old.to_string()).unwrap();
        assert_eq!(back.distortion_source, DistortionSource::Unknown);
    }

    #[test]
    fn metres_round_trip_through_distortion() {
        let c = example();
        for p in [
            Point2::new(100.0, 650.0),
            Point2::new(640.0, 400.0),
            Point2::new(1200.0, 500.0),
        ] {
            let m = c.camera_to_metres(p).unwrap();
            let expected = c
                .camera_to_satellite
                .apply(c.distortion.undistort(p))
                .unwrap()
                * 0.125;
            assert_relative_eq!(m, expected, epsilon = 1e-9);
            let back = c.metres_to_camera(m).unwrap();
            assert!((back - p).norm() < 1e-6, "{p:?} -> {back:?}");
            // Jacobian against central differences.
            let j = c.camera_to_metres_jacobian(p).unwrap();
            let e = 1e-3;
            let dx = (c
                .camera_to_metres(p + nalgebra::Vector2::new(e, 0.0))
                .unwrap()
                - c.camera_to_metres(p - nalgebra::Vector2::new(e, 0.0))
                    .unwrap())
                / (2.0 * e);
            assert_relative_eq!(j[(0, 0)], dx.x, max_relative = 1e-5);
            assert_relative_eq!(j[(1, 0)], dx.y, max_relative = 1e-5, epsilon = 1e-9);
        }
    }

    fn with(json: &str, key: &str, value: serde_json::Value) -> String {
        let mut v: serde_json::Value = serde_json::from_str(json).unwrap();
        if value.is_null() && key != "metres_per_pixel" {
            v.as_object_mut().unwrap().remove(key);
        } else {
            v[key] = value;
        }
        v.to_string()
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let json = example().to_json_string().unwrap();
        let missing = with(&json, "metres_per_pixel", serde_json::Value::Null);
        let err = Calibration::from_json_str(&missing)
            .unwrap_err()
            .to_string();
        assert!(err.contains("null") && err.contains("NaN"), "{err}");
        let no_g = with(&json, "camera_to_satellite", serde_json::Value::Null);
        let err = Calibration::from_json_str(&no_g).unwrap_err().to_string();
        assert!(err.contains("missing field `camera_to_satellite`"), "{err}");
        let singular = with(
            &json,
            "camera_to_satellite",
            serde_json::json!([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]),
        );
        let err = Calibration::from_json_str(&singular)
            .unwrap_err()
            .to_string();
        assert!(err.contains("singular"), "{err}");
        let newer = with(&json, "version", serde_json::json!(CALIBRATION_VERSION + 1));
        assert!(matches!(
            Calibration::from_json_str(&newer),
            Err(CalibError::UnsupportedVersion {
                found: 2,
                supported: 1,
                ..
            })
        ));
        let negative = with(&json, "metres_per_pixel", serde_json::json!(-0.1));
        let err = Calibration::from_json_str(&negative)
            .unwrap_err()
            .to_string();
        assert!(err.contains("metres_per_pixel"), "{err}");
        let mut nan = example();
        nan.metres_per_pixel = f64::NAN;
        assert!(nan.to_json_string().is_err());
    }

    #[test]
    fn save_and_load_a_file() {
        let dir = std::env::temp_dir().join(format!("traffic-calib-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("calibration.json");
        example().save(&path).unwrap();
        let back = Calibration::load(&path).unwrap();
        assert_eq!(back.method, CalibrationMethod::Manual);
        std::fs::write(&path, "{\"version\": 9}").unwrap();
        let err = Calibration::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("calibration.json") && err.contains("version 9"),
            "{err}"
        );
        let err = Calibration::load(dir.join("absent.json")).unwrap_err();
        let cause = std::error::Error::source(&err)
            .expect("the io error is the source")
            .to_string();
        let message = err.to_string();
        assert!(message.contains("absent.json"), "{message}");
        // The cause is printed once in a chain: by the source, not again in the message.
        assert!(!message.contains(&cause), "{message} repeats {cause}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
