//! Manual calibration from hand-picked points: camera pixel ↔ satellite pixel, or camera pixel ↔
//! (latitude, longitude).

use crate::calibration::{Calibration, CalibrationMethod, CalibrationQuality};
use crate::geo::{GeoReference, LatLon, LocalFrame, Scale};
use crate::{CalibError, Homography, Point2, RadialDistortion};

/// Where GPS points are placed for a GPS calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GpsTarget {
    /// A georeferenced satellite image: (lat, lon) → its pixels, ι from its georeference.
    Satellite(GeoReference),
    /// No image: a virtual north-up BEV grid of `metres_per_pixel`, framed around the points with
    /// `margin_m` on every side (x = east, y = south, as image axes).
    LocalGrid {
        /// ι of the grid.
        metres_per_pixel: f64,
        /// Border around the points' bounding box, metres.
        margin_m: f64,
    },
}

/// A manual calibration and how well it fits its points.
#[derive(Debug, Clone, PartialEq)]
pub struct ManualFit {
    /// The calibration (method [`CalibrationMethod::Manual`] or [`CalibrationMethod::Gps`]).
    pub calibration: Calibration,
    /// The satellite-pixel targets the homography was fitted to (for GPS: the converted points).
    pub satellite_px: Vec<Point2<f64>>,
    /// In-sample transfer error of every point, satellite pixels.
    pub residuals_px: Vec<f64>,
    /// For GPS calibrations: the local east–north frame used, and the satellite pixel of its
    /// origin.
    pub local_frame: Option<(LocalFrame, Point2<f64>)>,
}

impl ManualFit {
    /// In-sample transfer errors in metres.
    pub fn residuals_m(&self) -> Vec<f64> {
        self.residuals_px
            .iter()
            .map(|e| e * self.calibration.metres_per_pixel)
            .collect()
    }
}

/// Builder for manual calibrations; the camera has no distortion unless one is given.
///
/// ```
/// use traffic_calib::{ManualCalibration, Point2, Scale};
/// let camera = [Point2::new(100.0, 400.0), Point2::new(540.0, 400.0),
///               Point2::new(420.0, 250.0), Point2::new(220.0, 250.0), Point2::new(320.0, 300.0)];
/// let g = traffic_calib::Homography::fit(&camera[..4], &[Point2::new(10.0, 90.0),
///     Point2::new(60.0, 90.0), Point2::new(60.0, 10.0), Point2::new(10.0, 10.0)])?;
/// let satellite: Vec<_> = camera.iter().map(|p| g.apply(*p)).collect::<Result<_, _>>()?;
/// let fit = ManualCalibration::new([640, 480])
///     .from_pixel_pairs(&camera, &satellite, [100, 100], Scale::MetresPerPixel(0.2))?;
/// assert!(fit.residuals_px.iter().all(|e| *e < 1e-6));
/// # Ok::<(), traffic_calib::CalibError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManualCalibration {
    camera_size: [u32; 2],
    distortion: RadialDistortion,
}

impl ManualCalibration {
    /// For a camera image of `[width, height]`.
    pub fn new(camera_size: [u32; 2]) -> Self {
        Self {
            camera_size,
            distortion: RadialDistortion::none(camera_size[0], camera_size[1]),
        }
    }

    /// The camera's (already known) radial distortion: picked pixels are undistorted first.
    pub fn distortion(mut self, distortion: RadialDistortion) -> Self {
        self.distortion = distortion;
        self
    }

    fn fit(
        &self,
        camera_px: &[Point2<f64>],
        satellite_px: Vec<Point2<f64>>,
        satellite_size: [u32; 2],
        metres_per_pixel: f64,
        method: CalibrationMethod,
    ) -> Result<ManualFit, CalibError> {
        self.distortion.validate()?;
        let undistorted: Vec<Point2<f64>> = camera_px
            .iter()
            .map(|p| self.distortion.undistort(*p))
            .collect();
        let g = Homography::fit(&undistorted, &satellite_px)?;
        let residuals_px: Vec<f64> = undistorted
            .iter()
            .zip(&satellite_px)
            .map(|(p, q)| g.transfer_error(*p, *q))
            .collect();
        let quality =
            CalibrationQuality::from_errors(&residuals_px, &vec![true; residuals_px.len()]);
        let calibration = Calibration::new(
            g,
            self.distortion,
            metres_per_pixel,
            self.camera_size,
            satellite_size,
            method,
        )?
        .with_quality(quality);
        Ok(ManualFit {
            calibration,
            satellite_px,
            residuals_px,
            local_frame: None,
        })
    }

    /// Fits from ≥ 4 camera pixel ↔ satellite pixel pairs (least squares, DLT + LM).
    pub fn from_pixel_pairs(
        &self,
        camera_px: &[Point2<f64>],
        satellite_px: &[Point2<f64>],
        satellite_size: [u32; 2],
        scale: Scale,
    ) -> Result<ManualFit, CalibError> {
        let iota = scale.metres_per_pixel()?;
        self.fit(
            camera_px,
            satellite_px.to_vec(),
            satellite_size,
            iota,
            CalibrationMethod::Manual,
        )
    }

    /// Fits from ≥ 4 camera pixel ↔ (lat, lon) pairs: the positions are converted to the target
    /// (a georeferenced satellite image, or a local east–north grid about their centroid, see
    /// [`LocalFrame`]) before fitting.
    pub fn from_lat_lon(
        &self,
        camera_px: &[Point2<f64>],
        positions: &[LatLon],
        target: GpsTarget,
    ) -> Result<ManualFit, CalibError> {
        if camera_px.len() != positions.len() {
            return Err(CalibError::LengthMismatch {
                what: "camera pixels and (lat, lon) positions",
                left: camera_px.len(),
                right: positions.len(),
            });
        }
        let frame = LocalFrame::about_centroid(positions)?;
        match target {
            GpsTarget::Satellite(geo) => {
                let iota = geo.metres_per_pixel()?;
                let sat: Vec<Point2<f64>> = positions
                    .iter()
                    .map(|p| geo.lat_lon_to_pixel(*p))
                    .collect::<Result<_, _>>()?;
                let origin = geo.lat_lon_to_pixel(frame.origin())?;
                let mut fit = self.fit(camera_px, sat, geo.size, iota, CalibrationMethod::Gps)?;
                fit.local_frame = Some((frame, origin));
                Ok(fit)
            }
            GpsTarget::LocalGrid {
                metres_per_pixel,
                margin_m,
            } => {
                Scale::MetresPerPixel(metres_per_pixel).metres_per_pixel()?;
                if !(margin_m.is_finite() && margin_m >= 0.0) {
                    return Err(CalibError::InvalidInput {
                        what: "GPS grid margin",
                        message: format!("must be a non-negative number of metres, got {margin_m}"),
                    });
                }
                let en: Vec<[f64; 2]> = positions.iter().map(|p| frame.to_east_north(*p)).collect();
                let (mut e_min, mut e_max, mut n_min, mut n_max) = (
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                );
                for [e, n] in &en {
                    e_min = e_min.min(*e);
                    e_max = e_max.max(*e);
                    n_min = n_min.min(*n);
                    n_max = n_max.max(*n);
                }
                let (left, top) = (e_min - margin_m, n_max + margin_m);
                let to_px = |[e, n]: [f64; 2]| {
                    Point2::new((e - left) / metres_per_pixel, (top - n) / metres_per_pixel)
                };
                let sat: Vec<Point2<f64>> = en.iter().map(|v| to_px(*v)).collect();
                let size = |metres: f64| -> Result<u32, CalibError> {
                    let px = (metres / metres_per_pixel).ceil();
                    if (1.0..=32_768.0).contains(&px) {
                        Ok(px as u32)
                    } else {
                        Err(CalibError::InvalidInput {
                            what: "GPS grid",
                            message: format!(
                                "{metres:.1} m at {metres_per_pixel} m/px gives {px} px; choose a coarser metres_per_pixel"
                            ),
                        })
                    }
                };
                let satellite_size = [
                    size(e_max - e_min + 2.0 * margin_m)?,
                    size(n_max - n_min + 2.0 * margin_m)?,
                ];
                let origin = to_px([0.0, 0.0]);
                let mut fit = self.fit(
                    camera_px,
                    sat,
                    satellite_size,
                    metres_per_pixel,
                    CalibrationMethod::Gps,
                )?;
                fit.local_frame = Some((frame, origin));
                Ok(fit)
            }
        }
    }
}

/// Leave-one-out transfer errors: for every pair, the homography is fitted to all the others
/// (DLT + LM) and the left-out pair's error measured — an honest estimate of the error at a
/// point the fit has not seen. Needs ≥ 5 pairs; an entry is `None` when the remaining pairs are
/// degenerate.
pub fn leave_one_out_errors(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
) -> Result<Vec<Option<f64>>, CalibError> {
    if src.len() != dst.len() {
        return Err(CalibError::LengthMismatch {
            what: "leave-one-out correspondences",
            left: src.len(),
            right: dst.len(),
        });
    }
    if src.len() < 5 {
        return Err(CalibError::TooFewPoints {
            what: "correspondences for leave-one-out (4 to fit + 1 to test)",
            needed: 5,
            got: src.len(),
        });
    }
    Ok((0..src.len())
        .map(|i| {
            let (s, d): (Vec<_>, Vec<_>) = src
                .iter()
                .zip(dst)
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, (a, b))| (*a, *b))
                .unzip();
            Homography::fit(&s, &d)
                .ok()
                .map(|g| g.transfer_error(src[i], dst[i]))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn gps_grid_recovers_a_synthetic_camera() {
        // A ground plane 60 m × 40 m seen by a camera; ground truth metres (east, south).
        let g_true = Homography::from_matrix(nalgebra::Matrix3::new(
            0.05, 0.01, -10.0, 0.002, 0.09, -5.0, 0.0, 0.0015, 1.0,
        ))
        .unwrap();
        let camera: Vec<Point2<f64>> = [
            (100.0, 700.0),
            (1200.0, 690.0),
            (900.0, 300.0),
            (300.0, 320.0),
            (640.0, 500.0),
            (200.0, 550.0),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let origin = LocalFrame::new(LatLon::new(47.6, -122.33)).unwrap();
        let positions: Vec<LatLon> = camera
            .iter()
            .map(|p| {
                let m = g_true.apply(*p).unwrap();
                origin.to_lat_lon([m.x, -m.y])
            })
            .collect();
        let fit = ManualCalibration::new([1280, 720])
            .from_lat_lon(
                &camera,
                &positions,
                GpsTarget::LocalGrid {
                    metres_per_pixel: 0.1,
                    margin_m: 5.0,
                },
            )
            .unwrap();
        assert!(
            fit.residuals_m().iter().all(|e| *e < 1e-3),
            "{:?}",
            fit.residuals_m()
        );
        // Distances on the ground are preserved (the local frame is a near-isometry here).
        let a = fit.calibration.camera_to_metres(camera[0]).unwrap();
        let b = fit.calibration.camera_to_metres(camera[1]).unwrap();
        let truth = (g_true.apply(camera[0]).unwrap() - g_true.apply(camera[1]).unwrap()).norm();
        assert_relative_eq!((a - b).norm(), truth, max_relative = 1e-4);
        assert_eq!(fit.calibration.method, CalibrationMethod::Gps);
        let loo = leave_one_out_errors(&camera, &fit.satellite_px).unwrap();
        assert!(loo.iter().all(|e| e.is_some_and(|e| e < 1e-2)), "{loo:?}");
    }

    #[test]
    fn bad_manual_inputs() {
        let p = [Point2::new(0.0, 0.0); 4];
        let m = ManualCalibration::new([640, 480]);
        assert!(matches!(
            m.from_pixel_pairs(&p[..3], &p[..3], [10, 10], Scale::MetresPerPixel(0.1)),
            Err(CalibError::TooFewPoints { .. })
        ));
        assert!(
            m.from_pixel_pairs(&p, &p, [10, 10], Scale::MetresPerPixel(-1.0))
                .is_err()
        );
        assert!(matches!(
            m.from_lat_lon(
                &p,
                &[LatLon::new(1.0, 2.0)],
                GpsTarget::LocalGrid {
                    metres_per_pixel: 0.1,
                    margin_m: 1.0
                }
            ),
            Err(CalibError::LengthMismatch { .. })
        ));
        assert!(leave_one_out_errors(&p, &p).is_err());
    }
}
