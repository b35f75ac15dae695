//! Stage 2 of SG-IPM, the inverse perspective mapping itself: with a first `G`, the camera
//! background is warped into the satellite frame, where it looks (nearly) nadir like the
//! satellite image. Plain SIFT on both then matches far more, and more precisely, than ASIFT
//! across the perspective gap; each match is a search near the position the first `G`
//! predicts, and the warped keypoint maps back through `G⁻¹` to the camera pixel it shows.
//!
//! The warp samples a camera pyramid at the level that fits the local scale of `G⁻¹`
//! (trilinear), so the near field (camera finer than the satellite) is not aliased, and it
//! leaves out the far field where one camera pixel would cover several satellite pixels.

use image::{GrayImage, Luma};
use imageproc::distance_transform::{Norm, distance_transform};
use rayon::prelude::*;

use super::AutoCalibError;
use super::features::{Features, Keypoint};
use super::options::Rect;
use crate::{Homography, Point2, RadialDistortion};

/// Smallest local scale of `G⁻¹` (camera pixels per satellite pixel, geometric mean) at which a
/// satellite pixel is rendered: below it the camera resolves the ground too coarsely to match.
const MIN_CAMERA_PX_PER_SATELLITE_PX: f64 = 0.35;
/// Fewest satellite pixels the camera must see for a warp to be worth describing.
const MIN_WARP_PIXELS: usize = 48 * 48;

/// An `f32` grey plane.
struct Plane {
    data: Vec<f32>,
    width: usize,
    height: usize,
}

impl Plane {
    #[inline]
    fn bilinear(&self, x: f64, y: f64) -> f32 {
        let xc = x.clamp(0.0, (self.width - 1) as f64);
        let yc = y.clamp(0.0, (self.height - 1) as f64);
        let x0 = (xc as usize).min(self.width.saturating_sub(2));
        let y0 = (yc as usize).min(self.height.saturating_sub(2));
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let (fx, fy) = ((xc - x0 as f64) as f32, (yc - y0 as f64) as f32);
        let r0 = y0 * self.width;
        let r1 = y1 * self.width;
        let a = self.data[r0 + x0] + fx * (self.data[r0 + x1] - self.data[r0 + x0]);
        let b = self.data[r1 + x0] + fx * (self.data[r1 + x1] - self.data[r1 + x0]);
        a + fy * (b - a)
    }

    /// 2×2 box average (odd last row/column dropped).
    fn half(&self) -> Plane {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut data = vec![0f32; w * h];
        data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let r0 = 2 * y * self.width;
            let r1 = r0 + self.width;
            for (x, o) in row.iter_mut().enumerate() {
                let c = 2 * x;
                *o = 0.25
                    * (self.data[r0 + c]
                        + self.data[r0 + c + 1]
                        + self.data[r1 + c]
                        + self.data[r1 + c + 1]);
            }
        });
        Plane {
            data,
            width: w,
            height: h,
        }
    }
}

/// The camera background warped into (a crop of) the satellite frame.
pub(crate) struct Warp {
    /// The warped grey image; pixels the camera does not see hold the mean of those it does.
    pub image: GrayImage,
    /// Satellite pixel of the crop's top-left corner.
    pub x0: u32,
    /// Satellite pixel of the crop's top-left corner.
    pub y0: u32,
    /// Per crop pixel: L∞ distance (pixels, saturated at 255) to the nearest unseen pixel.
    pub clearance: GrayImage,
}

/// Warps the camera grey image into the satellite frame with `g` (undistorted camera →
/// satellite, continuous pixel coordinates) and the lens distortion; `None` when the camera
/// sees too little of it. Crop pixel (i, j) shows satellite pixel (x0 + i, y0 + j).
#[allow(clippy::too_many_arguments)]
pub(crate) fn warp_to_satellite(
    camera: &GrayImage,
    g: &Homography,
    distortion: &RadialDistortion,
    ground_side: f64,
    camera_roi: Option<Rect>,
    satellite_roi: Option<Rect>,
    satellite_width: u32,
    satellite_height: u32,
) -> Option<Warp> {
    let (cw, ch) = (camera.width() as usize, camera.height() as usize);
    if cw < 2 || ch < 2 {
        return None;
    }
    let mut levels = vec![Plane {
        data: camera.as_raw().iter().map(|&v| f32::from(v)).collect(),
        width: cw,
        height: ch,
    }];
    while levels.len() < 6 {
        let last = &levels[levels.len() - 1];
        if last.width < 32 || last.height < 32 {
            break;
        }
        let next = last.half();
        levels.push(next);
    }
    let top = (levels.len() - 1) as f64;
    let inv = g.inverse();
    let h = *inv.matrix();
    let (sw, sh) = (satellite_width as usize, satellite_height as usize);
    let (cwf, chf) = ((cw - 1) as f64, (ch - 1) as f64);
    let (rx0, ry0, rw, rh) = footprint(camera, g, distortion, ground_side, sw, sh)?;
    // value < 0: not seen. Only the camera's footprint is rendered: the satellite image may
    // be far larger than what the camera sees.
    let mut values = vec![-1f32; rw * rh];
    values.par_chunks_mut(rw).enumerate().for_each(|(y, row)| {
        // Continuous coordinates of the pixel centre (G's convention).
        let yf = (y + ry0) as f64 + 0.5;
        for (x, out) in row.iter_mut().enumerate() {
            let xf = (x + rx0) as f64 + 0.5;
            if satellite_roi.is_some_and(|r| !r.contains(xf, yf)) {
                continue;
            }
            let w = h[(2, 0)] * xf + h[(2, 1)] * yf + h[(2, 2)];
            if w.abs() < 1e-12 {
                continue;
            }
            let qx = (h[(0, 0)] * xf + h[(0, 1)] * yf + h[(0, 2)]) / w;
            let qy = (h[(1, 0)] * xf + h[(1, 1)] * yf + h[(1, 2)]) / w;
            let q = Point2::new(qx, qy);
            if g.depth_sign(q) != ground_side {
                continue;
            }
            // Local scale of G⁻¹ at the satellite pixel: √|det J|, camera px per satellite px.
            let j00 = (h[(0, 0)] - qx * h[(2, 0)]) / w;
            let j01 = (h[(0, 1)] - qx * h[(2, 1)]) / w;
            let j10 = (h[(1, 0)] - qy * h[(2, 0)]) / w;
            let j11 = (h[(1, 1)] - qy * h[(2, 1)]) / w;
            let scale = (j00 * j11 - j01 * j10).abs().sqrt();
            if scale.is_nan() || scale < MIN_CAMERA_PX_PER_SATELLITE_PX {
                continue;
            }
            let Ok(p) = distortion.distort(q) else {
                continue;
            };
            if camera_roi.is_some_and(|r| !r.contains(p.x, p.y)) {
                continue;
            }
            // The camera planes index pixel centres at integers.
            let p = Point2::new(p.x - 0.5, p.y - 0.5);
            // (A hair of slack: the edge pixels' centres must not drop out by rounding.)
            if !(p.x >= -1e-6 && p.y >= -1e-6 && p.x <= cwf + 1e-6 && p.y <= chf + 1e-6) {
                continue;
            }
            // Pyramid level whose pixel matches one satellite pixel; blend the two nearest.
            let level = scale.log2().clamp(0.0, top);
            let l0 = level.floor() as usize;
            let l1 = (l0 + 1).min(levels.len() - 1);
            let t = (level - l0 as f64) as f32;
            let at = |l: usize| {
                let s = f64::from(1u32 << l);
                // Box level l: pixel i covers level-0 pixels [s·i, s·(i+1)).
                levels[l].bilinear((p.x - 0.5 * (s - 1.0)) / s, (p.y - 0.5 * (s - 1.0)) / s)
            };
            let v0 = at(l0);
            *out = if t > 0.0 && l1 != l0 {
                v0 + t * (at(l1) - v0)
            } else {
                v0
            };
        }
    });
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    let mut seen = 0usize;
    let mut sum = 0f64;
    for (i, &v) in values.iter().enumerate() {
        if v >= 0.0 {
            let (x, y) = (i % rw + rx0, i / rw + ry0);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            seen += 1;
            sum += f64::from(v);
        }
    }
    if seen < MIN_WARP_PIXELS {
        return None;
    }
    // A margin of unseen pixels around the crop keeps the clearance honest at its edges.
    let margin = 8;
    let (x0, y0) = (x0.saturating_sub(margin), y0.saturating_sub(margin));
    let (x1, y1) = ((x1 + margin).min(sw - 1), (y1 + margin).min(sh - 1));
    let (w, hgt) = (x1 - x0 + 1, y1 - y0 + 1);
    let fill = (sum / seen as f64).round().clamp(0.0, 255.0) as u8;
    let mut image = GrayImage::new(w as u32, hgt as u32);
    let mut unseen = GrayImage::new(w as u32, hgt as u32);
    for y in 0..hgt {
        for x in 0..w {
            let (vx, vy) = (x + x0, y + y0);
            let v = if vx >= rx0 && vy >= ry0 && vx < rx0 + rw && vy < ry0 + rh {
                values[(vy - ry0) * rw + vx - rx0]
            } else {
                -1.0
            };
            if v >= 0.0 {
                image.put_pixel(
                    x as u32,
                    y as u32,
                    Luma([v.round().clamp(0.0, 255.0) as u8]),
                );
            } else {
                image.put_pixel(x as u32, y as u32, Luma([fill]));
                unseen.put_pixel(x as u32, y as u32, Luma([255]));
            }
        }
    }
    let clearance = distance_transform(&unseen, Norm::LInf);
    Some(Warp {
        image,
        x0: x0 as u32,
        y0: y0 as u32,
        clearance,
    })
}

/// The satellite pixels (x0, y0, width, height) the camera can show: the bounding box of
/// where `g` maps a 33×33 grid over the camera image, on the ground side and resolved at
/// least half as finely as the warp needs (slack for the grid step), plus a margin; `None`
/// when no grid point qualifies.
fn footprint(
    camera: &GrayImage,
    g: &Homography,
    distortion: &RadialDistortion,
    ground_side: f64,
    sw: usize,
    sh: usize,
) -> Option<(usize, usize, usize, usize)> {
    const N: usize = 32;
    let (cw, ch) = (f64::from(camera.width()), f64::from(camera.height()));
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for gy in 0..=N {
        for gx in 0..=N {
            let p = Point2::new(gx as f64 / N as f64 * cw, gy as f64 / N as f64 * ch);
            let q = distortion.undistort(p);
            if g.depth_sign(q) != ground_side {
                continue;
            }
            let (Ok(s), Ok(j)) = (g.apply(q), g.jacobian(q)) else {
                continue;
            };
            // Camera px per satellite px = 1/√|det J_G|.
            let det = j.determinant().abs();
            if det.is_nan() || det <= 0.0 || 1.0 / det.sqrt() < 0.5 * MIN_CAMERA_PX_PER_SATELLITE_PX
            {
                continue;
            }
            x0 = x0.min(s.x);
            y0 = y0.min(s.y);
            x1 = x1.max(s.x);
            y1 = y1.max(s.y);
        }
    }
    if x0 > x1 || y0 > y1 {
        return None;
    }
    let pad = 16.0 + 0.05 * (x1 - x0).max(y1 - y0);
    let clamp = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
    let (ax, ay) = (clamp(x0 - pad, sw), clamp(y0 - pad, sh));
    let (bx, by) = (clamp(x1 + pad + 1.0, sw), clamp(y1 + pad + 1.0, sh));
    if bx <= ax || by <= ay {
        return None;
    }
    Some((ax, ay, bx - ax, by - ay))
}

/// The features of a warp (`detect` on its image) in satellite pixel coordinates (centres at
/// integers), without those whose neighbourhood reaches the unseen fill (its edge is not
/// ground texture).
pub(crate) fn warp_features(
    warp: &Warp,
    detect: impl FnOnce(&GrayImage) -> Result<Features, AutoCalibError>,
) -> Result<Features, AutoCalibError> {
    let f = detect(&warp.image)?;
    let (w, h) = (warp.clearance.width(), warp.clearance.height());
    let mut keypoints = Vec::with_capacity(f.len());
    let mut descriptors = Vec::with_capacity(f.descriptors().len());
    for (i, k) in f.keypoints().iter().enumerate() {
        let (xi, yi) = (k.x.round() as i64, k.y.round() as i64);
        if xi < 0 || yi < 0 || xi >= i64::from(w) || yi >= i64::from(h) {
            continue;
        }
        let clearance = f64::from(warp.clearance.get_pixel(xi as u32, yi as u32).0[0]);
        if clearance < (1.5 * k.size).max(4.0) {
            continue;
        }
        keypoints.push(Keypoint {
            x: k.x + f64::from(warp.x0),
            y: k.y + f64::from(warp.y0),
            ..*k
        });
        descriptors.extend_from_slice(f.descriptor(i));
    }
    Features::with_dimension(keypoints, descriptors, f.dimension())
}

/// One match of a warped keypoint (`query`) with a satellite keypoint (`train`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LocalMatch {
    pub query: usize,
    pub train: usize,
    pub distance: f32,
}

/// Matches every query keypoint with the satellite keypoints within `radius_px` of the same
/// position: nearest descriptor (closer than `max_distance`), Lowe's ratio against the nearest
/// candidate at another place (not the same point's second orientation; `ratio` 1 disables
/// it), and one query per satellite keypoint (the closest).
pub(crate) fn local_matches(
    query: &Features,
    train: &Features,
    radius_px: f64,
    ratio: f32,
    max_distance: f32,
) -> Vec<LocalMatch> {
    let max_d2 = max_distance * max_distance;
    let dim = query.dimension().min(train.dimension());
    let cell = radius_px.max(1.0);
    let key = |x: f64, y: f64| ((x / cell).floor() as i64, (y / cell).floor() as i64);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> =
        std::collections::HashMap::new();
    for (j, k) in train.keypoints().iter().enumerate() {
        grid.entry(key(k.x, k.y)).or_default().push(j);
    }
    let ratio2 = ratio * ratio;
    let best: Vec<Option<LocalMatch>> = (0..query.len())
        .into_par_iter()
        .map(|i| {
            let k = query.keypoints()[i];
            let (cx, cy) = key(k.x, k.y);
            let qd = query.descriptor(i);
            let mut cands: Vec<(f32, usize)> = Vec::new();
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(list) = grid.get(&(cx + dx, cy + dy)) else {
                        continue;
                    };
                    for &j in list {
                        let t = train.keypoints()[j];
                        if (t.x - k.x).hypot(t.y - k.y) > radius_px {
                            continue;
                        }
                        let td = train.descriptor(j);
                        let mut d = 0f32;
                        for c in 0..dim {
                            let e = qd[c] - td[c];
                            d += e * e;
                        }
                        cands.push((d, j));
                    }
                }
            }
            let &(d1, j1) = cands.iter().min_by(|a, b| a.0.total_cmp(&b.0))?;
            if d1 > max_d2 {
                return None;
            }
            let b = train.keypoints()[j1];
            let second = cands
                .iter()
                .filter(|(_, j)| {
                    let t = train.keypoints()[*j];
                    (t.x - b.x).hypot(t.y - b.y) > 1.5
                })
                .map(|c| c.0)
                .fold(f32::MAX, f32::min);
            if ratio < 1.0 && second < f32::MAX && d1 >= ratio2 * second {
                return None;
            }
            Some(LocalMatch {
                query: i,
                train: j1,
                distance: d1.sqrt(),
            })
        })
        .collect();
    let mut per_train: std::collections::HashMap<usize, LocalMatch> =
        std::collections::HashMap::new();
    for m in best.into_iter().flatten() {
        let e = per_train.entry(m.train).or_insert(m);
        if m.distance < e.distance {
            *e = m;
        }
    }
    let mut out: Vec<LocalMatch> = per_train.into_values().collect();
    out.sort_by_key(|m| m.query);
    out
}

/// The camera side of a warped keypoint (satellite pixel, centres at integers): the observed
/// and the undistorted camera point (continuous coordinates) `G⁻¹` maps it to.
pub(crate) fn camera_point(
    g: &Homography,
    distortion: &RadialDistortion,
    k: &Keypoint,
) -> Option<(Point2<f64>, Point2<f64>)> {
    let und = g.apply_inverse(Point2::new(k.x + 0.5, k.y + 0.5)).ok()?;
    let obs = distortion.distort(und).ok()?;
    Some((obs, und))
}

/// Half size of the dense-matching patch (15×15 pixels).
const PATCH_RADIUS: i64 = 7;
/// Smallest zero-mean normalised cross-correlation a dense match must reach.
const MIN_NCC: f32 = 0.8;
/// Smallest grey-level standard deviation of a patch worth correlating (0..255 scale).
const MIN_PATCH_STD: f32 = 4.0;

/// A dense correspondence: satellite pixel `satellite` shows the warp's point `warp` (both in
/// satellite pixels, centres at integers; the warp point maps back to the camera through
/// `G⁻¹`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct DenseMatch {
    pub satellite: Point2<f64>,
    pub warp: Point2<f64>,
}

/// Dense patch matching between the satellite image and the warp: on a grid of `step_px`
/// cells, the satellite pixel with the strongest corner response (Shi–Tomasi, so it can be
/// located in both directions) is correlated (ZNCC, 15×15) with the warp over offsets up to
/// `search_px`; the peak is refined to sub-pixel by a parabola through its neighbours and kept
/// when it is an interior maximum with ZNCC ≥ 0.8.
pub(crate) fn dense_matches(
    satellite: &GrayImage,
    warp: &Warp,
    step_px: u32,
    search_px: u32,
) -> Vec<DenseMatch> {
    let (ww, wh) = (
        i64::from(warp.image.width()),
        i64::from(warp.image.height()),
    );
    let (sw, sh) = (i64::from(satellite.width()), i64::from(satellite.height()));
    let (ox, oy) = (i64::from(warp.x0), i64::from(warp.y0));
    let step = i64::from(step_px.max(2));
    let r = i64::from(search_px.max(1));
    let need = (PATCH_RADIUS + r + 1) as u8;
    let sat = |x: i64, y: i64| f32::from(satellite.get_pixel(x as u32, y as u32).0[0]);
    let wp = |x: i64, y: i64| f32::from(warp.image.get_pixel(x as u32, y as u32).0[0]);
    // Cells over the warp crop (satellite coordinates), rows in parallel.
    let cells_y: Vec<i64> = (0..wh).step_by(step as usize).collect();
    let out: Vec<Vec<DenseMatch>> = cells_y
        .par_iter()
        .map(|&cy| {
            let mut row = Vec::new();
            let mut cx = 0;
            while cx < ww {
                // Strongest Shi–Tomasi response in the cell, on the satellite image.
                let mut best: Option<(f32, i64, i64)> = None;
                for y in cy..(cy + step).min(wh) {
                    for x in cx..(cx + step).min(ww) {
                        if warp.clearance.get_pixel(x as u32, y as u32).0[0] < need {
                            continue;
                        }
                        let (sx, sy) = (x + ox, y + oy);
                        // Both the warp window and the satellite patch stay inside their images
                        // (the clearance does not see the satellite's own edges).
                        let m = PATCH_RADIUS + r + 1;
                        if x < m || y < m || x >= ww - m || y >= wh - m {
                            continue;
                        }
                        if sx < m || sy < m || sx >= sw - m || sy >= sh - m {
                            continue;
                        }
                        let (mut a, mut b, mut c) = (0f32, 0f32, 0f32);
                        for v in -2..=2 {
                            for u in -2..=2 {
                                let gx = 0.5 * (sat(sx + u + 1, sy + v) - sat(sx + u - 1, sy + v));
                                let gy = 0.5 * (sat(sx + u, sy + v + 1) - sat(sx + u, sy + v - 1));
                                a += gx * gx;
                                b += gx * gy;
                                c += gy * gy;
                            }
                        }
                        let lmin = 0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt());
                        if best.is_none_or(|bb| lmin > bb.0) {
                            best = Some((lmin, x, y));
                        }
                    }
                }
                cx += step;
                // At least ~2 grey levels per pixel of gradient in the weakest direction.
                let Some((lmin, x, y)) = best else { continue };
                if lmin < 100.0 {
                    continue;
                }
                if let Some(m) = correlate(&sat, &wp, x + ox, y + oy, x, y, r) {
                    row.push(DenseMatch {
                        satellite: Point2::new((x + ox) as f64, (y + oy) as f64),
                        warp: Point2::new((x + ox) as f64 + m.0, (y + oy) as f64 + m.1),
                    });
                }
            }
            row
        })
        .collect();
    out.into_iter().flatten().collect()
}

/// ZNCC of the satellite patch at `(sx, sy)` against the warp around `(wx, wy)` (crop
/// coordinates) for offsets in `[−r, r]²`: the sub-pixel offset of an interior peak and its
/// score.
#[allow(clippy::too_many_arguments)]
fn correlate(
    sat: &dyn Fn(i64, i64) -> f32,
    wp: &dyn Fn(i64, i64) -> f32,
    sx: i64,
    sy: i64,
    wx: i64,
    wy: i64,
    r: i64,
) -> Option<(f64, f64, f32)> {
    let n = (2 * PATCH_RADIUS + 1) as usize;
    let mut t = Vec::with_capacity(n * n);
    for v in -PATCH_RADIUS..=PATCH_RADIUS {
        for u in -PATCH_RADIUS..=PATCH_RADIUS {
            t.push(sat(sx + u, sy + v));
        }
    }
    let count = (n * n) as f32;
    let mean = t.iter().sum::<f32>() / count;
    for v in &mut t {
        *v -= mean;
    }
    let t_norm = t.iter().map(|v| v * v).sum::<f32>().sqrt();
    if t_norm / count.sqrt() < MIN_PATCH_STD {
        return None;
    }
    // The warp window, (2r + 2·PATCH_RADIUS + 1)² pixels.
    let side = (2 * (r + PATCH_RADIUS) + 1) as usize;
    let mut win = Vec::with_capacity(side * side);
    for v in -(r + PATCH_RADIUS)..=(r + PATCH_RADIUS) {
        for u in -(r + PATCH_RADIUS)..=(r + PATCH_RADIUS) {
            win.push(wp(wx + u, wy + v));
        }
    }
    let k = (2 * r + 1) as usize;
    let mut scores = vec![f32::MIN; k * k];
    for dy in 0..k {
        for dx in 0..k {
            let (mut s, mut s2, mut st) = (0f32, 0f32, 0f32);
            for v in 0..n {
                let row = &win[(dy + v) * side + dx..(dy + v) * side + dx + n];
                let trow = &t[v * n..(v + 1) * n];
                for (a, b) in row.iter().zip(trow) {
                    s += a;
                    s2 += a * a;
                    st += a * b;
                }
            }
            let var = s2 - s * s / count;
            if var <= (MIN_PATCH_STD * MIN_PATCH_STD) * count {
                continue;
            }
            // Σ(w − w̄)·t = Σ w·t because t has zero mean.
            scores[dy * k + dx] = st / (var.sqrt() * t_norm);
        }
    }
    let (bi, &best) = scores
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let (bx, by) = (bi % k, bi / k);
    if best < MIN_NCC || bx == 0 || by == 0 || bx == k - 1 || by == k - 1 {
        return None;
    }
    let at = |x: usize, y: usize| f64::from(scores[y * k + x]);
    let parabola = |l: f64, c: f64, r: f64| {
        let d = l - 2.0 * c + r;
        if d < 0.0 {
            (0.5 * (l - r) / d).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let fx = parabola(at(bx - 1, by), at(bx, by), at(bx + 1, by));
    let fy = parabola(at(bx, by - 1), at(bx, by), at(bx, by + 1));
    Some((bx as f64 - r as f64 + fx, by as f64 - r as f64 + fy, best))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    #[test]
    fn identity_warp_reproduces_the_image_and_marks_the_unseen_rest() {
        let cam = GrayImage::from_fn(100, 80, |x, y| Luma([((x * 7 + y * 3) % 251) as u8]));
        let g =
            Homography::from_matrix(Matrix3::new(1.0, 0.0, 20.0, 0.0, 1.0, 10.0, 0.0, 0.0, 1.0))
                .unwrap();
        let d = RadialDistortion::none(100, 80);
        let side = g.depth_sign(Point2::new(50.0, 40.0));
        // A satellite far larger than the view: only the camera's footprint is rendered.
        let w = warp_to_satellite(&cam, &g, &d, side, None, None, 20_000, 15_000).unwrap();
        // Seen: satellite x in [20, 119], y in [10, 89]; the crop adds 8 px of margin.
        assert_eq!((w.x0, w.y0), (12, 2));
        assert_eq!((w.image.width(), w.image.height()), (116, 96));
        for (x, y) in [(0u32, 0u32), (37, 51), (99, 79)] {
            let v = w.image.get_pixel(x + 20 - w.x0, y + 10 - w.y0).0[0];
            assert_eq!(v, cam.get_pixel(x, y).0[0], "at camera ({x}, {y})");
        }
        // Centre of the seen area is ≥ 40 px from the unseen margin; its corner 1 px.
        assert_eq!(
            w.clearance.get_pixel(50 + 20 - w.x0, 40 + 10 - w.y0).0[0],
            40
        );
        assert_eq!(w.clearance.get_pixel(20 - w.x0, 10 - w.y0).0[0], 1);
        assert_eq!(w.clearance.get_pixel(0, 0).0[0], 0);
    }

    #[test]
    fn a_halving_homography_samples_the_next_pyramid_level() {
        // G maps camera px to satellite px at scale 1/2: G⁻¹ has scale 2 → level 1 exactly.
        let cam = GrayImage::from_fn(128, 128, |x, _| Luma([if x % 2 == 0 { 0 } else { 200 }]));
        let g = Homography::from_matrix(Matrix3::new(0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0))
            .unwrap();
        let d = RadialDistortion::none(128, 128);
        let side = g.depth_sign(Point2::new(64.0, 64.0));
        let w = warp_to_satellite(&cam, &g, &d, side, None, None, 64, 64).unwrap();
        // The stripes average to 100 instead of aliasing to 0 or 200.
        let v = w.image.get_pixel(10 - w.x0, 10 - w.y0).0[0];
        assert_eq!(v, 100);
    }
}
