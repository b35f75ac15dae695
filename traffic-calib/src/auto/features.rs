//! SIFT keypoints and descriptors (through kornia-imgproc's pure-Rust SIFT, which reproduces
//! OpenCV's keypoints) and ASIFT: SIFT on simulated affine views [§Feature Matching].

use image::GrayImage;
use kornia_imgproc::features::{FirstOctave, SiftConfig, SiftWorkspace, sift_detect_and_compute};
use rayon::prelude::*;

use super::AutoCalibError;

/// Length of a SIFT descriptor.
pub const DESCRIPTOR_LEN: usize = 128;

/// A keypoint in the pixel coordinates of the image it was detected in (pixel centres at
/// integers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
    /// Diameter of the described neighbourhood, pixels of the view it was found in.
    pub size: f64,
    /// Dominant orientation in its view, degrees clockwise from +x.
    pub angle_deg: f64,
    /// Contrast of the extremum.
    pub response: f64,
    /// Index of the simulated affine view it was found in (0 = the image itself).
    pub view: u16,
}

/// Keypoints and their descriptors (row-major, one row per keypoint): 128-D SIFT descriptors
/// (values 0..255) or 64-D L2-normalised XFeat descriptors.
#[derive(Debug, Clone)]
pub struct Features {
    keypoints: Vec<Keypoint>,
    descriptors: Vec<f32>,
    dim: usize,
}

impl Default for Features {
    fn default() -> Self {
        Self {
            keypoints: Vec::new(),
            descriptors: Vec::new(),
            dim: DESCRIPTOR_LEN,
        }
    }
}

impl Features {
    /// Builds a SIFT feature set; fails unless there are exactly 128 descriptor values per
    /// keypoint.
    pub fn new(keypoints: Vec<Keypoint>, descriptors: Vec<f32>) -> Result<Self, AutoCalibError> {
        Self::with_dimension(keypoints, descriptors, DESCRIPTOR_LEN)
    }

    /// Builds a feature set of `dim`-D descriptors; fails unless there are exactly `dim`
    /// descriptor values per keypoint.
    pub fn with_dimension(
        keypoints: Vec<Keypoint>,
        descriptors: Vec<f32>,
        dim: usize,
    ) -> Result<Self, AutoCalibError> {
        if dim == 0 || descriptors.len() != keypoints.len() * dim {
            return Err(AutoCalibError::InvalidOption(format!(
                "{} descriptor values for {} keypoints; need {dim} (> 0) per keypoint",
                descriptors.len(),
                keypoints.len(),
            )));
        }
        Ok(Self {
            keypoints,
            descriptors,
            dim,
        })
    }
    /// Length of one descriptor (128 for SIFT, 64 for XFeat).
    pub fn dimension(&self) -> usize {
        self.dim
    }
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
    /// The keypoints.
    pub fn keypoints(&self) -> &[Keypoint] {
        &self.keypoints
    }
    /// All descriptors, row-major (`len() × dimension()`).
    pub fn descriptors(&self) -> &[f32] {
        &self.descriptors
    }
    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }
    /// Keeps the keypoints for which `keep` is true.
    pub fn retain(&mut self, mut keep: impl FnMut(&Keypoint) -> bool) {
        let mut out_k = Vec::with_capacity(self.keypoints.len());
        let mut out_d = Vec::with_capacity(self.descriptors.len());
        for (i, k) in self.keypoints.iter().enumerate() {
            if keep(k) {
                out_k.push(*k);
                out_d.extend_from_slice(&self.descriptors[i * self.dim..(i + 1) * self.dim]);
            }
        }
        self.keypoints = out_k;
        self.descriptors = out_d;
    }
    /// Scales keypoint positions by `fx`, `fy` and sizes by their mean (features of a resized
    /// image back to the original's pixels; pixel centres at integers in both).
    pub(crate) fn scale_positions(&mut self, fx: f64, fy: f64) {
        for k in &mut self.keypoints {
            k.x = (k.x + 0.5) * fx - 0.5;
            k.y = (k.y + 0.5) * fy - 0.5;
            k.size *= 0.5 * (fx + fy);
        }
    }
    /// Moves every keypoint to `to(x, y)` (positions, centres at integers), dropping those
    /// for which it returns `None`.
    #[cfg(feature = "xfeat")]
    pub(crate) fn map_positions(&mut self, mut to: impl FnMut(f64, f64) -> Option<(f64, f64)>) {
        let dim = self.dim;
        let mut out_k = Vec::with_capacity(self.keypoints.len());
        let mut out_d = Vec::with_capacity(self.descriptors.len());
        for (i, k) in self.keypoints.iter().enumerate() {
            if let Some((x, y)) = to(k.x, k.y) {
                out_k.push(Keypoint { x, y, ..*k });
                out_d.extend_from_slice(&self.descriptors[i * dim..(i + 1) * dim]);
            }
        }
        self.keypoints = out_k;
        self.descriptors = out_d;
    }
    fn extend(&mut self, other: Features) {
        debug_assert_eq!(self.dim, other.dim);
        self.keypoints.extend(other.keypoints);
        self.descriptors.extend(other.descriptors);
    }
}

/// SIFT detector settings (OpenCV's defaults, except that the pyramid starts at the input
/// resolution unless `upsample` is set).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiftOptions {
    /// Contrast threshold (OpenCV `contrastThreshold`, default 0.04).
    pub contrast_threshold: f64,
    /// Edge threshold (OpenCV `edgeThreshold`, default 10).
    pub edge_threshold: f64,
    /// Keep at most this many of the strongest keypoints per image or view (0 = all).
    pub max_features: usize,
    /// Upsample 2× before the pyramid (OpenCV's `firstOctave = −1`): about twice the keypoints
    /// at about 3.6× the time.
    pub upsample: bool,
}

impl Default for SiftOptions {
    fn default() -> Self {
        Self {
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            max_features: 0,
            upsample: false,
        }
    }
}

impl SiftOptions {
    fn config(&self) -> SiftConfig {
        SiftConfig {
            n_features: self.max_features,
            contrast_threshold: self.contrast_threshold,
            edge_threshold: self.edge_threshold,
            ..SiftConfig::default()
        }
    }
}

fn sift_raw(
    ws: &mut SiftWorkspace,
    pixels: &[f32],
    width: usize,
    height: usize,
    options: &SiftOptions,
    what: &'static str,
) -> Result<(Vec<Keypoint>, Vec<f32>), AutoCalibError> {
    // Below 16 pixels the pyramid has no octave; that is "no keypoints", not an error.
    if width < 16 || height < 16 {
        return Ok((Vec::new(), Vec::new()));
    }
    let first = if options.upsample {
        FirstOctave::Double
    } else {
        FirstOctave::Native
    };
    let f = sift_detect_and_compute(
        ws,
        pixels,
        width,
        height,
        &options.config(),
        first,
        usize::MAX,
        false,
    )
    .map_err(|e| AutoCalibError::Sift {
        what,
        message: e.to_string(),
    })?;
    let kps = f
        .keypoints
        .iter()
        .map(|k| Keypoint {
            x: f64::from(k.x),
            y: f64::from(k.y),
            size: f64::from(k.size),
            angle_deg: f64::from(k.angle),
            response: f64::from(k.response),
            view: 0,
        })
        .collect();
    Ok((kps, f.descriptors))
}

/// SIFT keypoints and descriptors of a grey image.
pub fn sift(image: &GrayImage, options: &SiftOptions) -> Result<Features, AutoCalibError> {
    let pixels: Vec<f32> = image.as_raw().iter().map(|&v| f32::from(v)).collect();
    let mut ws = SiftWorkspace::new();
    let (k, d) = sift_raw(
        &mut ws,
        &pixels,
        image.width() as usize,
        image.height() as usize,
        options,
        "image",
    )?;
    Features::new(k, d)
}

/// ASIFT settings: which affine views of the image are simulated.
#[derive(Debug, Clone, PartialEq)]
pub struct AsiftOptions {
    /// Tilts t = √2^k, k = 0, 1, …, while t ≤ `max_tilt` (default 4: t ∈ {1, √2, 2, 2√2, 4}).
    pub max_tilt: f64,
    /// Rotation step at tilt t is `rotation_step_deg / t` over [0°, 180°) (default 72°).
    pub rotation_step_deg: f64,
    /// Only simulate rotations within this many degrees of 0° (i.e. compressions close to the
    /// image's horizontal axis). 90° (the default) simulates every rotation. A roadside camera
    /// sees the ground foreshortened vertically, so compressing horizontally (rotation near 0°)
    /// restores its aspect; a smaller value trades generality for speed.
    pub max_rotation_deg: f64,
    /// SIFT settings of every view.
    pub sift: SiftOptions,
}

impl Default for AsiftOptions {
    fn default() -> Self {
        Self {
            max_tilt: 4.0,
            rotation_step_deg: 72.0,
            max_rotation_deg: 90.0,
            sift: SiftOptions::default(),
        }
    }
}

/// One simulated view: rotate by `rotation_deg`, then compress x by `tilt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AffineView {
    /// Tilt t ≥ 1 (compression factor along the rotated x axis).
    pub tilt: f64,
    /// In-plane rotation before the compression, degrees.
    pub rotation_deg: f64,
}

impl AsiftOptions {
    /// The list of simulated views (the first is the image itself).
    pub fn views(&self) -> Result<Vec<AffineView>, AutoCalibError> {
        if !(self.max_tilt >= 1.0 && self.max_tilt <= 16.0) {
            return Err(AutoCalibError::InvalidOption(format!(
                "ASIFT max_tilt must be in [1, 16], got {}",
                self.max_tilt
            )));
        }
        if !(self.rotation_step_deg > 0.0 && self.rotation_step_deg <= 180.0) {
            return Err(AutoCalibError::InvalidOption(format!(
                "ASIFT rotation_step_deg must be in (0, 180], got {}",
                self.rotation_step_deg
            )));
        }
        let mut views = vec![AffineView {
            tilt: 1.0,
            rotation_deg: 0.0,
        }];
        let mut k = 1;
        loop {
            let tilt = std::f64::consts::SQRT_2.powi(k);
            if tilt > self.max_tilt * (1.0 + 1e-9) {
                break;
            }
            let step = self.rotation_step_deg / tilt;
            let mut a: f64 = 0.0;
            while a < 180.0 - 1e-9 {
                let off_axis = a.min(180.0 - a);
                if off_axis <= self.max_rotation_deg + 1e-9 {
                    views.push(AffineView {
                        tilt,
                        rotation_deg: a,
                    });
                }
                a += step;
            }
            k += 1;
        }
        Ok(views)
    }
}

/// An image buffer of `f32` grey values.
struct Plane {
    data: Vec<f32>,
    width: usize,
    height: usize,
}

/// Bilinear sample with replicated border.
#[inline]
fn sample(p: &Plane, x: f64, y: f64) -> f32 {
    let xc = x.clamp(0.0, (p.width - 1) as f64);
    let yc = y.clamp(0.0, (p.height - 1) as f64);
    let x0 = (xc.floor() as usize).min(p.width.saturating_sub(2));
    let y0 = (yc.floor() as usize).min(p.height.saturating_sub(2));
    let fx = (xc - x0 as f64) as f32;
    let fy = (yc - y0 as f64) as f32;
    let x1 = (x0 + 1).min(p.width - 1);
    let y1 = (y0 + 1).min(p.height - 1);
    let r0 = y0 * p.width;
    let r1 = y1 * p.width;
    let a = p.data[r0 + x0] + fx * (p.data[r0 + x1] - p.data[r0 + x0]);
    let b = p.data[r1 + x0] + fx * (p.data[r1 + x1] - p.data[r1 + x0]);
    a + fy * (b - a)
}

/// The affine map from source pixels to view pixels: `view = m · (x, y) + o`.
#[derive(Debug, Clone, Copy)]
struct ViewMap {
    m: [[f64; 2]; 2],
    o: [f64; 2],
    width: usize,
    height: usize,
}

impl ViewMap {
    fn new(view: AffineView, width: usize, height: usize) -> Self {
        let (s, c) = view.rotation_deg.to_radians().sin_cos();
        let corners = [
            (0.0, 0.0),
            ((width - 1) as f64, 0.0),
            (0.0, (height - 1) as f64),
            ((width - 1) as f64, (height - 1) as f64),
        ];
        let rot = |(x, y): (f64, f64)| (c * x - s * y, s * x + c * y);
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &p in &corners {
            let (rx, ry) = rot(p);
            x0 = x0.min(rx);
            x1 = x1.max(rx);
            y0 = y0.min(ry);
            y1 = y1.max(ry);
        }
        let t = view.tilt;
        Self {
            m: [[c / t, -s / t], [s, c]],
            o: [-x0 / t, -y0],
            width: ((x1 - x0) / t).ceil() as usize + 1,
            height: (y1 - y0).ceil() as usize + 1,
        }
    }
    fn forward(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.m[0][0] * x + self.m[0][1] * y + self.o[0],
            self.m[1][0] * x + self.m[1][1] * y + self.o[1],
        )
    }
    fn backward(&self, u: f64, v: f64) -> (f64, f64) {
        let det = self.m[0][0] * self.m[1][1] - self.m[0][1] * self.m[1][0];
        let (du, dv) = (u - self.o[0], v - self.o[1]);
        (
            (self.m[1][1] * du - self.m[0][1] * dv) / det,
            (-self.m[1][0] * du + self.m[0][0] * dv) / det,
        )
    }
}

/// Renders a view: rotation (bilinear), then the ASIFT anti-aliasing blur along x
/// (σ = 0.8 √(t² − 1), as in Yu & Morel) evaluated only at the kept columns.
fn render_view(src: &Plane, view: AffineView, map: &ViewMap) -> Plane {
    let t = view.tilt;
    let (s, c) = view.rotation_deg.to_radians().sin_cos();
    // Rotated-frame width at full resolution; columns of the view sit at rotated x = u·t.
    let rot_w = ((map.width - 1) as f64 * t).ceil() as usize + 1;
    let x0 = -map.o[0] * t;
    let y0 = -map.o[1];
    let rotated_row = |v: usize, row: &mut [f32]| {
        let ry = v as f64 + y0;
        for (i, r) in row.iter_mut().enumerate() {
            let rx = i as f64 + x0;
            // Inverse rotation back to the source.
            *r = sample(src, c * rx + s * ry, -s * rx + c * ry);
        }
    };
    let mut data = vec![0f32; map.width * map.height];
    if t <= 1.0 + 1e-9 {
        data.par_chunks_mut(map.width)
            .enumerate()
            .for_each(|(v, out)| rotated_row(v, out));
    } else {
        let sigma = 0.8 * (t * t - 1.0).sqrt();
        let radius = (3.0 * sigma).ceil() as isize;
        data.par_chunks_mut(map.width).enumerate().for_each_init(
            || vec![0f32; rot_w],
            |row, (v, out)| {
                rotated_row(v, row);
                for (u, o) in out.iter_mut().enumerate() {
                    let centre = u as f64 * t;
                    let ci = centre.round() as isize;
                    let (mut acc, mut wsum) = (0f64, 0f64);
                    for k in -radius..=radius {
                        let idx = (ci + k).clamp(0, rot_w as isize - 1) as usize;
                        let d = (ci + k) as f64 - centre;
                        let w = (-0.5 * d * d / (sigma * sigma)).exp();
                        acc += w * f64::from(row[idx]);
                        wsum += w;
                    }
                    *o = (acc / wsum) as f32;
                }
            },
        );
    }
    Plane {
        data,
        width: map.width,
        height: map.height,
    }
}

/// Signed distance (view pixels) of `(u, v)` inside the view's image of the source rectangle;
/// negative outside.
fn inside_margin(map: &ViewMap, src_w: usize, src_h: usize, u: f64, v: f64) -> f64 {
    let (w, h) = ((src_w - 1) as f64, (src_h - 1) as f64);
    let c = [
        map.forward(0.0, 0.0),
        map.forward(w, 0.0),
        map.forward(w, h),
        map.forward(0.0, h),
    ];
    let mut best = f64::MAX;
    for i in 0..4 {
        let (a, b) = (c[i], c[(i + 1) % 4]);
        let (ex, ey) = (b.0 - a.0, b.1 - a.1);
        let len = (ex * ex + ey * ey).sqrt().max(1e-12);
        // The corners run clockwise on screen (y down), so the inside is to the right.
        let cross = ex * (v - a.1) - ey * (u - a.0);
        best = best.min(cross / len);
    }
    best
}

/// ASIFT: SIFT on every simulated affine view of `image`, keypoints mapped back into the
/// image's pixel coordinates (descriptors stay those of the view). Views run in parallel.
///
/// Keypoints closer to the border of the simulated view than their own size are dropped: the
/// replicated border there is not image content.
pub fn asift(image: &GrayImage, options: &AsiftOptions) -> Result<Features, AutoCalibError> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    if w < 2 || h < 2 {
        return Ok(Features::default());
    }
    let src = Plane {
        data: image.as_raw().iter().map(|&v| f32::from(v)).collect(),
        width: w,
        height: h,
    };
    let views = options.views()?;
    let per_view: Vec<Result<Features, AutoCalibError>> = views
        .par_iter()
        .enumerate()
        .map_init(SiftWorkspace::new, |ws, (vi, &view)| {
            let map = ViewMap::new(view, w, h);
            let rendered;
            let plane = if vi == 0 && view.tilt <= 1.0 && view.rotation_deg == 0.0 {
                &src
            } else {
                rendered = render_view(&src, view, &map);
                &rendered
            };
            let (kps, desc) = sift_raw(
                ws,
                &plane.data,
                plane.width,
                plane.height,
                &options.sift,
                "camera image view",
            )?;
            let mut out_k = Vec::with_capacity(kps.len());
            let mut out_d = Vec::with_capacity(desc.len());
            for (i, k) in kps.iter().enumerate() {
                if view.tilt > 1.0 || view.rotation_deg != 0.0 {
                    let margin = inside_margin(&map, w, h, k.x, k.y);
                    if margin < k.size.max(2.0) {
                        continue;
                    }
                }
                let (x, y) = map.backward(k.x, k.y);
                if x < 0.0 || y < 0.0 || x > (w - 1) as f64 || y > (h - 1) as f64 {
                    continue;
                }
                out_k.push(Keypoint {
                    x,
                    y,
                    view: vi as u16,
                    ..*k
                });
                out_d.extend_from_slice(&desc[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]);
            }
            Features::new(out_k, out_d)
        })
        .collect();
    let mut all = Features::default();
    for f in per_view {
        all.extend(f?);
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_list_follows_the_asift_sampling() {
        let v = AsiftOptions::default().views().unwrap();
        // t = 1: 1 view; √2: 4 (step 50.9°); 2: 5 (36°); 2√2: 8 (25.5°); 4: 10 (18°).
        assert_eq!(v.len(), 1 + 4 + 5 + 8 + 10);
        assert!(
            v.iter()
                .all(|a| a.tilt <= 4.0 + 1e-9 && a.rotation_deg < 180.0)
        );
        let narrow = AsiftOptions {
            max_rotation_deg: 20.0,
            ..AsiftOptions::default()
        };
        // Rotations within 20° of 0°/180°: t=√2: 0; 2: 0; 2√2: 0, 178.2; 4: 0, 18, 162.
        assert_eq!(narrow.views().unwrap().len(), 1 + 1 + 1 + 2 + 3);
        assert!(
            AsiftOptions {
                max_tilt: 0.5,
                ..AsiftOptions::default()
            }
            .views()
            .is_err()
        );
    }

    #[test]
    fn view_map_round_trips_and_stays_inside() {
        let view = AffineView {
            tilt: 2.0,
            rotation_deg: 36.0,
        };
        let map = ViewMap::new(view, 200, 100);
        for &(x, y) in &[
            (0.0, 0.0),
            (199.0, 0.0),
            (0.0, 99.0),
            (199.0, 99.0),
            (57.0, 31.0),
        ] {
            let (u, v) = map.forward(x, y);
            assert!(u >= -1e-9 && v >= -1e-9);
            assert!(u <= (map.width - 1) as f64 + 1e-9 && v <= (map.height - 1) as f64 + 1e-9);
            let (bx, by) = map.backward(u, v);
            assert!((bx - x).abs() < 1e-9 && (by - y).abs() < 1e-9);
        }
        let (cu, cv) = map.forward(100.0, 50.0);
        assert!(inside_margin(&map, 200, 100, cu, cv) > 10.0);
        let (ou, ov) = map.forward(-20.0, 50.0);
        assert!(inside_margin(&map, 200, 100, ou, ov) < 0.0);
    }
}
