//! What the pipeline hands the server: the live state ([`Shared`]) that the sink writes frame
//! by frame and the HTTP handlers read. The pipeline thread never waits for a client: frames
//! for the video streams go into a one-frame slot that the encoder thread takes when it is
//! free, and messages go into a bounded broadcast ring that slow clients fall behind on.

use super::messages::{Envelope, Message, MessageMaker};
use crate::counting::{CountingPlan, ZoneOverlay};
use crate::pipeline::{
    FrameAnalysis, PipelineError, RenderJob, RunArtifacts, Sink, SinkOutput, Tails,
};
use bytes::Bytes;
use image::RgbImage;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use traffic_bev::counting::CountingConfig;
use traffic_calib::Calibration;
use traffic_heatmap::HeatMap;

/// Messages kept for clients of `/api/events` that fall behind; one that falls further loses
/// the oldest (counted as dropped for it). The ring is shared, so memory does not grow with the
/// number of clients.
pub(crate) const EVENT_RING: usize = 256;

/// Events kept for `/api/counts` (the page's event list on load).
const RECENT_EVENTS: usize = 50;

/// A track not seen for this long is forgotten by the per-class totals (it was counted once).
const FORGET_AFTER_S: f64 = 10.0;

/// JPEG quality of the streams: sharp enough for labels, ~10× smaller than the raw frame.
const JPEG_QUALITY: u8 = 80;

/// Locks `m`, going on with the data of a thread that panicked while holding it (the state is
/// plain counters and frames, still fit to be shown).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A JPEG of one stream, shared by every client of it.
#[derive(Clone)]
pub(crate) struct Jpeg {
    /// Encoded frames of this stream so far (1 = the first).
    pub(crate) seq: u64,
    /// The JPEG file (reference-counted: clients share it, nobody copies it).
    pub(crate) bytes: Bytes,
}

/// One video stream (`/stream.mjpg` or `/bev.mjpg`): its latest JPEG and who watches.
pub(crate) struct Stream {
    pub(crate) latest: tokio::sync::watch::Sender<Option<Jpeg>>,
    pub(crate) viewers: AtomicUsize,
    pub(crate) encoded: AtomicU64,
}

impl Stream {
    fn new() -> Self {
        Self {
            latest: tokio::sync::watch::channel(None).0,
            viewers: AtomicUsize::new(0),
            encoded: AtomicU64::new(0),
        }
    }

    fn watched(&self) -> bool {
        self.viewers.load(Ordering::Relaxed) > 0
    }

    fn publish(&self, jpeg: Vec<u8>) {
        let seq = self.encoded.fetch_add(1, Ordering::Relaxed) + 1;
        self.latest.send_replace(Some(Jpeg {
            seq,
            bytes: Bytes::from(jpeg),
        }));
    }
}

/// Frames sent to and dropped for one client of a stream.
#[derive(Default)]
pub(crate) struct ClientStats {
    pub(crate) sent: AtomicU64,
    pub(crate) dropped: AtomicU64,
}

/// The clients of the streams, for `/metrics`.
#[derive(Default)]
pub(crate) struct Clients {
    next_id: AtomicU64,
    pub(crate) live: Mutex<BTreeMap<u64, (&'static str, Arc<ClientStats>)>>,
    /// Frames dropped for clients that have left.
    pub(crate) dropped_closed: AtomicU64,
}

impl Clients {
    /// Registers a client of `stream`; it is removed when the guard drops.
    pub(crate) fn join(self: &Arc<Self>, stream: &'static str) -> ClientGuard {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed) + 1;
        let stats = Arc::new(ClientStats::default());
        lock(&self.live).insert(id, (stream, Arc::clone(&stats)));
        ClientGuard {
            clients: Arc::clone(self),
            id,
            stats,
        }
    }

    /// Frames dropped for all clients, those still connected and those gone.
    pub(crate) fn dropped_total(&self) -> u64 {
        let live: u64 = lock(&self.live)
            .values()
            .map(|(_, s)| s.dropped.load(Ordering::Relaxed))
            .sum();
        live + self.dropped_closed.load(Ordering::Relaxed)
    }
}

/// A connected client; leaving (the connection closes, the body is dropped) removes it.
pub(crate) struct ClientGuard {
    clients: Arc<Clients>,
    id: u64,
    pub(crate) stats: Arc<ClientStats>,
}

impl Drop for ClientGuard {
    fn drop(&mut self) {
        lock(&self.clients.live).remove(&self.id);
        self.clients.dropped_closed.fetch_add(
            self.stats.dropped.load(Ordering::Relaxed),
            Ordering::Relaxed,
        );
    }
}

/// What does not change during a run, for `/api/status` and the page.
pub struct LiveInfo {
    /// The video, without credentials.
    pub video: String,
    /// The detector's name.
    pub detector: String,
    /// Where the detector runs (`cpu`, `cuda`, `simulated`, ...).
    pub device: String,
    /// Camera image size.
    pub camera_size: [u32; 2],
    /// Frame rate of the video.
    pub fps: f64,
    /// The calibration (none: no metres, no map).
    pub calibration: Option<Calibration>,
    /// The satellite image of the calibration (the map's background).
    pub satellite: Option<RgbImage>,
    /// Counting lines and zones with the counter's settings (none: per-class totals).
    pub counting: Option<(CountingPlan, CountingConfig)>,
}

/// Whether the pipeline is still running.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RunState {
    Running,
    /// The source ended (a file) or the run was stopped; the last state stays on view.
    Ended,
}

/// Counted road users: per line, direction and class (with a plan), and per class.
#[derive(Default)]
pub(crate) struct Counts {
    pub(crate) lines: BTreeMap<(String, String, String), u64>,
    pub(crate) classes: BTreeMap<String, u64>,
    pub(crate) recent: VecDeque<Envelope>,
    /// Traffic events per (state, transition).
    pub(crate) events: BTreeMap<(String, String), u64>,
    pub(crate) crossings: u64,
}

/// The live state, shared by the sink (writer) and the server (readers).
pub(crate) struct Shared {
    pub(crate) video: String,
    pub(crate) detector: String,
    pub(crate) device: String,
    pub(crate) camera_size: [u32; 2],
    pub(crate) video_fps: f64,
    pub(crate) metres_per_pixel: Option<f64>,
    pub(crate) satellite_size: Option<[u32; 2]>,
    pub(crate) georeferenced: bool,
    pub(crate) counting_lines: bool,
    pub(crate) started: Instant,
    pub(crate) frames: AtomicU64,
    pub(crate) last_frame: AtomicU64,
    pub(crate) last_time_s: Mutex<f64>,
    pub(crate) fps: Mutex<FpsMeter>,
    pub(crate) detector_nanos: AtomicU64,
    pub(crate) reconnects: AtomicU64,
    pub(crate) state: Mutex<(RunState, Option<String>)>,
    pub(crate) camera: Stream,
    pub(crate) bev: Stream,
    pub(crate) events: tokio::sync::broadcast::Sender<Bytes>,
    pub(crate) clients: Arc<Clients>,
    pub(crate) counts: Mutex<Counts>,
    pub(crate) heat: Mutex<Option<HeatMap>>,
    /// The map background for the page: the satellite image (≤ 1280 px) with the lines and
    /// zones, as PNG; made on first request.
    pub(crate) map_png: std::sync::OnceLock<Option<Bytes>>,
    pub(crate) bev_background: Option<(RgbImage, f64)>,
    /// The satellite image at full size (or a grey canvas of its size), for the heat maps.
    pub(crate) satellite_full: Option<RgbImage>,
    pub(crate) zones: Option<ZoneOverlay>,
    /// The latest frame for the encoder (only while someone watches a video stream).
    pub(crate) slot: Mutex<Option<RenderJob>>,
    pub(crate) slot_ready: Condvar,
    pub(crate) closing: AtomicBool,
    pub(crate) encode_nanos: AtomicU64,
    /// When the encoder wants its next frame, in nanoseconds after `started`: the sink prepares
    /// none before (at 150 fps unpaced, four frames in five would be replaced unseen).
    pub(crate) encode_due: AtomicU64,
    /// Closed (set true) when the server shuts down: every stream ends.
    pub(crate) shutdown: tokio::sync::watch::Sender<bool>,
}

/// Frames per second over the last second or so of frames.
#[derive(Default)]
pub(crate) struct FpsMeter {
    window_start: Option<(Instant, u64)>,
    pub(crate) fps: f64,
}

impl FpsMeter {
    fn tick(&mut self, frames: u64) {
        let now = Instant::now();
        match self.window_start {
            Some((t0, f0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                self.fps = (frames - f0) as f64 / now.duration_since(t0).as_secs_f64();
                self.window_start = Some((now, frames));
            }
            Some(_) => {}
            None => self.window_start = Some((now, frames)),
        }
    }
}

impl Shared {
    pub(crate) fn new(info: &LiveInfo) -> Self {
        let zones = info
            .counting
            .as_ref()
            .map(|(plan, _)| ZoneOverlay::new(plan, info.calibration.as_ref()));
        let background = match (&info.satellite, &info.calibration) {
            (Some(s), _) => Some(s.clone()),
            (None, Some(c)) => Some(RgbImage::from_pixel(
                c.satellite_size[0].clamp(1, 4096),
                c.satellite_size[1].clamp(1, 4096),
                image::Rgb([90, 90, 90]),
            )),
            (None, None) => None,
        };
        let heat = info.calibration.as_ref().and_then(|c| {
            HeatMap::builder(c.satellite_size[0], c.satellite_size[1])
                .metres_per_pixel(c.metres_per_pixel)
                .build()
                .ok()
        });
        Self {
            video: info.video.clone(),
            detector: info.detector.clone(),
            device: info.device.clone(),
            camera_size: info.camera_size,
            video_fps: info.fps,
            metres_per_pixel: info.calibration.as_ref().map(|c| c.metres_per_pixel),
            satellite_size: info.calibration.as_ref().map(|c| c.satellite_size),
            georeferenced: info
                .counting
                .as_ref()
                .is_some_and(|(p, _)| p.georeference.is_some()),
            counting_lines: info.counting.is_some(),
            started: Instant::now(),
            frames: AtomicU64::new(0),
            last_frame: AtomicU64::new(0),
            last_time_s: Mutex::new(0.0),
            fps: Mutex::new(FpsMeter::default()),
            detector_nanos: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            state: Mutex::new((RunState::Running, None)),
            camera: Stream::new(),
            bev: Stream::new(),
            events: tokio::sync::broadcast::channel(EVENT_RING).0,
            clients: Arc::new(Clients::default()),
            counts: Mutex::new(Counts::default()),
            heat: Mutex::new(heat),
            map_png: std::sync::OnceLock::new(),
            bev_background: background
                .as_ref()
                .map(|b| crate::pipeline::bev_background(b, zones.as_ref())),
            satellite_full: background,
            zones,
            slot: Mutex::new(None),
            slot_ready: Condvar::new(),
            closing: AtomicBool::new(false),
            encode_nanos: AtomicU64::new(0),
            encode_due: AtomicU64::new(0),
            shutdown: tokio::sync::watch::channel(false).0,
        }
    }

    /// Sends `message` to the clients of `/api/events` (if any) as one server-sent event.
    fn broadcast(&self, message: &Envelope) {
        if self.events.receiver_count() == 0 {
            return;
        }
        match serde_json::to_string(message) {
            Ok(json) => {
                let text = format!("event: {}\ndata: {json}\n\n", message.kind());
                // No receiver left between the check and now: nothing to do.
                let _ = self.events.send(Bytes::from(text));
            }
            Err(e) => log::warn!("live view: message not serialised: {e}"),
        }
    }

    /// Whether the encoder is due for a frame (see [`encode_loop`]).
    fn encoder_wants_frame(&self) -> bool {
        self.started.elapsed().as_nanos() as u64 >= self.encode_due.load(Ordering::Relaxed)
    }

    /// Stops the encoder thread.
    pub(crate) fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
        self.slot_ready.notify_all();
        self.shutdown.send_replace(true);
    }
}

/// The encoder thread: draws and encodes the latest frame of each watched stream, at most at
/// the video's frame rate (a run faster than real time would otherwise spend a core on frames
/// nobody can see): after each frame it tells the sink when it wants the next
/// ([`Shared::encode_due`]). Frames that come while it works are replaced, never queued.
pub(crate) fn encode_loop(shared: &Shared) {
    lower_priority();
    let period = Duration::from_secs_f64(1.0 / shared.video_fps.clamp(1.0, 120.0));
    loop {
        let job = {
            let mut slot = lock(&shared.slot);
            loop {
                if shared.closing.load(Ordering::SeqCst) {
                    return;
                }
                if let Some(job) = slot.take() {
                    break job;
                }
                slot = shared
                    .slot_ready
                    .wait(slot)
                    .unwrap_or_else(|poisoned| poisoned.into_inner());
            }
        };
        let t0 = Instant::now();
        if shared.camera.watched() {
            let mut image = crate::pipeline::draw_camera(&job);
            if let Some(z) = &shared.zones {
                z.draw_camera(&mut image);
            }
            match encode_jpeg(&image) {
                Ok(jpeg) => shared.camera.publish(jpeg),
                Err(e) => log::warn!("live view: camera frame not encoded: {e}"),
            }
        }
        if shared.bev.watched()
            && let Some((background, scale)) = &shared.bev_background
        {
            let image = crate::pipeline::draw_bev(background, &job, *scale);
            match encode_jpeg(&image) {
                Ok(jpeg) => shared.bev.publish(jpeg),
                Err(e) => log::warn!("live view: BEV frame not encoded: {e}"),
            }
        }
        shared
            .encode_nanos
            .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        // The next frame is wanted one period after this one began: the sink does not even
        // prepare the frames before then.
        let due = (t0 + period).max(Instant::now());
        shared.encode_due.store(
            due.duration_since(shared.started).as_nanos() as u64,
            Ordering::Relaxed,
        );
    }
}

/// The stream pictures give way to the analytics when the cores are busy: the counts and
/// events are the product, the pictures a view of it (a busy machine then streams fewer frames
/// instead of analysing fewer). Nice 19, not 10: a thread at 10 still gets about a tenth of
/// a contended core (weight 110 against 1024), at 19 about 1.5 %; lower still (`SCHED_IDLE`)
/// starved the streams to 5 fps on a machine busy with other work.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: `setpriority` with who = 0 changes the nice value of the calling thread only (on
    // Linux a thread is its own scheduling entity); it touches no memory. Failing (no
    // permission) leaves the priority as it was, which is fine.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 19);
    }
}

/// Encodes a stream frame. 4:2:0 chroma (as cameras' own MJPEG): the text and edges are in
/// the full-resolution luma, and it takes 55-60 % of the time and 75-85 % of the bytes of
/// 4:4:4 at 1-3 dB less PSNR, mostly in the colour of one-pixel lines. `jpeg-encoder` (AVX2)
/// takes 2.4 ms for 640×360 and 8.4 ms for 1200×800, where `image`'s encoder (4:4:4 only)
/// took 8.5 and 30 ms.
pub(crate) fn encode_jpeg(image: &RgbImage) -> Result<Vec<u8>, jpeg_encoder::EncodingError> {
    let too_large = || {
        jpeg_encoder::EncodingError::Write(format!(
            "{}x{} px is larger than a JPEG can be (65535 px a side)",
            image.width(),
            image.height()
        ))
    };
    let width = u16::try_from(image.width()).map_err(|_| too_large())?;
    let height = u16::try_from(image.height()).map_err(|_| too_large())?;
    let mut out = Vec::with_capacity(64 * 1024);
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, JPEG_QUALITY);
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    encoder.encode(image.as_raw(), width, height, jpeg_encoder::ColorType::Rgb)?;
    Ok(out)
}

/// The live view's sink: keeps the shared state current, frame by frame.
pub(crate) struct LiveSink {
    shared: Arc<Shared>,
    tails: Tails,
    messages: MessageMaker,
    /// Track id → time last seen, for the per-class totals.
    seen: HashMap<u64, f64>,
}

impl LiveSink {
    pub(crate) fn new(shared: Arc<Shared>, info: LiveInfo) -> Result<Self, PipelineError> {
        let messages = MessageMaker::new(info.counting)?;
        Ok(Self {
            shared,
            tails: Tails::default(),
            messages,
            seen: HashMap::new(),
        })
    }

    /// Counts road users seen for the first time per class.
    fn count_classes(&mut self, a: &FrameAnalysis, counts: &mut Counts) {
        let now = a.frame.time_s;
        for t in &a.tracks {
            if self.seen.insert(t.id, now).is_none() {
                *counts.classes.entry(t.class.name().into()).or_default() += 1;
            }
        }
        self.seen.retain(|_, last| now - *last <= FORGET_AFTER_S);
    }
}

fn push_recent(counts: &mut Counts, message: Envelope) {
    if counts.recent.len() == RECENT_EVENTS {
        counts.recent.pop_front();
    }
    counts.recent.push_back(message);
}

impl Sink for LiveSink {
    fn frame(&mut self, a: &FrameAnalysis) -> Result<(), PipelineError> {
        let shared = Arc::clone(&self.shared);
        let frames = shared.frames.fetch_add(1, Ordering::Relaxed) + 1;
        shared.last_frame.store(a.frame.index, Ordering::Relaxed);
        *lock(&shared.last_time_s) = a.frame.time_s;
        lock(&shared.fps).tick(frames);

        self.tails.update(a);
        if (shared.camera.watched() || shared.bev.watched()) && shared.encoder_wants_frame() {
            let mpp = shared.metres_per_pixel.unwrap_or(1.0);
            *lock(&shared.slot) = Some(self.tails.render_job(a, mpp));
            shared.slot_ready.notify_one();
        }

        let news = self.messages.news(a);
        let crossings = news.crossings;
        let events: Vec<Envelope> = news
            .events
            .into_iter()
            .map(|e| Envelope::new(Message::Event(e)))
            .collect();
        {
            let mut counts = lock(&shared.counts);
            self.count_classes(a, &mut counts);
            for e in &a.events {
                let key = (
                    e.state.name().to_string(),
                    crate::pipeline::transition_name(e).into(),
                );
                *counts.events.entry(key).or_default() += 1;
            }
            for c in &crossings {
                *counts
                    .lines
                    .entry((c.line.clone(), c.direction.clone(), c.class.clone()))
                    .or_default() += 1;
                counts.crossings += 1;
            }
            for e in &events {
                push_recent(&mut counts, e.clone());
            }
            for c in &crossings {
                push_recent(&mut counts, Envelope::new(Message::Crossing(c.clone())));
            }
        }
        if let Some(heat) = lock(&shared.heat).as_mut() {
            // Samples outside the grid are counted as dropped by the heat map, not errors.
            let _ = heat.add_frame(&crate::pipeline::heat_samples(&a.states));
        }

        if shared.events.receiver_count() > 0 {
            shared.broadcast(&Envelope::new(Message::Frame(self.messages.frame(a))));
            for e in &events {
                shared.broadcast(e);
            }
            for c in crossings {
                shared.broadcast(&Envelope::new(Message::Crossing(c)));
            }
        }
        Ok(())
    }

    fn finish(&mut self, run: &RunArtifacts) -> Result<SinkOutput, PipelineError> {
        let reason = if run.summary.interrupted {
            "stopped".to_string()
        } else if let Some(lost) = &run.summary.stream_lost {
            format!("stream lost: {lost}")
        } else {
            "the video ended".to_string()
        };
        *lock(&self.shared.state) = (RunState::Ended, Some(reason));
        Ok(SinkOutput::default().summary_line(
            "live view",
            format!(
                "{} frames dropped for slow clients",
                self.shared.clients.dropped_total()
            ),
        ))
    }

    fn background_time(&self) -> Duration {
        Duration::from_nanos(self.shared.encode_nanos.load(Ordering::Relaxed))
    }
}
