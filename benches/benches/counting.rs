//! Counting per frame: 100 road users against 20 counting lines and 8 zones (the bar:
//! ≤ 5 µs per frame for counting and OD). Two layouts: a line every 10 m along one road (every
//! road user is always near two or three lines: the worst case) and the same 20 lines spread
//! 40 m apart (a junction's arms: most road users near none).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use traffic_bev::counting::{CountObservation, Counter, CountingConfig, CountingLine, Zone};
use traffic_detect::RoadUserClass;

/// 20 cross-sections every `spacing` m along a 4-lane road running east, 8 zones between them.
fn plan(spacing: f64) -> (Vec<CountingLine>, Vec<Zone>) {
    let lines = (0..20)
        .map(|k| {
            let x = spacing * k as f64;
            CountingLine::new(format!("line {k}"), vec![[x, -7.0], [x, 7.0]]).expect("valid line")
        })
        .collect();
    let zones = (0..8)
        .map(|k| {
            let x = 2.5 * spacing * k as f64 + 2.0;
            Zone::new(
                format!("zone {k}"),
                vec![[x, -7.0], [x + 6.0, -7.0], [x + 6.0, 7.0], [x, 7.0]],
            )
            .expect("valid zone")
        })
        .collect();
    (lines, zones)
}

/// Frame `k`: 100 cars on 4 lanes, 8–20 m/s, wrapping round the 200 m road (so they keep
/// crossing lines and entering zones); a new id each lap, as new road users.
fn frame(k: u64, road_m: f64) -> Vec<CountObservation> {
    let t = k as f64 / 25.0;
    (0..100u64)
        .map(|i| {
            let speed = 8.0 + (i % 7) as f64 * 2.0;
            let travelled = 2.0 * i as f64 + speed * t;
            let lap = (travelled / road_m).floor() as u64;
            CountObservation {
                id: i + 100 * lap,
                class: RoadUserClass::Car,
                position: [travelled % road_m, -5.25 + 3.5 * (i % 4) as f64],
                speed_mps: Some(speed),
                length_m: Some(4.5),
                predicted: false,
            }
        })
        .collect()
}

fn bench_counting(c: &mut Criterion) {
    let mut group = c.benchmark_group("counting");
    let (spread_lines, spread_zones) = plan(40.0);
    let spread: Vec<Vec<CountObservation>> = (0..2500).map(|k| frame(k, 800.0)).collect();
    group.bench_function("update_100_users_20_lines_8_zones_40m_apart", |b| {
        let mut counter = Counter::new(
            spread_lines.clone(),
            spread_zones.clone(),
            CountingConfig::default(),
        )
        .expect("valid");
        let mut k = 0usize;
        b.iter(|| {
            black_box(counter.update(k as f64 / 25.0, black_box(&spread[k % spread.len()])));
            k += 1;
            if k.is_multiple_of(256) {
                black_box(counter.drain_finished());
            }
        })
    });
    let (lines, zones) = plan(10.0);
    let frames: Vec<Vec<CountObservation>> = (0..2500).map(|k| frame(k, 200.0)).collect();
    group.bench_function("update_100_users_20_lines_8_zones", |b| {
        let mut counter =
            Counter::new(lines.clone(), zones.clone(), CountingConfig::default()).expect("valid");
        let mut k = 0usize;
        b.iter(|| {
            let f = &frames[k % frames.len()];
            // Times keep increasing over the laps of the precomputed frames.
            let z = counter.update(k as f64 / 25.0, black_box(f));
            black_box(z);
            k += 1;
            if k.is_multiple_of(256) {
                black_box(counter.drain_finished());
            }
        })
    });
    for (name, l, z) in [
        ("lines_only", lines.clone(), vec![]),
        ("zones_only", vec![], zones.clone()),
        ("nothing", vec![], vec![]),
    ] {
        group.bench_function(name, |b| {
            let mut counter =
                Counter::new(l.clone(), z.clone(), CountingConfig::default()).expect("valid");
            let mut k = 0usize;
            b.iter(|| {
                let f = &frames[k % frames.len()];
                black_box(counter.update(k as f64 / 25.0, black_box(f)));
                k += 1;
                if k.is_multiple_of(256) {
                    black_box(counter.drain_finished());
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_counting);
criterion_main!(benches);
