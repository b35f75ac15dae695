//! The outputs of a run into one folder, each a [`Sink`]: record files streamed frame by frame
//! (tracks, MOT, events), the two videos drawn on a render thread, and at the end the
//! calibration overlay, the road mask, heat maps, time series with plots, and the report.

mod figures;
mod records;
mod report;
mod video;

pub(crate) use report::ReportSink;
#[cfg(feature = "serve")]
pub(crate) use video::{RenderJob, Tails, bev_background, draw_bev, draw_camera};

use super::{PipelineError, Sink};
use crate::output::{self, OutputError};
use image::{Rgb, RgbImage};
use std::path::Path;
use std::sync::Arc;
use traffic_bev::RoadUserState;
use traffic_calib::Calibration;

/// The names of the files a run writes into its output folder.
pub struct OutputFiles;

impl OutputFiles {
    /// Annotated camera video.
    pub const ANNOTATED: &'static str = "annotated.mp4";
    /// BEV digital-twin video.
    pub const BEV: &'static str = "bev.mp4";
    /// Per-frame tracks.
    pub const TRACKS: &'static str = "tracks.csv";
    /// MOTChallenge result file.
    pub const MOT: &'static str = "mot.txt";
    /// Traffic events, one JSON object per line.
    pub const EVENTS: &'static str = "events.jsonl";
    /// Counts and mean speed per second.
    pub const TIMESERIES: &'static str = "timeseries.csv";
    /// The HTML report.
    pub const REPORT: &'static str = "report.html";
    /// The road region on the satellite image (white = road), from seeded region growing.
    pub const ROAD_MASK: &'static str = "road_mask.png";
    /// The camera view warped onto the satellite image (how well the calibration fits).
    pub const CALIBRATION_OVERLAY: &'static str = "calibration_overlay.png";
}

/// What the sinks of one output folder are made from.
pub(crate) struct OutputFolder<'a> {
    pub(crate) dir: &'a Path,
    pub(crate) camera_size: [u32; 2],
    pub(crate) fps: f64,
    pub(crate) videos: bool,
    pub(crate) calibration: Option<&'a Calibration>,
    pub(crate) satellite: Option<&'a RgbImage>,
    /// A calibration overlay given by the caller (e.g. with the pairs it was fitted to).
    pub(crate) calibration_overlay: Option<RgbImage>,
    /// Counting lines and zones to draw on the videos.
    pub(crate) zones: Option<crate::counting::ZoneOverlay>,
}

impl OutputFolder<'_> {
    /// The file sinks, in the order they finish (the report's figures follow it): videos,
    /// records, calibration overlay, road mask, heat maps, time series. The report sink is made
    /// apart, so sinks added by the caller finish before it.
    /// The folder was created, proven writable and locked by the builder
    /// ([`output::FolderLock::acquire`]).
    pub(crate) fn sinks(self) -> Result<Vec<Box<dyn Sink>>, PipelineError> {
        // Without a satellite image the BEV is drawn on a neutral canvas of its size.
        let background: Option<Arc<RgbImage>> = match (self.satellite, self.calibration) {
            (Some(s), _) => Some(Arc::new(s.clone())),
            (None, Some(c)) => Some(Arc::new(RgbImage::from_pixel(
                c.satellite_size[0].clamp(1, 4096),
                c.satellite_size[1].clamp(1, 4096),
                Rgb([90, 90, 90]),
            ))),
            (None, None) => None,
        };
        let dir = self.dir;
        let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
        if self.videos {
            sinks.push(Box::new(video::VideoSink::create(
                dir,
                self.camera_size,
                self.fps,
                self.calibration.map(|c| c.metres_per_pixel),
                background.clone(),
                self.zones,
            )?));
        }
        sinks.push(Box::new(records::TracksSink::create(dir)?));
        sinks.push(Box::new(records::MotSink::create(dir)?));
        sinks.push(Box::new(records::EventsSink::create(dir)?));
        let satellite_given = self.satellite.is_some() && self.calibration.is_some();
        if self.calibration_overlay.is_some() || satellite_given {
            sinks.push(Box::new(figures::CalibrationOverlaySink::new(
                dir,
                self.calibration_overlay,
                background.clone().filter(|_| satellite_given),
                self.camera_size,
                self.fps,
            )));
        }
        sinks.push(Box::new(figures::RoadMaskSink::new(
            dir,
            background.clone(),
        )));
        if let Some(background) = background {
            sinks.push(Box::new(figures::HeatMapSink::new(dir, background)));
        }
        sinks.push(Box::new(figures::TimeSeriesSink::new(dir)));
        Ok(sinks)
    }
}

/// Longest side of an image embedded in the report; the PNG files keep full size.
const MAX_FIGURE_SIDE: u32 = 800;

/// PNG bytes of `image` for the report, scaled down to [`MAX_FIGURE_SIDE`] so the
/// self-contained HTML stays a few MB.
pub(crate) fn figure_png(image: &RgbImage) -> Result<Vec<u8>, OutputError> {
    let side = image.width().max(image.height());
    if side <= MAX_FIGURE_SIDE {
        return output::encode_png(image);
    }
    let scale = f64::from(MAX_FIGURE_SIDE) / f64::from(side);
    let small = image::imageops::resize(
        image,
        ((f64::from(image.width()) * scale).round() as u32).max(1),
        ((f64::from(image.height()) * scale).round() as u32).max(1),
        image::imageops::FilterType::Triangle,
    );
    output::encode_png(&small)
}

/// The states column of `tracks.csv`: `+`-joined states, or `moving` / `stationary`, or empty
/// until the speed has settled.
fn state_text(s: &RoadUserState) -> String {
    let f = &s.states;
    let mut parts: Vec<&str> = Vec::new();
    for (on, name) in [
        (f.parked, "parked"),
        (f.speeding, "speeding"),
        (f.collision_risk, "collision_risk"),
        (f.congested, "congested"),
    ] {
        if on {
            parts.push(name);
        }
    }
    if parts.is_empty() {
        // Before the speed has settled the road user is neither moving nor stationary: unknown.
        match s.speed {
            Some(v) if v.mps >= super::analytics::MOVING_SPEED_MPS => parts.push("moving"),
            Some(_) => parts.push("stationary"),
            None => {}
        }
    }
    parts.join("+")
}
