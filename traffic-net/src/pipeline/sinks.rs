//! The output folder of a run: record files streamed frame by frame, the two videos drawn on a
//! render thread, and at the end heat maps, time series, plots and the report.

use super::analytics::{Analytics, FrameAnalysis, transition_name};
use super::{PipelineError, RunSummary};
use crate::output::{
    self, AtomicFile, EventsWriter, MotWriter, OutputError, TrackRow, TracksCsvWriter,
};
use crate::render::{
    self, COLOUR_CONGESTED, COLOUR_MOVING, COLOUR_PARKED, COLOUR_PLAIN, COLOUR_RISK,
    COLOUR_SPEEDING,
};
use crate::report::Report;
use crate::video::{VideoError, VideoWriter};
use image::{Rgb, RgbImage};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;
use traffic_bev::{RoadUserState, StateFlags};
use traffic_calib::Calibration;
use traffic_heatmap::{CameraView, Interval, Layer, render::RenderOptions};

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

/// Frames averaged into the camera background of the calibration overlay.
const BACKGROUND_SAMPLES: u32 = 70;

/// A running mean of sampled frames: the camera background (moving road users fade out) that
/// the calibration overlay warps onto the satellite image.
struct BackgroundMean {
    sum: Vec<f32>,
    size: [u32; 2],
    samples: u32,
    stride: u64,
    seen: u64,
}

impl BackgroundMean {
    fn new(size: [u32; 2], fps: f64) -> Self {
        Self {
            sum: vec![0.0; size[0] as usize * size[1] as usize * 3],
            size,
            samples: 0,
            // Two samples a second spread the 70 frames over 35 s of video.
            stride: ((fps / 2.0).round() as u64).max(1),
            seen: 0,
        }
    }

    fn add(&mut self, image: &RgbImage) {
        let k = self.seen;
        self.seen += 1;
        if self.samples >= BACKGROUND_SAMPLES
            || !k.is_multiple_of(self.stride)
            || image.dimensions() != (self.size[0], self.size[1])
        {
            return;
        }
        for (s, &v) in self.sum.iter_mut().zip(image.as_raw()) {
            *s += f32::from(v);
        }
        self.samples += 1;
    }

    fn image(&self) -> Option<RgbImage> {
        if self.samples == 0 {
            return None;
        }
        let n = self.samples as f32;
        let raw = self.sum.iter().map(|&s| (s / n).round() as u8).collect();
        RgbImage::from_raw(self.size[0], self.size[1], raw)
    }
}

/// Extra content for the report, given by the caller.
pub(crate) struct ReportExtras {
    pub(crate) title: String,
    pub(crate) lines: Vec<(String, String)>,
    pub(crate) final_lines: Option<super::FinalLines>,
    pub(crate) calibration_overlay: Option<RgbImage>,
}

struct RenderItem {
    id: u64,
    label: String,
    colour: Rgb<u8>,
    bbox: [f64; 4],
    cuboid: Option<[[f64; 2]; 8]>,
    tail_camera: Vec<[f64; 2]>,
    footprint_satellite: Option<[[f64; 2]; 4]>,
    position_satellite: Option<[f64; 2]>,
    tail_satellite: Vec<[f64; 2]>,
}

struct RenderJob {
    image: Arc<RgbImage>,
    caption: String,
    items: Vec<RenderItem>,
}

struct Videos {
    annotated: VideoWriter,
    bev: Option<(VideoWriter, RgbImage)>,
}

type RenderResult = Result<Videos, VideoError>;

pub(crate) struct Sinks {
    dir: PathBuf,
    tracks: TracksCsvWriter,
    mot: MotWriter,
    events: EventsWriter,
    render_tx: Option<SyncSender<RenderJob>>,
    render_thread: Option<JoinHandle<RenderResult>>,
    render_nanos: Arc<AtomicU64>,
    satellite: Option<RgbImage>,
    last_image: Option<Arc<RgbImage>>,
    event_rows: Vec<Vec<String>>,
    metres_per_pixel: Option<f64>,
    satellite_given: bool,
    background: Option<BackgroundMean>,
}

/// Largest side of the BEV video; larger satellite images are drawn at this size.
const MAX_BEV_SIDE: u32 = 1280;

impl Sinks {
    pub(crate) fn create(
        dir: &Path,
        camera_size: [u32; 2],
        fps: f64,
        videos: bool,
        calibration: Option<&Calibration>,
        satellite: Option<&RgbImage>,
    ) -> Result<Self, PipelineError> {
        output::prepare_folder(dir)?;
        let satellite_given = satellite.is_some();
        let tracks = TracksCsvWriter::create(&dir.join(OutputFiles::TRACKS))?;
        let mot = MotWriter::create(&dir.join(OutputFiles::MOT))?;
        let events = EventsWriter::create(&dir.join(OutputFiles::EVENTS))?;
        // Without a satellite image the BEV is drawn on a neutral canvas of its size.
        let satellite: Option<RgbImage> = match (satellite, calibration) {
            (Some(s), _) => Some(s.clone()),
            (None, Some(c)) => Some(RgbImage::from_pixel(
                c.satellite_size[0].clamp(1, 4096),
                c.satellite_size[1].clamp(1, 4096),
                Rgb([90, 90, 90]),
            )),
            (None, None) => None,
        };
        let render_nanos = Arc::new(AtomicU64::new(0));
        let (render_tx, render_thread) = if videos {
            let annotated = VideoWriter::create(
                &dir.join(OutputFiles::ANNOTATED),
                camera_size[0],
                camera_size[1],
                fps,
            )?;
            let bev = match &satellite {
                Some(sat) => {
                    let scale = (f64::from(MAX_BEV_SIDE)
                        / f64::from(sat.width().max(sat.height())))
                    .min(1.0);
                    let background = if scale < 1.0 {
                        image::imageops::resize(
                            sat,
                            ((f64::from(sat.width()) * scale).round() as u32).max(1),
                            ((f64::from(sat.height()) * scale).round() as u32).max(1),
                            image::imageops::FilterType::Triangle,
                        )
                    } else {
                        sat.clone()
                    };
                    let writer = VideoWriter::create(
                        &dir.join(OutputFiles::BEV),
                        background.width(),
                        background.height(),
                        fps,
                    )?;
                    Some((writer, background))
                }
                None => None,
            };
            let sat_scale = satellite
                .as_ref()
                .zip(bev.as_ref())
                .map(|(s, (_, b))| f64::from(b.width()) / f64::from(s.width()))
                .unwrap_or(1.0);
            let (tx, rx) = sync_channel::<RenderJob>(4);
            let nanos = Arc::clone(&render_nanos);
            let mut videos = Videos { annotated, bev };
            let thread = std::thread::Builder::new()
                .name("render".into())
                .spawn(move || -> RenderResult {
                    for job in rx.iter() {
                        let t0 = Instant::now();
                        let camera = draw_camera(&job);
                        let bev = videos
                            .bev
                            .as_ref()
                            .map(|(_, bg)| draw_bev(bg, &job, sat_scale));
                        nanos.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                        videos.annotated.write(&camera)?;
                        if let (Some((w, _)), Some(frame)) = (videos.bev.as_mut(), bev) {
                            w.write(&frame)?;
                        }
                    }
                    Ok(videos)
                })
                .map_err(|e| PipelineError::Stage {
                    stage: "render thread",
                    reason: e.to_string(),
                })?;
            (Some(tx), Some(thread))
        } else {
            (None, None)
        };
        Ok(Self {
            dir: dir.into(),
            tracks,
            mot,
            events,
            render_tx,
            render_thread,
            render_nanos,
            satellite,
            last_image: None,
            event_rows: Vec::new(),
            metres_per_pixel: calibration.map(|c| c.metres_per_pixel),
            satellite_given: satellite_given && calibration.is_some(),
            background: (satellite_given && calibration.is_some())
                .then(|| BackgroundMean::new(camera_size, fps)),
        })
    }

    pub(crate) fn render_time(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.render_nanos.load(Ordering::Relaxed))
    }

    pub(crate) fn write_frame(
        &mut self,
        a: &FrameAnalysis,
        analytics: &Analytics,
    ) -> Result<(), PipelineError> {
        let states: HashMap<u64, &RoadUserState> = a.states.iter().map(|s| (s.id, s)).collect();
        let mut items = Vec::with_capacity(a.tracks.len());
        for t in &a.tracks {
            let s = states.get(&t.id).copied();
            let b = [t.bbox.x1, t.bbox.y1, t.bbox.x2, t.bbox.y2];
            self.tracks.write(&TrackRow {
                frame: a.frame.index,
                time_s: a.frame.time_s,
                id: t.id,
                class: t.class.name().to_string(),
                box_xyxy: b,
                ground_px: t.ground_point(),
                bev_m: s.map(|s| s.ground_point_m),
                speed_kmh: s.and_then(|s| s.speed).map(|v| v.kmh()),
                speed_sigma_kmh: s.and_then(|s| s.speed).map(|v| v.sigma_kmh()),
                heading_deg: s.and_then(|s| s.heading_deg),
                state: s.map(state_text).unwrap_or_default(),
                centre_m: s.and_then(|s| s.cuboid).map(|c| c.centre_m),
                road_border_m: s.and_then(|s| s.road_border_distance_m),
            })?;
            self.mot.write(a.frame.index, t.id, b)?;
            if self.render_tx.is_some() {
                let tails = analytics.tails.get(&t.id);
                let mut label = format!("{} {}", t.id, t.class.name());
                if let Some(v) = s.and_then(|s| s.speed) {
                    label.push_str(&format!(" {:.0}km/h", v.kmh()));
                }
                let mpp = self.metres_per_pixel.unwrap_or(1.0);
                items.push(RenderItem {
                    id: t.id,
                    label,
                    colour: s.map(|s| state_colour(&s.states)).unwrap_or(COLOUR_PLAIN),
                    bbox: b,
                    cuboid: s.and_then(|s| s.cuboid).map(|c| c.image_corners()),
                    tail_camera: tails
                        .map(|t| t.0.iter().copied().collect())
                        .unwrap_or_default(),
                    footprint_satellite: s
                        .and_then(|s| s.cuboid)
                        .map(|c| c.floor_m.map(|[x, y]| [x / mpp, y / mpp])),
                    position_satellite: s.map(|s| s.satellite_px),
                    tail_satellite: tails
                        .map(|t| t.1.iter().copied().collect())
                        .unwrap_or_default(),
                });
            }
        }
        for e in &a.events {
            let mut record = serde_json::json!({
                "frame": a.frame.index,
                "time_s": a.frame.time_s,
                "id": e.id,
                "class": e.class.name(),
                "state": e.state.name(),
                "transition": transition_name(e),
                "position_m": e.position_m,
                "speed_kmh": e.speed_mps * traffic_bev::MPS_TO_KMH,
            });
            if let Some(previous) = e.continues_id {
                record["continues_id"] = previous.into();
            }
            self.events.write(&record)?;
            self.event_rows.push(vec![
                a.frame.index.to_string(),
                format!("{:.2}", a.frame.time_s),
                e.id.to_string(),
                e.class.name().to_string(),
                e.state.name().to_string(),
                transition_name(e).to_string(),
                format!("{:.1}, {:.1}", e.position_m[0], e.position_m[1]),
                format!("{:.1}", e.speed_mps * traffic_bev::MPS_TO_KMH),
            ]);
        }
        self.last_image = Some(Arc::clone(&a.frame.image));
        if let Some(bg) = self.background.as_mut() {
            bg.add(&a.frame.image);
        }
        if let Some(tx) = &self.render_tx {
            let job = RenderJob {
                image: Arc::clone(&a.frame.image),
                caption: format!("frame {} t={:.2}s", a.frame.index, a.frame.time_s),
                items,
            };
            if tx.send(job).is_err() {
                // The render thread stopped: its error comes out in `finish`.
                self.render_tx = None;
            }
        }
        Ok(())
    }

    /// Closes every file into place and writes the end-of-run outputs; returns the paths.
    pub(crate) fn finish(
        mut self,
        analytics: &mut Analytics,
        summary: &RunSummary,
        detector_name: &str,
        extras: ReportExtras,
    ) -> Result<Vec<PathBuf>, PipelineError> {
        let mut written = Vec::new();
        self.render_tx = None;
        if let Some(thread) = self.render_thread.take() {
            let videos = thread.join().map_err(|_| PipelineError::Stage {
                stage: "render thread",
                reason: "panicked".into(),
            })??;
            if videos.annotated.finish()? {
                written.push(self.dir.join(OutputFiles::ANNOTATED));
            }
            if let Some((w, _)) = videos.bev
                && w.finish()?
            {
                written.push(self.dir.join(OutputFiles::BEV));
            }
        }
        written.push(self.tracks.commit()?);
        written.push(self.mot.commit()?);
        written.push(self.events.commit()?);

        let mut report = Report::new(&extras.title);
        report
            .summary("frames processed", summary.frames)
            .summary("frame rate (fps)", format!("{:.3}", summary.fps))
            .summary("detector", detector_name)
            .summary("detections", summary.detections)
            .summary("tracks (distinct ids)", summary.tracks)
            .summary("traffic events", summary.events)
            .summary(
                "processing speed",
                format!(
                    "{:.1} fps end to end, detector alone {:.1} fps",
                    summary.end_to_end_fps, summary.detector_fps
                ),
            );
        for (k, v) in analytics.traffic_summary() {
            report.summary(&k, v);
        }
        if summary.interrupted {
            report
                .note("the run was interrupted; the outputs cover the frames processed until then");
        }
        if let Some(e) = &summary.stream_lost {
            report.note(&format!(
                "the run ended early: {e}; the outputs cover the frames processed until then"
            ));
        }
        for (k, v) in &extras.lines {
            report.summary(k, v);
        }
        if let Some(lines) = extras.final_lines {
            for (k, v) in lines() {
                report.summary(&k, v);
            }
        }
        for n in &summary.notes {
            report.note(n);
        }

        // The calibration overlay: given by the caller (with its point pairs), or the camera
        // background of this run warped onto the satellite image.
        let overlay = match (
            &extras.calibration_overlay,
            &self.satellite,
            &analytics.calibration,
        ) {
            (Some(o), _, _) => Some(o.clone()),
            (None, Some(sat), Some(cal)) if self.satellite_given => self
                .background
                .as_ref()
                .and_then(BackgroundMean::image)
                .map(|bg| traffic_calib::auto::calibration_overlay(&bg, sat, cal, &[])),
            _ => None,
        };
        if let Some(overlay) = &overlay {
            let path = self.dir.join(OutputFiles::CALIBRATION_OVERLAY);
            output::save_png(&path, overlay)?;
            let png = figure_png(overlay)?;
            written.push(path);
            report.png(
                "Calibration: camera view warped onto the satellite image (points: the pairs it was fitted to)",
                png,
            );
        }

        // The road region the parked state and reference headings used.
        let seeds = analytics.bev().map_or(0, |b| b.road_seeds().len());
        if let Some(mask) = analytics.final_road() {
            let path = self.dir.join(OutputFiles::ROAD_MASK);
            output::save_png_gray(&path, &mask.to_image())?;
            written.push(path);
            if let Some(sat) = self.satellite.as_ref() {
                let shown = render::road_overlay(sat, mask);
                let png = figure_png(&shown)?;
                report.png(
                    &format!(
                        "Road region: seeded region growing on the satellite image from {seeds} trajectory points"
                    ),
                    png,
                );
            }
        }

        // Heat maps on the satellite image and in the camera view.
        if let (Some(heat), Some(sat), Some(cal)) = (
            analytics.heat.as_ref(),
            self.satellite.as_ref(),
            analytics.calibration.as_ref(),
        ) {
            let opts = RenderOptions::default();
            let camera_view = CameraView::new(
                &cal.camera_to_satellite,
                &cal.distortion,
                cal.camera_size,
                heat.geometry(),
            )
            .ok();
            for layer in Layer::ALL {
                if heat.stamps(layer) == 0 {
                    continue;
                }
                let heat_err = |e: traffic_heatmap::HeatMapError| PipelineError::Stage {
                    stage: "heat map",
                    reason: e.to_string(),
                };
                let mut bev =
                    traffic_heatmap::render::overlay_on_satellite(heat, layer, sat, &opts)
                        .map_err(heat_err)?;
                let max = opts.resolved_max(heat, layer);
                let _ = traffic_heatmap::render::draw_legend(
                    &mut bev,
                    &opts,
                    max,
                    traffic_heatmap::render::Corner::TopRight,
                );
                let path = self.dir.join(format!("heatmap_{}.png", layer.name()));
                output::save_png(&path, &bev)?;
                let png = figure_png(&bev)?;
                written.push(path);
                report.png(&format!("Heat map: {} (BEV)", layer.title()), png);
                if let (Some(view), Some(frame)) = (camera_view.as_ref(), self.last_image.as_ref())
                {
                    let cam = view.overlay(heat, layer, frame, &opts).map_err(heat_err)?;
                    let path = self
                        .dir
                        .join(format!("heatmap_camera_{}.png", layer.name()));
                    output::save_png(&path, &cam)?;
                    let png = figure_png(&cam)?;
                    written.push(path);
                    report.png(&format!("Heat map: {} (camera view)", layer.title()), png);
                }
            }
        }

        // Time series and plots.
        let ts = &analytics.timeseries;
        let ts_path = self.dir.join(OutputFiles::TIMESERIES);
        let mut f = AtomicFile::create(&ts_path)?;
        ts.write_csv(Interval::Second, f.writer())
            .map_err(|source| OutputError::Write {
                path: ts_path.clone(),
                source,
            })?;
        written.push(f.commit()?);
        let mut charts = vec![(
            "counts.svg",
            "Road users per second",
            ts.counts_chart(Interval::Second),
        )];
        if analytics.bev().is_some() {
            charts.push((
                "speed.svg",
                "Mean speed of moving vehicles",
                ts.speed_chart(Interval::Second),
            ));
            charts.push((
                "events.svg",
                "Traffic events",
                ts.events_chart(Interval::Second),
            ));
        }
        for (name, caption, chart) in charts {
            let svg = chart.to_svg();
            let path = self.dir.join(name);
            output::write_atomic(&path, svg.as_bytes())?;
            written.push(path);
            report.svg(caption, svg);
        }

        report.table_header(&[
            "frame",
            "time (s)",
            "id",
            "class",
            "state",
            "transition",
            "position (m)",
            "speed (km/h)",
        ]);
        for row in std::mem::take(&mut self.event_rows) {
            report.table_row(row);
        }
        let path = self.dir.join(OutputFiles::REPORT);
        output::write_atomic(&path, report.render().as_bytes())?;
        written.push(path);
        Ok(written)
    }
}

/// Longest side of an image embedded in the report; the PNG files keep full size.
const MAX_FIGURE_SIDE: u32 = 800;

/// PNG bytes of `image` for the report, scaled down to [`MAX_FIGURE_SIDE`] so the
/// self-contained HTML stays a few MB.
fn figure_png(image: &RgbImage) -> Result<Vec<u8>, OutputError> {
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

fn state_text(s: &RoadUserState) -> String {
    let f = &s.states;
    let mut parts: Vec<&str> = Vec::new();
    if f.parked {
        parts.push("parked");
    }
    if f.speeding {
        parts.push("speeding");
    }
    if f.collision_risk {
        parts.push("collision_risk");
    }
    if f.congested {
        parts.push("congested");
    }
    if parts.is_empty() {
        // Before the speed has settled the road user is neither moving nor stationary: unknown.
        match s.speed {
            Some(v) if v.mps >= 1.0 => parts.push("moving"),
            Some(_) => parts.push("stationary"),
            None => {}
        }
    }
    parts.join("+")
}

fn state_colour(f: &StateFlags) -> Rgb<u8> {
    if f.collision_risk {
        COLOUR_RISK
    } else if f.speeding {
        COLOUR_SPEEDING
    } else if f.congested {
        COLOUR_CONGESTED
    } else if f.parked {
        COLOUR_PARKED
    } else {
        COLOUR_MOVING
    }
}

fn draw_camera(job: &RenderJob) -> RgbImage {
    let mut img = (*job.image).clone();
    for it in &job.items {
        for pair in it.tail_camera.windows(2) {
            render::draw_line(&mut img, pair[0], pair[1], it.colour, 1);
        }
        match &it.cuboid {
            Some(c) => {
                let floor = [c[0], c[1], c[2], c[3]];
                let roof = [c[4], c[5], c[6], c[7]];
                render::draw_polygon(&mut img, &floor, it.colour, 2);
                render::draw_polygon(&mut img, &roof, it.colour, 1);
                for k in 0..4 {
                    render::draw_line(&mut img, floor[k], roof[k], it.colour, 1);
                }
                render::draw_box(&mut img, it.bbox, Rgb([255, 255, 255]), 1);
            }
            None => render::draw_box(&mut img, it.bbox, it.colour, 2),
        }
        render::draw_label(
            &mut img,
            it.bbox[0],
            it.bbox[1] - 10.0,
            &it.label,
            it.colour,
            1,
        );
    }
    render::draw_label(&mut img, 4.0, 4.0, &job.caption, Rgb([255, 255, 255]), 1);
    img
}

fn draw_bev(background: &RgbImage, job: &RenderJob, scale: f64) -> RgbImage {
    let mut img = background.clone();
    let s = |p: [f64; 2]| [p[0] * scale, p[1] * scale];
    for it in &job.items {
        for pair in it.tail_satellite.windows(2) {
            render::draw_line(&mut img, s(pair[0]), s(pair[1]), it.colour, 1);
        }
        if let Some(fp) = &it.footprint_satellite {
            let pts = fp.map(s);
            render::fill_polygon(&mut img, &pts, it.colour, 0.6);
            render::draw_polygon(&mut img, &pts, it.colour, 1);
            // Mark the front edge (front-left → front-right) so the heading reads at a glance.
            render::draw_line(&mut img, pts[0], pts[1], Rgb([255, 255, 255]), 2);
        } else if let Some(p) = it.position_satellite {
            let p = s(p);
            render::fill_polygon(
                &mut img,
                &[
                    [p[0] - 3.0, p[1] - 3.0],
                    [p[0] + 3.0, p[1] - 3.0],
                    [p[0] + 3.0, p[1] + 3.0],
                    [p[0] - 3.0, p[1] + 3.0],
                ],
                it.colour,
                1.0,
            );
        }
        if let Some(p) = it.position_satellite {
            let p = s(p);
            let _ = it.id;
            render::draw_label(&mut img, p[0] + 6.0, p[1] - 6.0, &it.label, it.colour, 1);
        }
    }
    render::draw_label(&mut img, 4.0, 4.0, &job.caption, Rgb([255, 255, 255]), 1);
    img
}
