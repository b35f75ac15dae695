//! Every parser of a user file, fed arbitrary bytes and mutations of a valid file: never a
//! panic, never a hang, and what is accepted holds only finite numbers (and is usable: a
//! tracked det.txt gives finite boxes, an accepted calibration maps points to finite points).
//!
//! `TRAFFIC_NET_FUZZ_CASES` sets the cases per property (default 2000, as CI runs it); the
//! longer run is `TRAFFIC_NET_FUZZ_CASES=200000 cargo test --release -p traffic-net --test
//! fuzz_parsers`.

use std::path::Path;

use proptest::prelude::*;
use traffic_calib::{Calibration, GeoReference, Point2, RoadLines, WorldUnits};
use traffic_detect::{LabelMap, RoadUserClass};
use traffic_heatmap::{HeatMap, HeatSample, Layer};
use traffic_track::{MotSequence, Tracker, mot::track_sequence};

const CALIBRATION: &str = include_str!("data/street_pole_640x352.calib.json");

const DET_TXT: &str = "1,-1,10,20,30,60,0.9,-1,-1,-1\n1,-1,200,40,35,70,0.8,-1,-1,-1\n\
2,-1,12,21,30,60,0.9,-1,-1,-1\n2,-1,203,41,35,70,0.7,-1,-1,-1\n3 -1 14 22 30 60 0.95\n\
5,-1,18,24,30,60,0.9,-1,-1,-1\n";

const GT_TXT: &str = "1,1,10,20,30,60,1,1,1\n1,2,200,40,35,70,1,1,0.8\n2,1,12,21,30,60,1,1,1\n\
2,2,203,41,35,70,1,1,1\n3,1,14,22,30,60,1,1,1\n";

const LINES: &str = r#"{"image_size": [640, 360],
 "along_road": [[1, 0.1, -300], [1, -0.1, -340]],
 "across_road": [[0, 1, -200], [0.05, 1, -260]],
 "distances": [{"p1": [300, 200], "p2": [300, 260], "metres": 5},
               {"p1": [250, 230], "p2": [350, 230], "metres": 3.5}]}"#;

const WORLD_FILE: &str = "0.3\n0\n0\n-0.3\n500000.15\n5200000.0\n";

const LABELS_JSON: &str = r#"{"0": "person", "1": "bicycle", "2": {"name": "lorry", "class": "articulated_truck"}, "3": {"name": "sign", "class": null}}"#;

const LABELS_TEXT: &str = "person\nbicycle\ncar\nmotorcycle\n# comment\nbus\ntruck\n";

/// Numbers a hostile or broken file holds.
const EXTREMES: [&str; 14] = [
    "1e308",
    "-1e308",
    "NaN",
    "inf",
    "-inf",
    "1e-320",
    "-0",
    "0",
    "4294967295",
    "4294967296",
    "-1",
    "99999999999999999999999",
    "1.7976931348623157e309",
    "\"3\"",
];

fn cases() -> u32 {
    std::env::var("TRAFFIC_NET_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000)
}

/// An edit of a valid file: at a position, insert, delete or overwrite bytes, or replace the
/// number there by an extreme one.
#[derive(Debug, Clone)]
struct Edit {
    at: usize,
    op: u8,
    bytes: Vec<u8>,
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        (
            any::<usize>(),
            0u8..4,
            prop::collection::vec(any::<u8>(), 1..12),
        )
            .prop_map(|(at, op, bytes)| Edit { at, op, bytes }),
        1..6,
    )
}

fn mutate(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut v = base.to_vec();
    for e in edits {
        let at = if v.is_empty() {
            0
        } else {
            e.at % (v.len() + 1)
        };
        match e.op {
            0 => {
                v.splice(at..at, e.bytes.iter().copied());
            }
            1 => {
                let end = (at + e.bytes.len()).min(v.len());
                v.drain(at..end);
            }
            2 => {
                for (i, b) in e.bytes.iter().enumerate() {
                    if let Some(slot) = v.get_mut(at + i) {
                        *slot = *b;
                    }
                }
            }
            _ => {
                // The number token at or after `at`, replaced whole.
                let is_num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'-' | b'e' | b'+');
                let Some(start) = (at..v.len()).find(|&i| v[i].is_ascii_digit()) else {
                    continue;
                };
                let start = (0..start)
                    .rev()
                    .take_while(|&i| is_num(v[i]))
                    .last()
                    .unwrap_or(start);
                let end = (start..v.len()).find(|&i| !is_num(v[i])).unwrap_or(v.len());
                let extreme = EXTREMES[usize::from(e.bytes[0]) % EXTREMES.len()];
                v.splice(start..end, extreme.bytes());
            }
        }
    }
    v
}

/// Text of arbitrary bytes, the way a reader that must take text sees it.
fn text_of(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn check_mot(text: &str) {
    let origin = Path::new("fuzz.txt");
    if let Ok(det) = MotSequence::parse_detections(text, origin) {
        for r in det.rows() {
            let b = r.bbox;
            assert!(
                [b.x1, b.y1, b.x2, b.y2, r.confidence]
                    .iter()
                    .all(|v| v.is_finite()),
                "accepted a non-finite row {r:?}"
            );
            assert!(r.frame >= 1);
        }
        // Accepted detections track to finite boxes, in time independent of frame numbers.
        for mut tracker in [Tracker::sort_compatible(), Tracker::default()] {
            let out = track_sequence(&mut tracker, &det, RoadUserClass::Car);
            for r in out.rows() {
                let b = r.bbox;
                assert!(
                    [b.x1, b.y1, b.x2, b.y2].iter().all(|v| v.is_finite()),
                    "tracked to a non-finite box {r:?}"
                );
            }
        }
    }
    if let Ok(gt) = MotSequence::parse_with_ids(text, origin) {
        assert!(gt.rows().iter().all(|r| r.id >= 0));
        let m = traffic_track::metrics::evaluate(&gt, &gt);
        assert!(m.mota.is_finite() || gt.is_empty(), "{m:?}");
    }
}

fn check_calibration(text: &str) {
    if let Ok(c) = Calibration::from_json_str(text) {
        assert!(c.metres_per_pixel.is_finite() && c.metres_per_pixel > 0.0);
        // An accepted calibration maps its image centre somewhere finite, or says why not.
        let centre = Point2::new(
            f64::from(c.camera_size[0]) / 2.0,
            f64::from(c.camera_size[1]) / 2.0,
        );
        if let Ok(p) = c.camera_to_metres(centre) {
            assert!(p.x.is_finite() && p.y.is_finite(), "{p:?} from {text}");
        }
    }
}

fn check_lines(text: &str) {
    if let Ok(lines) = RoadLines::from_json_str(text) {
        for d in &lines.distances {
            assert!(d.metres.is_finite() && d.metres > 0.0);
            assert!(d.p1.iter().chain(&d.p2).all(|v| v.is_finite()));
        }
        // Fitting either works or is refused; it never panics.
        let _ = lines.calibration();
    }
}

fn check_world_file(text: &str) {
    for units in [
        WorldUnits::Degrees,
        WorldUnits::Metres,
        WorldUnits::WebMercator,
    ] {
        if let Ok(g) = GeoReference::from_world_file(text, units, [640, 480]) {
            assert!(g.affine.iter().all(|v| v.is_finite()));
        }
    }
}

fn check_labels(text: &str) {
    for map in [LabelMap::from_json_str(text), LabelMap::from_text(text)]
        .into_iter()
        .flatten()
    {
        assert!(!map.is_empty());
    }
}

/// A small heat map with a few stamps, as `HeatMap::save` writes it.
fn heat_map_bytes() -> Vec<u8> {
    let mut map = match HeatMap::builder(120, 80).cell_size_px(4.0).build() {
        Ok(m) => m,
        Err(e) => panic!("{e}"),
    };
    for f in 0..5 {
        let samples = [
            HeatSample::at_pixel(Layer::MovingVehicles, 10.0 + f as f64 * 7.0, 40.0),
            HeatSample::at_pixel(Layer::Pedestrians, 60.0, 10.0 + f as f64 * 5.0),
        ];
        if let Err(e) = map.add_frame(&samples) {
            panic!("{e}");
        }
    }
    let mut bytes = Vec::new();
    if let Err(e) = map.write_to(&mut bytes) {
        panic!("{e}");
    }
    bytes
}

fn check_heat_map(bytes: &[u8]) {
    if let Ok(map) = HeatMap::read_from(&mut &bytes[..], Path::new("fuzz.tnhm")) {
        for layer in Layer::ALL {
            assert!(map.total(layer).is_finite(), "non-finite {layer:?}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn mot_files_of_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_mot(&text_of(&bytes));
    }

    #[test]
    fn mot_files_mutated(det in edits(), gt in edits()) {
        check_mot(&text_of(&mutate(DET_TXT.as_bytes(), &det)));
        check_mot(&text_of(&mutate(GT_TXT.as_bytes(), &gt)));
    }

    #[test]
    fn calibration_files_of_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_calibration(&text_of(&bytes));
    }

    #[test]
    fn calibration_files_mutated(e in edits()) {
        check_calibration(&text_of(&mutate(CALIBRATION.as_bytes(), &e)));
    }

    #[test]
    fn lines_files_mutated(e in edits(), bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        check_lines(&text_of(&mutate(LINES.as_bytes(), &e)));
        check_lines(&text_of(&bytes));
    }

    #[test]
    fn world_files_mutated(e in edits(), bytes in prop::collection::vec(any::<u8>(), 0..100)) {
        check_world_file(&text_of(&mutate(WORLD_FILE.as_bytes(), &e)));
        check_world_file(&text_of(&bytes));
    }

    #[test]
    fn label_maps_mutated(json in edits(), plain in edits(), bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        check_labels(&text_of(&mutate(LABELS_JSON.as_bytes(), &json)));
        check_labels(&text_of(&mutate(LABELS_TEXT.as_bytes(), &plain)));
        check_labels(&text_of(&bytes));
    }

    #[test]
    fn heat_map_files_mutated(e in edits(), bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_heat_map(&mutate(&heat_map_bytes(), &e));
        check_heat_map(&bytes);
    }
}

/// The valid inputs the mutations start from are accepted: otherwise the properties above
/// would only ever see refusals.
#[test]
fn the_seeds_of_the_mutations_are_valid() -> Result<(), Box<dyn std::error::Error>> {
    assert_eq!(
        MotSequence::parse_detections(DET_TXT, "det.txt")?
            .rows()
            .len(),
        6
    );
    assert_eq!(
        MotSequence::parse_with_ids(GT_TXT, "gt.txt")?.rows().len(),
        5
    );
    Calibration::from_json_str(CALIBRATION)?;
    RoadLines::from_json_str(LINES)?;
    GeoReference::from_world_file(WORLD_FILE, WorldUnits::Metres, [640, 480])?;
    assert_eq!(LabelMap::from_json_str(LABELS_JSON)?.len(), 4);
    assert_eq!(LabelMap::from_text(LABELS_TEXT)?.len(), 6);
    let map = HeatMap::read_from(&mut &heat_map_bytes()[..], Path::new("seed.tnhm"))?;
    assert_eq!(map.frames(), 5);
    Ok(())
}

/// A header that claims an enormous grid must be refused before anything that size is
/// allocated (the process would abort, not panic).
#[test]
fn a_heat_map_header_claiming_a_huge_grid_is_refused() {
    let bytes = heat_map_bytes();
    let header_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
    let json = String::from_utf8_lossy(&bytes[16..16 + header_len]).into_owned();
    let header: serde_json::Value = match serde_json::from_str(&json) {
        Ok(v) => v,
        Err(e) => panic!("{e}"),
    };
    for (key, value) in [
        (
            "satellite_size",
            serde_json::json!([4_000_000_000u32, 4_000_000_000u32]),
        ),
        ("kernel_size", serde_json::json!(2_000_000_001u64)),
        ("cell_size_px", serde_json::json!(1e-9)),
    ] {
        let mut h = header.clone();
        h[key] = value;
        let text = h.to_string();
        let mut file = bytes[..12].to_vec();
        file.extend((text.len() as u32).to_le_bytes());
        file.extend(text.as_bytes());
        file.extend(&bytes[16 + header_len..]);
        let r = HeatMap::read_from(&mut &file[..], Path::new("huge.tnhm"));
        assert!(r.is_err(), "{key}: accepted");
    }
}
