//! A satellite-like texture for the calibration tests: multi-scale value noise (grass, asphalt
//! wear) with "roofs" and "cars" (rectangles), "trees" (discs) and "road markings" (thin bars).
//! Unlike a traffic-sim scene it is rich in distinct keypoints everywhere, which is what the
//! SG-IPM pose tests need.
//!
//! The noise is drawn from the same seeded stream as the shapes (a lattice of ChaCha8 values),
//! not traffic-sim's hashed noise: the SG-IPM tests' poses were set on this kind of texture, and
//! on traffic-sim's noise pose A fell one inlier short of the gate.

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Smooth value noise in [0, 1] on a lattice of `cell` pixels (cubic smoothstep).
fn lattice_noise(w: u32, h: u32, cell: f64, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let gw = (f64::from(w) / cell).ceil() as usize + 2;
    let gh = (f64::from(h) / cell).ceil() as usize + 2;
    let lattice: Vec<f64> = (0..gw * gh).map(|_| rng.random::<f64>()).collect();
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let at = |i: usize, j: usize| lattice[j * gw + i];
    let mut out = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (f64::from(x) / cell, f64::from(y) / cell);
            let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
            let (sx, sy) = (smooth(fx - ix as f64), smooth(fy - iy as f64));
            let top = at(ix, iy) + sx * (at(ix + 1, iy) - at(ix, iy));
            let bottom = at(ix, iy + 1) + sx * (at(ix + 1, iy + 1) - at(ix, iy + 1));
            out.push(top + sy * (bottom - top));
        }
    }
    out
}

/// The texture, `width`×`height` pixels, a pure function of `seed`.
pub fn satellite_texture(width: u32, height: u32, seed: u64) -> RgbImage {
    let (w, h) = (width, height);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Three octaves with lattices of 48, 12 and 4 pixels: fields, wear, grain.
    let n1 = lattice_noise(w, h, 48.0, &mut rng);
    let n2 = lattice_noise(w, h, 12.0, &mut rng);
    let n3 = lattice_noise(w, h, 4.0, &mut rng);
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
    for _ in 0..(area / 900.0) as usize {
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
        let (cx, cy) = (
            i64::from(rng.random_range(0..w)),
            i64::from(rng.random_range(0..h)),
        );
        let r: i64 = rng.random_range(3..10);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_is_seeded_and_textured() {
        let a = satellite_texture(96, 64, 3);
        assert_eq!(a, satellite_texture(96, 64, 3));
        assert_ne!(a, satellite_texture(96, 64, 4));
        let grey: Vec<f64> = a.pixels().map(|p| f64::from(p.0[1])).collect();
        let mean = grey.iter().sum::<f64>() / grey.len() as f64;
        let var = grey.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / grey.len() as f64;
        assert!(var.sqrt() > 10.0, "std dev {}", var.sqrt());
    }
}
