//! Our RANSAC on the synthetic benchmark pairs of `benches/scripts/calib_ransac_opencv.py`: prints
//! time per call and transfer error as JSON so the script can put them beside OpenCV's.
//!
//! The pairs come from a SplitMix64 generator that the script reimplements bit for bit, so both
//! sides see the same 500 pairs: inliers = G·p + N(0, 1 px) per coordinate, outliers uniform.
//!
//! Run: `cargo run --release -p traffic-calib --example ransac_compare [repeats]`

use std::time::Instant;

use traffic_calib::{Homography, Point2, RansacConfig, ransac_homography};

/// SplitMix64 (Steele et al. 2014): tiny and easy to reproduce in Python.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

type Pairs = (Vec<Point2<f64>>, Vec<Point2<f64>>, Vec<bool>, Homography);

fn pairs(outlier_fraction: f64, seed: u64) -> Result<Pairs, traffic_calib::CalibError> {
    let truth = Homography::from_matrix(nalgebra::Matrix3::new(
        0.9, -0.25, 120.0, 0.08, 1.3, -40.0, 1e-4, 9e-4, 1.0,
    ))?;
    let mut rng = SplitMix64(seed);
    let n = 500;
    let n_out = (n as f64 * outlier_fraction).round() as usize;
    let (mut src, mut dst, mut inlier) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let p = Point2::new(rng.uniform() * 1280.0, rng.uniform() * 720.0);
        src.push(p);
        if i < n_out {
            dst.push(Point2::new(rng.uniform() * 1500.0, rng.uniform() * 1500.0));
            inlier.push(false);
        } else {
            let q = truth.apply(p)?;
            let (a, b) = (rng.normal(), rng.normal());
            dst.push(Point2::new(q.x + a, q.y + b));
            inlier.push(true);
        }
    }
    Ok((src, dst, inlier, truth))
}

/// Datasets per case (seeds 2024, 2025, …): the error is averaged over them, since one noise
/// draw alone can favour either method by ±10 %.
const DATASETS: u64 = 10;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let repeats: usize = std::env::args().nth(1).map_or(Ok(200), |s| s.parse())?;
    let per_dataset = (repeats / DATASETS as usize).max(1);
    let mut cases = Vec::new();
    for (name, fraction) in [("outliers_30", 0.3), ("outliers_70", 0.7)] {
        let mut times_ms = Vec::new();
        let (mut err_sum, mut recall_sum, mut iterations) = (0.0, 0.0, 0usize);
        for seed in 2024..2024 + DATASETS {
            let (src, dst, inlier, truth) = pairs(fraction, seed)?;
            let config = RansacConfig::new().threshold(3.0).seed(1);
            let result = ransac_homography(&src, &dst, &config)?;
            for _ in 0..per_dataset {
                let t = Instant::now();
                let r = ransac_homography(&src, &dst, &config)?;
                times_ms.push(t.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(r);
            }
            let (mut err, mut n, mut found) = (0.0, 0usize, 0usize);
            for i in 0..src.len() {
                if inlier[i] {
                    err += (result.model.apply(src[i])? - truth.apply(src[i])?).norm();
                    n += 1;
                    found += usize::from(result.inliers[i]);
                }
            }
            err_sum += err / n as f64;
            recall_sum += found as f64 / n as f64;
            iterations += result.iterations;
        }
        times_ms.sort_by(f64::total_cmp);
        let k = DATASETS as f64;
        cases.push(format!(
            "\"{name}\": {{\"median_time_ms\": {:.5}, \"mean_transfer_error_px\": {:.5}, \"inlier_recall\": {:.4}, \"mean_iterations\": {:.1}}}",
            times_ms[times_ms.len() / 2],
            err_sum / k,
            recall_sum / k,
            iterations as f64 / k
        ));
    }
    println!("{{{}}}", cases.join(", "));
    Ok(())
}
