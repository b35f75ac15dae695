//! Heat-map benchmarks (issue 7): stamping 200 objects per frame on a 2000×2000 grid (goal
//! ≤ 20 µs per frame), plus the once-per-run rendering and camera back-projection.
//!
//! Run: `cargo bench -p benches --bench heatmap -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_calib::{Homography, RadialDistortion};
use traffic_heatmap::render::{self, RenderOptions};
use traffic_heatmap::{CameraView, HeatMap, HeatSample, Layer};

const GRID: u32 = 2000;
const OBJECTS: usize = 200;
const FRAMES: usize = 256;

/// 200 road users moving along straight paths (positions coherent from frame to frame, as in
/// a video): 150 moving vehicles, 50 pedestrians, a tenth of each also in a second layer.
fn moving_frames() -> Vec<Vec<HeatSample>> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let starts: Vec<([f64; 2], [f64; 2])> = (0..OBJECTS)
        .map(|_| {
            let p = [rng.random_range(0.0..2000.0), rng.random_range(0.0..2000.0)];
            let v = [rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0)];
            (p, v)
        })
        .collect();
    (0..FRAMES)
        .map(|f| {
            starts
                .iter()
                .enumerate()
                .map(|(i, (p, v))| {
                    let x = (p[0] + v[0] * f as f64).rem_euclid(2000.0);
                    let y = (p[1] + v[1] * f as f64).rem_euclid(2000.0);
                    let layer = if i < 150 {
                        if i % 10 == 0 {
                            Layer::Speeding
                        } else {
                            Layer::MovingVehicles
                        }
                    } else if i % 10 == 0 {
                        Layer::CollisionRisk
                    } else {
                        Layer::Pedestrians
                    };
                    HeatSample::at_pixel(layer, x, y)
                })
                .collect()
        })
        .collect()
}

/// Worst case for the cache: 200 uniformly random positions every frame.
fn random_frames() -> Vec<Vec<HeatSample>> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..FRAMES)
        .map(|_| {
            (0..OBJECTS)
                .map(|i| {
                    HeatSample::at_pixel(
                        Layer::ALL[i % Layer::COUNT],
                        rng.random_range(0.0..2000.0),
                        rng.random_range(0.0..2000.0),
                    )
                })
                .collect()
        })
        .collect()
}

fn bench_stamping(c: &mut Criterion) {
    let mut group = c.benchmark_group("heatmap_stamp_200_objects_2000x2000");
    group.throughput(Throughput::Elements(OBJECTS as u64));
    for (name, frames) in [("moving", moving_frames()), ("random", random_frames())] {
        for (label, builder) in [
            ("3x3", HeatMap::builder(GRID, GRID)),
            (
                "3x3_decay",
                HeatMap::builder(GRID, GRID).decay_half_life_frames(300.0),
            ),
            ("5x5", HeatMap::builder(GRID, GRID).kernel_size(5)),
        ] {
            let mut heat = builder.build().expect("valid configuration");
            // Touch every page once so first-touch faults are not timed.
            for f in &frames {
                heat.add_frame(f).expect("pixel samples");
            }
            let mut i = 0;
            group.bench_function(format!("{name}_{label}"), |b| {
                b.iter(|| {
                    i = (i + 1) % FRAMES;
                    black_box(
                        heat.add_frame(black_box(&frames[i]))
                            .expect("pixel samples"),
                    )
                })
            });
        }
    }
    group.finish();
}

fn bench_rendering(c: &mut Criterion) {
    let mut heat = HeatMap::builder(GRID, GRID)
        .build()
        .expect("valid configuration");
    for f in &moving_frames() {
        heat.add_frame(f).expect("pixel samples");
    }
    let satellite = image::RgbImage::from_pixel(GRID, GRID, image::Rgb([90, 90, 90]));
    let opts = RenderOptions::default();
    let mut group = c.benchmark_group("heatmap_render");
    group.sample_size(10);
    group.bench_function("overlay_on_satellite_2000x2000", |b| {
        b.iter(|| {
            render::overlay_on_satellite(&heat, Layer::MovingVehicles, &satellite, &opts)
                .expect("sizes match")
        })
    });
    // A tilted camera over the grid: satellite → camera scales by ~0.3 with perspective.
    let g = Homography::from_matrix(nalgebra::Matrix3::new(
        3.0, 0.4, 50.0, 0.0, 4.5, 20.0, 0.0, 0.004, 1.0,
    ))
    .expect("regular matrix");
    let distortion = RadialDistortion::centred(640, 352, -0.1, 0.0);
    group.bench_function("camera_view_build_640x352", |b| {
        b.iter(|| CameraView::new(&g, &distortion, [640, 352], heat.geometry()).expect("valid"))
    });
    let view = CameraView::new(&g, &distortion, [640, 352], heat.geometry()).expect("valid");
    let frame = image::RgbImage::new(640, 352);
    group.bench_function("camera_overlay_640x352", |b| {
        b.iter(|| {
            view.overlay(&heat, Layer::MovingVehicles, &frame, &opts)
                .expect("sizes match")
        })
    });
    group.finish();
}

criterion_group!(benches, bench_stamping, bench_rendering);
criterion_main!(benches);
