//! A camera view of a satellite texture with exact ground truth: a traffic-sim [`Camera`] placed
//! over the texture renders what it sees (radial distortion, lighting, blur, noise, occluding
//! boxes), so the true `G` of the pair is known.

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_calib::{Calibration, CalibrationMethod, Homography, Point2, RadialDistortion};
use traffic_sim::{Camera, CameraConfig};

use crate::TestkitError;
use crate::pyramid::Pyramid;

/// Where a camera stands over a satellite texture, in the texture's own terms (satellite pixels,
/// a focal length in pixels, a heading on the image), as the calibration tests state poses.
#[derive(Debug, Clone, Copy)]
pub struct CameraPose {
    /// Camera position over the ground, satellite pixels.
    pub position_px: [f64; 2],
    /// Height above the ground, metres.
    pub height_m: f64,
    /// Viewing direction on the satellite image, degrees from +x towards +y (clockwise as seen
    /// on the image, y down).
    pub heading_deg: f64,
    /// Angle of the optical axis below the horizon, degrees.
    pub pitch_deg: f64,
    /// Roll about the optical axis, degrees (the image turns clockwise).
    pub roll_deg: f64,
    /// Focal length, pixels.
    pub focal_px: f64,
}

impl CameraPose {
    /// The traffic-sim camera of this pose: `camera_size` pixels, principal point at the image
    /// centre, lens `k1` (SPEC model, k2 = 0), over a satellite of `metres_per_px`.
    pub fn camera(
        &self,
        camera_size: [u32; 2],
        metres_per_px: f64,
        k1: f64,
    ) -> Result<Camera, TestkitError> {
        // traffic-sim takes a field of view; f = (w/2)/tan(hfov/2) gives the focal back.
        let hfov_deg = 2.0
            * (f64::from(camera_size[0]) / 2.0 / self.focal_px)
                .atan()
                .to_degrees();
        let config = CameraConfig {
            image_size: camera_size,
            hfov_deg,
            principal_point: None,
            position_m: [
                self.position_px[0] * metres_per_px,
                self.position_px[1] * metres_per_px,
            ],
            height_m: self.height_m,
            // traffic-sim's pan is counter-clockwise on the image; the heading here is clockwise.
            pan_deg: -self.heading_deg,
            tilt_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
            k1,
            k2: 0.0,
        };
        Ok(Camera::new(&config, metres_per_px)?)
    }
}

/// How the camera's picture differs from the satellite's.
#[derive(Debug, Clone, Copy)]
pub struct Degradation {
    /// Per-channel gain (lighting / white balance).
    pub gain: [f64; 3],
    /// Added offset, grey levels.
    pub offset: f64,
    /// Gamma applied after the gain.
    pub gamma: f64,
    /// Gaussian blur σ in camera pixels (0 = none).
    pub blur_px: f64,
    /// Gaussian noise σ in grey levels.
    pub noise: f64,
    /// Number of occluding boxes ("vehicles").
    pub boxes: usize,
}

impl Default for Degradation {
    fn default() -> Self {
        Self {
            gain: [0.8, 0.9, 1.1],
            offset: 12.0,
            gamma: 0.85,
            blur_px: 0.7,
            noise: 3.0,
            boxes: 12,
        }
    }
}

/// A rendered camera view with its ground truth.
#[derive(Debug, Clone)]
pub struct CameraView {
    /// The observed (distorted) camera image.
    pub image: RgbImage,
    /// The camera that saw it.
    pub camera: Camera,
    /// True `G`: undistorted camera px → satellite px.
    pub camera_to_satellite: Homography,
    /// The camera's lens.
    pub distortion: RadialDistortion,
    /// Satellite image `[width, height]`, pixels.
    pub satellite_size: [u32; 2],
}

impl CameraView {
    /// The exact calibration of this pair (method `synthetic`): what a calibration of the view
    /// against its satellite should recover.
    pub fn calibration(&self) -> Calibration {
        Calibration {
            version: traffic_calib::CALIBRATION_VERSION,
            camera_to_satellite: self.camera_to_satellite.clone(),
            distortion: self.distortion,
            metres_per_pixel: self.camera.metres_per_pixel(),
            camera_size: self.camera.size(),
            satellite_size: self.satellite_size,
            method: CalibrationMethod::Synthetic,
            quality: None,
            distortion_source: traffic_calib::DistortionSource::Given,
        }
    }
}

/// Renders camera views of a satellite texture: size, scale, lens, degradation and seed, then
/// [`ViewRenderer::render`] per pose.
#[derive(Debug, Clone)]
pub struct ViewRenderer {
    camera_size: [u32; 2],
    metres_per_px: f64,
    k1: f64,
    degradation: Degradation,
    seed: u64,
}

impl ViewRenderer {
    /// A `width`×`height` camera over a satellite of `metres_per_px`; no lens distortion, the
    /// default degradation, seed 0.
    pub fn new(width: u32, height: u32, metres_per_px: f64) -> Self {
        Self {
            camera_size: [width, height],
            metres_per_px,
            k1: 0.0,
            degradation: Degradation::default(),
            seed: 0,
        }
    }

    /// Radial distortion k1 of the lens (0).
    pub fn k1(mut self, k1: f64) -> Self {
        self.k1 = k1;
        self
    }

    /// How the picture differs from the satellite ([`Degradation::default`]).
    pub fn degradation(mut self, degradation: Degradation) -> Self {
        self.degradation = degradation;
        self
    }

    /// Seed of the occluding boxes and the pixel noise (0).
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// The satellite image as the camera at `pose` sees it: distorted, degraded, with a sky
    /// colour above the horizon and grey where the ground leaves the satellite image.
    pub fn render(
        &self,
        satellite: &RgbImage,
        pose: &CameraPose,
    ) -> Result<CameraView, TestkitError> {
        let [camera_w, camera_h] = self.camera_size;
        if camera_w < 40 || camera_h < 40 {
            return Err(TestkitError::InvalidRequest(format!(
                "camera {camera_w}×{camera_h} is too small to render: ask for at least 40×40"
            )));
        }
        let camera = pose.camera(self.camera_size, self.metres_per_px, self.k1)?;
        let distortion = camera.distortion();
        let iota = self.metres_per_px;
        let pyr = Pyramid::new(satellite);
        let (w, h) = (camera_w as usize, camera_h as usize);
        let mut planes = vec![vec![0.0f64; w * h]; 3];
        let map = |x: f64, y: f64| -> Option<[f64; 2]> {
            let q = distortion.undistort(Point2::new(x, y));
            let g = camera.ground_point_undistorted_m(q)?;
            Some([g[0] / iota, g[1] / iota])
        };
        let sky = [150.0, 170.0, 200.0];
        for y in 0..h {
            for x in 0..w {
                // Continuous pixel coordinates: pixel (x, y) covers [x, x+1) × [y, y+1), so its
                // centre is (x + ½, y + ½) on both images (the sampler indexes centres at
                // integers).
                let (xf, yf) = (x as f64 + 0.5, y as f64 + 0.5);
                let value = match (map(xf, yf), map(xf + 1.0, yf), map(xf, yf + 1.0)) {
                    (Some(s), Some(sx), Some(sy)) => {
                        let ax = [sx[0] - s[0], sx[1] - s[1]];
                        let ay = [sy[0] - s[0], sy[1] - s[1]];
                        pyr.sample([s[0] - 0.5, s[1] - 0.5], ax, ay)
                            .unwrap_or([90.0, 90.0, 90.0])
                    }
                    _ => sky,
                };
                for (plane, v) in planes.iter_mut().zip(value) {
                    plane[y * w + x] = v;
                }
            }
        }
        let d = &self.degradation;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        for _ in 0..d.boxes {
            let bw = rng.random_range(w / 20..w / 8);
            let bh = rng.random_range(h / 20..h / 8);
            let x0 = rng.random_range(0..w - bw);
            let y0 = rng.random_range(h / 3..h - bh);
            let colour: [f64; 3] = [
                rng.random_range(0.0..255.0),
                rng.random_range(0.0..255.0),
                rng.random_range(0.0..255.0),
            ];
            for y in y0..y0 + bh {
                for x in x0..x0 + bw {
                    for (plane, c) in planes.iter_mut().zip(colour) {
                        plane[y * w + x] = c;
                    }
                }
            }
        }
        for p in planes.iter_mut() {
            gaussian_blur(p, w, h, d.blur_px);
        }
        let image = RgbImage::from_fn(camera_w, camera_h, |x, y| {
            let i = y as usize * w + x as usize;
            let mut out = [0u8; 3];
            for (c, o) in out.iter_mut().enumerate() {
                let v = (planes[c][i] * d.gain[c] / 255.0).clamp(0.0, 1.0);
                // Box–Muller: a standard normal from two uniforms.
                let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
                let n = d.noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                *o = (255.0 * v.powf(d.gamma) + d.offset + n)
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
            Rgb(out)
        });
        Ok(CameraView {
            image,
            camera_to_satellite: camera.camera_to_satellite(),
            distortion,
            camera,
            satellite_size: [satellite.width(), satellite.height()],
        })
    }
}

/// Separable Gaussian blur of one plane (σ in pixels, edges clamped); σ ≤ 0 leaves it as is.
fn gaussian_blur(img: &mut [f64], w: usize, h: usize, sigma: f64) {
    if sigma <= 0.0 {
        return;
    }
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-0.5 * (i * i) as f64 / (sigma * sigma)).exp())
        .collect();
    let ks: f64 = k.iter().sum();
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let xx = (x as isize + j as isize - r).clamp(0, w as isize - 1) as usize;
                a += kv * img[y * w + xx];
            }
            tmp[y * w + x] = a / ks;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let yy = (y as isize + j as isize - r).clamp(0, h as isize - 1) as usize;
                a += kv * tmp[yy * w + x];
            }
            img[y * w + x] = a / ks;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pose's camera is the pinhole the tests describe: the image centre sees the ground
    /// `height / tan(pitch)` ahead along the heading, and `G` maps it there.
    #[test]
    fn pose_sees_the_ground_where_the_pitch_says() {
        let pose = CameraPose {
            position_px: [100.0, 50.0],
            height_m: 10.0,
            heading_deg: 90.0,
            pitch_deg: 45.0,
            roll_deg: 0.0,
            focal_px: 400.0,
        };
        let cam = pose.camera([480, 320], 0.2, 0.0).unwrap();
        let centre = cam
            .camera_to_satellite()
            .apply(Point2::new(240.0, 160.0))
            .unwrap();
        // 10 m ahead along +y (heading 90° = down the image) = 50 satellite px.
        assert!((centre.x - 100.0).abs() < 1e-6, "{centre:?}");
        assert!((centre.y - 100.0).abs() < 1e-6, "{centre:?}");
        let f = cam.intrinsics()[(0, 0)];
        assert!((f - 400.0).abs() < 1e-9, "focal {f}");
    }
}
