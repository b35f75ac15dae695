//! The real camera of `shared/data/calib/montreal_c103`: its frame, satellite image, 8
//! hand-picked pairs and its lens, in this workspace's conventions.

use std::path::PathBuf;

use traffic_calib::{Homography, Point2, RadialDistortion};

use crate::TestkitError;

/// Metres per C103 satellite pixel (the upstream PROVENANCE).
pub const MONTREAL_METRES_PER_PX: f64 = 0.086206;

/// The folder of the montreal_c103 data (`shared/data/calib/montreal_c103`).
pub fn montreal_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/calib/montreal_c103"
    ))
}

/// One hand-picked pair: the raw (distorted) camera pixel and its satellite pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MontrealPair {
    /// Pixel of `original.jpg` (barrel-distorted).
    pub raw: Point2<f64>,
    /// Pixel of `C103.JPG`.
    pub satellite: Point2<f64>,
}

/// The 8 hand-picked pairs (`correspondences_pixels.csv`).
pub fn montreal_pairs() -> Result<Vec<MontrealPair>, TestkitError> {
    let path = montreal_dir().join("correspondences_pixels.csv");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| TestkitError::Data(format!("{}: {e}", path.display())))?;
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| TestkitError::Data(format!("{}: {l:?}: {e}", path.display())))?;
            let [.., sx, sy, _, _, _, _, rx, ry] = v[..] else {
                return Err(TestkitError::Data(format!(
                    "{}: {l:?} has {} columns, expected 11",
                    path.display(),
                    v.len()
                )));
            };
            Ok(MontrealPair {
                raw: Point2::new(rx, ry),
                satellite: Point2::new(sx, sy),
            })
        })
        .collect()
}

/// The camera's lens in this crate's model. Upstream gives K and `x_raw = x_ideal (1 + k1 r²)`
/// on ideal normalised coordinates (k1 = −0.14); [`RadialDistortion`] corrects an observed pixel,
/// `ideal = c + (raw − c)(1 + k1' r² + k2' r⁴)` with `r = |raw − c| / f`: a linear least-squares
/// fit of k1', k2' over the image (about 1 px from the upstream undistorted pixels).
pub fn montreal_distortion() -> RadialDistortion {
    let (fx, fy, cx, cy, k): (f64, f64, f64, f64, f64) =
        (1005.976, 1018.470, 903.086, 534.825, -0.14);
    let f = (fx * fy).sqrt();
    let (mut ata, mut atb) = (
        nalgebra::Matrix2::<f64>::zeros(),
        nalgebra::Vector2::zeros(),
    );
    for i in 0..=40 {
        for j in 0..=24 {
            let (u, v) = (f64::from(i) * 48.0, f64::from(j) * 45.0);
            let (xi, yi) = ((u - cx) / fx, (v - cy) / fy);
            let s = 1.0 + k * (xi * xi + yi * yi);
            let (rx, ry) = (xi * s * fx, yi * s * fy);
            let r2 = (rx * rx + ry * ry) / (f * f);
            for (raw, ideal) in [(rx, u - cx), (ry, v - cy)] {
                let a = nalgebra::Vector2::new(raw * r2, raw * r2 * r2);
                ata += a * a.transpose();
                atb += a * (ideal - raw);
            }
        }
    }
    let kk = ata.try_inverse().map(|inv| inv * atb).unwrap_or_default();
    RadialDistortion {
        centre: [cx, cy],
        k1: kk[0],
        k2: kk[1],
        diagonal: f,
    }
}

/// Ground errors (metres) of `g` (undistorted camera → satellite pixels) at the pairs `idx`.
pub fn montreal_errors_m(g: &Homography, pairs: &[MontrealPair], idx: &[usize]) -> Vec<f64> {
    let d = montreal_distortion();
    idx.iter()
        .map(|&i| {
            let p = &pairs[i];
            g.apply(d.undistort(p.raw))
                .map(|s| (s - p.satellite).norm() * MONTREAL_METRES_PER_PX)
                .unwrap_or(f64::INFINITY)
        })
        .collect()
}
