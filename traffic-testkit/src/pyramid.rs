//! A Gaussian-ish (2×2 box) mip pyramid of the satellite image with an anisotropic sampler, so a
//! rendered oblique view is filtered like a real lens integrates the ground, not aliased.

use image::RgbImage;

/// One level: RGB planes as f64, width, height.
type Level = (Vec<[f64; 3]>, usize, usize);

/// The pyramid, level 0 = full resolution, at most 6 levels, none smaller than 8 px.
pub(crate) struct Pyramid {
    levels: Vec<Level>,
}

fn half(prev: &Level) -> Option<Level> {
    let (data, pw, _) = prev;
    let (nw, nh) = (prev.1 / 2, prev.2 / 2);
    if nw < 8 || nh < 8 {
        return None;
    }
    let mut next = vec![[0.0; 3]; nw * nh];
    for y in 0..nh {
        for x in 0..nw {
            let mut a = [0.0; 3];
            for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                let p = data[(2 * y + dy) * pw + 2 * x + dx];
                for (ac, pc) in a.iter_mut().zip(p) {
                    *ac += 0.25 * pc;
                }
            }
            next[y * nw + x] = a;
        }
    }
    Some((next, nw, nh))
}

impl Pyramid {
    pub(crate) fn new(img: &RgbImage) -> Self {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let base: Vec<[f64; 3]> = img
            .pixels()
            .map(|p| [f64::from(p.0[0]), f64::from(p.0[1]), f64::from(p.0[2])])
            .collect();
        let mut levels = vec![(base, w, h)];
        while levels.len() < 6 {
            let Some(next) = levels.last().and_then(half) else {
                break;
            };
            levels.push(next);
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
        for (c, o) in out.iter_mut().enumerate() {
            let a = p(x0, y0)[c] + fx * (p(x0 + 1, y0)[c] - p(x0, y0)[c]);
            let b = p(x0, y0 + 1)[c] + fx * (p(x0 + 1, y0 + 1)[c] - p(x0, y0 + 1)[c]);
            *o = a + fy * (b - a);
        }
        Some(out)
    }

    /// Anisotropic filtered sample at level-0 position `s` (pixel centres at integers) with the
    /// pixel footprint's axes `ax`, `ay`: mip level from the minor axis, several taps along the
    /// major one. `None` outside the image.
    pub(crate) fn sample(&self, s: [f64; 2], ax: [f64; 2], ay: [f64; 2]) -> Option<[f64; 3]> {
        let la = ax[0].hypot(ax[1]);
        let lb = ay[0].hypot(ay[1]);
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
            for (a, vc) in acc.iter_mut().zip(v) {
                *a += vc / taps as f64;
            }
        }
        Some(acc)
    }
}
