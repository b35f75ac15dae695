//! End-to-end tests of the `traffic-net` command line: the demo against ground truth, a real
//! street video with the YOLOX-Nano model, and bad inputs that must fail cleanly.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use traffic_testkit::shared::{STREET_VIDEO as STREET, YOLOX_NANO as MODEL, text};

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");

const STREET_POINTS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/street_pole_640x352.points.json"
);
const STREET_CALIBRATION: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/street_pole_640x352.calib.json"
);

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn traffic_net(args: &[&str]) -> std::io::Result<Output> {
    Command::new(BIN).args(args).output()
}

/// The hand-made calibration of the street video (tests/data/street_pole_640x352.points.json:
/// the left kerb and the yellow centre line at two image rows, taken as a 5.5 m wide, 25 m long
/// rectangle on a 300×500, 0.1 m/px satellite frame), made with `traffic-net calibrate
/// --points` and written to `path`; `camera_size` other than 640×352 makes a calibration for
/// the wrong camera.
fn street_calibration(path: &Path, camera_size: [u32; 2]) -> TestResult {
    let dir = tempfile::tempdir()?;
    let satellite = dir.path().join("satellite.png");
    image::RgbImage::from_pixel(300, 500, image::Rgb([60, 60, 60])).save(&satellite)?;
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--video",
        STREET,
        "--background-frames",
        "1",
        "--points",
        STREET_POINTS,
        "--out",
        &path.to_string_lossy(),
    ])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    if camera_size != [640, 352] {
        let mut cal = traffic_calib::Calibration::load(path)?;
        cal.camera_size = camera_size;
        cal.save(path)?;
    }
    Ok(())
}

fn assert_clean_failure(out: &Output, must_mention: &str, out_dir: &Path) {
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "must fail; stderr: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected, got: {stderr}");
    assert!(lines[0].starts_with("traffic-net: error:"), "{stderr}");
    assert!(
        lines[0]
            .to_lowercase()
            .contains(&must_mention.to_lowercase()),
        "error should mention {must_mention:?}: {stderr}"
    );
    let leftovers: Vec<PathBuf> = std::fs::read_dir(out_dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    assert!(leftovers.is_empty(), "partial outputs left: {leftovers:?}");
}

#[test]
#[cfg(feature = "demo")]
fn demo_writes_all_outputs_and_meets_the_accuracy_bars() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("demo");
    let out_s = out.to_string_lossy().to_string();
    let result = traffic_net(&[
        "demo", "--frames", "240", "--width", "480", "--height", "270", "--out", &out_s, "--json",
    ])?;
    assert!(
        result.status.success(),
        "demo failed: {}",
        text(&result.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(text(&result.stdout).trim())?;
    for name in [
        "annotated.mp4",
        "bev.mp4",
        "tracks.csv",
        "mot.txt",
        "events.jsonl",
        "timeseries.csv",
        "counts.svg",
        "speed.svg",
        "report.html",
        "heatmap_moving_vehicles.png",
        "heatmap_camera_moving_vehicles.png",
        "road_mask.png",
        "calibration_overlay.png",
    ] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    // No temporary files left behind; the one hidden file is the list of what the run wrote
    // (so a later run into the folder removes what it does not rewrite).
    let manifest = traffic_net::output::MANIFEST_FILE;
    for e in std::fs::read_dir(&out)? {
        let name = e?.file_name().to_string_lossy().to_string();
        assert!(
            name == manifest || (!name.ends_with(".partial") && !name.starts_with('.')),
            "leftover {name}"
        );
    }
    let listed: Vec<String> = serde_json::from_slice(&std::fs::read(out.join(manifest))?)?;
    assert!(listed.iter().any(|n| n == "report.html") && listed.iter().any(|n| n == "bev.mp4"));
    let tracks = std::fs::read_to_string(out.join("tracks.csv"))?;
    let mut lines = tracks.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    assert_eq!(header[0], "frame");
    assert!(header.contains(&"speed_kmh") && header.contains(&"bev_x_m"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.len() > 100, "only {} track rows", rows.len());
    assert!(rows.iter().all(|r| r.len() == header.len()));
    for line in std::fs::read_to_string(out.join("events.jsonl"))?.lines() {
        let e: serde_json::Value = serde_json::from_str(line)?;
        assert!(e["state"].is_string() && e["id"].is_u64());
    }
    let html = std::fs::read_to_string(out.join("report.html"))?;
    assert!(html.contains("data:image/png;base64,") && html.contains("<svg"));

    // Errors against the exact ground truth, bars from the BEV and tracking issues.
    let f = |k: &str| report[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "demo 480x270: speed MAE {:.3} p95 {:.3} km/h, position median {:.3} m, MOTA {:.3}",
        f("speed_mae_kmh"),
        f("speed_p95_kmh"),
        f("position_median_m"),
        f("mota")
    );
    assert!(f("calibration_median_error_m") < 0.25, "{report}");
    assert!(
        report["speed_samples"].as_u64().unwrap_or(0) > 300,
        "{report}"
    );
    // Measured on this clip: MAE 1.23 km/h, p95 3.04 km/h, position median 0.15 m. (With the
    // earlier hand calibration, 8 points in the near field only, the homography's scale was off
    // by +1 to +5.5 % along the road's far part: MAE 2.14, p95 5.5.) The BEV issue's metrology
    // goal (MAE <= 1 km/h, p95 <= 3 km/h) is not met at this low resolution (truncated boxes at
    // the image edges: MAE 2.1, p95 6.8); at the camera's 1280x720 it is (demo_accuracy.rs).
    assert!(
        f("speed_mae_kmh") <= 1.5,
        "speed MAE {}",
        f("speed_mae_kmh")
    );
    assert!(
        f("speed_p95_kmh") <= 3.5,
        "speed p95 {}",
        f("speed_p95_kmh")
    );
    assert!(
        f("position_median_m") <= 0.3,
        "position median {}",
        f("position_median_m")
    );
    assert!(
        f("heading_median_deg") <= 5.0,
        "heading {}",
        f("heading_median_deg")
    );
    assert!(f("mota") >= 0.6, "MOTA {}", f("mota"));

    // Traffic states against the scene's scripted events. Two cars are parked in view from the
    // start; with the road grown from the trajectories (road_mask.png) both are found parked. A
    // passing vehicle occludes the far one at frames 143–148 and its BEV speed estimate spikes to
    // 2.1 m/s; that is shorter than traffic-bev's `moving_after_s`, so its parked timer goes on.
    // The one scripted speeder is found, with no false speeding episode.
    let score = |k: &str, m: &str| report[k][m].as_f64().unwrap_or(f64::NAN);
    assert_eq!(report["parked"]["truth"].as_u64(), Some(2), "{report}");
    assert!(score("parked", "precision") >= 1.0, "{report}");
    assert!(score("parked", "recall") >= 1.0, "{report}");
    assert!(score("speeding", "recall") >= 1.0, "{report}");
    assert!(score("speeding", "precision") >= 1.0, "{report}");
    let parked_events: Vec<serde_json::Value> = std::fs::read_to_string(out.join("events.jsonl"))?
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["state"] == "parked" && e["transition"] == "entered")
        .collect();
    assert!(!parked_events.is_empty(), "no parked event in events.jsonl");
    // Parked cars stand still: the event says so.
    assert!(
        parked_events
            .iter()
            .all(|e| e["speed_kmh"].as_f64().unwrap_or(99.0) < 2.0)
    );
    assert!(report["run"]["road_segmentations"].as_u64().unwrap_or(0) >= 1);
    // The BEV issue's bar for the road region: IoU >= 0.9 with the true carriageway.
    assert!(f("road_iou") >= 0.9, "road IoU {}", f("road_iou"));
    let mask = image::open(out.join("road_mask.png"))?.to_luma8();
    assert_eq!(mask.dimensions(), (1200, 800));
    // The road mask covers the carriageway the cars drive on: every moving car's BEV ground point
    // is on it.
    let road = traffic_bev::RoadMask::from_image(&mask)?;
    let iota = 0.1;
    let (mut on, mut all) = (0, 0);
    for r in &rows {
        let (Ok(x), Ok(y), Ok(v)) = (
            r[10].parse::<f64>(),
            r[11].parse::<f64>(),
            r[12].parse::<f64>(),
        ) else {
            continue;
        };
        if v > 10.0 {
            all += 1;
            on += usize::from(road.contains(traffic_calib::Point2::new(x / iota, y / iota)));
        }
    }
    assert!(
        all > 100 && on as f64 >= 0.98 * all as f64,
        "{on} of {all} on the road"
    );
    assert!(html.contains("Road region") && html.contains("Calibration: camera view"));

    // Counting: the demo draws a cross-section over the carriageway; what counts.csv says per
    // direction is the number of scripted crossings in view (one each way in these 8 s).
    let counts = report["counts"].as_array().cloned().unwrap_or_default();
    assert_eq!(counts.len(), 2, "{report}");
    for c in &counts {
        assert_eq!(c["counted"], c["truth"], "{c}");
    }
    let truth: u64 = counts.iter().filter_map(|c| c["truth"].as_u64()).sum();
    assert!(truth >= 2, "{report}");
    for name in [
        "counts.csv",
        "od.csv",
        "zones.csv",
        "zone_events.jsonl",
        "tracks.geojson",
        "traffic_flow.jsonld",
        "counts_per_interval.svg",
    ] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let flow: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("traffic_flow.jsonld"))?)?;
    let entities = flow.as_array().cloned().unwrap_or_default();
    let intensity: u64 = entities
        .iter()
        .filter(|e| e["type"] == "TrafficFlowObserved" && e.get("vehicleType").is_none())
        .filter(|e| e.get("laneId").is_some())
        .filter_map(|e| e["intensity"]["value"].as_u64())
        .sum();
    assert_eq!(
        intensity, truth,
        "the all-vehicle entities per lane add up to the counts"
    );
    assert!(
        entities
            .iter()
            .all(|e| e["dateObservedFrom"]["value"]["@type"] == "DateTime")
    );
    let tracks: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("tracks.geojson"))?)?;
    assert_eq!(tracks["type"], "FeatureCollection");
    let features = tracks["features"].as_array().cloned().unwrap_or_default();
    assert!(
        features
            .iter()
            .all(|f| f["geometry"]["type"] == "LineString")
    );
    let crossed = features
        .iter()
        .filter(|f| {
            f["properties"]["crossings"]
                .as_array()
                .is_some_and(|c| !c.is_empty())
        })
        .count() as u64;
    assert_eq!(crossed, truth);
    Ok(())
}

#[test]
fn run_on_the_street_video_tracks_the_passing_cars() -> TestResult {
    let dir = tempfile::tempdir()?;
    let calib = dir.path().join("calib.json");
    street_calibration(&calib, [640, 352])?;
    let out = dir.path().join("run");
    let result = traffic_net(&[
        "run",
        "--video",
        STREET,
        "--calibration",
        &calib.to_string_lossy(),
        "--model",
        MODEL,
        "--start",
        "3",
        "--max-frames",
        "72",
        "--out",
        &out.to_string_lossy(),
        "--quiet",
    ])?;
    assert!(
        result.status.success(),
        "run failed: {}",
        text(&result.stderr)
    );
    let tracks = std::fs::read_to_string(out.join("tracks.csv"))?;
    let mut per_id: std::collections::BTreeMap<u64, (String, usize, Vec<f64>)> = Default::default();
    for line in tracks.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        let id: u64 = c[2].parse()?;
        let e = per_id
            .entry(id)
            .or_insert((c[3].to_string(), 0, Vec::new()));
        e.1 += 1;
        if let Ok(v) = c[12].parse::<f64>() {
            e.2.push(v);
        }
    }
    // Between 3 s and 6 s a red and then a grey car drive toward the camera past parked cars:
    // some car is tracked for at least half the clip (the parked ones), and some car tracked for
    // at least half a second moves at a residential-street speed.
    assert!(
        per_id
            .values()
            .any(|(class, n, _)| class == "car" && *n >= 36),
        "no car tracked for 1.5 s: {per_id:?}"
    );
    let moving = per_id.values().any(|(class, n, speeds)| {
        class == "car"
            && *n >= 12
            && speeds
                .iter()
                .copied()
                .fold(f64::NAN, f64::max)
                .clamp(-1.0, 1e3)
                >= 8.0
            && speeds.iter().all(|v| *v < 120.0)
    });
    assert!(moving, "no passing car at 8–120 km/h: {per_id:?}");
    assert!(out.join("annotated.mp4").is_file() && out.join("report.html").is_file());
    Ok(())
}

#[test]
fn the_committed_street_calibration_is_what_calibrate_makes_of_its_points() -> TestResult {
    // The benchmarks and the README use the committed file; it must not drift from its points.
    let dir = tempfile::tempdir()?;
    let made = dir.path().join("calib.json");
    street_calibration(&made, [640, 352])?;
    let made = traffic_calib::Calibration::load(&made)?;
    let committed = traffic_calib::Calibration::load(STREET_CALIBRATION)?;
    assert_eq!(made.camera_size, committed.camera_size);
    assert_eq!(made.satellite_size, committed.satellite_size);
    assert_eq!(made.metres_per_pixel, committed.metres_per_pixel);
    let (a, b) = (
        made.camera_to_satellite.matrix(),
        committed.camera_to_satellite.matrix(),
    );
    assert!((a - b).abs().max() < 1e-9, "{a} vs {b}");
    // And it maps the kerb corner (278, 300) to satellite (50, 420): 5.0 m, 42.0 m.
    let m = committed.camera_to_metres(traffic_calib::Point2::new(278.0, 300.0))?;
    assert!((m.x - 5.0).abs() < 1e-9 && (m.y - 42.0).abs() < 1e-9, "{m}");
    Ok(())
}

#[test]
fn missing_video_fails_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        "/no/such/video.mp4",
        "--detections",
        "/dev/null",
        "--out",
        &out.to_string_lossy(),
    ])?;
    assert_clean_failure(&r, "no such file", dir.path());
    Ok(())
}

#[test]
fn corrupt_video_fails_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let bad = dir.path().join("broken.mp4");
    std::fs::write(
        &bad,
        b"this is not a video at all, just text pretending to be one\n".repeat(50),
    )?;
    let inputs = tempfile::tempdir()?;
    let out = inputs.path().join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        &bad.to_string_lossy(),
        "--detections",
        "/dev/null",
        "--out",
        &out.to_string_lossy(),
    ])?;
    assert_clean_failure(&r, "not a readable video", inputs.path());
    Ok(())
}

#[test]
fn zero_frame_video_fails_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let empty = dir.path().join("empty.mp4");
    // A valid MP4 with a video stream and no frames.
    let made = Command::new("ffmpeg")
        .args([
            "-nostdin",
            "-v",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "color=c=black:s=64x48:r=10",
            "-frames:v",
            "0",
        ])
        .arg(&empty)
        .status()?;
    assert!(made.success());
    let inputs = tempfile::tempdir()?;
    let out = inputs.path().join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        &empty.to_string_lossy(),
        "--detections",
        "/dev/null",
        "--out",
        &out.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    // ffprobe may already refuse it, or it opens and yields no frame: both are clean refusals.
    let mention = if stderr.contains("no frames") {
        "no frames"
    } else {
        "video"
    };
    assert_clean_failure(&r, mention, inputs.path());
    Ok(())
}

#[test]
fn calibration_for_another_image_size_fails_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let calib = dir.path().join("calib.json");
    street_calibration(&calib, [1280, 720])?;
    let inputs = tempfile::tempdir()?;
    let out = inputs.path().join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        STREET,
        "--calibration",
        &calib.to_string_lossy(),
        "--detections",
        "/dev/null",
        "--out",
        &out.to_string_lossy(),
    ])?;
    assert_clean_failure(&r, "1280×720", inputs.path());
    Ok(())
}

#[test]
fn unwritable_output_folder_fails_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("a_file");
    std::fs::write(&file, b"x")?;
    let out = file.join("out");
    let r = traffic_net(&[
        "run",
        "--video",
        STREET,
        "--detections",
        "/dev/null",
        "--max-frames",
        "2",
        "--out",
        &out.to_string_lossy(),
    ])?;
    assert!(!r.status.success());
    let stderr = text(&r.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("not writable"), "{stderr}");
    assert!(!out.exists());
    Ok(())
}

#[test]
fn track_and_eval_reproduce_the_reference_sort_numbers() -> TestResult {
    let data = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/mot/TUD-Campus"
    );
    let dir = tempfile::tempdir()?;
    let result = dir.path().join("sort.txt");
    let r = traffic_net(&[
        "track",
        "--det",
        &format!("{data}/det.txt"),
        "--out",
        &result.to_string_lossy(),
        "--sort",
    ])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let r = traffic_net(&[
        "eval",
        "--gt",
        &format!("{data}/gt.txt"),
        "--hyp",
        &result.to_string_lossy(),
        "--json",
    ])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let m: serde_json::Value = serde_json::from_str(text(&r.stdout).trim())?;
    // SPEC.md §4: reference SORT on TUD-Campus.
    let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    assert!((f("mota") - 0.627).abs() < 1e-3, "{m}");
    assert!((f("idf1") - 0.606).abs() < 1e-3, "{m}");
    assert_eq!(m["num_false_positives"].as_u64(), Some(15));
    assert_eq!(m["num_misses"].as_u64(), Some(113));
    assert_eq!(m["num_switches"].as_u64(), Some(6));
    Ok(())
}

#[test]
fn run_with_a_satellite_grows_the_road_finds_the_parked_car_and_reuses_the_mask() -> TestResult {
    // A traffic-sim clip as a video file, its exact calibration and satellite image, and the
    // simulated detector's boxes as a MOTChallenge det.txt: `run` as a user runs it.
    let mut config = traffic_sim::SceneConfig::urban_straight();
    config.camera.image_size = [480, 270];
    let sim = traffic_sim::Simulation::new(config, 7)?;
    let dir = tempfile::tempdir()?;
    let video = dir.path().join("clip.mp4");
    let calib = dir.path().join("calib.json");
    let satellite = dir.path().join("satellite.png");
    let det = dir.path().join("det.txt");
    sim.calibration().save(&calib)?;
    sim.satellite_image().save(&satellite)?;
    let mut detector = traffic_sim::SimulatedDetector::builder()
        .miss_rate(0.05)
        .jitter_px(1.0)
        .image_size(480, 270)
        .seed(7)
        .build();
    let mut writer = traffic_net::video::VideoWriter::create(&video, 480, 270, sim.fps())?;
    let mut rows = String::new();
    for k in 0..180 {
        let frame = sim.frame(k)?;
        writer.write(&frame.camera_image)?;
        for d in detector.detect(&frame.truth) {
            let b = d.bbox;
            rows.push_str(&format!(
                "{},-1,{:.2},{:.2},{:.2},{:.2},{:.3},-1,-1,-1\n",
                k + 1,
                b.x1,
                b.y1,
                b.width(),
                b.height(),
                d.score
            ));
        }
    }
    assert!(writer.finish()?);
    std::fs::write(&det, rows)?;
    let run = |out: &Path, extra: &[&str]| -> std::io::Result<Output> {
        let mut args = vec![
            "run".to_string(),
            "--video".into(),
            video.to_string_lossy().into(),
            "--calibration".into(),
            calib.to_string_lossy().into(),
            "--satellite".into(),
            satellite.to_string_lossy().into(),
            "--detections".into(),
            det.to_string_lossy().into(),
            "--parked-after-s".into(),
            "3".into(),
            "--no-video".into(),
            "--json".into(),
            "--out".into(),
            out.to_string_lossy().into(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        Command::new(BIN).args(&args).output()
    };
    let first = dir.path().join("first");
    let r = run(&first, &[])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let summary: serde_json::Value = serde_json::from_str(text(&r.stdout).trim())?;
    assert!(
        summary["summary"]["road_segmentations"]
            .as_u64()
            .unwrap_or(0)
            >= 1,
        "{summary}"
    );
    let overlay = image::open(first.join("calibration_overlay.png"))?;
    assert_eq!((overlay.width(), overlay.height()), (1200, 800));
    let html = std::fs::read_to_string(first.join("report.html"))?;
    assert!(html.contains("Road region") && html.contains("Calibration: camera view"));
    // The car parked at the near kerb from the start (scene truth: BEV (48.5, 44.6) m) is found
    // parked there, standing still.
    let parked_here = |out: &Path| -> Result<bool, Box<dyn std::error::Error>> {
        Ok(std::fs::read_to_string(out.join("events.jsonl"))?
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .any(|e| {
                let p = |i: usize| e["position_m"][i].as_f64().unwrap_or(f64::NAN);
                e["state"] == "parked"
                    && e["transition"] == "entered"
                    && (p(0) - 48.46).hypot(p(1) - 44.6) < 1.5
                    && e["speed_kmh"].as_f64().unwrap_or(99.0) < 2.0
            }))
    };
    assert!(parked_here(&first)?, "no parked car at the near kerb");
    // A second run with the first run's road mask segments nothing and keeps that mask.
    let second = dir.path().join("second");
    let mask = first.join("road_mask.png");
    let r = run(&second, &["--road-mask", &mask.to_string_lossy()])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let summary: serde_json::Value = serde_json::from_str(text(&r.stdout).trim())?;
    assert_eq!(summary["summary"]["road_segmentations"].as_u64(), Some(0));
    assert_eq!(
        std::fs::read(second.join("road_mask.png"))?,
        std::fs::read(&mask)?
    );
    assert!(parked_here(&second)?);
    // A mask of another size than the calibration's satellite image is refused up front.
    let small = dir.path().join("small_mask.png");
    image::GrayImage::new(100, 100).save(&small)?;
    let third = dir.path().join("third");
    let r = run(&third, &["--road-mask", &small.to_string_lossy()])?;
    assert!(!r.status.success());
    assert!(text(&r.stderr).contains("road-mask"), "{}", text(&r.stderr));
    assert!(!third.exists());
    Ok(())
}

#[test]
fn an_automatic_stride_is_instead_of_a_fixed_one_and_at_least_two() -> TestResult {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "run",
            "--video",
            STREET,
            "--detections",
            "/dev/null",
            "--out",
            out.to_str().unwrap_or("out"),
        ];
        args.extend_from_slice(extra);
        traffic_net(&args)
    };
    let both = run(&["--auto-stride", "3", "--detect-every", "2"])?;
    let stderr = text(&both.stderr);
    assert!(!both.status.success(), "{stderr}");
    assert!(
        stderr.contains("--auto-stride") && stderr.contains("cannot be used with"),
        "{stderr}"
    );
    let one = run(&["--auto-stride", "1"])?;
    let stderr = text(&one.stderr);
    assert!(!one.status.success(), "{stderr}");
    assert!(stderr.contains("2..=30"), "{stderr}");
    assert!(!out.exists(), "nothing written for refused options");
    Ok(())
}
