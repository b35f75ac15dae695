//! Tracker benchmarks: MOMCT update per frame with 10 / 50 / 200 objects, and the whole
//! ETH-Sunnyday `det.txt` (354 frames) in SORT-compatible and MOMCT modes.
//!
//! Throughput is reported in frames. The Python reference SORT is timed on the same file by
//! `benches/scripts/track_sort_reference.py` (run side by side, see the script's docstring).

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_detect::{BBox, Detection, RoadUserClass};
use traffic_track::{MotSequence, Tracker};

const FRAMES: usize = 100;

/// A synthetic road user: position, velocity and box size (pixels), class.
type SyntheticObject = ([f64; 2], [f64; 2], [f64; 2], RoadUserClass);

/// `FRAMES` frames of detections of `n` road users moving across a 1920×1080 view, with box
/// jitter, 5 % missed detections and 20 % class flicker (seeded).
fn synthetic_frames(n: usize, seed: u64) -> Vec<Vec<Detection>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let objects: Vec<SyntheticObject> = (0..n)
        .map(|_| {
            let pos = [rng.random_range(0.0..1800.0), rng.random_range(0.0..1000.0)];
            let vel = [rng.random_range(-6.0..6.0), rng.random_range(-2.0..2.0)];
            let size = [rng.random_range(30.0..140.0), rng.random_range(30.0..90.0)];
            let class = RoadUserClass::ALL[rng.random_range(0..RoadUserClass::COUNT)];
            (pos, vel, size, class)
        })
        .collect();
    (0..FRAMES)
        .map(|f| {
            objects
                .iter()
                .filter_map(|(p, v, s, c)| {
                    if rng.random_bool(0.05) {
                        return None;
                    }
                    let t = f as f64;
                    let x = p[0] + v[0] * t + rng.random_range(-1.0..1.0);
                    let y = p[1] + v[1] * t + rng.random_range(-1.0..1.0);
                    let class = if rng.random_bool(0.2) {
                        RoadUserClass::Car
                    } else {
                        *c
                    };
                    Some(Detection::new(
                        BBox::new(x, y, x + s[0], y + s[1]),
                        0.8,
                        class,
                    ))
                })
                .collect()
        })
        .collect()
}

fn bench_update(c: &mut Criterion) {
    let mut group = c.benchmark_group("track/update_per_frame");
    for n in [10, 50, 200] {
        let frames = synthetic_frames(n, 42);
        group.throughput(Throughput::Elements(FRAMES as u64));
        group.bench_with_input(BenchmarkId::new("momct", n), &frames, |b, frames| {
            b.iter(|| {
                let mut tracker = Tracker::new();
                let mut reported = 0;
                for dets in frames {
                    reported += tracker.update(black_box(dets)).len();
                }
                reported
            })
        });
    }
    group.finish();
}

fn bench_eth_sunnyday(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/mot/ETH-Sunnyday/det.txt"
    );
    let seq = MotSequence::read_detections(path).expect("ETH-Sunnyday det.txt in shared/data/mot");
    // Detections converted once, as the Python script converts its array once.
    let frames: Vec<Vec<Detection>> = seq
        .frames()
        .map(|(_, rows)| {
            rows.iter()
                .map(|r| r.to_detection(RoadUserClass::Pedestrian))
                .collect()
        })
        .collect();
    let mut group = c.benchmark_group("track/eth_sunnyday");
    group.throughput(Throughput::Elements(frames.len() as u64));
    group.bench_function("sort_compatible", |b| {
        b.iter(|| {
            let mut tracker = Tracker::sort_compatible();
            frames
                .iter()
                .map(|d| tracker.update(black_box(d)).len())
                .sum::<usize>()
        })
    });
    group.bench_function("momct", |b| {
        b.iter(|| {
            let mut tracker = Tracker::new();
            frames
                .iter()
                .map(|d| tracker.update(black_box(d)).len())
                .sum::<usize>()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_update, bench_eth_sunnyday);
criterion_main!(benches);
