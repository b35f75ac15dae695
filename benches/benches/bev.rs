//! Per-frame BEV stage: mapping, motion filter, heading, cuboids and states for 50 tracks.

use criterion::{Criterion, criterion_group};
use nalgebra::Matrix3;
use std::hint::black_box;
use traffic_bev::{BevAnalyser, BevCamera, BevMapper, CuboidBuilder, TrackObservation};
use traffic_calib::{CameraModel, Homography, RadialDistortion};
use traffic_detect::{BBox, RoadUserClass};

/// A 1280×720 camera over a road (a perspective homography with mild barrel distortion).
fn mapper() -> BevMapper {
    let ground_to_image = Matrix3::new(
        900.0, 640.0, 0.0, //
        0.0, -90.0, 7000.0, //
        0.0, 1.0, 10.0,
    );
    // Satellite px = metres / 0.1 with y down.
    let metres_to_sat = Matrix3::new(10.0, 0.0, 500.0, 0.0, -10.0, 1000.0, 0.0, 0.0, 1.0);
    let g = metres_to_sat * ground_to_image.try_inverse().expect("invertible");
    BevMapper::new(
        Homography::from_matrix(g).expect("valid"),
        RadialDistortion::centred(1280, 720, -0.05, 0.0),
        0.1,
    )
    .expect("valid mapper")
}

/// Frame `k` of 50 road users: 40 cars in 4 lanes at 8–20 m/s, 10 pedestrians. Each box is
/// the image extent of the road user's cuboid (class size priors, heading along its lane), as a
/// detector would draw it, so the cuboid fit sees consistent boxes.
fn observations(m: &BevMapper, k: u64) -> Vec<TrackObservation> {
    let camera = CameraModel::from_mapper(m).expect("the bench mapper is a pinhole view");
    let cuboids = CuboidBuilder::new();
    let t = k as f64 / 25.0;
    (0..50u64)
        .filter_map(|i| {
            let (class, x, y, heading, lap) = if i < 40 {
                let lane = (i % 4) as f64;
                let speed = 8.0 + (i % 7) as f64 * 2.0;
                let x = -20.0 + 3.5 * lane;
                // Each car drives 60 m up its lane, then a new car (a new track id) starts over.
                let travelled = (i / 4) as f64 * 8.0 + speed * t;
                let y = -(10.0 + travelled % 60.0);
                (RoadUserClass::Car, x, y, 90.0, (travelled / 60.0) as u64)
            } else {
                let x = -25.0 + 1.4 * (t % 20.0);
                (
                    RoadUserClass::Pedestrian,
                    x,
                    -(12.0 + (i - 40) as f64 * 3.0),
                    0.0,
                    (t / 20.0) as u64,
                )
            };
            let c = cuboids
                .build_with_camera(&camera, [x + 50.0, y + 100.0], heading, class)
                .ok()?;
            let corners = c.image_corners();
            let (mut x1, mut y1, mut x2, mut y2) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for p in corners {
                x1 = x1.min(p[0]);
                y1 = y1.min(p[1]);
                x2 = x2.max(p[0]);
                y2 = y2.max(p[1]);
            }
            Some(TrackObservation::new(
                i + 1 + 100 * lap,
                class,
                BBox::new(x1, y1, x2, y2),
            ))
        })
        .collect()
}

fn bench_bev(c: &mut Criterion) {
    let m = mapper();
    // A minute of video; the benchmark cycles through it (one jump back in time per cycle).
    let frames: Vec<Vec<TrackObservation>> = (0..1500).map(|k| observations(&m, k)).collect();
    assert!(
        frames.iter().all(|f| f.len() == 50),
        "all 50 road users in view"
    );
    // With the camera recovered from G (the default: cuboid fits of the boxes) and without it
    // (the paper's bottom-centre reference point).
    for (name, camera) in [
        ("bev_update_50_tracks", true),
        ("bev_update_50_tracks_bottom_centre", false),
    ] {
        let mut bev = warmed_up(&m, camera, &frames);
        let mut k = 50;
        c.bench_function(name, |b| {
            b.iter(|| {
                let out = bev.update(black_box(&frames[k % frames.len()]));
                k += 1;
                black_box(out)
            })
        });
    }
}

/// The analyser of the benchmark (with the camera recovered from G, or on bottom-centre
/// points) after the first 50 frames, so every track is past its speed warm-up.
fn warmed_up(m: &BevMapper, camera: bool, frames: &[Vec<TrackObservation>]) -> BevAnalyser {
    let mut builder = BevAnalyser::builder(m.clone())
        .fps(25.0)
        .image_size(1280, 720);
    if !camera {
        builder = builder.camera_model(None);
    }
    let mut bev = builder.build().expect("valid config");
    for f in &frames[..50] {
        bev.update(f);
    }
    bev
}

/// CPU time this thread has run, nanoseconds (Linux `schedstat`): unlike wall time it does not
/// count the time other processes held the core, so a busy machine changes it little.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// `BEV_BENCH_FRAMES=N`: instead of criterion, N frames per configuration, printing wall and
/// CPU time per frame (for side-by-side runs on a shared machine).
fn fixed_frames(n: usize) {
    let m = mapper();
    let frames: Vec<Vec<TrackObservation>> = (0..1500).map(|k| observations(&m, k)).collect();
    // `BEV_BENCH_ONLY=camera_fit` (or `bottom_centre`): one configuration, e.g. for a profiler.
    let only = std::env::var("BEV_BENCH_ONLY").ok();
    for (name, camera) in [("camera_fit", true), ("bottom_centre", false)] {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let mut bev = warmed_up(&m, camera, &frames);
        let (wall, cpu) = (std::time::Instant::now(), thread_cpu_ns());
        for k in 0..n {
            black_box(bev.update(black_box(&frames[(50 + k) % frames.len()])));
        }
        let wall_us = wall.elapsed().as_secs_f64() * 1e6 / n as f64;
        let cpu_us = thread_cpu_ns()
            .zip(cpu)
            .map(|(b, a)| (b - a) as f64 / 1e3 / n as f64);
        println!("{name}: wall {wall_us:.1} us/frame, cpu {cpu_us:.1?} us/frame ({n} frames)");
    }
}

criterion_group!(benches, bench_bev);

fn main() {
    if let Some(n) = std::env::var("BEV_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        fixed_frames(n);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
