//! Synthetic class flicker: the detector calls cars trucks (and a truck a car) on 30 % of
//! frames. MOMCT keeps one id and a stable class per object; plain per-class SORT breaks tracks.

use std::collections::{BTreeSet, HashMap};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_detect::{BBox, Detection, RoadUserClass};
use traffic_track::{Track, Tracker};

const FRAMES: usize = 120;
const FLICKER: f64 = 0.3;

struct Object {
    class: RoadUserClass,
    other: RoadUserClass,
    start: [f64; 2],
    velocity: [f64; 2],
    size: [f64; 2],
}

fn objects() -> Vec<Object> {
    vec![
        Object {
            class: RoadUserClass::Car,
            other: RoadUserClass::SingleUnitTruck,
            start: [20.0, 100.0],
            velocity: [4.0, 0.3],
            size: [80.0, 45.0],
        },
        Object {
            class: RoadUserClass::Car,
            other: RoadUserClass::SingleUnitTruck,
            start: [600.0, 180.0],
            velocity: [-3.5, 0.0],
            size: [90.0, 50.0],
        },
        Object {
            class: RoadUserClass::SingleUnitTruck,
            other: RoadUserClass::Car,
            start: [100.0, 300.0],
            velocity: [2.5, -0.2],
            size: [140.0, 80.0],
        },
    ]
}

fn truth_box(o: &Object, frame: usize) -> BBox {
    let t = frame as f64;
    let x = o.start[0] + o.velocity[0] * t;
    let y = o.start[1] + o.velocity[1] * t;
    BBox::new(x, y, x + o.size[0], y + o.size[1])
}

/// Per object: the ids and classes reported for it over the sequence (frames after `skip`).
fn run(tracker: &mut Tracker, seed: u64, skip: usize) -> Vec<(BTreeSet<u64>, Vec<RoadUserClass>)> {
    let objs = objects();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut seen: Vec<(BTreeSet<u64>, Vec<RoadUserClass>)> = vec![Default::default(); objs.len()];
    for frame in 0..FRAMES {
        let dets: Vec<Detection> = objs
            .iter()
            .map(|o| {
                let b = truth_box(o, frame);
                let j = |rng: &mut ChaCha8Rng| rng.random_range(-1.5..1.5);
                let b = BBox::new(
                    b.x1 + j(&mut rng),
                    b.y1 + j(&mut rng),
                    b.x2 + j(&mut rng),
                    b.y2 + j(&mut rng),
                );
                let class = if rng.random_bool(FLICKER) {
                    o.other
                } else {
                    o.class
                };
                Detection::new(b, 0.8, class)
            })
            .collect();
        let tracks: Vec<Track> = tracker.update(&dets);
        if frame < skip {
            continue;
        }
        for t in tracks {
            let (k, iou) = objs
                .iter()
                .enumerate()
                .map(|(k, o)| (k, truth_box(o, frame).iou(&t.bbox)))
                .fold((0, 0.0), |best, c| if c.1 > best.1 { c } else { best });
            assert!(
                iou > 0.7,
                "frame {frame}: track {} matches no object (IoU {iou})",
                t.id
            );
            seen[k].0.insert(t.id);
            seen[k].1.push(t.class);
        }
    }
    seen
}

/// Frames a new track may need before its class vector has seen enough detections.
const WARM_UP: usize = 30;

#[test]
fn momct_keeps_one_id_and_a_stable_class_per_object() {
    let mut wrong_total = 0;
    for seed in 1..=10 {
        let seen = run(&mut Tracker::new(), seed, 0);
        for (k, (ids, classes)) in seen.iter().enumerate() {
            let o = &objects()[k];
            assert_eq!(ids.len(), 1, "seed {seed} object {k}: ids {ids:?}");
            // Reported on every frame.
            assert_eq!(classes.len(), FRAMES, "seed {seed} object {k}");
            let wrong: Vec<usize> = (0..FRAMES).filter(|&f| classes[f] != o.class).collect();
            // Early on the filter follows the majority of the few classes seen (it may start
            // wrong when the first detections flicker); after that the class never flips.
            assert!(
                wrong.iter().all(|&f| f < WARM_UP),
                "seed {seed} object {k}: wrong class at frames {wrong:?}"
            );
            let changes = classes[WARM_UP..]
                .windows(2)
                .filter(|w| w[0] != w[1])
                .count();
            assert_eq!(
                changes, 0,
                "seed {seed} object {k}: class changes after warm-up"
            );
            wrong_total += wrong.len();
        }
    }
    // The detector is wrong on ~30 % of the 3600 object-frames; the tracker (wrong only while
    // a track's first detections still outvote each other) on under a tenth of that.
    eprintln!(
        "MOMCT wrong class on {wrong_total} of {} object-frames",
        10 * 3 * FRAMES
    );
    assert!(
        wrong_total * 10 < (10 * 3 * FRAMES) * 3 / 10,
        "{wrong_total} wrong object-frames"
    );
}

#[test]
fn per_class_sort_breaks_tracks_under_the_same_flicker() {
    let mut per_class = Tracker::builder()
        .class_vector(false)
        .class_gated(true)
        .max_age(1)
        .min_hits(3)
        .keep_confirmed(false)
        .build()
        .unwrap();
    let seen = run(&mut per_class, 1, 0);
    let mut classes_per_id: HashMap<u64, BTreeSet<RoadUserClass>> = HashMap::new();
    for (k, (ids, _)) in seen.iter().enumerate() {
        // With 30 % flicker every object is split into many short tracks.
        assert!(ids.len() >= 5, "object {k}: only {} ids", ids.len());
        for id in ids {
            classes_per_id
                .entry(*id)
                .or_default()
                .insert(objects()[k].class);
        }
    }
    // And far fewer frames are reported at all (tracks rarely reach min_hits).
    let reported: usize = seen.iter().map(|s| s.1.len()).sum();
    assert!(reported < FRAMES * 3 / 2, "reported {reported}");
}
