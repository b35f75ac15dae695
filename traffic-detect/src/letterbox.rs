//! Letterbox preprocessing: resize keeping the aspect ratio, pad, convert to a planar `f32` tensor.

use fast_image_resize::images::{TypedImage, TypedImageRef};
use fast_image_resize::pixels::U8x3;
use fast_image_resize::{FilterType, ResizeAlg, ResizeOptions, Resizer};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::DetectError;
use crate::decode::Letterbox;

/// Grey level of the padding, as YOLOX and Ultralytics use.
pub const PAD_VALUE: u8 = 114;

/// How a model wants its input tensor filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Preprocess {
    /// Channel planes in B, G, R order (YOLOX) instead of R, G, B (Ultralytics).
    pub bgr: bool,
    /// Values scaled to `0..1` (Ultralytics) instead of raw `0..255` (YOLOX).
    pub scale_0_1: bool,
    /// Image centred in the input instead of placed at the top-left (YOLOX).
    pub centred: bool,
}

impl Preprocess {
    /// YOLOX: BGR, raw 0..255, top-left (see `models/PROVENANCE.md`).
    pub const YOLOX: Self = Self {
        bgr: true,
        scale_0_1: false,
        centred: false,
    };
    /// Ultralytics YOLOv5/v8/11: RGB, 0..1, centred.
    pub const ULTRALYTICS: Self = Self {
        bgr: false,
        scale_0_1: true,
        centred: true,
    };
}

/// Letterboxes images into a model input tensor, reusing its resize buffers between frames.
///
/// The resize is bilinear interpolation with a fixed 2×2 kernel (fast_image_resize's
/// `Interpolation(Bilinear)`), the closest match to OpenCV's `INTER_LINEAR` that the reference
/// detections were made with.
pub struct Letterboxer {
    resizer: Resizer,
    resized: Vec<u8>,
}

impl Default for Letterboxer {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Letterboxer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Letterboxer").finish_non_exhaustive()
    }
}

impl Letterboxer {
    /// A letterboxer with empty buffers.
    pub fn new() -> Self {
        Self {
            resizer: Resizer::new(),
            resized: Vec::new(),
        }
    }

    /// Letterboxes `image` into `out`, one image's planar `3 × input_height × input_width` tensor,
    /// and returns the geometry needed to map boxes back.
    pub fn letterbox_into(
        &mut self,
        image: &RgbImage,
        input_width: u32,
        input_height: u32,
        preprocess: Preprocess,
        out: &mut [f32],
    ) -> Result<Letterbox, DetectError> {
        let (w, h) = image.dimensions();
        if w == 0 || h == 0 {
            return Err(DetectError::EmptyImage {
                index: 0,
                width: w,
                height: h,
            });
        }
        let plane = input_width as usize * input_height as usize;
        if out.len() != 3 * plane {
            return Err(DetectError::Config {
                reason: format!(
                    "input buffer has {} values, a 3x{input_height}x{input_width} tensor needs {}",
                    out.len(),
                    3 * plane
                ),
            });
        }
        let lb = Letterbox::new(w, h, input_width, input_height, preprocess.centred);
        let (rw, rh) = (lb.resized_width, lb.resized_height);
        let pixels: &[u8] = if (rw, rh) == (w, h) {
            image.as_raw()
        } else {
            // The typed API instantiates the resizer for RGB8 only (the untyped one compiles all
            // pixel types).
            let src = TypedImageRef::<U8x3>::from_buffer(w, h, image.as_raw()).map_err(|e| {
                DetectError::Config {
                    reason: format!("image buffer does not match {w}x{h} RGB: {e}"),
                }
            })?;
            self.resized.resize(rw as usize * rh as usize * 3, 0);
            let mut dst =
                TypedImage::<U8x3>::from_buffer(rw, rh, &mut self.resized).map_err(|e| {
                    DetectError::Config {
                        reason: format!("resize buffer: {e}"),
                    }
                })?;
            let options =
                ResizeOptions::new().resize_alg(ResizeAlg::Interpolation(FilterType::Bilinear));
            self.resizer
                .resize_typed(&src, &mut dst, &options)
                .map_err(|e| DetectError::Config {
                    reason: format!("resizing {w}x{h} to {rw}x{rh} failed: {e}"),
                })?;
            &self.resized
        };

        let norm = if preprocess.scale_0_1 {
            1.0 / 255.0
        } else {
            1.0
        };
        out.fill(f32::from(PAD_VALUE) * norm);
        let (p0, rest) = out.split_at_mut(plane);
        let (p1, p2) = rest.split_at_mut(plane);
        // Plane 0 receives red for RGB models and blue for BGR ones.
        let (first, third) = if preprocess.bgr { (p2, p0) } else { (p0, p2) };
        let iw = input_width as usize;
        let (px, py) = (lb.pad_x as usize, lb.pad_y as usize);
        for (y, row) in pixels.chunks_exact(rw as usize * 3).enumerate() {
            let start = (y + py) * iw + px;
            let end = start + rw as usize;
            let (r_dst, g_dst, b_dst) = (
                &mut first[start..end],
                &mut p1[start..end],
                &mut third[start..end],
            );
            for (i, px) in row.chunks_exact(3).enumerate() {
                r_dst[i] = f32::from(px[0]) * norm;
                g_dst[i] = f32::from(px[1]) * norm;
                b_dst[i] = f32::from(px[2]) * norm;
            }
        }
        Ok(lb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_geometry_matches_python_truncation() {
        // bus.jpg: 810x1080 -> r = 416/1080, int(810 r) = 311 or 312 depending on rounding; Python
        // computes 810 * (416 / 1080) = 311.99999999999994 -> 311.
        let lb = Letterbox::new(810, 1080, 416, 416, false);
        assert_eq!(lb.resized_height, 416);
        assert_eq!(lb.resized_width, (810.0f64 * (416.0f64 / 1080.0)) as u32);
        assert_eq!((lb.pad_x, lb.pad_y), (0, 0));
        let centred = Letterbox::new(1920, 1080, 640, 640, true);
        assert_eq!((centred.resized_width, centred.resized_height), (640, 360));
        assert_eq!((centred.pad_x, centred.pad_y), (0, 140));
    }

    #[test]
    fn planes_channels_and_padding() {
        // A 4x2 image in a 6x2 input needs no resize (r = 1), so exact values are checkable.
        let mut img = RgbImage::new(4, 2);
        for (x, y, p) in img.enumerate_pixels_mut() {
            *p = image::Rgb([10 + x as u8, 20 + y as u8, 30]);
        }
        let mut lbx = Letterboxer::new();
        let mut out = vec![0.0f32; 3 * 6 * 2];
        let lb = lbx
            .letterbox_into(&img, 6, 2, Preprocess::YOLOX, &mut out)
            .unwrap();
        assert_eq!(lb.scale, 1.0);
        let at = |c: usize, x: usize, y: usize| out[c * 12 + y * 6 + x];
        // BGR: plane 0 is blue (30), plane 2 red.
        assert_eq!(at(0, 0, 0), 30.0);
        assert_eq!(at(2, 3, 0), 13.0);
        assert_eq!(at(1, 2, 1), 21.0);
        // Right of the image: padding.
        assert_eq!(at(0, 4, 0), 114.0);
        assert_eq!(at(2, 5, 1), 114.0);

        let mut out = vec![0.0f32; 3 * 6 * 2];
        lbx.letterbox_into(&img, 6, 2, Preprocess::ULTRALYTICS, &mut out)
            .unwrap();
        let at = |c: usize, x: usize, y: usize| out[c * 12 + y * 6 + x];
        // Centred: one padding column on the left, RGB, 0..1.
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(at(0, 0, 0), 114.0 / 255.0));
        assert!(close(at(0, 1, 0), 10.0 / 255.0));
        assert!(close(at(2, 1, 1), 30.0 / 255.0));
    }

    #[test]
    fn uniform_image_stays_uniform_after_resize() {
        let img = RgbImage::from_pixel(1920, 1080, image::Rgb([200, 100, 50]));
        let mut out = vec![0.0f32; 3 * 416 * 416];
        let lb = Letterboxer::new()
            .letterbox_into(&img, 416, 416, Preprocess::YOLOX, &mut out)
            .unwrap();
        assert_eq!((lb.resized_width, lb.resized_height), (416, 234));
        let plane = 416 * 416;
        assert_eq!(out[0], 50.0);
        assert_eq!(out[plane + 415], 100.0);
        assert_eq!(out[2 * plane + 233 * 416], 200.0);
        assert_eq!(out[234 * 416], 114.0);
    }

    #[test]
    fn empty_image_is_an_error() {
        let err = Letterboxer::new()
            .letterbox_into(
                &RgbImage::new(0, 0),
                416,
                416,
                Preprocess::YOLOX,
                &mut vec![0.0; 3 * 416 * 416],
            )
            .unwrap_err();
        assert!(matches!(
            err,
            DetectError::EmptyImage {
                width: 0,
                height: 0,
                ..
            }
        ));
    }
}
