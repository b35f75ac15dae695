//! The HTTP side: routes, the token check, limits, the streams and the JSON and text answers.
//! Nothing is served from disk: the page is compiled in and everything else is made from the
//! live state, so there is no path to traverse.

use super::hub::{Jpeg, RunState, Shared, Stream, lock};
use super::messages::SCHEMA_VERSION;
use super::{ServeError, Server, ServerOptions, check_token};
use axum::Router;
use axum::body::Body;
use axum::extract::{Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use bytes::Bytes;
use futures_util::StreamExt;
use std::convert::Infallible;
use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use subtle::ConstantTimeEq;
use tokio::sync::broadcast::error::RecvError;

/// Longest request target accepted (the longest real one is a heat-map path with a token).
const MAX_URI_BYTES: usize = 2048;

/// How long a shutdown waits for clients to take the end of their streams before it closes
/// their connections (a stalled client would otherwise hold it for ever).
pub(super) const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

const PAGE: &str = include_str!("page/index.html");
const SCRIPT: &str = include_str!("page/app.js");
const STYLE: &str = include_str!("page/style.css");

#[derive(Clone)]
struct App {
    shared: Arc<Shared>,
    token: Option<Arc<str>>,
}

pub(super) fn start(shared: Arc<Shared>, options: &ServerOptions) -> Result<Server, ServeError> {
    let addr = options.listen;
    if let Some(token) = &options.token {
        check_token(token)?;
    } else if !addr.ip().is_loopback() {
        return Err(ServeError::TokenRequired { addr });
    }
    let listener =
        std::net::TcpListener::bind(addr).map_err(|source| ServeError::Bind { addr, source })?;
    let local = listener
        .local_addr()
        .map_err(|source| ServeError::Bind { addr, source })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| ServeError::Bind { addr, source })?;
    // Two workers: the server moves bytes that are already made; the cores belong to the
    // pipeline.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("live-http")
        .enable_io()
        .enable_time()
        .build()
        .map_err(ServeError::Start)?;
    let app = App {
        shared: Arc::clone(&shared),
        token: options.token.as_deref().map(Arc::from),
    };
    let limits = super::conn::Limits {
        max_clients: options.max_clients,
        header_timeout: options.header_timeout,
        grace: SHUTDOWN_GRACE,
    };
    let router = routes(app);
    let listener = {
        let _guard = runtime.enter();
        tokio::net::TcpListener::from_std(listener)
            .map_err(|source| ServeError::Bind { addr, source })?
    };
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("live-http".into())
        .spawn(move || {
            runtime.block_on(super::conn::serve(listener, router, limits, rx));
            runtime.shutdown_timeout(Duration::from_millis(200));
        })
        .map_err(ServeError::Start)?;
    Ok(Server {
        addr: local,
        shutdown: Some(tx),
        shared,
        thread: Some(thread),
    })
}

fn routes(app: App) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/app.js", get(script))
        .route("/style.css", get(style))
        .route("/stream.mjpg", get(camera_stream))
        .route("/bev.mjpg", get(bev_stream))
        .route("/api/events", get(events))
        .route("/api/status", get(status))
        .route("/api/counts", get(counts))
        .route("/api/map.png", get(map_png))
        .route("/api/heatmap/{file}", get(heatmap))
        .route("/metrics", get(metrics))
        .fallback(|| async { plain(StatusCode::NOT_FOUND, "not found\n") })
        .layer(middleware::from_fn_with_state(app.clone(), guard))
        .with_state(app)
}

/// Every request: size limits and the token (the connection limit is the accept loop's,
/// [`super::conn`]).
async fn guard(State(app): State<App>, request: Request, next: Next) -> Response {
    if request.uri().to_string().len() > MAX_URI_BYTES {
        return plain(StatusCode::URI_TOO_LONG, "request target too long\n");
    }
    // Only GET is routed; a body is refused before anyone reads it.
    let has_body = request.headers().contains_key(header::TRANSFER_ENCODING)
        || request
            .headers()
            .get(header::CONTENT_LENGTH)
            .is_some_and(|v| v.as_bytes() != b"0");
    if has_body {
        return plain(
            StatusCode::PAYLOAD_TOO_LARGE,
            "this server takes no request bodies\n",
        );
    }
    if let Some(token) = &app.token
        && !authorised(&request, token)
    {
        let mut response = plain(
            StatusCode::UNAUTHORIZED,
            "a token is needed: `Authorization: Bearer TOKEN` or `?token=TOKEN`\n",
        );
        response
            .headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        return response;
    }
    next.run(request).await
}

/// Whether the request carries `token` in its `Authorization: Bearer` header or `token=` query.
fn authorised(request: &Request, token: &str) -> bool {
    let header = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    let query = request
        .uri()
        .query()
        .and_then(|q| q.split('&').find_map(|pair| pair.strip_prefix("token=")));
    [header, query]
        .into_iter()
        .flatten()
        .any(|given| same_token(given, token))
}

/// Compares in time independent of where the first difference is, so the answer's timing
/// does not tell an attacker how much of a guess was right (only the length can leak, and
/// the token is long).
fn same_token(given: &str, token: &str) -> bool {
    given.as_bytes().ct_eq(token.as_bytes()).into()
}

fn plain(status: StatusCode, text: &'static str) -> Response {
    (
        status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        text,
    )
        .into_response()
}

fn json(value: &serde_json::Value) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        value.to_string(),
    )
        .into_response()
}

/// The page's own files; the policy forbids anything from elsewhere.
fn embedded(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; connect-src 'self'",
            ),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        body,
    )
        .into_response()
}

async fn page() -> Response {
    embedded("text/html; charset=utf-8", PAGE)
}

async fn script() -> Response {
    embedded("text/javascript; charset=utf-8", SCRIPT)
}

async fn style() -> Response {
    embedded("text/css; charset=utf-8", STYLE)
}

/// Counts a stream's viewer while its response lives, so frames are encoded only then.
struct Viewer {
    shared: Arc<Shared>,
    which: fn(&Shared) -> &Stream,
}

impl Viewer {
    fn new(shared: Arc<Shared>, which: fn(&Shared) -> &Stream) -> Self {
        which(&shared).viewers.fetch_add(1, Ordering::Relaxed);
        Self { shared, which }
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        (self.which)(&self.shared)
            .viewers
            .fetch_sub(1, Ordering::Relaxed);
    }
}

async fn camera_stream(State(app): State<App>) -> Response {
    mjpeg(app.shared, |s| &s.camera, "camera")
}

async fn bev_stream(State(app): State<App>) -> Response {
    if app.shared.bev_background.is_none() {
        return plain(
            StatusCode::NOT_FOUND,
            "no BEV: the run has no calibration (give --calibration)\n",
        );
    }
    mjpeg(app.shared, |s| &s.bev, "bev")
}

/// `multipart/x-mixed-replace`: each part one JPEG, the latest one when the client is ready.
fn mjpeg(shared: Arc<Shared>, which: fn(&Shared) -> &Stream, name: &'static str) -> Response {
    let mut latest = which(&shared).latest.subscribe();
    // The frame already there goes out first.
    latest.mark_changed();
    let shutdown = shared.shutdown.subscribe();
    let client = shared.clients.join(name);
    let viewer = Viewer::new(Arc::clone(&shared), which);
    let state = (latest, shutdown, client, viewer, 0u64);
    let parts = futures_util::stream::unfold(
        state,
        |(mut latest, mut shutdown, client, viewer, last_seq)| async move {
            loop {
                if *shutdown.borrow() {
                    return None;
                }
                tokio::select! {
                    changed = latest.changed() => changed.ok()?,
                    _ = shutdown.changed() => return None,
                }
                let Some(Jpeg { seq, bytes }) = latest.borrow_and_update().clone() else {
                    continue;
                };
                if last_seq > 0 && seq > last_seq + 1 {
                    client
                        .stats
                        .dropped
                        .fetch_add(seq - last_seq - 1, Ordering::Relaxed);
                }
                client.stats.sent.fetch_add(1, Ordering::Relaxed);
                let head = format!(
                    "--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                    bytes.len()
                );
                let chunks = [Bytes::from(head), bytes, Bytes::from_static(b"\r\n")];
                return Some((chunks, (latest, shutdown, client, viewer, seq)));
            }
        },
    )
    .flat_map(|chunks| futures_util::stream::iter(chunks.map(Ok::<_, Infallible>)));
    (
        [
            (
                header::CONTENT_TYPE,
                "multipart/x-mixed-replace; boundary=frame",
            ),
            (header::CACHE_CONTROL, "no-store"),
        ],
        Body::from_stream(parts),
    )
        .into_response()
}

/// Server-sent events: every message of [`super::messages`] as `event: TYPE` / `data: JSON`.
async fn events(State(app): State<App>) -> Response {
    let shared = app.shared;
    let receiver = shared.events.subscribe();
    let shutdown = shared.shutdown.subscribe();
    let client = shared.clients.join("events");
    let messages = futures_util::stream::unfold(
        (receiver, shutdown, client),
        |(mut receiver, mut shutdown, client)| async move {
            loop {
                if *shutdown.borrow() {
                    return None;
                }
                let message = tokio::select! {
                    m = receiver.recv() => m,
                    _ = shutdown.changed() => return None,
                };
                match message {
                    Ok(bytes) => {
                        client.stats.sent.fetch_add(1, Ordering::Relaxed);
                        return Some((bytes, (receiver, shutdown, client)));
                    }
                    // Fell behind the ring: the oldest messages are gone for this client.
                    Err(RecvError::Lagged(n)) => {
                        client.stats.dropped.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(RecvError::Closed) => return None,
                }
            }
        },
    );
    let body = futures_util::stream::once(async { Bytes::from_static(b"retry: 2000\n\n") })
        .chain(messages)
        .map(Ok::<_, Infallible>);
    (
        [
            (header::CONTENT_TYPE, "text/event-stream"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        Body::from_stream(body),
    )
        .into_response()
}

async fn status(State(app): State<App>) -> Response {
    json(&status_value(&app.shared))
}

fn status_value(s: &Shared) -> serde_json::Value {
    let frames = s.frames.load(Ordering::Relaxed);
    let (state, ended) = lock(&s.state).clone();
    let viewers = |st: &Stream| st.viewers.load(Ordering::Relaxed);
    serde_json::json!({
        "version": SCHEMA_VERSION,
        "video": s.video,
        "detector": s.detector,
        "device": s.device,
        "state": match state { RunState::Running => "running", RunState::Ended => "ended" },
        "ended": ended,
        "frames": frames,
        "frame": s.last_frame.load(Ordering::Relaxed),
        "time_s": *lock(&s.last_time_s),
        "fps": (lock(&s.fps).fps * 10.0).round() / 10.0,
        "video_fps": s.video_fps,
        "uptime_s": s.started.elapsed().as_secs_f64().round(),
        "detector_ms_per_frame": if frames > 0 {
            s.detector_nanos.load(Ordering::Relaxed) as f64 / 1e6 / frames as f64
        } else { 0.0 },
        "reconnects": s.reconnects.load(Ordering::Relaxed),
        "dropped_frames": s.clients.dropped_total(),
        "clients": {
            "camera": viewers(&s.camera),
            "bev": viewers(&s.bev),
            "events": s.events.receiver_count(),
        },
        "camera_size": s.camera_size,
        "satellite_size": s.satellite_size,
        "metres_per_pixel": s.metres_per_pixel,
        "map_scale": s.bev_background.as_ref().map(|(_, scale)| scale),
        "georeferenced": s.georeferenced,
        "counting": if s.counting_lines { "lines" } else { "classes" },
    })
}

async fn counts(State(app): State<App>) -> Response {
    let s = &app.shared;
    let c = lock(&s.counts);
    let lines: Vec<serde_json::Value> = c
        .lines
        .iter()
        .map(|((line, direction, class), n)| {
            serde_json::json!({"line": line, "direction": direction, "class": class, "count": n})
        })
        .collect();
    json(&serde_json::json!({
        "version": SCHEMA_VERSION,
        "counting": if s.counting_lines { "lines" } else { "classes" },
        "time_s": *lock(&s.last_time_s),
        "lines": lines,
        "classes": c.classes,
        "recent_events": c.recent,
    }))
}

fn png(bytes: Bytes) -> Response {
    (
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        bytes,
    )
        .into_response()
}

/// The map's background: the satellite image as the BEV is drawn (lines and zones in it).
async fn map_png(State(app): State<App>) -> Response {
    let shared = Arc::clone(&app.shared);
    let made = tokio::task::spawn_blocking(move || {
        shared
            .map_png
            .get_or_init(|| {
                let (background, _) = shared.bev_background.as_ref()?;
                crate::output::encode_png(background).ok().map(Bytes::from)
            })
            .clone()
    })
    .await;
    match made {
        Ok(Some(bytes)) => png(bytes),
        _ => plain(
            StatusCode::NOT_FOUND,
            "no map: the run has no calibration (give --calibration)\n",
        ),
    }
}

/// `/api/heatmap/<layer>.png`: the layer so far on the satellite image.
async fn heatmap(State(app): State<App>, Path(file): Path<String>) -> Response {
    let Some(layer) = file.strip_suffix(".png").and_then(|name| {
        traffic_heatmap::Layer::ALL
            .into_iter()
            .find(|l| l.name() == name)
    }) else {
        return plain(
            StatusCode::NOT_FOUND,
            "no such layer; the layers are moving_vehicles, pedestrians, speeding, congestion, collision_risk (`/api/heatmap/<layer>.png`)\n",
        );
    };
    let shared = Arc::clone(&app.shared);
    let made = tokio::task::spawn_blocking(move || -> Option<Vec<u8>> {
        // A copy, so the pipeline waits for no rendering.
        let heat = lock(&shared.heat).clone()?;
        let satellite = shared.satellite_full.as_ref()?;
        let opts = traffic_heatmap::render::RenderOptions::default();
        let mut image =
            traffic_heatmap::render::overlay_on_satellite(&heat, layer, satellite, &opts).ok()?;
        let max = opts.resolved_max(&heat, layer);
        let _ = traffic_heatmap::render::draw_legend(
            &mut image,
            &opts,
            max,
            traffic_heatmap::render::Corner::TopRight,
        );
        crate::output::encode_png(&image).ok()
    })
    .await;
    match made {
        Ok(Some(bytes)) => png(Bytes::from(bytes)),
        _ => plain(
            StatusCode::NOT_FOUND,
            "no heat map: the run has no calibration (give --calibration)\n",
        ),
    }
}

/// Prometheus text format, version 0.0.4.
async fn metrics(State(app): State<App>) -> Response {
    let text = metrics_text(&app.shared);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response()
}

fn metrics_text(s: &Shared) -> String {
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, samples: &[(String, f64)]| {
        let _ = writeln!(out, "# HELP traffic_net_{name} {help}");
        let _ = writeln!(out, "# TYPE traffic_net_{name} {kind}");
        for (labels, value) in samples {
            let _ = writeln!(out, "traffic_net_{name}{labels} {value}");
        }
    };
    let one = |v: f64| vec![(String::new(), v)];
    metric(
        "frames_total",
        "counter",
        "Frames through the pipeline.",
        &one(s.frames.load(Ordering::Relaxed) as f64),
    );
    metric(
        "fps",
        "gauge",
        "Frames per second over the last second.",
        &one(lock(&s.fps).fps),
    );
    metric(
        "detector_seconds_total",
        "counter",
        "Time spent in the detector.",
        &one(s.detector_nanos.load(Ordering::Relaxed) as f64 / 1e9),
    );
    metric(
        "encode_seconds_total",
        "counter",
        "Time spent drawing and encoding the video streams.",
        &one(s.encode_nanos.load(Ordering::Relaxed) as f64 / 1e9),
    );
    metric(
        "reconnects_total",
        "counter",
        "Stream reconnects after the camera dropped.",
        &one(s.reconnects.load(Ordering::Relaxed) as f64),
    );
    let pending = u8::from(lock(&s.slot).is_some());
    metric(
        "queue_depth",
        "gauge",
        "Items waiting: the frame for the encoder (at most 1) and messages in the event ring.",
        &[
            ("{queue=\"encoder\"}".into(), f64::from(pending)),
            ("{queue=\"events\"}".into(), s.events.len() as f64),
        ],
    );
    metric(
        "jpeg_frames_total",
        "counter",
        "JPEG frames encoded per stream.",
        &[
            (
                "{stream=\"camera\"}".into(),
                s.camera.encoded.load(Ordering::Relaxed) as f64,
            ),
            (
                "{stream=\"bev\"}".into(),
                s.bev.encoded.load(Ordering::Relaxed) as f64,
            ),
        ],
    );
    let (events, crossings) = {
        let c = lock(&s.counts);
        let events: Vec<(String, f64)> = c
            .events
            .iter()
            .map(|((state, transition), n)| {
                (
                    format!("{{state=\"{state}\",transition=\"{transition}\"}}"),
                    *n as f64,
                )
            })
            .collect();
        (events, c.crossings)
    };
    metric(
        "events_total",
        "counter",
        "Traffic events by state and transition.",
        &events,
    );
    metric(
        "crossings_total",
        "counter",
        "Road users counted over the counting lines.",
        &one(crossings as f64),
    );
    let clients: Vec<(u64, &'static str, u64, u64)> = lock(&s.clients.live)
        .iter()
        .map(|(id, (stream, stats))| {
            (
                *id,
                *stream,
                stats.sent.load(Ordering::Relaxed),
                stats.dropped.load(Ordering::Relaxed),
            )
        })
        .collect();
    let per_client = |pick: fn(&(u64, &'static str, u64, u64)) -> u64| -> Vec<(String, f64)> {
        clients
            .iter()
            .map(|c| {
                (
                    format!("{{client=\"{}\",stream=\"{}\"}}", c.0, c.1),
                    pick(c) as f64,
                )
            })
            .collect()
    };
    metric(
        "clients",
        "gauge",
        "Connected clients per stream.",
        &["camera", "bev", "events"].map(|name| {
            (
                format!("{{stream=\"{name}\"}}"),
                clients.iter().filter(|c| c.1 == name).count() as f64,
            )
        }),
    );
    metric(
        "client_sent_frames_total",
        "counter",
        "Frames (or messages) sent to each connected client.",
        &per_client(|c| c.2),
    );
    metric(
        "client_dropped_frames_total",
        "counter",
        "Frames (or messages) skipped for each connected client because it read too slowly.",
        &per_client(|c| c.3),
    );
    metric(
        "dropped_frames_total",
        "counter",
        "Frames skipped for slow clients, those connected and those gone.",
        &one(s.clients.dropped_total() as f64),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::same_token;

    #[test]
    fn tokens_match_only_when_equal() {
        assert!(same_token("0123456789abcdef", "0123456789abcdef"));
        assert!(!same_token("0123456789abcdeX", "0123456789abcdef"));
        assert!(!same_token("0123456789abcde", "0123456789abcdef"));
        assert!(!same_token("", "0123456789abcdef"));
    }
}
