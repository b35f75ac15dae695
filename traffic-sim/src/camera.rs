//! The pinhole camera with radial distortion, and the exact ground-plane homography `G` it
//! implies.

use nalgebra::{Matrix3, Point2, Vector3};
use serde::{Deserialize, Serialize};
use traffic_calib::{Homography, RadialDistortion};

use crate::SimError;

/// Where the camera stands, where it looks and its lens.
///
/// Angles: `pan_deg` is the viewing direction on the satellite image in the workspace heading
/// convention (0° = +x, counter-clockwise positive as seen on the image); `tilt_deg` is the
/// depression of the optical axis below the horizon; `roll_deg` turns the image clockwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width and height, pixels.
    pub image_size: [u32; 2],
    /// Horizontal field of view of the undistorted (pinhole) image, degrees.
    pub hfov_deg: f64,
    /// Principal point in pixels; `None` for the image centre.
    pub principal_point: Option<[f64; 2]>,
    /// Ground position below the camera, satellite metres.
    pub position_m: [f64; 2],
    /// Height of the optical centre above the ground, metres.
    pub height_m: f64,
    /// Viewing direction (heading convention), degrees.
    pub pan_deg: f64,
    /// Depression of the optical axis below horizontal, degrees (0 = level, 90 = straight down).
    pub tilt_deg: f64,
    /// Rotation about the optical axis, degrees.
    pub roll_deg: f64,
    /// Radial distortion k1 of the SPEC model (corrected = c + (p − c)(1 + k1 r² + k2 r⁴), r
    /// normalised by the image diagonal); positive values give barrel distortion.
    pub k1: f64,
    /// Radial distortion k2.
    pub k2: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            image_size: [1280, 720],
            hfov_deg: 62.0,
            principal_point: None,
            position_m: [0.0, 0.0],
            height_m: 8.0,
            pan_deg: 0.0,
            tilt_deg: 25.0,
            roll_deg: 0.0,
            k1: 0.08,
            k2: 0.0,
        }
    }
}

impl CameraConfig {
    /// Checks the ranges; the error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::InvalidConfig(format!("camera: {m}")));
        let [w, h] = self.image_size;
        if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
            return bad(format!("image_size must be 16..=8192 each, got {w}×{h}"));
        }
        if !(self.hfov_deg.is_finite() && self.hfov_deg > 1.0 && self.hfov_deg < 170.0) {
            return bad(format!(
                "hfov_deg must be in (1, 170), got {}",
                self.hfov_deg
            ));
        }
        if !(self.height_m.is_finite() && self.height_m > 0.1 && self.height_m < 1000.0) {
            return bad(format!(
                "height_m must be in (0.1, 1000), got {}",
                self.height_m
            ));
        }
        if !(self.tilt_deg.is_finite() && self.tilt_deg > 0.5 && self.tilt_deg <= 90.0) {
            return bad(format!(
                "tilt_deg must be in (0.5, 90] so the camera sees the ground, got {}",
                self.tilt_deg
            ));
        }
        let finite = [
            self.pan_deg,
            self.roll_deg,
            self.k1,
            self.k2,
            self.position_m[0],
            self.position_m[1],
        ];
        if finite.iter().any(|v| !v.is_finite()) {
            return bad("pan_deg, roll_deg, k1, k2 and position_m must be finite".into());
        }
        if self.k1.abs() > 1.0 || self.k2.abs() > 1.0 {
            return bad(format!(
                "|k1|, |k2| must be ≤ 1, got {} and {}",
                self.k1, self.k2
            ));
        }
        if let Some(pp) = self.principal_point
            && pp.iter().any(|v| !v.is_finite())
        {
            return bad("principal_point must be finite".into());
        }
        Ok(())
    }
}

/// A calibrated pinhole camera over the ground plane z = 0, with radial distortion.
///
/// World points are satellite metres `[x, y, z]` (x right, y down on the satellite image, z up).
/// Observed pixels are what the camera records (distorted); undistorted pixels are their
/// correction by [`RadialDistortion::undistort`], where the pinhole model holds.
#[derive(Debug, Clone)]
pub struct Camera {
    size: [u32; 2],
    k: Matrix3<f64>,
    k_inv: Matrix3<f64>,
    /// World (east, north, up) → camera (right, down, forward).
    r: Matrix3<f64>,
    /// Optical centre in east-north-up metres.
    centre_enu: Vector3<f64>,
    distortion: RadialDistortion,
    metres_per_pixel: f64,
    g: Homography,
}

#[inline]
fn to_enu(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], -p[1], p[2])
}

impl Camera {
    /// Builds the camera; `metres_per_pixel` (ι) fixes the satellite pixel frame that `G` maps to.
    pub fn new(config: &CameraConfig, metres_per_pixel: f64) -> Result<Self, SimError> {
        config.validate()?;
        if !(metres_per_pixel.is_finite() && metres_per_pixel > 0.0) {
            return Err(SimError::InvalidConfig(format!(
                "metres_per_pixel must be positive, got {metres_per_pixel}"
            )));
        }
        let [w, h] = config.image_size;
        let (wf, hf) = (f64::from(w), f64::from(h));
        let f = (wf / 2.0) / (config.hfov_deg.to_radians() / 2.0).tan();
        let [cx, cy] = config.principal_point.unwrap_or([wf / 2.0, hf / 2.0]);
        let k = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
        let k_inv = Matrix3::new(1.0 / f, 0.0, -cx / f, 0.0, 1.0 / f, -cy / f, 0.0, 0.0, 1.0);

        let (pan, tilt, roll) = (
            config.pan_deg.to_radians(),
            config.tilt_deg.to_radians(),
            config.roll_deg.to_radians(),
        );
        let up = Vector3::new(0.0, 0.0, 1.0);
        let horizontal = Vector3::new(pan.cos(), pan.sin(), 0.0);
        let forward = horizontal * tilt.cos() - up * tilt.sin();
        let right0 = horizontal.cross(&up);
        let down0 = forward.cross(&right0);
        // Roll turns the image clockwise: the camera's right axis rotates towards its down axis.
        let right = right0 * roll.cos() + down0 * roll.sin();
        let down = forward.cross(&right);
        let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
        let centre_enu = Vector3::new(config.position_m[0], -config.position_m[1], config.height_m);

        // Satellite pixel (sx, sy) → ENU ground (ι·sx, −ι·sy) → undistorted camera pixel.
        let t = -(r * centre_enu);
        let plane = Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), t]);
        let sat_to_enu = Matrix3::new(
            metres_per_pixel,
            0.0,
            0.0,
            0.0,
            -metres_per_pixel,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let sat_to_cam = k * plane * sat_to_enu;
        let g = Homography::from_matrix(sat_to_cam)?.inverse();
        Ok(Self {
            size: config.image_size,
            k,
            k_inv,
            r,
            centre_enu,
            distortion: RadialDistortion::centred(w, h, config.k1, config.k2),
            metres_per_pixel,
            g,
        })
    }

    /// Image width and height, pixels.
    pub fn size(&self) -> [u32; 2] {
        self.size
    }

    /// The intrinsic matrix K (of undistorted pixels).
    pub fn intrinsics(&self) -> Matrix3<f64> {
        self.k
    }

    /// Rotation from world east-north-up axes to camera axes (right, down, forward).
    pub fn rotation_enu(&self) -> Matrix3<f64> {
        self.r
    }

    /// The optical centre in world metres `[x, y, z]` (satellite axes, z up).
    pub fn centre_m(&self) -> [f64; 3] {
        [self.centre_enu.x, -self.centre_enu.y, self.centre_enu.z]
    }

    /// The lens distortion (observed ↔ undistorted pixels).
    pub fn distortion(&self) -> RadialDistortion {
        self.distortion
    }

    /// ι, metres per satellite pixel of the frame `G` maps to.
    pub fn metres_per_pixel(&self) -> f64 {
        self.metres_per_pixel
    }

    /// `G`: undistorted camera pixel → satellite pixel, exact for the ground plane.
    pub fn camera_to_satellite(&self) -> Homography {
        self.g.clone()
    }

    /// `G⁻¹`: satellite pixel → undistorted camera pixel.
    pub fn satellite_to_camera(&self) -> Homography {
        self.g.inverse()
    }

    /// Camera coordinates (right, down, forward; metres) of a world point.
    pub fn to_camera_frame(&self, p_m: [f64; 3]) -> [f64; 3] {
        let c = self.r * (to_enu(p_m) - self.centre_enu);
        [c.x, c.y, c.z]
    }

    /// Undistorted pixel of a world point; `None` behind (or too close to) the camera.
    pub fn project_undistorted(&self, p_m: [f64; 3]) -> Option<Point2<f64>> {
        let c = self.r * (to_enu(p_m) - self.centre_enu);
        if c.z <= 1e-3 {
            return None;
        }
        let q = self.k * c;
        Some(Point2::new(q.x / q.z, q.y / q.z))
    }

    /// Observed (distorted) pixel of a world point; `None` behind the camera or where the lens
    /// model cannot be inverted.
    pub fn project(&self, p_m: [f64; 3]) -> Option<Point2<f64>> {
        let q = self.project_undistorted(p_m)?;
        self.distortion.distort(q).ok()
    }

    /// Unit viewing-ray direction (world metres, satellite axes, z up) through an undistorted
    /// pixel.
    pub fn ray_undistorted(&self, q: Point2<f64>) -> [f64; 3] {
        let d = self.r.transpose() * (self.k_inv * Vector3::new(q.x, q.y, 1.0));
        let d = d.normalize();
        [d.x, -d.y, d.z]
    }

    /// Where the viewing ray of an observed pixel meets the ground, satellite metres; `None` at
    /// or above the horizon.
    pub fn ground_point_m(&self, observed: Point2<f64>) -> Option<[f64; 2]> {
        self.ground_point_undistorted_m(self.distortion.undistort(observed))
    }

    /// Like [`Camera::ground_point_m`] for an undistorted pixel.
    pub fn ground_point_undistorted_m(&self, q: Point2<f64>) -> Option<[f64; 2]> {
        let d = self.ray_undistorted(q);
        if d[2] >= -1e-9 {
            return None;
        }
        let c = self.centre_m();
        let t = -c[2] / d[2];
        Some([c[0] + t * d[0], c[1] + t * d[1]])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        let cfg = CameraConfig {
            position_m: [20.0, 50.0],
            pan_deg: 20.0,
            tilt_deg: 25.0,
            roll_deg: 2.0,
            k1: 0.1,
            k2: 0.01,
            ..CameraConfig::default()
        };
        Camera::new(&cfg, 0.1).unwrap()
    }

    #[test]
    fn image_is_not_mirrored_and_looks_where_pan_says() {
        let c = cam();
        // A point 30 m ahead along the pan direction lands near the image's vertical centre line.
        let (pan, d) = (20f64.to_radians(), 30.0);
        let ahead = [20.0 + d * pan.cos(), 50.0 - d * pan.sin(), 0.0];
        let p = c.project(ahead).unwrap();
        assert!((p.x - 640.0).abs() < 40.0, "{p:?}");
        // A point to the right of the viewing direction (clockwise on the image) is right in the image.
        let right_dir = (20f64 - 90.0).to_radians();
        let right = [
            ahead[0] + 5.0 * right_dir.cos(),
            ahead[1] - 5.0 * right_dir.sin(),
            0.0,
        ];
        assert!(c.project(right).unwrap().x > p.x + 50.0);
        // Higher points appear higher in the image.
        let up = c.project([ahead[0], ahead[1], 2.0]).unwrap();
        assert!(up.y < p.y - 20.0);
    }

    #[test]
    fn g_maps_undistorted_pixels_to_the_ground() {
        let c = cam();
        let ground = [35.0, 44.0];
        let q = c.project_undistorted([ground[0], ground[1], 0.0]).unwrap();
        let s = c.camera_to_satellite().apply(q).unwrap();
        assert!(
            (s.x * 0.1 - ground[0]).abs() < 1e-9 && (s.y * 0.1 - ground[1]).abs() < 1e-9,
            "{s:?}"
        );
        let back = c.ground_point_undistorted_m(q).unwrap();
        assert!((back[0] - ground[0]).abs() < 1e-9 && (back[1] - ground[1]).abs() < 1e-9);
        // Through the lens and back.
        let o = c.project([ground[0], ground[1], 0.0]).unwrap();
        let g = c.ground_point_m(o).unwrap();
        assert!((g[0] - ground[0]).abs() < 1e-6 && (g[1] - ground[1]).abs() < 1e-6);
    }

    #[test]
    fn sky_has_no_ground_point_and_bad_config_is_rejected() {
        let c = cam();
        assert!(c.ground_point_m(Point2::new(640.0, -1500.0)).is_none());
        let bad = CameraConfig {
            tilt_deg: -5.0,
            ..CameraConfig::default()
        };
        assert!(Camera::new(&bad, 0.1).is_err());
    }
}
