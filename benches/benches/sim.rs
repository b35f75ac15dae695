//! Simulator benchmarks: rendering a 1280×720 camera frame (background copy, ray-cast cuboids,
//! cast shadows, sensor noise) for the urban and motorway presets, the truth-only pass, the BEV
//! frame, and building a whole scene (satellite texture, camera background, traffic plan).
//!
//! Throughput is in frames, so criterion's `elem/s` is the frame rate (target ≥ 30 fps on 2
//! cores). Run short: `cargo bench -p benches --bench sim -- --warm-up-time 1 --measurement-time 3`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use image::RgbImage;
use traffic_sim::{SceneConfig, Simulation};

fn render(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim");
    group.throughput(Throughput::Elements(1));
    for preset in ["urban_straight", "motorway"] {
        let scene = SceneConfig::preset(preset).expect("preset exists");
        let sim = Simulation::new(scene, 1).expect("preset builds");
        let [w, h] = sim.camera_size();
        let mut img = RgbImage::new(w, h);
        let count = sim.frame_count();
        // Walk through the clip so the number of road users in view varies as it does in use.
        let mut frame = 0u64;
        group.bench_function(format!("render_frame_{w}x{h}_{preset}"), |b| {
            b.iter(|| {
                frame = (frame + 7) % count;
                black_box(sim.render_into(frame, &mut img).expect("frame in range"))
            })
        });
        let mut frame = 0u64;
        group.bench_function(format!("truth_only_{w}x{h}_{preset}"), |b| {
            b.iter(|| {
                frame = (frame + 7) % count;
                black_box(sim.truth(frame).expect("frame in range"))
            })
        });
        let mut frame = 0u64;
        group.bench_function(format!("bev_frame_{preset}"), |b| {
            b.iter(|| {
                frame = (frame + 7) % count;
                black_box(sim.bev_frame(frame).expect("frame in range"))
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("sim_setup");
    group.sample_size(10);
    group.bench_function("build_urban_straight", |b| {
        b.iter(|| {
            black_box(Simulation::new(SceneConfig::urban_straight(), 1).expect("preset builds"))
        })
    });
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
