//! `traffic-net calibrate`: from a points file (exact pairs of a traffic-sim scene, and the
//! hand-clicked pairs of a real street photo) and automatic (SG-IPM) from a simulated video, with
//! a clean refusal when the automatic calibration cannot succeed.

use std::path::Path;
use std::process::{Command, Output};

use traffic_calib::{Calibration, GeoReference, LatLon, Point2};
use traffic_sim::{SceneConfig, Simulation};

const BIN: &str = env!("CARGO_BIN_EXE_traffic-net");
const BEN8T: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/ben8t_square"
);

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// A camera pixel and its satellite pixel.
type Pair = ([f64; 2], [f64; 2]);

/// The shared XFeat model, which `calibrate`'s default features (`auto`) use.
const XFEAT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/xfeat.onnx"
);

fn traffic_net(args: &[&str]) -> std::io::Result<Output> {
    Command::new(BIN)
        .env("TRAFFIC_NET_XFEAT_MODEL", XFEAT)
        .args(args)
        .output()
}

/// `calibrate --satellite S --image I --points P --out C`, plus `extra` arguments.
fn calibrate_points(
    satellite: &Path,
    camera: &Path,
    points: &Path,
    calib: &Path,
    extra: &[&str],
) -> std::io::Result<Output> {
    Command::new(BIN)
        .env("TRAFFIC_NET_XFEAT_MODEL", XFEAT)
        .arg("calibrate")
        .arg("--satellite")
        .arg(satellite)
        .arg("--image")
        .arg(camera)
        .arg("--points")
        .arg(points)
        .arg("--out")
        .arg(calib)
        .args(extra)
        .output()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).to_string()
}

/// The urban scene at 480×270 without lens distortion, so a homography maps it exactly.
fn scene() -> Result<Simulation, Box<dyn std::error::Error>> {
    let mut config = SceneConfig::urban_straight();
    config.camera.image_size = [480, 270];
    config.camera.k1 = 0.0;
    config.camera.k2 = 0.0;
    config.duration_s = 4.0;
    Ok(Simulation::new(config, 3)?)
}

/// The scene's background and satellite images, written into `dir`: (camera, satellite).
fn scene_images(
    sim: &Simulation,
    dir: &Path,
) -> Result<(std::path::PathBuf, std::path::PathBuf), Box<dyn std::error::Error>> {
    let camera = dir.join("camera.png");
    let satellite = dir.join("satellite.png");
    sim.background_image().save(&camera)?;
    sim.satellite_image().save(&satellite)?;
    Ok((camera, satellite))
}

/// Ground points spread over the lower two thirds of the view and their exact satellite pixels.
fn exact_pairs(sim: &Simulation) -> Result<Vec<Pair>, Box<dyn std::error::Error>> {
    let g = sim.camera_to_satellite();
    let [w, h] = sim.camera_size();
    let mut pairs = Vec::new();
    for (fx, fy) in [
        (0.1, 0.5),
        (0.5, 0.45),
        (0.9, 0.5),
        (0.2, 0.75),
        (0.8, 0.75),
        (0.35, 0.95),
        (0.65, 0.95),
    ] {
        let c = Point2::new(fx * f64::from(w), fy * f64::from(h));
        let s = g.apply(c)?;
        pairs.push(([c.x, c.y], [s.x, s.y]));
    }
    Ok(pairs)
}

fn points_json(pairs: &[Pair], metres_per_pixel: f64) -> String {
    let pairs: Vec<serde_json::Value> = pairs
        .iter()
        .map(|(c, s)| serde_json::json!({"camera": c, "satellite": s}))
        .collect();
    serde_json::json!({"metres_per_pixel": metres_per_pixel, "pairs": pairs}).to_string()
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().to_string())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// The one non-empty line of `stderr` (a failed command prints exactly one error line).
fn one_error_line(stderr: &str) -> &str {
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {stderr}");
    lines[0]
}

#[test]
fn points_file_of_a_simulated_scene_recovers_its_exact_mapping() -> TestResult {
    let sim = scene()?;
    let dir = tempfile::tempdir()?;
    let (camera, satellite) = scene_images(&sim, dir.path())?;
    let points = dir.path().join("pairs.json");
    std::fs::write(
        &points,
        points_json(&exact_pairs(&sim)?, sim.metres_per_pixel()),
    )?;
    let calib = dir.path().join("calib.json");
    let overlay = dir.path().join("overlay.png");
    let r = calibrate_points(
        &satellite,
        &camera,
        &points,
        &calib,
        &["--overlay", &overlay.to_string_lossy()],
    )?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert!(
        text(&r.stderr).contains("from 7 pairs: largest residual 0.00 satellite px"),
        "{}",
        text(&r.stderr)
    );
    let cal = Calibration::load(&calib)?;
    assert_eq!(cal.camera_size, [480, 270]);
    assert_eq!(
        cal.satellite_size,
        [
            sim.satellite_image().width(),
            sim.satellite_image().height()
        ]
    );
    assert_eq!(cal.metres_per_pixel, sim.metres_per_pixel());
    // Every ground pixel of the lower half maps where the simulator's exact G puts it.
    let g = sim.camera_to_satellite();
    let iota = sim.metres_per_pixel();
    let mut worst_m: f64 = 0.0;
    for i in 0..=10 {
        for j in 0..=5 {
            let p = Point2::new(48.0 * f64::from(i), 135.0 + 27.0 * f64::from(j) - 1.0);
            let truth = g.apply(p)?;
            let ours = cal.camera_to_metres(p)?;
            worst_m = worst_m.max((truth.x * iota - ours.x).hypot(truth.y * iota - ours.y));
        }
    }
    assert!(worst_m < 1e-6, "ground error {worst_m} m");
    let img = image::open(&overlay)?;
    assert_eq!(
        (img.width(), img.height()),
        sim.satellite_image().dimensions()
    );
    Ok(())
}

#[test]
fn lat_lon_pairs_with_the_satellite_bounds_recover_the_exact_mapping() -> TestResult {
    let sim = scene()?;
    let dir = tempfile::tempdir()?;
    let (camera, satellite) = scene_images(&sim, dir.path())?;
    // A north-up satellite image near Seattle with the scene's metres per pixel (spherical
    // degrees per metre; the calibration reads its scale back from the bounds on WGS84).
    let iota = sim.metres_per_pixel();
    let (w, h) = sim.satellite_image().dimensions();
    let (lat0, lon0) = (47.6_f64, -122.33_f64);
    let deg_per_m_lat = 1.0 / 111_132.0;
    let deg_per_m_lon = deg_per_m_lat / lat0.to_radians().cos();
    let top_left = LatLon::new(lat0, lon0);
    let bottom_right = LatLon::new(
        lat0 - f64::from(h) * iota * deg_per_m_lat,
        lon0 + f64::from(w) * iota * deg_per_m_lon,
    );
    let geo = GeoReference::from_corners([w, h], top_left, bottom_right)?;
    let pairs: Vec<serde_json::Value> = exact_pairs(&sim)?
        .iter()
        .map(|(c, s)| {
            let [lon, lat] = geo.pixel_to_world(Point2::new(s[0], s[1]));
            serde_json::json!({"camera": c, "lat_lon": [lat, lon]})
        })
        .collect();
    let points = dir.path().join("pairs.json");
    std::fs::write(
        &points,
        serde_json::json!({
            "satellite_bounds": {
                "top_left": [top_left.lat_deg, top_left.lon_deg],
                "bottom_right": [bottom_right.lat_deg, bottom_right.lon_deg],
            },
            "pairs": pairs,
        })
        .to_string(),
    )?;
    let calib = dir.path().join("calib.json");
    let r = calibrate_points(&satellite, &camera, &points, &calib, &[])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let cal = Calibration::load(&calib)?;
    // The scale comes from the bounds: within 0.5% of the scene's (sphere vs ellipsoid).
    assert!(
        (cal.metres_per_pixel / iota - 1.0).abs() < 5e-3,
        "{} vs {iota} m/px",
        cal.metres_per_pixel
    );
    // Every ground pixel of the lower half maps to the satellite pixel the simulator's G gives.
    let g = sim.camera_to_satellite();
    let mut worst_px: f64 = 0.0;
    for i in 0..=10 {
        for j in 0..=5 {
            let p = Point2::new(48.0 * f64::from(i), 135.0 + 27.0 * f64::from(j) - 1.0);
            let truth = g.apply(p)?;
            let ours = cal.camera_px_to_satellite_px(p)?;
            worst_px = worst_px.max((truth.x - ours.x).hypot(truth.y - ours.y));
        }
    }
    assert!(worst_px < 1e-6, "satellite error {worst_px} px");
    Ok(())
}

#[test]
fn hand_clicked_pairs_of_a_street_photo_fit_within_their_click_error() -> TestResult {
    // ben8t_square/points.json: 7 colour-tagged street-view ↔ satellite pixel pairs, hand-clicked
    // on a ground-level panorama (PROVENANCE: 10–45 px residuals).
    let raw: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{BEN8T}/points.json"))?)?;
    let coords = |key: &str| -> Vec<[f64; 2]> {
        raw[key]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|p| [p[0].as_f64().unwrap_or(0.0), p[1].as_f64().unwrap_or(0.0)])
                    .collect()
            })
            .unwrap_or_default()
    };
    let (street, sat) = (coords("street_view_points"), coords("satellite_points"));
    assert_eq!(street.len(), 7);
    let pairs: Vec<Pair> = street.into_iter().zip(sat).collect();
    let dir = tempfile::tempdir()?;
    let points = dir.path().join("pairs.json");
    std::fs::write(&points, points_json(&pairs, 0.3))?;
    let calib = dir.path().join("calib.json");
    let r = calibrate_points(
        Path::new(&format!("{BEN8T}/satellite.png")),
        Path::new(&format!("{BEN8T}/street_view.png")),
        &points,
        &calib,
        &[],
    )?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let cal = Calibration::load(&calib)?;
    assert_eq!(cal.camera_size, [2818, 1074]);
    assert_eq!(cal.satellite_size, [850, 688]);
    let mut errors: Vec<f64> = pairs
        .iter()
        .map(|(c, s)| {
            cal.camera_px_to_satellite_px(Point2::new(c[0], c[1]))
                .map(|p| (p.x - s[0]).hypot(p.y - s[1]))
                .unwrap_or(f64::INFINITY)
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    assert!(errors[6] <= 50.0, "transfer errors {errors:?} px");
    assert!(errors[3] <= 30.0, "transfer errors {errors:?} px");
    // The printed largest residual is the largest of these.
    let stderr = text(&r.stderr);
    assert!(
        stderr.contains(&format!("largest residual {:.2} satellite px", errors[6])),
        "{stderr} vs {errors:?}"
    );
    Ok(())
}

#[test]
fn automatic_calibration_from_a_simulated_video_is_near_the_truth_or_refused_cleanly() -> TestResult
{
    let sim = scene()?;
    let dir = tempfile::tempdir()?;
    let video = dir.path().join("camera.mp4");
    let mut writer = traffic_net::video::VideoWriter::create(&video, 480, 270, sim.fps())?;
    for k in 0..24 {
        writer.write(&sim.frame(k * 3)?.camera_image)?;
    }
    assert!(writer.finish()?);
    let satellite = dir.path().join("satellite.png");
    sim.satellite_image().save(&satellite)?;
    let out = tempfile::tempdir()?;
    let calib = out.path().join("calib.json");
    let overlay = out.path().join("overlay.png");
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--video",
        &video.to_string_lossy(),
        "--background-frames",
        "24",
        "--metres-per-pixel",
        &sim.metres_per_pixel().to_string(),
        "--out",
        &calib.to_string_lossy(),
        "--overlay",
        &overlay.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    eprintln!("calibrate --video: {stderr}");
    if r.status.success() {
        // Accepted: then it must be right on the road the camera looks at.
        let cal = Calibration::load(&calib)?;
        let g = sim.camera_to_satellite();
        let iota = sim.metres_per_pixel();
        let mut errors = Vec::new();
        for i in 1..10 {
            for j in 0..4 {
                let p = Point2::new(48.0 * f64::from(i), 180.0 + 25.0 * f64::from(j));
                let truth = g.apply(p)?;
                let ours = cal.camera_to_metres(p)?;
                errors.push((truth.x * iota - ours.x).hypot(truth.y * iota - ours.y));
            }
        }
        errors.sort_by(f64::total_cmp);
        assert!(
            errors[errors.len() / 2] < 0.5,
            "accepted with median ground error {} m: {stderr}",
            errors[errors.len() / 2]
        );
        assert!(overlay.is_file());
        assert!(stderr.contains("SG-IPM:"), "{stderr}");
    } else {
        let line = one_error_line(&stderr);
        assert!(
            line.starts_with("traffic-net: error: automatic calibration (SG-IPM)"),
            "{stderr}"
        );
        assert_eq!(files_in(out.path()), Vec::<String>::new());
    }
    Ok(())
}

#[test]
fn automatic_calibration_against_a_textureless_satellite_is_refused_cleanly() -> TestResult {
    let dir = tempfile::tempdir()?;
    let camera = dir.path().join("camera.png");
    // Some texture in the camera view, none at all on the "satellite".
    image::RgbImage::from_fn(160, 120, |x, y| {
        image::Rgb([((x * 7 + y * 3) % 256) as u8, ((x * y) % 256) as u8, 90])
    })
    .save(&camera)?;
    let satellite = dir.path().join("satellite.png");
    image::RgbImage::from_pixel(200, 200, image::Rgb([80, 80, 80])).save(&satellite)?;
    let out = tempfile::tempdir()?;
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--out",
        &out.path().join("calib.json").to_string_lossy(),
        "--overlay",
        &out.path().join("overlay.png").to_string_lossy(),
    ])?;
    assert!(!r.status.success());
    let stderr = text(&r.stderr);
    let line = one_error_line(&stderr);
    assert!(
        line.starts_with("traffic-net: error: automatic calibration (SG-IPM)")
            && line.contains("satellite image"),
        "{stderr}"
    );
    assert_eq!(files_in(out.path()), Vec::<String>::new());
    Ok(())
}

#[test]
fn automatic_calibration_of_a_simulated_camera_view_matches_the_truth() -> TestResult {
    // The urban scene at its own 1280×720 with its lens (k1 = 0.08): one clean camera view and
    // the satellite image, the distortion given as known.
    let mut config = SceneConfig::urban_straight();
    config.duration_s = 4.0;
    let sim = Simulation::new(config, 3)?;
    let d = sim.distortion();
    assert_eq!((d.k1, d.k2), (0.08, 0.0));
    let dir = tempfile::tempdir()?;
    let camera = dir.path().join("camera.png");
    let satellite = dir.path().join("satellite.png");
    sim.background_image().save(&camera)?;
    sim.satellite_image().save(&satellite)?;
    let calib = dir.path().join("calib.json");
    let overlay = dir.path().join("overlay.png");
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--k1",
        "0.08",
        "--out",
        &calib.to_string_lossy(),
        "--overlay",
        &overlay.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(stderr.contains("SG-IPM:"), "{stderr}");
    let cal = Calibration::load(&calib)?;
    assert_eq!(cal.distortion.k1, 0.08);
    let truth = sim.calibration();
    // Ground error over the road half of the view against the exact calibration, sorted.
    let ground_errors = |cal: &Calibration| {
        let mut errors = Vec::new();
        for i in 1..16 {
            for j in 0..6 {
                let p = Point2::new(80.0 * f64::from(i), 400.0 + 60.0 * f64::from(j));
                if let (Ok(t), Ok(e)) = (truth.camera_to_metres(p), cal.camera_to_metres(p)) {
                    errors.push((t.x - e.x).hypot(t.y - e.y));
                }
            }
        }
        errors.sort_by(f64::total_cmp);
        errors
    };
    let errors = ground_errors(&cal);
    let median = errors[errors.len() / 2];
    let p90 = errors[errors.len() * 9 / 10];
    eprintln!(
        "automatic calibration: ground error median {median:.3} m, p90 {p90:.3} m over {} points",
        errors.len()
    );
    assert!(errors.len() >= 80, "{} grid points", errors.len());
    assert!(
        median < 0.05 && p90 < 0.1,
        "ground error median {median} m, p90 {p90} m"
    );
    let img = image::open(&overlay)?;
    assert_eq!(
        (img.width(), img.height()),
        sim.satellite_image().dimensions()
    );
    // The camera-position hint, as a user gives it: the camera's spot on the satellite image
    // and its heading (here from the truth: image bottom centre → image centre on the ground),
    // both rounded; the calibration is as good with it.
    let iota = sim.metres_per_pixel();
    let [px, py] = sim.config().camera.position_m.map(|m| (m / iota).round());
    let near = truth.camera_px_to_satellite_px(Point2::new(640.0, 700.0))?;
    let far = truth.camera_px_to_satellite_px(Point2::new(640.0, 400.0))?;
    let facing = (far.x - near.x).atan2(near.y - far.y).to_degrees().round();
    let hinted = dir.path().join("hinted.json");
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--k1",
        "0.08",
        "--camera-at",
        &format!("{px},{py}"),
        "--facing",
        &facing.to_string(),
        "--view-range",
        "120",
        "--out",
        &hinted.to_string_lossy(),
    ])?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let errors = ground_errors(&Calibration::load(&hinted)?);
    let median = errors[errors.len() / 2];
    eprintln!("with --camera-at {px},{py} --facing {facing}: ground error median {median:.3} m");
    assert!(
        median < 0.05,
        "with --camera-at {px},{py} --facing {facing}: median {median} m"
    );
    // Facing away from everything the camera sees, the hint leaves no ground: said plainly.
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--camera-at",
        "-5000,-5000",
        "--facing",
        "0",
        "--out",
        &dir.path().join("never.json").to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(
        !r.status.success() && stderr.contains("no ground within"),
        "{stderr}"
    );
    Ok(())
}

#[test]
fn points_file_errors_are_one_clear_line() -> TestResult {
    let dir = tempfile::tempdir()?;
    let camera = dir.path().join("camera.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([1, 2, 3])).save(&camera)?;
    let satellite = dir.path().join("satellite.png");
    image::RgbImage::from_pixel(64, 64, image::Rgb([1, 2, 3])).save(&satellite)?;
    let out = tempfile::tempdir()?;
    let calib = out.path().join("calib.json");
    let three = dir.path().join("three.json");
    std::fs::write(
        &three,
        points_json(
            &[
                ([1.0, 1.0], [1.0, 1.0]),
                ([20.0, 1.0], [20.0, 1.0]),
                ([1.0, 20.0], [1.0, 20.0]),
            ],
            0.1,
        ),
    )?;
    let garbage = dir.path().join("garbage.json");
    std::fs::write(&garbage, "{\"pairs\": 5}")?;
    let no_scale = dir.path().join("no_scale.json");
    std::fs::write(
        &no_scale,
        r#"{"pairs": [{"camera": [1, 1], "satellite": [1, 1]}]}"#,
    )?;
    let four_lat_lon = r#""pairs": [{"camera": [1, 1], "lat_lon": [47.6, -122.3]}, {"camera": [20, 1], "lat_lon": [47.6, -122.2999]}, {"camera": [1, 20], "lat_lon": [47.5999, -122.3]}, {"camera": [20, 20], "lat_lon": [47.5999, -122.2999]}]"#;
    let no_georeference = dir.path().join("no_georeference.json");
    std::fs::write(&no_georeference, format!("{{{four_lat_lon}}}"))?;
    let mixed = dir.path().join("mixed.json");
    std::fs::write(
        &mixed,
        r#"{"metres_per_pixel": 0.1, "pairs": [{"camera": [1, 1], "satellite": [1, 1]}, {"camera": [2, 1], "lat_lon": [47.6, -122.3]}]}"#,
    )?;
    let missing_world_file = dir.path().join("missing_world_file.json");
    std::fs::write(
        &missing_world_file,
        format!("{{\"world_file\": \"nowhere.pgw\", {four_lat_lon}}}"),
    )?;
    for (points, mention) in [
        (&three, "pairs"),
        (&garbage, "expected"),
        (&no_scale, "metres-per-pixel"),
        (&no_georeference, "satellite_bounds"),
        (&mixed, "one kind for all pairs"),
        (&missing_world_file, "nowhere.pgw"),
    ] {
        let r = calibrate_points(&satellite, &camera, points, &calib, &[])?;
        let stderr = text(&r.stderr);
        assert!(!r.status.success(), "{stderr}");
        let line = one_error_line(&stderr);
        assert!(line.contains(mention), "{mention}: {stderr}");
        assert_eq!(files_in(out.path()), Vec::<String>::new());
    }
    Ok(())
}

const BRNO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/brno_session0_left"
);
const YOLOX: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/models/yolox_nano.onnx"
);

/// A `lines.json` from the BrnoCompSpeed ground truth: its lane dividers, measurement lines and
/// surveyed distances.
fn brno_lines() -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    let gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(format!(
        "{BRNO}/gt_data.derived.json"
    ))?)?;
    let point = |v: &serde_json::Value| -> [f64; 2] {
        let w = v[2].as_f64().unwrap_or(1.0);
        [
            v[0].as_f64().unwrap_or(f64::NAN) / w,
            v[1].as_f64().unwrap_or(f64::NAN) / w,
        ]
    };
    let distances: Vec<serde_json::Value> = gt["distanceMeasurement"]
        .as_array()
        .ok_or("segments")?
        .iter()
        .map(|s| serde_json::json!({"p1": point(&s["p1"]), "p2": point(&s["p2"]), "metres": s["distance"]}))
        .collect();
    Ok(serde_json::json!({
        "image_size": [1920, 1080],
        "along_road": gt["laneDivLines"],
        "across_road": gt["measurementLines"],
        "distances": distances,
    }))
}

/// No satellite image: `calibrate --lines` on a real highway frame gives a calibration file and
/// a top view, and `run` uses them unchanged (detections located in metres on the top view).
#[test]
fn lane_line_calibration_without_a_satellite_runs_end_to_end() -> TestResult {
    let dir = tempfile::tempdir()?;
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames)?;
    // Three copies of the one real frame: a still video the tracker confirms parked cars in.
    for i in 0..3 {
        std::fs::copy(
            format!("{BRNO}/screen.png"),
            frames.join(format!("{i:03}.png")),
        )?;
    }
    let lines = dir.path().join("lines.json");
    std::fs::write(&lines, brno_lines()?.to_string())?;
    let calib = dir.path().join("calib.json");
    let top = dir.path().join("top.png");
    let r = traffic_net(&[
        "calibrate",
        "--image",
        &frames.join("000.png").to_string_lossy(),
        "--lines",
        &lines.to_string_lossy(),
        "--out",
        &calib.to_string_lossy(),
        "--top-view",
        &top.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        stderr
            .contains("lane-line calibration: 4 along-road and 5 across-road lines, 14 distances"),
        "{stderr}"
    );
    let cal = Calibration::load(&calib)?;
    let top_img = image::open(&top)?;
    assert_eq!([top_img.width(), top_img.height()], cal.satellite_size);
    let out = dir.path().join("out");
    let r = Command::new(BIN)
        .args(["run", "--video"])
        .arg(&frames)
        .args([
            "--fps",
            "25",
            "--no-video",
            "--model",
            YOLOX,
            "--calibration",
        ])
        .arg(&calib)
        .arg("--satellite")
        .arg(&top)
        .arg("--out")
        .arg(&out)
        .output()?;
    assert!(r.status.success(), "{}", text(&r.stderr));
    let tracks = std::fs::read_to_string(out.join("tracks.csv"))?;
    let header: Vec<&str> = tracks.lines().next().ok_or("header")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or(name.to_owned())
    };
    let (bx, by, gx, gy) = (
        col("bev_x_m")?,
        col("bev_y_m")?,
        col("ground_x_px")?,
        col("ground_y_px")?,
    );
    let extent = [
        f64::from(cal.satellite_size[0]) * cal.metres_per_pixel,
        f64::from(cal.satellite_size[1]) * cal.metres_per_pixel,
    ];
    let mut located = 0;
    for row in tracks.lines().skip(1) {
        let v: Vec<&str> = row.split(',').collect();
        let (x, y): (f64, f64) = (v[bx].parse()?, v[by].parse()?);
        // The run's metres are the calibration's: its ground point through the file.
        let g = cal.camera_to_metres(Point2::new(v[gx].parse()?, v[gy].parse()?))?;
        assert!(
            (g.x - x).abs() < 0.01 && (g.y - y).abs() < 0.01,
            "{row}: calibration gives {g:?}"
        );
        assert!(
            x >= 0.0 && y >= 0.0 && x <= extent[0] && y <= extent[1],
            "{row} outside {extent:?}"
        );
        located += 1;
    }
    assert!(located >= 10, "{located} located detections:\n{tracks}");
    Ok(())
}

/// Rough hint pairs (each click a few pixels off) start the automatic calibration of a
/// simulated view; the result is near the truth, and stdout reports how far the hints are from
/// it as an independent check.
#[test]
fn hint_points_start_the_automatic_calibration() -> TestResult {
    let sim = scene()?;
    let dir = tempfile::tempdir()?;
    let (camera, satellite) = scene_images(&sim, dir.path())?;
    let rough: Vec<Pair> = exact_pairs(&sim)?
        .iter()
        .enumerate()
        .map(|(i, (c, s))| {
            let off = if i % 2 == 0 { 3.0 } else { -3.0 };
            ([c[0] + off, c[1] - off], *s)
        })
        .collect();
    let hints = dir.path().join("hints.json");
    std::fs::write(&hints, points_json(&rough, sim.metres_per_pixel()))?;
    let calib = dir.path().join("calib.json");
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        &sim.metres_per_pixel().to_string(),
        "--hint-points",
        &hints.to_string_lossy(),
        "--out",
        &calib.to_string_lossy(),
    ])?;
    let stderr = text(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(stderr.contains("the hint pairs are at most"), "{stderr}");
    let cal = Calibration::load(&calib)?;
    let g = sim.camera_to_satellite();
    let iota = sim.metres_per_pixel();
    let mut errors = Vec::new();
    for i in 1..10 {
        for j in 0..4 {
            let p = Point2::new(48.0 * f64::from(i), 180.0 + 25.0 * f64::from(j));
            let truth = g.apply(p)?;
            let ours = cal.camera_to_metres(p)?;
            errors.push((truth.x * iota - ours.x).hypot(truth.y * iota - ours.y));
        }
    }
    errors.sort_by(f64::total_cmp);
    eprintln!(
        "hinted: median ground error {:.3} m; {stderr}",
        errors[errors.len() / 2]
    );
    assert!(
        errors[errors.len() / 2] < 0.1,
        "median ground error {} m",
        errors[errors.len() / 2]
    );
    // Three hint pairs cannot start anything: one clear error line.
    std::fs::write(&hints, points_json(&rough[..3], sim.metres_per_pixel()))?;
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--hint-points",
        &hints.to_string_lossy(),
        "--out",
        &calib.to_string_lossy(),
    ])?;
    assert!(!r.status.success());
    assert!(
        one_error_line(&text(&r.stderr)).contains("at least 4"),
        "{}",
        text(&r.stderr)
    );
    // A malformed ROI is named with its flag.
    let r = traffic_net(&[
        "calibrate",
        "--satellite",
        &satellite.to_string_lossy(),
        "--image",
        &camera.to_string_lossy(),
        "--metres-per-pixel",
        "0.1",
        "--camera-roi",
        "10,20,5",
        "--out",
        &calib.to_string_lossy(),
    ])?;
    assert!(!r.status.success());
    assert!(
        one_error_line(&text(&r.stderr)).contains("--camera-roi"),
        "{}",
        text(&r.stderr)
    );
    Ok(())
}
