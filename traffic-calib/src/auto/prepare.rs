//! Image preparation [§Feature Enhancement]: background extraction (eq. accsum) and histogram
//! matching of the camera background to the satellite image (eq. histogram-eq).

use image::{GrayImage, RgbImage};
use rayon::prelude::*;

use super::AutoCalibError;

/// How the background is extracted from a frame sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BackgroundMethod {
    /// The paper's running average `B_t = (1 − α) B_{t−1} + α I_t`, `B_0 = I_0` (eq. accsum).
    ///
    /// Note that with the paper's α = 0.01 and n_t = 70 the first frame keeps a weight of
    /// 0.99^70 ≈ 0.49, so road users of the first frame stay half visible; the median removes
    /// them completely.
    RunningAverage {
        /// Weight of each new frame, in (0, 1].
        alpha: f64,
    },
    /// The per-pixel, per-channel temporal median of the frames (robust to any road user that
    /// covers a pixel in fewer than half of the frames).
    TemporalMedian,
}

/// Options of [`extract_background`]; build with [`BackgroundOptions::builder`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundOptions {
    method: BackgroundMethod,
    max_frames: usize,
}

impl Default for BackgroundOptions {
    /// The paper's defaults: running average with α = 0.01 over n_t = 70 frames.
    fn default() -> Self {
        Self {
            method: BackgroundMethod::RunningAverage { alpha: 0.01 },
            max_frames: 70,
        }
    }
}

impl BackgroundOptions {
    /// A builder starting from the defaults.
    pub fn builder() -> BackgroundOptionsBuilder {
        BackgroundOptionsBuilder(Self::default())
    }
    /// The extraction method.
    pub fn method(&self) -> BackgroundMethod {
        self.method
    }
    /// n_t: how many frames (from the start of the sequence) are used at most.
    pub fn max_frames(&self) -> usize {
        self.max_frames
    }
}

/// Builder of [`BackgroundOptions`].
#[derive(Debug, Clone, Copy)]
pub struct BackgroundOptionsBuilder(BackgroundOptions);

impl BackgroundOptionsBuilder {
    /// Running average with weight `alpha` (eq. accsum).
    pub fn running_average(mut self, alpha: f64) -> Self {
        self.0.method = BackgroundMethod::RunningAverage { alpha };
        self
    }
    /// Temporal median instead of the running average.
    pub fn temporal_median(mut self) -> Self {
        self.0.method = BackgroundMethod::TemporalMedian;
        self
    }
    /// n_t, the number of frames used at most (default 70).
    pub fn max_frames(mut self, n_t: usize) -> Self {
        self.0.max_frames = n_t;
        self
    }
    /// Checks the options.
    pub fn build(self) -> Result<BackgroundOptions, AutoCalibError> {
        if let BackgroundMethod::RunningAverage { alpha } = self.0.method
            && !(alpha > 0.0 && alpha <= 1.0)
        {
            return Err(AutoCalibError::InvalidOption(format!(
                "background running-average alpha must be in (0, 1], got {alpha}"
            )));
        }
        if self.0.max_frames == 0 {
            return Err(AutoCalibError::InvalidOption(
                "background max_frames (n_t) must be at least 1".into(),
            ));
        }
        Ok(self.0)
    }
}

/// Extracts the static background of a frame sequence so that moving road users vanish.
///
/// Uses at most `options.max_frames()` frames from the start. Fails on an empty sequence or
/// frames of different sizes.
pub fn extract_background(
    frames: &[RgbImage],
    options: &BackgroundOptions,
) -> Result<RgbImage, AutoCalibError> {
    let first = frames.first().ok_or(AutoCalibError::NoFrames)?;
    let (width, height) = first.dimensions();
    let used = &frames[..frames.len().min(options.max_frames)];
    for (index, f) in used.iter().enumerate() {
        if f.dimensions() != (width, height) {
            return Err(AutoCalibError::FrameSizeMismatch {
                index,
                got_width: f.width(),
                got_height: f.height(),
                width,
                height,
            });
        }
    }
    let row_len = width as usize * 3;
    let mut out = vec![0u8; row_len * height as usize];
    if row_len == 0 {
        return Ok(first.clone());
    }
    match options.method {
        BackgroundMethod::RunningAverage { alpha } => {
            let alpha = alpha as f32;
            out.par_chunks_mut(row_len)
                .enumerate()
                .for_each(|(y, row)| {
                    let range = y * row_len..(y + 1) * row_len;
                    let mut acc: Vec<f32> = first.as_raw()[range.clone()]
                        .iter()
                        .map(|&v| f32::from(v))
                        .collect();
                    for f in &used[1..] {
                        for (a, &v) in acc.iter_mut().zip(&f.as_raw()[range.clone()]) {
                            *a = (1.0 - alpha) * *a + alpha * f32::from(v);
                        }
                    }
                    for (o, a) in row.iter_mut().zip(&acc) {
                        *o = a.round().clamp(0.0, 255.0) as u8;
                    }
                });
        }
        BackgroundMethod::TemporalMedian => {
            out.par_chunks_mut(row_len)
                .enumerate()
                .for_each(|(y, row)| {
                    let base = y * row_len;
                    let mut values = vec![0u8; used.len()];
                    for (i, o) in row.iter_mut().enumerate() {
                        for (v, f) in values.iter_mut().zip(used) {
                            *v = f.as_raw()[base + i];
                        }
                        let mid = values.len() / 2;
                        let (_, m, _) = values.select_nth_unstable(mid);
                        *o = *m;
                    }
                });
        }
    }
    RgbImage::from_raw(width, height, out).ok_or(AutoCalibError::NoFrames)
}

/// Rec. 601 luma of an RGB image.
pub fn to_grey(image: &RgbImage) -> GrayImage {
    let mut out = GrayImage::new(image.width(), image.height());
    for (o, p) in out.pixels_mut().zip(image.pixels()) {
        let [r, g, b] = p.0;
        let l = 0.299 * f32::from(r) + 0.587 * f32::from(g) + 0.114 * f32::from(b);
        o.0[0] = l.round().clamp(0.0, 255.0) as u8;
    }
    out
}

fn histogram<'a>(values: impl Iterator<Item = &'a u8>) -> [u64; 256] {
    let mut h = [0u64; 256];
    for &v in values {
        h[usize::from(v)] += 1;
    }
    h
}

/// The monotonic grey-level map `E` that takes the histogram of `source` to that of
/// `reference` (eq. histogram-eq): each level goes to the reference level whose cumulative
/// share first reaches the source level's cumulative share (mid-bin).
pub fn histogram_matching_lut(source: &[u64; 256], reference: &[u64; 256]) -> [u8; 256] {
    let cdf = |h: &[u64; 256]| {
        let total = h.iter().sum::<u64>().max(1) as f64;
        let mut c = [0f64; 256];
        let mut acc = 0u64;
        for (i, &n) in h.iter().enumerate() {
            // Mid-bin cumulative share: a level maps to the centre of its probability mass.
            c[i] = (acc as f64 + 0.5 * n as f64) / total;
            acc += n;
        }
        c
    };
    let (cs, cr) = (cdf(source), cdf(reference));
    let mut lut = [0u8; 256];
    let mut j = 0usize;
    for (i, l) in lut.iter_mut().enumerate() {
        while j < 255 && cr[j] < cs[i] {
            j += 1;
        }
        *l = j as u8;
    }
    lut
}

/// Matches the grey-level histogram of `source` to that of `reference` (eq. histogram-eq).
pub fn match_histogram_grey(source: &GrayImage, reference: &GrayImage) -> GrayImage {
    let lut = histogram_matching_lut(
        &histogram(source.as_raw().iter()),
        &histogram(reference.as_raw().iter()),
    );
    let mut out = source.clone();
    for v in out.iter_mut() {
        *v = lut[usize::from(*v)];
    }
    out
}

/// Matches each colour channel of `source` to the same channel of `reference`, which brings
/// hue and luminance of the camera background into the satellite image's range.
pub fn match_histogram_rgb(source: &RgbImage, reference: &RgbImage) -> RgbImage {
    let mut out = source.clone();
    for c in 0..3 {
        let lut = histogram_matching_lut(
            &histogram(source.as_raw().iter().skip(c).step_by(3)),
            &histogram(reference.as_raw().iter().skip(c).step_by(3)),
        );
        for v in out.iter_mut().skip(c).step_by(3) {
            *v = lut[usize::from(*v)];
        }
    }
    out
}

/// Grey-level standard deviation (0..255 scale), the texture measure of the input checks.
pub(crate) fn grey_std_dev(image: &GrayImage) -> f64 {
    let n = image.as_raw().len().max(1) as f64;
    let mean = image.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = image
        .as_raw()
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n;
    var.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn median_removes_a_passing_object_and_average_follows_eq_accsum() {
        // A 4×1 road of grey 100; a white car (255) covers pixel k in frame k only.
        let frames: Vec<RgbImage> = (0..5)
            .map(|k| {
                RgbImage::from_fn(4, 1, |x, _| {
                    if x as usize == k {
                        Rgb([255; 3])
                    } else {
                        Rgb([100; 3])
                    }
                })
            })
            .collect();
        let med = BackgroundOptions::builder()
            .temporal_median()
            .build()
            .unwrap();
        let b = extract_background(&frames, &med).unwrap();
        assert!(b.pixels().all(|p| p.0 == [100; 3]));
        let avg = BackgroundOptions::builder()
            .running_average(0.5)
            .build()
            .unwrap();
        let b = extract_background(&frames, &avg).unwrap();
        // Pixel 0: B0 = 255, then four frames of 100: 100 + 155 / 16 = 109.6875.
        assert_eq!(b.get_pixel(0, 0).0[0], 110);
        // Pixel 2: 100, 100, then 255 (B = 177.5), then 100 twice: 100 + 77.5 / 4 = 119.375.
        assert_eq!(b.get_pixel(2, 0).0[0], 119);
    }

    #[test]
    fn background_rejects_bad_sequences() {
        let o = BackgroundOptions::default();
        assert!(matches!(
            extract_background(&[], &o),
            Err(AutoCalibError::NoFrames)
        ));
        let frames = vec![RgbImage::new(4, 4), RgbImage::new(4, 5)];
        assert!(matches!(
            extract_background(&frames, &o),
            Err(AutoCalibError::FrameSizeMismatch { index: 1, .. })
        ));
        assert!(
            BackgroundOptions::builder()
                .running_average(0.0)
                .build()
                .is_err()
        );
        assert!(BackgroundOptions::builder().max_frames(0).build().is_err());
    }

    #[test]
    fn histogram_matching_maps_a_dark_image_onto_the_reference_levels() {
        // Source: levels 10 and 20 in equal shares; reference: 100 and 200 in equal shares.
        let src = GrayImage::from_fn(10, 10, |x, _| image::Luma([if x < 5 { 10 } else { 20 }]));
        let reference =
            GrayImage::from_fn(10, 10, |_, y| image::Luma([if y < 5 { 100 } else { 200 }]));
        let out = match_histogram_grey(&src, &reference);
        assert_eq!(out.get_pixel(0, 0).0[0], 100);
        assert_eq!(out.get_pixel(9, 0).0[0], 200);
        // The map is monotonic.
        let lut = histogram_matching_lut(
            &histogram(src.as_raw().iter()),
            &histogram(reference.as_raw().iter()),
        );
        assert!(lut.windows(2).all(|w| w[0] <= w[1]));
    }
}
