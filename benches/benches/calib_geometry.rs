//! Calibration geometry: homography fits, RANSAC at 30 % and 70 % outliers (the same 500 pairs as
//! benches/scripts/calib_ransac_opencv.py, which times OpenCV beside us), the distortion ES and
//! the per-point camera → metres mapping.
//!
//! Run: `cargo bench -p benches --bench calib_geometry -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use traffic_calib::{
    Calibration, CalibrationMethod, DistortionFitConfig, Homography, Point2, RadialDistortion,
    RansacConfig, fit_radial_distortion, ransac_homography,
};

/// SplitMix64, bit-identical to the comparison script's generator.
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

fn truth() -> Homography {
    Homography::from_matrix(nalgebra::Matrix3::new(
        0.9, -0.25, 120.0, 0.08, 1.3, -40.0, 1e-4, 9e-4, 1.0,
    ))
    .expect("benchmark homography is valid")
}

fn pairs(outlier_fraction: f64, seed: u64) -> (Vec<Point2<f64>>, Vec<Point2<f64>>) {
    let g = truth();
    let mut rng = SplitMix64(seed);
    let n = 500;
    let n_out = (n as f64 * outlier_fraction).round() as usize;
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for i in 0..n {
        let p = Point2::new(rng.uniform() * 1280.0, rng.uniform() * 720.0);
        src.push(p);
        if i < n_out {
            dst.push(Point2::new(rng.uniform() * 1500.0, rng.uniform() * 1500.0));
        } else {
            let q = g.apply(p).expect("in front of the horizon");
            let (a, b) = (rng.normal(), rng.normal());
            dst.push(Point2::new(q.x + a, q.y + b));
        }
    }
    (src, dst)
}

fn homography_fits(c: &mut Criterion) {
    let (src, dst) = pairs(0.0, 7);
    c.bench_function("homography_dlt_500", |b| {
        b.iter(|| Homography::from_correspondences(black_box(&src), black_box(&dst)))
    });
    c.bench_function("homography_dlt_lm_500", |b| {
        b.iter(|| Homography::fit(black_box(&src), black_box(&dst)))
    });
    c.bench_function("homography_dlt_4", |b| {
        b.iter(|| Homography::from_correspondences(black_box(&src[..4]), black_box(&dst[..4])))
    });
}

fn ransac(c: &mut Criterion) {
    for (name, fraction) in [
        ("ransac_500_outliers_30", 0.3),
        ("ransac_500_outliers_70", 0.7),
    ] {
        let (src, dst) = pairs(fraction, 2024);
        let config = RansacConfig::new().threshold(3.0).seed(1);
        c.bench_function(name, |b| {
            b.iter(|| ransac_homography(black_box(&src), black_box(&dst), &config))
        });
    }
}

fn distortion(c: &mut Criterion) {
    let lens = RadialDistortion::centred(1280, 720, -0.25, 0.05);
    let lines = [
        ((40.0, 60.0), (1240.0, 120.0)),
        ((30.0, 650.0), (1250.0, 600.0)),
        ((80.0, 700.0), (700.0, 20.0)),
        ((1200.0, 700.0), (500.0, 30.0)),
        ((60.0, 360.0), (1220.0, 420.0)),
        ((100.0, 200.0), (1100.0, 690.0)),
    ];
    let trajectories: Vec<Vec<Point2<f64>>> = lines
        .iter()
        .map(|&(a, b)| {
            (0..25)
                .map(|i| {
                    let s = f64::from(i) / 24.0;
                    let q = Point2::new(a.0 + s * (b.0 - a.0), a.1 + s * (b.1 - a.1));
                    lens.distort(q).expect("invertible in the image")
                })
                .collect()
        })
        .collect();
    c.bench_function("distortion_es_6_tracks", |b| {
        b.iter(|| {
            fit_radial_distortion(
                black_box(&trajectories),
                [1280, 720],
                &DistortionFitConfig::default(),
            )
        })
    });
    // Eight corners of a cuboid's image through a mild lens, one at a time and batched (the BEV
    // stage's case), and the closed-form estimate the box fit orders corners by.
    let mild = RadialDistortion::centred(1280, 720, -0.05, 0.0);
    let corners: [Point2<f64>; 8] =
        std::array::from_fn(|i| Point2::new(100.0 + 140.0 * i as f64, 80.0 + 70.0 * i as f64));
    c.bench_function("distort_8_one_by_one", |b| {
        b.iter(|| black_box(corners).map(|q| mild.distort(q)))
    });
    c.bench_function("distort_8_batch", |b| {
        b.iter(|| mild.distort_batch(black_box(corners)))
    });
    c.bench_function("distort_estimate_8_batch", |b| {
        b.iter(|| mild.distort_estimate_batch(black_box(corners)))
    });
    let calib = Calibration::new(
        truth(),
        lens,
        0.05,
        [1280, 720],
        [2000, 2000],
        CalibrationMethod::Given,
    )
    .expect("valid calibration");
    c.bench_function("camera_to_metres_and_back", |b| {
        b.iter(|| {
            let m = calib.camera_to_metres(black_box(Point2::new(900.0, 500.0)))?;
            calib.metres_to_camera(m)
        })
    });
}

criterion_group!(benches, homography_fits, ransac, distortion);
criterion_main!(benches);
