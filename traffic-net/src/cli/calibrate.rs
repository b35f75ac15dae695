//! `traffic-net calibrate`: a camera calibration against a satellite image, automatic (SG-IPM,
//! from video or one frame) or from hand-picked point pairs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use image::RgbImage;
use serde::Deserialize;
use traffic_calib::auto::{
    AutoCalibOptions, BackgroundOptions, CameraInput, PointMatch, auto_calibrate_detailed,
    calibration_overlay,
};
use traffic_calib::{
    GeoReference, GpsTarget, LatLon, ManualCalibration, Point2, Scale, WorldUnits,
};
use traffic_net::video::{self, VideoOptions};

#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  traffic-net calibrate --satellite sat.png --video street.mp4 --metres-per-pixel 0.1 --out calib.json --overlay overlay.png\n  traffic-net calibrate --satellite sat.png --image frame.png --points pairs.json --out calib.json\n\nPoints file (JSON): {\"metres_per_pixel\": 0.1, \"pairs\": [{\"camera\": [x, y], \"satellite\": [x, y]}, ...]} with at least 4 pairs of pixel coordinates, or with (lat, lon) positions and the satellite image's georeference: {\"satellite_bounds\": {\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}, \"pairs\": [{\"camera\": [x, y], \"lat_lon\": [lat, lon]}, ...]} (or \"world_file\": \"sat.pgw\", \"world_units\": \"degrees\" | \"web_mercator\" instead of the bounds)."
)]
pub struct CalibrateArgs {
    /// Satellite (top-down) image of the same place.
    #[arg(long, value_name = "IMAGE")]
    satellite: PathBuf,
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
        let img = image::open(p)
            .with_context(|| format!("camera image {}", p.display()))?
            .to_rgb8();
        return Ok(vec![img]);
    }
    bail!("give the camera view with --video VIDEO or --image IMAGE")
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    let satellite = image::open(&args.satellite)
        .with_context(|| format!("satellite image {}", args.satellite.display()))?
        .to_rgb8();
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
                .background(background.build()?);
            if let Some(m) = args.metres_per_pixel {
                b = b.metres_per_pixel(m);
            } else {
                bail!(
                    "automatic calibration needs the satellite image's scale: give --metres-per-pixel"
                );
            }
            let options = b.build()?;
            let auto = auto_calibrate_detailed(CameraInput::Frames(&frames), &satellite, &options)
                .context("automatic calibration (SG-IPM)")?;
            let r = &auto.report;
            eprintln!(
                "SG-IPM: {} tentative matches, {} inliers ({:.0}%), spread {:.2}, median error {:.2} px",
                r.tentative_matches,
                r.final_inliers,
                r.inlier_ratio * 100.0,
                r.spread,
                r.median_error_px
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
