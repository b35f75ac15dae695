//! Real-data checks on the MOTChallenge sequences in shared/data/mot.

use std::collections::HashMap;

use traffic_detect::RoadUserClass;
use traffic_track::metrics::evaluate;
use traffic_track::mot::{MotSequence, track_sequence};
use traffic_track::{MotMetrics, Tracker};

fn data(rel: &str) -> String {
    format!("{}/../../shared/data/mot/{rel}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn metrics_reproduce_py_motmetrics_on_tud_campus() {
    let gt = MotSequence::read_ground_truth(data("TUD-Campus/gt.txt")).unwrap();
    let hyp = MotSequence::read_results(data("TUD-Campus/motmetrics_test_hyp.txt")).unwrap();
    let m = evaluate(&gt, &hyp);
    // py-motmetrics 1.4.0 values (SPEC.md §4).
    let expected_f = [
        ("idf1", m.idf1, 0.557659),
        ("idp", m.idp, 0.729730),
        ("idr", m.idr, 0.451253),
        ("recall", m.recall, 0.582173),
        ("precision", m.precision, 0.941441),
        ("mota", m.mota, 0.526462),
        ("motp", m.motp, 0.277201),
    ];
    for (name, got, want) in expected_f {
        assert!((got - want).abs() < 1e-3, "{name}: {got} vs {want}");
    }
    let counts = [
        ("num_unique_objects", m.num_unique_objects, 8),
        ("mostly_tracked", m.mostly_tracked, 1),
        ("partially_tracked", m.partially_tracked, 6),
        ("mostly_lost", m.mostly_lost, 1),
        ("num_false_positives", m.num_false_positives, 13),
        ("num_misses", m.num_misses, 150),
        ("num_switches", m.num_switches, 7),
        ("num_fragmentations", m.num_fragmentations, 7),
        ("num_frames", m.num_frames, 71),
        // Further values printed by py-motmetrics 1.4.0 for the same pair of files.
        ("num_transfer", m.num_transfer, 2),
        ("num_ascend", m.num_ascend, 7),
        ("num_migrate", m.num_migrate, 2),
        ("num_objects", m.num_objects, 359),
        ("num_predictions", m.num_predictions, 222),
        ("idtp", m.idtp, 162),
        ("idfn", m.idfn, 197),
        ("idfp", m.idfp, 60),
    ];
    for (name, got, want) in counts {
        assert_eq!(got, want, "{name}");
    }
    let json = serde_json::to_value(&m).unwrap();
    assert_eq!(json["num_switches"], 7);
    assert!((json["idf1"].as_f64().unwrap() - 0.557659).abs() < 1e-6);
}

/// Checks `ours` against the reference SORT output: per frame the same boxes (the reference
/// prints 2 decimals, so |Δ| ≤ 0.005 + 1e-3) and one consistent id bijection over the sequence.
fn assert_same_tracks(ours: &MotSequence, reference: &MotSequence, name: &str) {
    let mut ours_to_ref: HashMap<i64, i64> = HashMap::new();
    let mut ref_to_ours: HashMap<i64, i64> = HashMap::new();
    let last = ours.last_frame().max(reference.last_frame());
    let mut rows = 0;
    for f in 1..=last {
        let a = ours.frame(f);
        let b = reference.frame(f);
        assert_eq!(
            a.len(),
            b.len(),
            "{name} frame {f}: {} tracks vs reference {}",
            a.len(),
            b.len()
        );
        let mut used = vec![false; b.len()];
        for ra in a {
            let found = b.iter().enumerate().find(|(j, rb)| {
                !used[*j]
                    && [
                        (ra.bbox.x1, rb.bbox.x1),
                        (ra.bbox.y1, rb.bbox.y1),
                        (ra.bbox.x2 - ra.bbox.x1, rb.bbox.x2 - rb.bbox.x1),
                        (ra.bbox.y2 - ra.bbox.y1, rb.bbox.y2 - rb.bbox.y1),
                    ]
                    .iter()
                    .all(|(x, y)| (x - y).abs() <= 0.005 + 1e-3)
            });
            let Some((j, rb)) = found else {
                panic!(
                    "{name} frame {f}: no reference box for track {} {:?}",
                    ra.id, ra.bbox
                );
            };
            used[j] = true;
            rows += 1;
            assert_eq!(
                *ours_to_ref.entry(ra.id).or_insert(rb.id),
                rb.id,
                "{name} frame {f}: track {} changes reference id",
                ra.id
            );
            assert_eq!(
                *ref_to_ours.entry(rb.id).or_insert(ra.id),
                ra.id,
                "{name} frame {f}: reference id {} split",
                rb.id
            );
        }
    }
    assert_eq!(rows, reference.rows().len(), "{name}");
}

/// Our rows formatted as the reference prints them (`%.2f`), per frame as a sorted list of
/// box strings (ids aside), for an exact-text comparison.
fn formatted(seq: &MotSequence, frame: u32) -> Vec<String> {
    let mut v: Vec<String> = seq
        .frame(frame)
        .iter()
        .map(|r| {
            format!(
                "{:.2},{:.2},{:.2},{:.2}",
                r.bbox.x1,
                r.bbox.y1,
                r.bbox.x2 - r.bbox.x1,
                r.bbox.y2 - r.bbox.y1
            )
        })
        .collect();
    v.sort();
    v
}

fn sort_on(seq: &str) -> (MotSequence, MotSequence) {
    let det = MotSequence::read_detections(data(&format!("{seq}/det.txt"))).unwrap();
    let reference = MotSequence::read_results(data(&format!("{seq}/sort_reference.txt"))).unwrap();
    let ours = track_sequence(
        &mut Tracker::sort_compatible(),
        &det,
        RoadUserClass::Pedestrian,
    );
    (ours, reference)
}

#[test]
fn sort_mode_reproduces_reference_on_tud_campus() {
    let (ours, reference) = sort_on("TUD-Campus");
    assert_eq!(reference.rows().len(), 261);
    assert_same_tracks(&ours, &reference, "TUD-Campus");
    assert_same_text(&ours, "TUD-Campus");
}

/// The reference's boxes are `%.2f` roundings; ours, printed the same way, are the same text.
fn assert_same_text(ours: &MotSequence, seq: &str) {
    let text = std::fs::read_to_string(data(&format!("{seq}/sort_reference.txt"))).unwrap();
    let mut by_frame: HashMap<u32, Vec<String>> = HashMap::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split(',').collect();
        by_frame
            .entry(f[0].parse().unwrap())
            .or_default()
            .push(f[2..6].join(","));
    }
    for (frame, mut boxes) in by_frame {
        boxes.sort();
        assert_eq!(formatted(ours, frame), boxes, "{seq} frame {frame}");
    }
}

#[test]
fn sort_mode_reproduces_reference_on_eth_sunnyday() {
    let (ours, reference) = sort_on("ETH-Sunnyday");
    assert_eq!(reference.rows().len(), 1759);
    assert_same_tracks(&ours, &reference, "ETH-Sunnyday");
    assert_same_text(&ours, "ETH-Sunnyday");
}

#[test]
fn sort_mode_reproduces_reference_on_kitti_17() {
    let (ours, reference) = sort_on("KITTI-17");
    assert_eq!(reference.rows().len(), 496);
    assert_same_tracks(&ours, &reference, "KITTI-17");
    assert_same_text(&ours, "KITTI-17");
}

fn score(tracker: &mut Tracker) -> MotMetrics {
    let det = MotSequence::read_detections(data("TUD-Campus/det.txt")).unwrap();
    let gt = MotSequence::read_ground_truth(data("TUD-Campus/gt.txt")).unwrap();
    evaluate(
        &gt,
        &track_sequence(tracker, &det, RoadUserClass::Pedestrian),
    )
}

#[test]
fn sort_mode_scores_the_published_sort_numbers() {
    let m = score(&mut Tracker::sort_compatible());
    // SORT README (MATLAB devkit): Rcll 68.5, Prcn 94.3, FP 15, FN 113, IDs 6, MOTA 62.7.
    assert!((m.recall - 0.685).abs() < 1e-3, "{m:?}");
    assert!((m.precision - 0.943).abs() < 1e-3, "{m:?}");
    assert_eq!(
        (m.num_false_positives, m.num_misses, m.num_switches),
        (15, 113, 6)
    );
    assert!((m.mota - 0.627).abs() < 1e-3);
    assert!((m.idf1 - 0.606).abs() < 1e-3);
}

#[test]
fn momct_scores_at_least_reference_sort_on_tud_campus() {
    let m = score(&mut Tracker::new());
    eprintln!(
        "MOMCT on TUD-Campus: MOTA {:.4} IDF1 {:.4} ({m:?})",
        m.mota, m.idf1
    );
    assert!(
        m.mota >= 0.627,
        "MOMCT MOTA {} < SORT 0.627 ({m:?})",
        m.mota
    );
    assert!(
        m.idf1 >= 0.606,
        "MOMCT IDF1 {} < SORT 0.606 ({m:?})",
        m.idf1
    );
}
