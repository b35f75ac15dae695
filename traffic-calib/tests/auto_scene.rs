//! A small synthetic world for the SG-IPM tests: a procedural satellite texture and a pinhole
//! camera with radial distortion that renders it, so the true `G` is known exactly. Pixel
//! coordinates are continuous (pixel i covers [i, i + 1)), as in traffic-sim and `G`.
//!
//! Included by the other `auto_*` tests (`#[path]`); it has no tests of its own.
#![allow(dead_code, clippy::needless_range_loop, clippy::too_many_arguments)]

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_calib::{Homography, Point2, RadialDistortion};

/// Smooth value noise in [0, 1] on a lattice of `cell` pixels.
fn value_noise(w: u32, h: u32, cell: f64, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let gw = (f64::from(w) / cell).ceil() as usize + 2;
    let gh = (f64::from(h) / cell).ceil() as usize + 2;
    let lattice: Vec<f64> = (0..gw * gh).map(|_| rng.random::<f64>()).collect();
    let mut out = vec![0.0; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let fx = f64::from(x) / cell;
            let fy = f64::from(y) / cell;
            let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
            let (tx, ty) = (fx - ix as f64, fy - iy as f64);
            let s = |t: f64| t * t * (3.0 - 2.0 * t);
            let (sx, sy) = (s(tx), s(ty));
            let l = |i: usize, j: usize| lattice[j * gw + i];
            let a = l(ix, iy) + sx * (l(ix + 1, iy) - l(ix, iy));
            let b = l(ix, iy + 1) + sx * (l(ix + 1, iy + 1) - l(ix, iy + 1));
            out[(y * w + x) as usize] = a + sy * (b - a);
        }
    }
    out
}

/// A satellite-like texture: multi-scale noise (grass, asphalt wear), "roofs" and "cars"
/// (rectangles), "road markings" (thin bars) and "trees" (discs), all seeded.
pub fn satellite_texture(w: u32, h: u32, seed: u64) -> RgbImage {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n1 = value_noise(w, h, 48.0, &mut rng);
    let n2 = value_noise(w, h, 12.0, &mut rng);
    let n3 = value_noise(w, h, 4.0, &mut rng);
    let mut img = RgbImage::from_fn(w, h, |x, y| {
        let i = (y * w + x) as usize;
        let v = 0.5 * n1[i] + 0.3 * n2[i] + 0.2 * n3[i];
        let g = (40.0 + 160.0 * v) as u8;
        Rgb([
            g,
            (f64::from(g) * 1.05).min(255.0) as u8,
            (f64::from(g) * 0.9) as u8,
        ])
    });
    let area = f64::from(w) * f64::from(h);
    let n_rect = (area / 900.0) as usize;
    for _ in 0..n_rect {
        let rw = rng.random_range(4..28);
        let rh = rng.random_range(4..28);
        let x0 = rng.random_range(0..w.saturating_sub(rw).max(1));
        let y0 = rng.random_range(0..h.saturating_sub(rh).max(1));
        let c = Rgb([rng.random::<u8>(), rng.random::<u8>(), rng.random::<u8>()]);
        for y in y0..(y0 + rh).min(h) {
            for x in x0..(x0 + rw).min(w) {
                img.put_pixel(x, y, c);
            }
        }
    }
    for _ in 0..(area / 2500.0) as usize {
        let (cx, cy) = (rng.random_range(0..w) as i64, rng.random_range(0..h) as i64);
        let r = rng.random_range(3..10) as i64;
        let shade = rng.random_range(20..90u8);
        let c = Rgb([shade / 2, shade, shade / 3]);
        for y in (cy - r).max(0)..(cy + r).min(i64::from(h)) {
            for x in (cx - r).max(0)..(cx + r).min(i64::from(w)) {
                if (x - cx).pow(2) + (y - cy).pow(2) <= r * r {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
    for _ in 0..(area / 4000.0) as usize {
        let horizontal = rng.random_bool(0.5);
        let len = rng.random_range(10..40);
        let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
        for k in 0..len {
            for t in 0..2 {
                let (x, y) = if horizontal {
                    (x0 + k, y0 + t)
                } else {
                    (x0 + t, y0 + k)
                };
                if x < w && y < h {
                    img.put_pixel(x, y, Rgb([235, 235, 225]));
                }
            }
        }
    }
    img
}

/// A pinhole camera over the ground plane z = 0 (world axes = satellite axes: x right, y down,
/// z into the ground), looking along `heading_deg` and down by `pitch_deg`.
#[derive(Debug, Clone, Copy)]
pub struct CameraPose {
    /// Camera position over the ground, satellite pixels.
    pub position_px: [f64; 2],
    /// Height above the ground, metres.
    pub height_m: f64,
    /// Viewing direction in the ground plane, degrees from +x towards +y.
    pub heading_deg: f64,
    /// Angle of the optical axis below the horizon (the elevation at which the image centre
    /// sees the ground), degrees.
    pub pitch_deg: f64,
    /// Roll about the optical axis, degrees.
    pub roll_deg: f64,
    /// Focal length, pixels.
    pub focal_px: f64,
}

/// The true map satellite px → undistorted camera px of a pose.
pub fn satellite_to_camera(
    pose: &CameraPose,
    camera_w: u32,
    camera_h: u32,
    metres_per_px: f64,
) -> Matrix3<f64> {
    let (sp, cp) = pose.heading_deg.to_radians().sin_cos();
    let (st, ct) = pose.pitch_deg.to_radians().sin_cos();
    let d = Vector3::new(cp, sp, 0.0);
    let down = Vector3::new(0.0, 0.0, 1.0);
    let x_c = Vector3::new(-sp, cp, 0.0);
    let z_c = d * ct + down * st;
    let y_c = -d * st + down * ct;
    let (sr, cr) = pose.roll_deg.to_radians().sin_cos();
    let (x_r, y_r) = (x_c * cr + y_c * sr, -x_c * sr + y_c * cr);
    let r = Matrix3::from_rows(&[x_r.transpose(), y_r.transpose(), z_c.transpose()]);
    let c = Vector3::new(
        pose.position_px[0] * metres_per_px,
        pose.position_px[1] * metres_per_px,
        -pose.height_m,
    );
    let t = -(r * c);
    let k = Matrix3::new(
        pose.focal_px,
        0.0,
        f64::from(camera_w) / 2.0,
        0.0,
        pose.focal_px,
        f64::from(camera_h) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    let rt = Matrix3::from_columns(&[r.column(0).into(), r.column(1).into(), t]);
    k * rt
        * Matrix3::new(
            metres_per_px,
            0.0,
            0.0,
            0.0,
            metres_per_px,
            0.0,
            0.0,
            0.0,
            1.0,
        )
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
pub struct CameraView {
    /// The observed (distorted) camera image.
    pub image: RgbImage,
    /// True camera (undistorted) → satellite homography.
    pub camera_to_satellite: Homography,
    /// True satellite → undistorted camera matrix, unnormalised (third row = depth).
    pub satellite_to_camera: Matrix3<f64>,
    /// The camera's lens.
    pub distortion: RadialDistortion,
}

fn box_blur_sep(img: &mut [f64], w: usize, h: usize, sigma: f64) {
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

/// Gaussian pyramid of the satellite image (f64 RGB planes), level 0 = full resolution.
struct Pyramid {
    levels: Vec<(Vec<[f64; 3]>, usize, usize)>,
}

impl Pyramid {
    fn new(img: &RgbImage) -> Self {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let base: Vec<[f64; 3]> = img
            .pixels()
            .map(|p| [f64::from(p.0[0]), f64::from(p.0[1]), f64::from(p.0[2])])
            .collect();
        let mut levels = vec![(base, w, h)];
        while levels.len() < 6 {
            let (prev, pw, ph) = levels.last().unwrap();
            let (nw, nh) = (pw / 2, ph / 2);
            if nw < 8 || nh < 8 {
                break;
            }
            let mut next = vec![[0.0; 3]; nw * nh];
            for y in 0..nh {
                for x in 0..nw {
                    let mut a = [0.0; 3];
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        let p = prev[(2 * y + dy) * pw + 2 * x + dx];
                        for c in 0..3 {
                            a[c] += 0.25 * p[c];
                        }
                    }
                    next[y * nw + x] = a;
                }
            }
            levels.push((next, nw, nh));
        }
        Self { levels }
    }

    fn sample_level(&self, level: usize, x: f64, y: f64) -> Option<[f64; 3]> {
        let (data, w, h) = &self.levels[level];
        let s = f64::from(1u32 << level);
        // Pixel centres of level L sit at 2^L·i + (2^L − 1)/2 in level-0 coordinates.
        let (lx, ly) = ((x - (s - 1.0) / 2.0) / s, (y - (s - 1.0) / 2.0) / s);
        if lx < 0.0 || ly < 0.0 || lx > (*w - 1) as f64 || ly > (*h - 1) as f64 {
            return None;
        }
        let (x0, y0) = (
            (lx.floor() as usize).min(w - 2),
            (ly.floor() as usize).min(h - 2),
        );
        let (fx, fy) = (lx - x0 as f64, ly - y0 as f64);
        let p = |i: usize, j: usize| data[j * w + i];
        let mut out = [0.0; 3];
        for c in 0..3 {
            let a = p(x0, y0)[c] + fx * (p(x0 + 1, y0)[c] - p(x0, y0)[c]);
            let b = p(x0, y0 + 1)[c] + fx * (p(x0 + 1, y0 + 1)[c] - p(x0, y0 + 1)[c]);
            out[c] = a + fy * (b - a);
        }
        Some(out)
    }

    /// Anisotropic filtered sample: mip level from the minor axis of the pixel footprint,
    /// several taps along its major axis.
    fn sample(&self, s: [f64; 2], ax: [f64; 2], ay: [f64; 2]) -> Option<[f64; 3]> {
        let la = (ax[0] * ax[0] + ax[1] * ax[1]).sqrt();
        let lb = (ay[0] * ay[0] + ay[1] * ay[1]).sqrt();
        let (major, major_len) = if la >= lb { (ax, la) } else { (ay, lb) };
        let det = (ax[0] * ay[1] - ax[1] * ay[0]).abs();
        let minor_len = (det / major_len.max(1e-12)).max(1e-6);
        let level = minor_len
            .max(1.0)
            .log2()
            .floor()
            .min((self.levels.len() - 1) as f64) as usize;
        let taps = ((major_len / minor_len.max(1.0)).ceil() as usize).clamp(1, 16);
        let mut acc = [0.0; 3];
        for k in 0..taps {
            let f = (k as f64 + 0.5) / taps as f64 - 0.5;
            let v = self.sample_level(level, s[0] + f * major[0], s[1] + f * major[1])?;
            for c in 0..3 {
                acc[c] += v[c] / taps as f64;
            }
        }
        Some(acc)
    }
}

/// Renders the satellite image as seen by the camera, with distortion, the degradation and a
/// seeded random sky/outside colour.
pub fn render_camera(
    satellite: &RgbImage,
    pose: &CameraPose,
    camera_w: u32,
    camera_h: u32,
    metres_per_px: f64,
    k1: f64,
    degradation: &Degradation,
    seed: u64,
) -> CameraView {
    let h_sc = satellite_to_camera(pose, camera_w, camera_h, metres_per_px);
    let sat_to_cam = Homography::from_matrix(h_sc).unwrap();
    let cam_to_sat = sat_to_cam.inverse();
    let distortion = RadialDistortion::centred(camera_w, camera_h, k1, 0.0);
    let pyr = Pyramid::new(satellite);
    let (w, h) = (camera_w as usize, camera_h as usize);
    let mut planes = vec![vec![0.0f64; w * h]; 3];
    // The unnormalised inverse keeps the sign of the depth: w > 0 in front of the camera.
    let inv = h_sc.try_inverse().unwrap();
    let map = |x: f64, y: f64| -> Option<[f64; 2]> {
        let q = distortion.undistort(Point2::new(x, y));
        let v = inv * Vector3::new(q.x, q.y, 1.0);
        if v.z <= 1e-12 {
            return None;
        }
        Some([v.x / v.z, v.y / v.z])
    };
    let sky = [150.0, 170.0, 200.0];
    for y in 0..h {
        for x in 0..w {
            // Continuous pixel coordinates: pixel (x, y) covers [x, x+1) × [y, y+1), so its
            // centre is (x + ½, y + ½) on both images (the sampler indexes centres at integers).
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
            for c in 0..3 {
                planes[c][y * w + x] = value[c];
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..degradation.boxes {
        let bw = rng.random_range(w / 20..w / 8);
        let bh = rng.random_range(h / 20..h / 8);
        let x0 = rng.random_range(0..w - bw);
        let y0 = rng.random_range(h / 3..h - bh);
        let col = [
            rng.random_range(0.0..255.0),
            rng.random_range(0.0..255.0),
            rng.random_range(0.0..255.0),
        ];
        for y in y0..y0 + bh {
            for x in x0..x0 + bw {
                for c in 0..3 {
                    planes[c][y * w + x] = col[c];
                }
            }
        }
    }
    for p in planes.iter_mut() {
        box_blur_sep(p, w, h, degradation.blur_px);
    }
    let image = RgbImage::from_fn(camera_w, camera_h, |x, y| {
        let i = y as usize * w + x as usize;
        let mut out = [0u8; 3];
        for c in 0..3 {
            let v = (planes[c][i] * degradation.gain[c] / 255.0).clamp(0.0, 1.0);
            // Box–Muller: a standard normal from two uniforms.
            let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            let n =
                degradation.noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            out[c] = (255.0 * v.powf(degradation.gamma) + degradation.offset + n)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
        Rgb(out)
    });
    CameraView {
        image,
        camera_to_satellite: cam_to_sat,
        satellite_to_camera: h_sc,
        distortion,
    }
}

/// Errors (satellite px) of `estimate` against `truth` on a 16-px grid of ground points that the
/// camera sees inside its image (10 px margin) at a resolution of at most 2 satellite px per
/// camera px (RMS stretch): ground the camera resolves at least half as finely as the satellite.
/// Farther ground cannot be localised to a satellite pixel by any camera.
pub fn grid_errors(
    truth: &CameraView,
    estimate: &Homography,
    satellite_w: u32,
    satellite_h: u32,
    camera_w: u32,
    camera_h: u32,
) -> Vec<f64> {
    let sat_to_cam = truth.camera_to_satellite.inverse();
    let mut errs = Vec::new();
    for sy in (0..satellite_h).step_by(16) {
        for sx in (0..satellite_w).step_by(16) {
            let s = Point2::new(f64::from(sx), f64::from(sy));
            if (truth.satellite_to_camera * Vector3::new(s.x, s.y, 1.0)).z <= 0.0 {
                continue;
            }
            let Ok(q) = sat_to_cam.apply(s) else { continue };
            let Ok(p) = truth.distortion.distort(q) else {
                continue;
            };
            if p.x < 10.0
                || p.y < 10.0
                || p.x > f64::from(camera_w) - 10.0
                || p.y > f64::from(camera_h) - 10.0
            {
                continue;
            }
            let j = truth.camera_to_satellite.jacobian(q).unwrap();
            if j.norm() / std::f64::consts::SQRT_2 > 2.0 {
                continue;
            }
            let e = estimate.apply(q).map_or(f64::INFINITY, |g| (g - s).norm());
            errs.push(e);
        }
    }
    errs
}
