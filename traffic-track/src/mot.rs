//! MOTChallenge text files: detections (`det.txt`), ground truth (`gt.txt`) and tracker
//! results, one row per box: `frame,id,left,top,width,height,conf,x,y,z`.
//!
//! Frames are 1-based; detections carry id −1. Fields may be separated by commas or
//! whitespace; rows need at least the first seven fields (MOT16+ ground truth has 9, MOT15 10).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use traffic_detect::{BBox, Detection, RoadUserClass};

use crate::error::{Result, TrackError};
use crate::tracker::{Track, Tracker};

/// One row of a MOTChallenge file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotRow {
    /// Frame number, 1-based.
    pub frame: u32,
    /// Object / track id (−1 for detections).
    pub id: i64,
    /// The box (converted from `left, top, width, height`), pixels.
    pub bbox: BBox,
    /// Detection confidence, or the ground-truth "consider" flag, or 1 in results.
    pub confidence: f64,
    /// The remaining columns (world coordinates in MOT15, class and visibility in MOT16+ ground
    /// truth), −1 where absent.
    pub extra: [f64; 3],
}

/// The rows of one MOTChallenge file, sorted by frame (file order within a frame).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MotSequence {
    rows: Vec<MotRow>,
}

/// What kind of file is being read, for the id check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Detections,
    WithIds,
}

/// The largest box coordinate or size accepted, in pixels: far beyond any image, small enough
/// that `left + width` and the tracker's area products stay finite (1e308 would not).
const MAX_COORDINATE: f64 = 1.0e7;

const FIELDS: [&str; 10] = [
    "frame", "id", "left", "top", "width", "height", "conf", "x", "y", "z",
];

impl MotSequence {
    /// A sequence from rows (sorted by frame, stable).
    pub fn from_rows(mut rows: Vec<MotRow>) -> Self {
        rows.sort_by_key(|r| r.frame);
        Self { rows }
    }

    /// Reads a detection file (`det.txt`); ids are not checked.
    ///
    /// # Errors
    /// [`TrackError::Io`] if the file cannot be read, [`TrackError::Parse`] naming the file,
    /// line and field of the first malformed row.
    pub fn read_detections(path: impl AsRef<Path>) -> Result<Self> {
        read(path.as_ref(), Kind::Detections)
    }

    /// Reads a ground-truth file (`gt.txt`); every row needs a non-negative integer id.
    ///
    /// All rows are kept, as py-motmetrics does by default.
    ///
    /// # Errors
    /// As [`MotSequence::read_detections`], plus a parse error for a negative or fractional id.
    pub fn read_ground_truth(path: impl AsRef<Path>) -> Result<Self> {
        read(path.as_ref(), Kind::WithIds)
    }

    /// Reads a tracker result file; every row needs a non-negative integer id.
    ///
    /// # Errors
    /// As [`MotSequence::read_ground_truth`].
    pub fn read_results(path: impl AsRef<Path>) -> Result<Self> {
        read(path.as_ref(), Kind::WithIds)
    }

    /// Parses detection-file text; `origin` names the source in error messages.
    ///
    /// # Errors
    /// [`TrackError::Parse`] for the first malformed row.
    pub fn parse_detections(text: &str, origin: impl AsRef<Path>) -> Result<Self> {
        parse(text, origin.as_ref(), Kind::Detections)
    }

    /// Parses ground-truth or result text (ids required); `origin` names the source in errors.
    ///
    /// # Errors
    /// [`TrackError::Parse`] for the first malformed row.
    pub fn parse_with_ids(text: &str, origin: impl AsRef<Path>) -> Result<Self> {
        parse(text, origin.as_ref(), Kind::WithIds)
    }

    /// All rows, sorted by frame.
    pub fn rows(&self) -> &[MotRow] {
        &self.rows
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The highest frame number (0 when empty).
    pub fn last_frame(&self) -> u32 {
        self.rows.last().map_or(0, |r| r.frame)
    }

    /// The rows of `frame`.
    pub fn frame(&self, frame: u32) -> &[MotRow] {
        let start = self.rows.partition_point(|r| r.frame < frame);
        let end = self.rows.partition_point(|r| r.frame <= frame);
        &self.rows[start..end]
    }

    /// Every frame `1..=last_frame()` with its rows, including frames without any, the way
    /// the reference SORT walks a `det.txt`. Its length is the last frame number: to walk a
    /// file whose numbers may jump, use [`MotSequence::frame_numbers`].
    pub fn frames(&self) -> impl Iterator<Item = (u32, &[MotRow])> + '_ {
        (1..=self.last_frame()).map(move |f| (f, self.frame(f)))
    }

    /// Distinct frame numbers present, ascending.
    pub fn frame_numbers(&self) -> Vec<u32> {
        let mut v: Vec<u32> = self.rows.iter().map(|r| r.frame).collect();
        v.dedup();
        v
    }

    /// The `(frame, id)` pairs that occur more than once, with their count: a ground truth or
    /// result must name each object once per frame (a repeated id is scored as two objects,
    /// which moves IDF1 and MOTA silently). Detections (id −1) are not counted.
    pub fn repeated_ids(&self) -> Vec<(u32, i64, usize)> {
        let mut keys: Vec<(u32, i64)> = self
            .rows
            .iter()
            .filter(|r| r.id >= 0)
            .map(|r| (r.frame, r.id))
            .collect();
        keys.sort_unstable();
        let mut out = Vec::new();
        for group in keys.chunk_by(|a, b| a == b) {
            if group.len() > 1 {
                out.push((group[0].0, group[0].1, group.len()));
            }
        }
        out
    }

    /// Writes the rows as MOTChallenge text (boxes with 2 decimals, as the devkit and SORT do),
    /// atomically: to a temporary file beside `path`, then renamed over it.
    ///
    /// # Errors
    /// [`TrackError::Io`] naming the file.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let mut w = MotWriter::create(path)?;
        for r in &self.rows {
            w.write_row(r)?;
        }
        w.finish()
    }
}

impl MotRow {
    /// The detection of this row as a road user of `class` (MOTChallenge has no classes).
    pub fn to_detection(&self, class: RoadUserClass) -> Detection {
        Detection::new(self.bbox, self.confidence as f32, class)
    }

    /// The result row for a track at `frame` (confidence 1, extras −1, like SORT's output).
    pub fn from_track(frame: u32, track: &Track) -> Self {
        Self {
            frame,
            id: track.id as i64,
            bbox: track.bbox,
            confidence: 1.0,
            extra: [-1.0; 3],
        }
    }
}

/// Runs `tracker` over every frame `1..=last_frame` of a detection sequence and returns the
/// reported tracks as a result sequence (MOTChallenge detections have no class: all are taken
/// as `class`).
///
/// ```
/// use traffic_detect::RoadUserClass;
/// use traffic_track::{mot::{track_sequence, MotSequence}, Tracker};
/// let det = MotSequence::parse_detections(
///     "1,-1,10,20,30,60,0.9,-1,-1,-1\n2,-1,12,20,30,60,0.9,-1,-1,-1\n",
///     "inline det.txt",
/// )?;
/// let results = track_sequence(&mut Tracker::sort_compatible(), &det, RoadUserClass::Pedestrian);
/// assert_eq!(results.rows().len(), 2);
/// assert_eq!(results.rows()[1].id, 1);
/// # Ok::<(), traffic_track::TrackError>(())
/// ```
pub fn track_sequence(
    tracker: &mut Tracker,
    detections: &MotSequence,
    class: RoadUserClass,
) -> MotSequence {
    let never = std::sync::atomic::AtomicBool::new(false);
    track_sequence_until(tracker, detections, class, &never).unwrap_or_default()
}

/// [`track_sequence`] that gives up when `stop` is raised (e.g. by a Ctrl-C handler): `None`
/// then, after the frame it was working on.
pub fn track_sequence_until(
    tracker: &mut Tracker,
    detections: &MotSequence,
    class: RoadUserClass,
    stop: &std::sync::atomic::AtomicBool,
) -> Option<MotSequence> {
    let mut rows = Vec::new();
    let mut dets = Vec::new();
    let mut next_frame = 1u64;
    for frame in detections.frame_numbers() {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        // The frames without detections in between, in time independent of their number.
        tracker.skip_empty_frames(u64::from(frame).saturating_sub(next_frame));
        next_frame = u64::from(frame) + 1;
        dets.clear();
        dets.extend(
            detections
                .frame(frame)
                .iter()
                .map(|r| r.to_detection(class)),
        );
        for t in tracker.update(&dets) {
            rows.push(MotRow::from_track(frame, &t));
        }
    }
    Some(MotSequence { rows })
}

/// Streams MOTChallenge rows to a temporary file and renames it into place on
/// [`MotWriter::finish`]; dropped unfinished, it removes the temporary file.
#[derive(Debug)]
pub struct MotWriter {
    path: PathBuf,
    out: Option<BufWriter<tempfile::NamedTempFile>>,
}

impl MotWriter {
    /// Starts writing `path`, through a hidden temporary file beside it.
    ///
    /// # Errors
    /// [`TrackError::Io`] if the temporary file cannot be created.
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = temp_file_beside(&path).map_err(|source| TrackError::Io {
            action: "creating a temporary file for",
            path: path.clone(),
            source,
        })?;
        Ok(Self {
            path,
            out: Some(BufWriter::new(file)),
        })
    }

    /// Writes one row.
    ///
    /// # Errors
    /// [`TrackError::Io`] on a write failure.
    pub fn write_row(&mut self, r: &MotRow) -> Result<()> {
        let Some(out) = self.out.as_mut() else {
            return Ok(());
        };
        writeln!(
            out,
            "{},{},{:.2},{:.2},{:.2},{:.2},{},{},{},{}",
            r.frame,
            r.id,
            r.bbox.x1,
            r.bbox.y1,
            r.bbox.x2 - r.bbox.x1,
            r.bbox.y2 - r.bbox.y1,
            r.confidence,
            r.extra[0],
            r.extra[1],
            r.extra[2]
        )
        .map_err(|source| TrackError::Io {
            action: "writing",
            path: self.path.clone(),
            source,
        })
    }

    /// Writes the tracks reported for `frame`.
    ///
    /// # Errors
    /// [`TrackError::Io`] on a write failure.
    pub fn write_tracks(&mut self, frame: u32, tracks: &[Track]) -> Result<()> {
        for t in tracks {
            self.write_row(&MotRow::from_track(frame, t))?;
        }
        Ok(())
    }

    /// Flushes and renames the file into place.
    ///
    /// # Errors
    /// [`TrackError::Io`] if flushing or renaming fails.
    pub fn finish(mut self) -> Result<()> {
        let Some(out) = self.out.take() else {
            return Ok(());
        };
        let io = |action, source| TrackError::Io {
            action,
            path: self.path.clone(),
            source,
        };
        let file = out
            .into_inner()
            .map_err(|e| io("flushing", e.into_error()))?;
        file.as_file().sync_all().map_err(|e| io("flushing", e))?;
        file.persist(&self.path)
            .map_err(|e| io("renaming into place", e.error))?;
        Ok(())
    }
}

/// A temporary file beside `path` that becomes it when persisted (same folder, so the rename is
/// atomic; mode 0644 like any output; deleted if dropped) — the workspace's one way of writing
/// a file atomically, on the `tempfile` crate.
fn temp_file_beside(path: &Path) -> std::io::Result<tempfile::NamedTempFile> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".partial");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    builder.tempfile_in(dir)
}

fn read(path: &Path, kind: Kind) -> Result<MotSequence> {
    let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
        action: "reading",
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path, kind)
}

fn parse(text: &str, path: &Path, kind: Kind) -> Result<MotSequence> {
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let err = |field: &'static str, value: &str, problem: String| TrackError::Parse {
            path: path.to_path_buf(),
            line: line_no,
            field,
            value: value.to_string(),
            problem,
        };
        let fields: Vec<&str> = trimmed
            .split(|c: char| c == ',' || c.is_whitespace())
            .map(str::trim)
            .filter(|f| !f.is_empty())
            .collect();
        if fields.len() < 7 || fields.len() > 10 {
            return Err(err(
                "columns",
                trimmed,
                format!("has {} fields, need 7 to 10", fields.len()),
            ));
        }
        let mut values = [-1.0f64; 10];
        for (i, f) in fields.iter().enumerate() {
            let v: f64 = f
                .parse()
                .map_err(|_| err(FIELDS[i], f, "is not a number".to_string()))?;
            if !v.is_finite() {
                return Err(err(FIELDS[i], f, "is not finite".to_string()));
            }
            values[i] = v;
        }
        let frame = values[0];
        if frame < 1.0 || frame.fract() != 0.0 || frame > f64::from(u32::MAX) {
            return Err(err(
                "frame",
                fields[0],
                "must be a positive integer (frames are 1-based)".to_string(),
            ));
        }
        let id = values[1];
        if id.fract() != 0.0 || (kind == Kind::WithIds && id < 0.0) {
            return Err(err(
                "id",
                fields[1],
                "must be a non-negative integer track/object id".to_string(),
            ));
        }
        for i in 2..6 {
            if values[i].abs() > MAX_COORDINATE {
                return Err(err(
                    FIELDS[i],
                    fields[i],
                    format!("is beyond ±{MAX_COORDINATE:e} pixels, not a box in an image"),
                ));
            }
        }
        if values[4] < 0.0 {
            return Err(err("width", fields[4], "is negative".to_string()));
        }
        if values[5] < 0.0 {
            return Err(err("height", fields[5], "is negative".to_string()));
        }
        rows.push(MotRow {
            frame: frame as u32,
            id: id as i64,
            bbox: BBox::from_xywh(values[2], values[3], values[4], values[5]),
            confidence: values[6],
            extra: [values[7], values[8], values[9]],
        });
    }
    Ok(MotSequence::from_rows(rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jump_to_the_last_frame_number_costs_nothing() {
        // Frames 1 and u32::MAX: walking every frame in between took minutes.
        let det = MotSequence::parse_detections(
            "1,-1,10,10,20,20,0.9\n4294967295,-1,10,10,20,20,0.9\n",
            "jump.txt",
        )
        .unwrap();
        let start = std::time::Instant::now();
        let mut tracker = Tracker::sort_compatible();
        let out = track_sequence(&mut tracker, &det, RoadUserClass::Pedestrian);
        // A hang guard, not a timing: walking 4e9 frames takes many minutes.
        assert!(start.elapsed().as_secs() < 30, "{:?}", start.elapsed());
        assert_eq!(tracker.frame_count(), u64::from(u32::MAX));
        // SORT's early-frames rule reports the first box; the second starts a new track that
        // is not confirmed yet.
        assert_eq!(out.rows().len(), 1);
        assert_eq!(out.rows()[0].frame, 1);
    }

    #[test]
    fn skipping_empty_frames_equals_stepping_them() {
        let text = "1,-1,10,10,20,20,0.9\n2,-1,12,10,20,20,0.9\n3,-1,14,10,20,20,0.9\n\
                    4,-1,16,10,20,20,0.9\n9,-1,26,10,20,20,0.9\n10,-1,28,10,20,20,0.9\n\
                    40,-1,30,10,20,20,0.9\n41,-1,32,10,20,20,0.9\n42,-1,34,10,20,20,0.9\n";
        let det = MotSequence::parse_detections(text, "gaps.txt").unwrap();
        for builder in [Tracker::builder().max_age(1), Tracker::builder().max_age(6)] {
            let mut stepped = builder.clone().build().unwrap();
            let mut rows = Vec::new();
            for (frame, frame_rows) in det.frames() {
                let dets: Vec<Detection> = frame_rows
                    .iter()
                    .map(|r| r.to_detection(RoadUserClass::Car))
                    .collect();
                for t in stepped.update(&dets) {
                    rows.push(MotRow::from_track(frame, &t));
                }
            }
            let mut skipping = builder.build().unwrap();
            let out = track_sequence(&mut skipping, &det, RoadUserClass::Car);
            assert_eq!(out.rows(), rows.as_slice());
            assert_eq!(skipping.frame_count(), stepped.frame_count());
        }
    }

    #[test]
    fn absurd_box_coordinates_are_refused_with_the_line() {
        // 1e308 is finite, but left + width is not: the tracker produced NaN boxes.
        let err = MotSequence::parse_detections(
            "1,-1,10,10,20,20,0.9\n2,-1,1e308,10,1e308,20,0.9\n",
            "huge.txt",
        )
        .unwrap_err();
        match &err {
            TrackError::Parse { line, field, .. } => {
                assert_eq!((*line, *field), (2, "left"));
            }
            other => panic!("{other:?}"),
        }
        assert!(err.to_string().contains("huge.txt"), "{err}");
        assert!(MotSequence::parse_detections("1,-1,-5,3,9999999,20,0.9\n", "ok.txt").is_ok());
    }

    #[test]
    fn repeated_ids_in_a_frame_are_found() {
        let s = MotSequence::parse_with_ids(
            "1,3,0,0,5,5,1\n1,3,9,9,5,5,1\n1,4,0,0,5,5,1\n2,3,0,0,5,5,1\n2,3,1,1,5,5,1\n2,3,2,2,5,5,1\n",
            "gt.txt",
        )
        .unwrap();
        assert_eq!(s.repeated_ids(), vec![(1, 3, 2), (2, 3, 3)]);
        let det =
            MotSequence::parse_detections("1,-1,0,0,5,5,1\n1,-1,9,9,5,5,1\n", "d.txt").unwrap();
        assert!(det.repeated_ids().is_empty());
    }

    #[test]
    fn parses_commas_and_whitespace_and_short_rows() {
        let s = MotSequence::parse_with_ids(
            "2 7 10 20 30 40 1 1 0.5\n1,3,1.5,2.5,3,4,1,-1,-1,-1\n",
            "t.txt",
        )
        .unwrap();
        assert_eq!(s.rows().len(), 2);
        assert_eq!(s.rows()[0].frame, 1);
        assert_eq!(s.rows()[0].bbox, BBox::new(1.5, 2.5, 4.5, 6.5));
        assert_eq!(s.rows()[1].extra, [1.0, 0.5, -1.0]);
        assert_eq!(s.last_frame(), 2);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = MotSequence::parse_detections("1,-1,1,2,3,4,0.9\n1,-1,1,x2,3,4,0.9\n", "det.txt")
            .unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("det.txt:2"), "{msg}");
        assert!(msg.contains("field top"), "{msg}");
        match e {
            TrackError::Parse { line, field, .. } => {
                assert_eq!((line, field), (2, "top"));
            }
            other => panic!("unexpected {other:?}"),
        }
        let e = MotSequence::parse_with_ids("1,-1,1,2,3,4,1\n", "gt.txt").unwrap_err();
        assert!(matches!(
            e,
            TrackError::Parse {
                field: "id",
                line: 1,
                ..
            }
        ));
        let e = MotSequence::parse_detections("0,-1,1,2,3,4,1\n", "d").unwrap_err();
        assert!(matches!(e, TrackError::Parse { field: "frame", .. }));
        let e = MotSequence::parse_detections("1,-1,1,2,3\n", "d").unwrap_err();
        assert!(matches!(
            e,
            TrackError::Parse {
                field: "columns",
                ..
            }
        ));
        let e = MotSequence::parse_detections("1,-1,1,2,-3,4,1\n", "d").unwrap_err();
        assert!(matches!(e, TrackError::Parse { field: "width", .. }));
    }

    #[test]
    fn frames_include_empty_ones() {
        let s =
            MotSequence::parse_detections("1,-1,1,2,3,4,1\n3,-1,1,2,3,4,1\n3,-1,5,2,3,4,1\n", "d")
                .unwrap();
        let counts: Vec<(u32, usize)> = s.frames().map(|(f, r)| (f, r.len())).collect();
        assert_eq!(counts, vec![(1, 1), (2, 0), (3, 2)]);
        assert_eq!(s.frame(3).len(), 2);
        assert!(s.frame(2).is_empty());
        assert_eq!(s.frame_numbers(), vec![1, 3]);
    }

    #[test]
    fn write_round_trips_and_is_atomic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("res.txt");
        let s = MotSequence::parse_with_ids("1,4,10.123,20,30,40,1,-1,-1,-1\n", "x").unwrap();
        s.write(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "1,4,10.12,20.00,30.00,40.00,1,-1,-1,-1\n");
        assert!(!dir.path().join("res.txt.tmp").exists());
        // An unfinished writer leaves neither the file nor its temporary behind.
        let other = dir.path().join("other.txt");
        {
            let mut w = MotWriter::create(&other).unwrap();
            w.write_row(&s.rows()[0]).unwrap();
        }
        assert!(!other.exists());
        assert!(!dir.path().join("other.txt.tmp").exists());
        let e = MotSequence::read_results(dir.path().join("missing.txt")).unwrap_err();
        assert!(e.to_string().contains("missing.txt"));
    }
}
