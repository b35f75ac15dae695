//! `traffic-net calibrate`: a camera calibration against a satellite image, automatic (SG-IPM,
//! from video or one frame, optionally started from hints) or from hand-picked point pairs, or
//! without a satellite image from lane lines and known distances.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use image::RgbImage;
use serde::Deserialize;
use std::sync::Arc;

use traffic_calib::auto::{
    AutoCalibOptions, BackgroundOptions, CameraInput, FeatureMethod, ManualPair, PointMatch, Rect,
    XFeat, auto_calibrate_detailed, calibration_overlay,
};
use traffic_calib::{
    GeoReference, GpsTarget, LatLon, ManualCalibration, Point2, RoadLines, Scale, WorldUnits,
};
use traffic_net::video::{self, VideoOptions};

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net calibrate --satellite sat.png --video street.mp4 --metres-per-pixel 0.1 --out calib.json --overlay overlay.png\n  traffic-net calibrate --satellite sat.png --image frame.png --metres-per-pixel 0.1 --hint-points rough.json --out calib.json\n  traffic-net calibrate --satellite sat.png --image frame.png --points pairs.json --out calib.json\n  traffic-net calibrate --image frame.png --lines lines.json --out calib.json --top-view top.png\n\nLines file (JSON): {\"image_size\": [w, h], \"along_road\": [[a, b, c], ...], \"across_road\": [[a, b, c], ...], \"distances\": [{\"p1\": [x, y], \"p2\": [x, y], \"metres\": d}, ...]} (image lines a x + b y + c = 0 in pixels, at least 2 of each kind; 2 or more known ground distances along and across the road). The calibration maps onto a synthesised top view of the road, written with --top-view: pass it to `run --satellite`.\n\nPoints file (JSON): {\"metres_per_pixel\": 0.1, \"pairs\": [{\"camera\": [x, y], \"satellite\": [x, y]}, ...]} with at least 4 pairs of pixel coordinates, or with (lat, lon) positions and the satellite image's georeference: {\"satellite_bounds\": {\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}, \"pairs\": [{\"camera\": [x, y], \"lat_lon\": [lat, lon]}, ...]} (or \"world_file\": \"sat.pgw\", \"world_units\": \"degrees\" | \"web_mercator\" instead of the bounds)."
)]
pub struct CalibrateArgs {
    /// Satellite (top-down) image of the same place (not with --lines).
    #[arg(
        long,
        value_name = "IMAGE",
        required_unless_present = "lines",
        conflicts_with = "lines"
    )]
    satellite: Option<PathBuf>,
    /// Lane lines, lines across the road and known distances (JSON): calibrate without a
    /// satellite image, onto a synthesised top view (see below).
    #[arg(long, value_name = "LINES_JSON", conflicts_with_all = ["points", "hint_points", "video"])]
    lines: Option<PathBuf>,
    /// With --lines: where to write the synthesised top view (the calibration's "satellite
    /// image"; default: next to --out, as NAME.top.png).
    #[arg(long, value_name = "PNG", requires = "lines")]
    top_view: Option<PathBuf>,
    /// Rough hand-picked pairs (same format as --points, 4 or more) as the start of the
    /// automatic calibration: refined on image evidence, not taken as truth.
    #[arg(long, value_name = "POINTS_JSON", conflicts_with = "points")]
    hint_points: Option<PathBuf>,
    /// Hint: only this camera rectangle X0,Y0,X1,Y1 (pixels) is matched (e.g. the road, no sky).
    #[arg(long, value_name = "X0,Y0,X1,Y1")]
    camera_roi: Option<String>,
    /// Hint: only this satellite rectangle X0,Y0,X1,Y1 (pixels) is matched (what the camera sees).
    #[arg(long, value_name = "X0,Y0,X1,Y1", conflicts_with = "camera_at")]
    satellite_roi: Option<String>,
    /// Hint: where the camera stands on the satellite image, X,Y pixels: only the ground
    /// within --view-range of it is matched (with --facing, only the sector it faces).
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    camera_at: Option<String>,
    /// Hint: the camera's rough heading, degrees clockwise from the satellite image's up
    /// (north on a north-up image); needs --camera-at.
    #[arg(
        long,
        value_name = "DEG",
        requires = "camera_at",
        allow_hyphen_values = true
    )]
    facing: Option<f64>,
    /// How far the camera sees the ground for --camera-at, metres.
    #[arg(long, value_name = "M", default_value_t = 150.0)]
    view_range: f64,
    /// Local features of the automatic calibration: `auto` (SIFT first, XFeat's view
    /// synthesis when SIFT finds too little, stage 2 with the features that worked), `xfeat`
    /// (learned features throughout; survive season and weather) or `sift`. XFeat needs the
    /// model (--feature-model); `auto` without it is SIFT only, with a warning.
    #[arg(long, value_enum, default_value_t = FeaturesArg::Auto)]
    features: FeaturesArg,
    /// The XFeat ONNX model; default: $TRAFFIC_NET_XFEAT_MODEL, else ../shared/models/xfeat.onnx.
    #[arg(long, value_name = "ONNX")]
    feature_model: Option<PathBuf>,
    /// Video of the camera (a background is extracted from its first frames).
    #[arg(long, value_name = "VIDEO", conflicts_with = "image")]
    video: Option<String>,
    /// One frame of the camera.
    #[arg(long, value_name = "IMAGE")]
    image: Option<PathBuf>,
    /// Hand-picked camera ↔ satellite pixel pairs (JSON); without it the calibration is automatic.
    #[arg(long, value_name = "POINTS_JSON")]
    points: Option<PathBuf>,
    /// Metres per satellite pixel (overrides the points file's).
    #[arg(long, value_name = "M")]
    metres_per_pixel: Option<f64>,
    /// Known radial distortion k1 of the camera (centred, radius normalised by the image
    /// diagonal; see the calibration file's `distortion`); default none.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    k1: f64,
    /// Known radial distortion k2.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    k2: f64,
    /// Frames of the video used for the background.
    #[arg(long, default_value_t = 70, value_name = "N")]
    background_frames: u64,
    /// How the background is made from the video's frames: `median` (per-pixel temporal median;
    /// passing road users vanish) or `average` (the paper's running average, α = 0.01).
    #[arg(long, value_enum, default_value_t = BackgroundArg::Median)]
    background: BackgroundArg,
    /// Where to write the calibration.
    #[arg(long, value_name = "CALIB_JSON")]
    out: PathBuf,
    /// Also write the overlay image (camera view warped onto the satellite image).
    #[arg(long, value_name = "PNG")]
    overlay: Option<PathBuf>,
    /// Seed of RANSAC.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// One hand-picked pair: a camera pixel and either its satellite pixel or its (lat, lon).
#[derive(Debug, Deserialize)]
struct PointPair {
    camera: [f64; 2],
    #[serde(default)]
    satellite: Option<[f64; 2]>,
    #[serde(default)]
    lat_lon: Option<[f64; 2]>,
}

/// A north-up satellite image's outer corners, `[lat, lon]` degrees.
#[derive(Debug, Deserialize)]
struct Bounds {
    top_left: [f64; 2],
    bottom_right: [f64; 2],
}

/// `--features`: the local features of the automatic calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum FeaturesArg {
    Auto,
    Xfeat,
    Sift,
}

/// Where the XFeat model is looked for without --feature-model.
const XFEAT_ENV: &str = "TRAFFIC_NET_XFEAT_MODEL";
const XFEAT_DEFAULT: &str = "../shared/models/xfeat.onnx";

/// `N` finite comma-separated numbers of `flag`; `expected` says which ("two numbers X,Y").
fn parse_numbers<const N: usize>(flag: &str, text: &str, expected: &str) -> Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{flag} {text:?}: expected {expected}"))?;
    let numbers: [f64; N] = v
        .as_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("{flag} {text:?}: expected {expected}, got {}", v.len()))?;
    if numbers.iter().any(|c| !c.is_finite()) {
        bail!("{flag} {text:?}: expected {expected}, all finite");
    }
    Ok(numbers)
}

/// `X0,Y0,X1,Y1` as a rectangle.
fn parse_rect(flag: &str, text: &str) -> Result<Rect> {
    let [x0, y0, x1, y1] = parse_numbers(flag, text, "four numbers X0,Y0,X1,Y1")?;
    if !(x1 > x0 && y1 > y0) {
        bail!("{flag} {text:?}: the rectangle is empty (need X1 > X0 and Y1 > Y0)");
    }
    Ok(Rect::new(x0, y0, x1, y1))
}

/// `--camera-at X,Y [--facing DEG] [--view-range M]` as the satellite rectangle to match.
fn ground_ahead(
    args: &CalibrateArgs,
    at: &str,
    iota: f64,
    satellite_size: [u32; 2],
) -> Result<Rect> {
    let [x, y] = parse_numbers("--camera-at", at, "two numbers X,Y (satellite pixels)")?;
    if !(args.view_range.is_finite() && args.view_range > 0.0) {
        bail!(
            "--view-range {}: give a distance > 0 metres",
            args.view_range
        );
    }
    if let Some(f) = args.facing
        && !f.is_finite()
    {
        bail!(
            "--facing {f}: give the heading in degrees clockwise from the image's up (e.g. 0 = up, 90 = right)"
        );
    }
    let range_px = args.view_range / iota;
    Rect::ground_ahead(Point2::new(x, y), args.facing, range_px, satellite_size).ok_or_else(|| {
        anyhow::anyhow!(
            "--camera-at {x},{y}{}: no ground within {} m of it lies on the {}×{} satellite image (are the coordinates satellite pixels, and the heading clockwise from the image's up?)",
            args.facing.map(|f| format!(" --facing {f}")).unwrap_or_default(),
            args.view_range,
            satellite_size[0],
            satellite_size[1]
        )
    })
}

/// The features the automatic calibration uses, with the model loaded.
fn feature_method(args: &CalibrateArgs) -> Result<FeatureMethod> {
    if args.features == FeaturesArg::Sift {
        return Ok(FeatureMethod::Sift);
    }
    let explicit = args
        .feature_model
        .clone()
        .or_else(|| std::env::var_os(XFEAT_ENV).map(PathBuf::from));
    let path = explicit
        .clone()
        .unwrap_or_else(|| PathBuf::from(XFEAT_DEFAULT));
    let xfeat = match XFeat::load(&path, None) {
        Ok(x) => Arc::new(x),
        // The default choice without a model anywhere it was looked for: SIFT alone, said once.
        Err(e) if args.features == FeaturesArg::Auto && explicit.is_none() => {
            eprintln!(
                "warning: {e}; calibrating with SIFT only (give --feature-model PATH or set {XFEAT_ENV} for XFeat)"
            );
            return Ok(FeatureMethod::Sift);
        }
        Err(e) => {
            return Err(e).context(format!(
                "loading the XFeat model (give --feature-model PATH, set {XFEAT_ENV}, or use --features sift)"
            ));
        }
    };
    Ok(match args.features {
        FeaturesArg::Xfeat => FeatureMethod::XFeat(xfeat),
        _ => FeatureMethod::Auto(xfeat),
    })
}

/// `--background`: how the camera background is extracted from a video.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BackgroundArg {
    Median,
    Average,
}

#[derive(Debug, Deserialize)]
struct PointsFile {
    #[serde(default)]
    metres_per_pixel: Option<f64>,
    /// Georeference for `lat_lon` pairs: the satellite image's corners ...
    #[serde(default)]
    satellite_bounds: Option<Bounds>,
    /// ... or its world file (path relative to the points file) and that file's units.
    #[serde(default)]
    world_file: Option<PathBuf>,
    #[serde(default)]
    world_units: Option<WorldUnits>,
    pairs: Vec<PointPair>,
}

const POINTS_FORMAT: &str = "expected {\"metres_per_pixel\": M, \"pairs\": [{\"camera\": [x, y], \"satellite\": [x, y]}, ...]} or {\"satellite_bounds\": {\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}, \"pairs\": [{\"camera\": [x, y], \"lat_lon\": [lat, lon]}, ...]}";

/// The pairs of a points file, one kind for all of them.
enum Targets {
    SatellitePx(Vec<Point2<f64>>),
    LatLon(Vec<LatLon>),
}

impl PointsFile {
    fn targets(&self, path: &Path) -> Result<Targets> {
        let satellite: Vec<_> = self.pairs.iter().filter_map(|p| p.satellite).collect();
        let lat_lon: Vec<_> = self.pairs.iter().filter_map(|p| p.lat_lon).collect();
        if satellite.len() == self.pairs.len() && lat_lon.is_empty() {
            return Ok(Targets::SatellitePx(
                satellite.iter().map(|s| Point2::new(s[0], s[1])).collect(),
            ));
        }
        if lat_lon.len() == self.pairs.len() && satellite.is_empty() {
            return Ok(Targets::LatLon(
                lat_lon.iter().map(|p| LatLon::new(p[0], p[1])).collect(),
            ));
        }
        bail!(
            "points file {}: every pair needs either \"satellite\" or \"lat_lon\" (one kind for all pairs); {} of {} have \"satellite\", {} have \"lat_lon\"",
            path.display(),
            satellite.len(),
            self.pairs.len(),
            lat_lon.len()
        )
    }

    /// Refuses camera points outside the camera image and satellite-pixel points outside the
    /// satellite image (a point at x = 5278 in a 640-wide view is a typo or another image's
    /// coordinates, and would be fitted without a word). One pixel of slack for clicks on the
    /// border.
    fn check_inside(
        &self,
        path: &Path,
        camera_size: [u32; 2],
        satellite_size: [u32; 2],
    ) -> Result<()> {
        let inside = |p: [f64; 2], size: [u32; 2]| {
            p[0] >= -1.0
                && p[1] >= -1.0
                && p[0] <= f64::from(size[0]) + 1.0
                && p[1] <= f64::from(size[1]) + 1.0
        };
        for (i, pair) in self.pairs.iter().enumerate() {
            if !inside(pair.camera, camera_size) {
                bail!(
                    "points file {}: pair {} (from 1): camera point [{}, {}] lies outside the {}×{} camera image; camera points are pixels of the camera view (x right, y down from its top-left corner)",
                    path.display(),
                    i + 1,
                    pair.camera[0],
                    pair.camera[1],
                    camera_size[0],
                    camera_size[1]
                );
            }
            if let Some(sat) = pair.satellite
                && !inside(sat, satellite_size)
            {
                bail!(
                    "points file {}: pair {} (from 1): satellite point [{}, {}] lies outside the {}×{} satellite image",
                    path.display(),
                    i + 1,
                    sat[0],
                    sat[1],
                    satellite_size[0],
                    satellite_size[1]
                );
            }
        }
        Ok(())
    }

    /// The satellite image's georeference, needed for `lat_lon` pairs.
    fn georeference(&self, path: &Path, size: [u32; 2]) -> Result<GeoReference> {
        match (&self.satellite_bounds, &self.world_file) {
            (Some(b), None) => GeoReference::from_corners(
                size,
                LatLon::new(b.top_left[0], b.top_left[1]),
                LatLon::new(b.bottom_right[0], b.bottom_right[1]),
            )
            .with_context(|| format!("points file {}: satellite_bounds", path.display())),
            (None, Some(world)) => {
                let world = path.parent().unwrap_or(Path::new(".")).join(world);
                let text = std::fs::read_to_string(&world)
                    .with_context(|| format!("world file {}", world.display()))?;
                GeoReference::from_world_file(
                    &text,
                    self.world_units.unwrap_or(WorldUnits::Degrees),
                    size,
                )
                .with_context(|| format!("world file {}", world.display()))
            }
            (Some(_), Some(_)) => bail!(
                "points file {}: give the satellite image's georeference once, as \"satellite_bounds\" or as \"world_file\"",
                path.display()
            ),
            (None, None) => bail!(
                "points file {}: \"lat_lon\" pairs need the satellite image's georeference: add \"satellite_bounds\": {{\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}} or \"world_file\": \"sat.pgw\"",
                path.display()
            ),
        }
    }
}

fn camera_frames(args: &CalibrateArgs) -> Result<Vec<RgbImage>> {
    if let Some(v) = &args.video {
        let options = VideoOptions {
            max_frames: Some(args.background_frames.max(1)),
            ..Default::default()
        };
        let mut src = video::open(v, &options)?;
        let mut frames = Vec::new();
        while let Some(f) = src.next_frame()? {
            frames.push((*f.image).clone());
        }
        return Ok(frames);
    }
    if let Some(p) = &args.image {
        return Ok(vec![super::open_image(p, "camera image")?]);
    }
    bail!("give the camera view with --video VIDEO or --image IMAGE")
}

/// `--hint-points`: a points file of satellite-pixel pairs as [`ManualPair`]s.
fn hint_pairs(
    path: &Path,
    camera_size: [u32; 2],
    satellite_size: [u32; 2],
) -> Result<Vec<ManualPair>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("hint points file {}", path.display()))?;
    let file: PointsFile = serde_json::from_str(&text)
        .with_context(|| format!("hint points file {}: {POINTS_FORMAT}", path.display()))?;
    file.check_inside(path, camera_size, satellite_size)?;
    let Targets::SatellitePx(sat) = file.targets(path)? else {
        bail!(
            "hint points file {}: give satellite pixels (\"satellite\": [x, y]) for the hints; (lat, lon) hints are not supported",
            path.display()
        );
    };
    if sat.len() < 4 {
        bail!(
            "hint points file {}: {} pair(s); give at least 4 rough camera ↔ satellite pairs",
            path.display(),
            sat.len()
        );
    }
    Ok(file
        .pairs
        .iter()
        .zip(sat)
        .map(|(p, satellite)| ManualPair {
            camera: Point2::new(p.camera[0], p.camera[1]),
            satellite,
        })
        .collect())
}

/// `--lines`: the calibration from lane lines and distances, and its synthesised top view.
fn run_lines(args: &CalibrateArgs, lines_path: &Path) -> Result<()> {
    let lines = RoadLines::load(lines_path)?;
    let Some(image_path) = &args.image else {
        bail!("--lines needs the camera frame the lines were drawn on: give --image FRAME");
    };
    let frame = super::open_image(image_path, "camera image")?;
    if [frame.width(), frame.height()] != lines.image_size {
        bail!(
            "{} is {}×{} but {} says image_size {:?}: draw the lines on this frame, or fix image_size",
            image_path.display(),
            frame.width(),
            frame.height(),
            lines_path.display(),
            lines.image_size
        );
    }
    let calibration = lines
        .calibration()
        .with_context(|| format!("calibrating from {}", lines_path.display()))?;
    let top = top_view(&frame, &calibration)?;
    let top_path = args
        .top_view
        .clone()
        .unwrap_or_else(|| args.out.with_extension("top.png"));
    traffic_net::output::save_png(&top_path, &top)?;
    if let Err(e) = calibration.save(&args.out) {
        let _ = std::fs::remove_file(&top_path);
        return Err(e).with_context(|| format!("writing {}", args.out.display()));
    }
    let rect = lines.rectification()?;
    let segments: Vec<traffic_calib::DistanceSegment> = lines
        .distances
        .iter()
        .map(|d| traffic_calib::DistanceSegment {
            p1: d.p1,
            p2: d.p2,
            distance_m: d.metres,
        })
        .collect();
    let worst = rect
        .relative_errors(&segments)?
        .iter()
        .fold(0f64, |m, e| m.max(e.abs()));
    eprintln!(
        "lane-line calibration: {} along-road and {} across-road lines, {} distances (largest misfit {:.1}%); top view {}×{} at {:.3} m/px",
        lines.along_road.len(),
        lines.across_road.len(),
        lines.distances.len(),
        100.0 * worst,
        calibration.satellite_size[0],
        calibration.satellite_size[1],
        calibration.metres_per_pixel
    );
    eprintln!("wrote {}", top_path.display());
    println!("wrote {}", args.out.display());
    Ok(())
}

/// The camera frame warped onto the calibration's top view (unseen pixels black).
fn top_view(frame: &RgbImage, calibration: &traffic_calib::Calibration) -> Result<RgbImage> {
    use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp_into};
    let m = calibration.camera_to_satellite.matrix();
    let values: Vec<f32> = (0..3)
        .flat_map(|r| (0..3).map(move |c| (r, c)))
        .map(|(r, c)| (m[(r, c)] / m[(2, 2)]) as f32)
        .collect();
    let Some(projection) = <[f32; 9]>::try_from(values)
        .ok()
        .and_then(Projection::from_matrix)
    else {
        bail!("the lane-line homography is not invertible in single precision");
    };
    let [w, h] = calibration.satellite_size;
    let mut out = RgbImage::new(w, h);
    warp_into(
        frame,
        projection,
        Interpolation::Bilinear,
        Border::Constant(image::Rgb([0, 0, 0])),
        &mut out,
    );
    Ok(out)
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    if let Some(lines) = &args.lines {
        return run_lines(&args, lines);
    }
    let Some(satellite_path) = &args.satellite else {
        bail!("give the satellite image with --satellite IMAGE (or calibrate from --lines)");
    };
    let satellite = super::open_image(satellite_path, "satellite image")?;
    let frames = camera_frames(&args)?;
    let Some(first) = frames.first() else {
        bail!("the camera input has no frames");
    };
    let camera_size = [first.width(), first.height()];
    let sat_size = [satellite.width(), satellite.height()];
    if !(args.k1.is_finite() && args.k2.is_finite()) {
        bail!("--k1 {} / --k2 {}: give finite numbers", args.k1, args.k2);
    }
    let distortion =
        traffic_calib::RadialDistortion::centred(camera_size[0], camera_size[1], args.k1, args.k2);
    let (calibration, background, matches) = match &args.points {
        Some(points) => {
            let text = std::fs::read_to_string(points)
                .with_context(|| format!("points file {}", points.display()))?;
            let file: PointsFile = serde_json::from_str(&text)
                .with_context(|| format!("points file {}: {POINTS_FORMAT}", points.display()))?;
            file.check_inside(points, camera_size, sat_size)?;
            let cam: Vec<Point2<f64>> = file
                .pairs
                .iter()
                .map(|p| Point2::new(p.camera[0], p.camera[1]))
                .collect();
            let manual = ManualCalibration::new(camera_size).distortion(distortion);
            let (fit, iota) = match file.targets(points)? {
                Targets::SatellitePx(sat) => {
                    let Some(iota) = args.metres_per_pixel.or(file.metres_per_pixel) else {
                        bail!(
                            "no scale: give --metres-per-pixel or \"metres_per_pixel\" in {}",
                            points.display()
                        );
                    };
                    let fit = manual
                        .from_pixel_pairs(&cam, &sat, sat_size, Scale::MetresPerPixel(iota))
                        .with_context(|| format!("fitting the pairs of {}", points.display()))?;
                    (fit, iota)
                }
                Targets::LatLon(positions) => {
                    if args.metres_per_pixel.is_some() || file.metres_per_pixel.is_some() {
                        bail!(
                            "points file {}: with \"lat_lon\" pairs the satellite image's georeference sets the scale; leave out --metres-per-pixel and \"metres_per_pixel\"",
                            points.display()
                        );
                    }
                    let geo = file.georeference(points, sat_size)?;
                    let fit = manual
                        .from_lat_lon(&cam, &positions, GpsTarget::Satellite(geo))
                        .with_context(|| format!("fitting the pairs of {}", points.display()))?;
                    let iota = fit.calibration.metres_per_pixel;
                    (fit, iota)
                }
            };
            let worst = fit.residuals_px.iter().copied().fold(0.0, f64::max);
            eprintln!(
                "manual calibration from {} pairs: largest residual {:.2} satellite px ({:.2} m)",
                cam.len(),
                worst,
                worst * iota
            );
            // The given pairs, drawn on the overlay like inlier matches.
            let pairs = cam
                .iter()
                .zip(&fit.satellite_px)
                .zip(&fit.residuals_px)
                .map(|((&camera, &satellite), &error_px)| PointMatch {
                    camera,
                    camera_undistorted: fit.calibration.distortion.undistort(camera),
                    satellite,
                    error_px,
                    descriptor_distance: 0.0,
                    inlier: true,
                })
                .collect();
            (fit.calibration, first.clone(), pairs)
        }
        None => {
            let background = BackgroundOptions::builder().max_frames(frames.len().max(1));
            let background = match args.background {
                BackgroundArg::Median => background.temporal_median(),
                BackgroundArg::Average => background.running_average(0.01),
            };
            let mut b = AutoCalibOptions::builder()
                .seed(args.seed)
                .distortion(distortion)
                .features(feature_method(&args)?)
                .ipm_passes(8)
                .background(background.build()?);
            if let Some(path) = &args.hint_points {
                b = b.hint_pairs(hint_pairs(path, camera_size, sat_size)?);
            }
            if let Some(r) = &args.camera_roi {
                b = b.camera_roi(parse_rect("--camera-roi", r)?);
            }
            if let Some(r) = &args.satellite_roi {
                b = b.satellite_roi(parse_rect("--satellite-roi", r)?);
            }
            let Some(iota) = args.metres_per_pixel else {
                bail!(
                    "automatic calibration needs the satellite image's scale: give --metres-per-pixel"
                );
            };
            b = b.metres_per_pixel(iota);
            if let Some(at) = &args.camera_at {
                b = b.satellite_roi(ground_ahead(&args, at, iota, sat_size)?);
            }
            let options = b.build()?;
            let auto = auto_calibrate_detailed(CameraInput::Frames(&frames), &satellite, &options)
                .context("automatic calibration (SG-IPM)")?;
            let r = &auto.report;
            let iota = auto.calibration.metres_per_pixel;
            eprintln!(
                "SG-IPM: {} tentative matches, {} inliers ({:.0}%), spread {:.2}, median inlier error {:.2} px = {:.2} m on the ground",
                r.tentative_matches,
                r.final_inliers,
                r.inlier_ratio * 100.0,
                r.spread,
                r.median_error_px,
                r.median_error_px * iota
            );
            if r.manual_max_error_px.is_finite() {
                eprintln!(
                    "the hint pairs are at most {:.2} m from where the calibration puts them (an independent check: the fit does not use them)",
                    r.manual_max_error_px * iota
                );
            }
            eprintln!(
                "check the overlay (--overlay PNG) before trusting the metres: the inlier error says how well the matches agree, not that they are right"
            );
            (auto.calibration, auto.background, auto.matches)
        }
    };
    // Everything is computed before the first file is written, and each is written atomically;
    // if the calibration cannot be written the overlay is taken back.
    let overlay = args.overlay.as_ref().map(|path| {
        (
            path,
            calibration_overlay(&background, &satellite, &calibration, &matches),
        )
    });
    if let Some((path, image)) = &overlay {
        traffic_net::output::save_png(path, image)?;
    }
    if let Err(e) = calibration.save(&args.out) {
        if let Some((path, _)) = &overlay {
            let _ = std::fs::remove_file(path);
        }
        return Err(e).with_context(|| format!("writing {}", args.out.display()));
    }
    if let Some((path, _)) = &overlay {
        eprintln!("wrote {}", path.display());
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{PointsFile, Targets};
    use proptest::prelude::*;
    use std::path::Path;

    const POINTS: &str = r#"{"metres_per_pixel": 0.1, "pairs": [{"camera": [278, 300], "satellite": [50, 420]}, {"camera": [545, 300], "satellite": [105, 420]}, {"camera": [375, 170], "satellite": [105, 170]}, {"camera": [215, 170], "satellite": [50, 170]}]}"#;
    const LAT_LON: &str = r#"{"satellite_bounds": {"top_left": [45.5005856, -73.6005], "bottom_right": [45.4994144, -73.5995]}, "pairs": [{"camera": [278, 300], "lat_lon": [45.50009, -73.60033]}, {"camera": [545, 300], "lat_lon": [45.50009, -73.60015]}, {"camera": [375, 170], "lat_lon": [45.50039, -73.60015]}, {"camera": [215, 170], "lat_lon": [45.50039, -73.60033]}]}"#;

    /// The whole check a points file goes through before fitting.
    fn check(text: &str) {
        let path = Path::new("fuzz.json");
        let Ok(file) = serde_json::from_str::<PointsFile>(text) else {
            return;
        };
        if file.check_inside(path, [640, 352], [300, 500]).is_err() {
            return;
        }
        for p in &file.pairs {
            assert!(p.camera.iter().all(|v| v.is_finite()), "{text}");
        }
        match file.targets(path) {
            Ok(Targets::SatellitePx(sat)) => {
                assert!(sat.iter().all(|p| p.x.is_finite() && p.y.is_finite()))
            }
            Ok(Targets::LatLon(_)) => {
                if let Ok(geo) = file.georeference(path, [300, 500]) {
                    assert!(geo.affine.iter().all(|v| v.is_finite()), "{text}");
                }
            }
            Err(_) => {}
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// Any text, and either valid file with a byte range replaced: never a panic, and what
        /// passes the checks holds finite numbers.
        #[test]
        fn points_files_of_any_text(
            bytes in prop::collection::vec(any::<u8>(), 0..300),
            which in any::<bool>(),
            at in any::<usize>(),
            len in 0usize..8,
            with in prop::sample::select(vec!["1e308", "-1e308", "-1", "0", "NaN", "5278", "95", "201.5", "x", "", "]", "null"]),
        ) {
            check(&String::from_utf8_lossy(&bytes));
            let base = if which { POINTS } else { LAT_LON };
            let at = at % base.len();
            let end = (at + len).min(base.len());
            if base.is_char_boundary(at) && base.is_char_boundary(end) {
                let mut text = base.to_string();
                text.replace_range(at..end, with);
                check(&text);
            }
        }
    }

    #[test]
    fn the_valid_points_files_pass() -> anyhow::Result<()> {
        let path = Path::new("points.json");
        for text in [POINTS, LAT_LON] {
            let file: PointsFile = serde_json::from_str(text)?;
            file.check_inside(path, [640, 352], [300, 500])?;
            if let Targets::LatLon(_) = file.targets(path)? {
                file.georeference(path, [300, 500])?;
            }
        }
        Ok(())
    }
}
