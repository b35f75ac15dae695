//! Output-layout detection, decoding of YOLO-family outputs, and class-aware NMS.
//!
//! Pure functions over `f32` slices: they need no ONNX Runtime, so they can be tested and
//! benchmarked on their own.

use serde::{Deserialize, Serialize};

use crate::{BBox, DetectError, LabelMap, ModelDetection};

/// Strides of the three YOLO detection heads (P3, P4, P5).
pub const STRIDES: [u32; 3] = [8, 16, 32];

/// How a model lays out its raw output tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputLayout {
    /// YOLOX without in-graph decoding: `[B, cells, 5 + C]` rows `[dx, dy, log w, log h, obj, C class
    /// scores]`, one row per grid cell of strides 8/16/32; boxes need the grid decode.
    Yolox,
    /// YOLOv5 (and any already-decoded `[B, N, 5 + C]`): rows `[cx, cy, w, h, obj, C class scores]`
    /// in input pixels.
    Yolov5,
    /// YOLOv8 / YOLO11: `[B, 4 + C, N]`, columns `[cx, cy, w, h, C class scores]`, no objectness.
    Yolov8,
}

impl OutputLayout {
    /// Number of grid cells of strides 8/16/32 for an input of `width` × `height` pixels
    /// (each stride-2 convolution rounds up).
    pub fn grid_cells(width: u32, height: u32) -> usize {
        STRIDES
            .iter()
            .map(|&s| width.div_ceil(s) as usize * height.div_ceil(s) as usize)
            .sum()
    }

    /// Recognises the layout and class count from an output shape (batch first) and the model's
    /// input size: YOLOX has one row per grid cell, YOLOv5 three (anchors), YOLOv8 one column per
    /// cell.
    pub fn detect(
        shape: &[i64],
        input_width: u32,
        input_height: u32,
    ) -> Result<(Self, usize), DetectError> {
        let unsupported = |reason: String| DetectError::UnsupportedOutput {
            shape: shape.to_vec(),
            reason,
        };
        let [_, a, b] = shape else {
            return Err(unsupported(format!(
                "expected a rank-3 tensor, got rank {}",
                shape.len()
            )));
        };
        let (a, b) = (*a, *b);
        if a <= 0 || b <= 0 {
            return Err(unsupported("dimensions must be known and positive".into()));
        }
        let (a, b) = (a as usize, b as usize);
        let cells = Self::grid_cells(input_width, input_height);
        if b > 5 && a == cells {
            Ok((Self::Yolox, b - 5))
        } else if b > 5 && a == 3 * cells {
            Ok((Self::Yolov5, b - 5))
        } else if a > 4 && b == cells {
            Ok((Self::Yolov8, a - 4))
        } else {
            Err(unsupported(format!(
                "for a {input_width}x{input_height} input expected {cells} (YOLOX) or {} (YOLOv5) rows, or {cells} columns (YOLOv8)",
                3 * cells
            )))
        }
    }

    /// Number of values per batch item and the number of candidate boxes, for `classes` classes.
    fn dims(self, classes: usize, cells: usize) -> (usize, usize) {
        match self {
            Self::Yolox => (cells, cells * (5 + classes)),
            Self::Yolov5 => (3 * cells, 3 * cells * (5 + classes)),
            Self::Yolov8 => (cells, cells * (4 + classes)),
        }
    }
}

/// Where the letterboxed image sits in the model input, to map boxes back to the source image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Letterbox {
    /// Scale `r = min(input_h / h, input_w / w)` from source to input pixels.
    pub scale: f64,
    /// Left padding in input pixels (0 for top-left placement).
    pub pad_x: u32,
    /// Top padding in input pixels (0 for top-left placement).
    pub pad_y: u32,
    /// Width of the resized image inside the input, `int(w · r)`.
    pub resized_width: u32,
    /// Height of the resized image inside the input, `int(h · r)`.
    pub resized_height: u32,
    /// Source image width in pixels.
    pub source_width: u32,
    /// Source image height in pixels.
    pub source_height: u32,
}

impl Letterbox {
    /// The letterbox geometry of a `source_width` × `source_height` image in an
    /// `input_width` × `input_height` model input: scale `r = min(ih / h, iw / w)`, resized size
    /// `int(w · r)` × `int(h · r)` (truncated, at least 1, as the reference Python code does), placed
    /// at the top-left or centred.
    pub fn new(
        source_width: u32,
        source_height: u32,
        input_width: u32,
        input_height: u32,
        centred: bool,
    ) -> Self {
        // Same operation order as Python's `min(416 / h, 416 / w)` and `int(w * r)`, so the
        // truncation lands on the same integer.
        let scale = (f64::from(input_height) / f64::from(source_height))
            .min(f64::from(input_width) / f64::from(source_width));
        let resized_width = ((f64::from(source_width) * scale) as u32).clamp(1, input_width);
        let resized_height = ((f64::from(source_height) * scale) as u32).clamp(1, input_height);
        let (pad_x, pad_y) = if centred {
            (
                (input_width - resized_width) / 2,
                (input_height - resized_height) / 2,
            )
        } else {
            (0, 0)
        };
        Self {
            scale,
            pad_x,
            pad_y,
            resized_width,
            resized_height,
            source_width,
            source_height,
        }
    }

    /// The identity letterbox for an input that is already `width` × `height`.
    pub fn identity(width: u32, height: u32) -> Self {
        Self::new(width, height, width, height, false)
    }

    /// Maps a box from model-input pixels to source-image pixels (not clipped).
    pub fn to_source(&self, b: &BBox) -> BBox {
        let (px, py) = (f64::from(self.pad_x), f64::from(self.pad_y));
        BBox::new(
            (b.x1 - px) / self.scale,
            (b.y1 - py) / self.scale,
            (b.x2 - px) / self.scale,
            (b.y2 - py) / self.scale,
        )
    }
}

/// Thresholds of decoding and NMS.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecodeConfig {
    /// Keep a (box, class) candidate when its score is strictly above this (default 0.3).
    pub score_threshold: f32,
    /// Suppress a candidate whose IoU with a higher-scoring one of the same class is strictly
    /// above this (default 0.45).
    pub nms_iou: f64,
    /// One candidate per class above threshold for each box (the YOLOX reference behaviour) when
    /// true (default); only the best class per box when false.
    pub multi_label: bool,
    /// At most this many detections per image, best first (default 300).
    pub max_detections: usize,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        Self {
            score_threshold: 0.3,
            nms_iou: 0.45,
            multi_label: true,
            max_detections: 300,
        }
    }
}

impl DecodeConfig {
    pub(crate) fn validate(&self) -> Result<(), DetectError> {
        if !(0.0..=1.0).contains(&self.score_threshold) {
            return Err(DetectError::Config {
                reason: format!("score threshold {} is outside [0, 1]", self.score_threshold),
            });
        }
        if !(0.0..=1.0).contains(&self.nms_iou) {
            return Err(DetectError::Config {
                reason: format!("NMS IoU {} is outside [0, 1]", self.nms_iou),
            });
        }
        Ok(())
    }
}

/// A candidate before NMS: box in input pixels plus the row it came from (to fold its scores later).
#[derive(Debug, Clone, Copy)]
struct Candidate {
    bbox: BBox,
    score: f32,
    class_id: usize,
    row: usize,
}

/// Decodes one image's raw output of a known layout into detections in source-image pixels.
///
/// Holds the precomputed YOLOX grid; reuse it for every frame of the same model.
#[derive(Debug, Clone)]
pub struct Decoder {
    layout: OutputLayout,
    classes: usize,
    rows: usize,
    len: usize,
    /// Per row: grid x, grid y, stride (YOLOX only).
    grid: Vec<[f32; 3]>,
    config: DecodeConfig,
    candidates: Vec<Candidate>,
}

impl Decoder {
    /// A decoder for `classes` classes on a `input_width` × `input_height` model input.
    pub fn new(
        layout: OutputLayout,
        classes: usize,
        input_width: u32,
        input_height: u32,
        config: DecodeConfig,
    ) -> Result<Self, DetectError> {
        config.validate()?;
        if classes == 0 {
            return Err(DetectError::Config {
                reason: "a detector needs at least one class".into(),
            });
        }
        let cells = OutputLayout::grid_cells(input_width, input_height);
        let (rows, len) = layout.dims(classes, cells);
        let grid = if layout == OutputLayout::Yolox {
            let mut grid = Vec::with_capacity(cells);
            for s in STRIDES {
                let (w, h) = (input_width.div_ceil(s), input_height.div_ceil(s));
                for gy in 0..h {
                    for gx in 0..w {
                        grid.push([gx as f32, gy as f32, s as f32]);
                    }
                }
            }
            grid
        } else {
            Vec::new()
        };
        Ok(Self {
            layout,
            classes,
            rows,
            len,
            grid,
            config,
            candidates: Vec::new(),
        })
    }

    /// The layout decoded.
    pub fn layout(&self) -> OutputLayout {
        self.layout
    }

    /// Number of model classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Number of `f32` values one image's output has.
    pub fn output_len(&self) -> usize {
        self.len
    }

    /// The thresholds in use.
    pub fn config(&self) -> &DecodeConfig {
        &self.config
    }

    /// Decodes `output` (one image's slice of the output tensor), applies the score threshold and
    /// class-aware NMS, maps boxes to source pixels through `letterbox`, and returns detections
    /// sorted by descending score. `label_map` folds each box's class scores into the taxonomy.
    pub fn decode(
        &mut self,
        output: &[f32],
        letterbox: &Letterbox,
        label_map: &LabelMap,
    ) -> Result<Vec<ModelDetection>, DetectError> {
        if output.len() != self.len {
            return Err(DetectError::Inference {
                reason: format!(
                    "output has {} values per image, the {:?} layout with {} classes needs {}",
                    output.len(),
                    self.layout,
                    self.classes,
                    self.len
                ),
            });
        }
        self.candidates.clear();
        match self.layout {
            OutputLayout::Yolox | OutputLayout::Yolov5 => self.collect_rows(output),
            OutputLayout::Yolov8 => self.collect_columns(output),
        }
        let kept = nms_candidates(
            &mut self.candidates,
            self.config.nms_iou,
            self.config.max_detections,
        );
        Ok(kept
            .into_iter()
            .map(|c| ModelDetection {
                bbox: letterbox.to_source(&c.bbox),
                score: c.score,
                class_id: c.class_id,
                class_scores: label_map.fold_scores(self.row_scores(output, c.row)),
            })
            .collect())
    }

    /// Scores of every class for one candidate row (objectness applied).
    fn row_scores<'a>(&self, output: &'a [f32], row: usize) -> impl Iterator<Item = f32> + 'a {
        let (obj, start, step) = match self.layout {
            OutputLayout::Yolox | OutputLayout::Yolov5 => {
                let base = row * (5 + self.classes);
                (output[base + 4], base + 5, 1)
            }
            OutputLayout::Yolov8 => (1.0, 4 * self.rows + row, self.rows),
        };
        (0..self.classes).map(move |c| obj * output[start + c * step])
    }

    fn collect_rows(&mut self, output: &[f32]) {
        let width = 5 + self.classes;
        let threshold = self.config.score_threshold;
        for (row, values) in output.chunks_exact(width).enumerate() {
            let obj = values[4];
            // Class scores are at most 1, so a row whose objectness is at or below the threshold
            // cannot produce a candidate: skip it before touching its 80 class scores.
            if obj <= threshold {
                continue;
            }
            let (cx, cy, w, h) = if self.layout == OutputLayout::Yolox {
                let [gx, gy, s] = self.grid[row];
                (
                    (values[0] + gx) * s,
                    (values[1] + gy) * s,
                    values[2].exp() * s,
                    values[3].exp() * s,
                )
            } else {
                (values[0], values[1], values[2], values[3])
            };
            let bbox = BBox::from_cxcywh(f64::from(cx), f64::from(cy), f64::from(w), f64::from(h));
            push_class_candidates(
                &mut self.candidates,
                bbox,
                row,
                values[5..].iter().map(|&c| obj * c),
                threshold,
                self.config.multi_label,
            );
        }
    }

    fn collect_columns(&mut self, output: &[f32]) {
        let n = self.rows;
        let threshold = self.config.score_threshold;
        for row in 0..n {
            let scores = (0..self.classes).map(|c| output[(4 + c) * n + row]);
            if scores.clone().all(|s| s <= threshold) {
                continue;
            }
            let (cx, cy, w, h) = (
                output[row],
                output[n + row],
                output[2 * n + row],
                output[3 * n + row],
            );
            let bbox = BBox::from_cxcywh(f64::from(cx), f64::from(cy), f64::from(w), f64::from(h));
            push_class_candidates(
                &mut self.candidates,
                bbox,
                row,
                scores,
                threshold,
                self.config.multi_label,
            );
        }
    }
}

fn push_class_candidates(
    out: &mut Vec<Candidate>,
    bbox: BBox,
    row: usize,
    scores: impl Iterator<Item = f32>,
    threshold: f32,
    multi_label: bool,
) {
    if multi_label {
        for (class_id, score) in scores.enumerate() {
            if score > threshold {
                out.push(Candidate {
                    bbox,
                    score,
                    class_id,
                    row,
                });
            }
        }
    } else {
        let best = scores
            .enumerate()
            .fold(None::<(usize, f32)>, |best, (c, s)| match best {
                Some((_, bs)) if bs >= s => best,
                _ => Some((c, s)),
            });
        if let Some((class_id, score)) = best
            && score > threshold
        {
            out.push(Candidate {
                bbox,
                score,
                class_id,
                row,
            });
        }
    }
}

/// Greedy class-aware NMS over candidates; returns the kept ones by descending score.
fn nms_candidates(
    candidates: &mut [Candidate],
    iou_threshold: f64,
    max_keep: usize,
) -> Vec<Candidate> {
    // Stable sort: equal scores keep their row order, as numpy's argsort-based reference does
    // closely enough for ties that never occur with real float scores.
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates.iter() {
        if kept.len() >= max_keep {
            break;
        }
        let suppressed = kept
            .iter()
            .any(|k| k.class_id == c.class_id && k.bbox.iou(&c.bbox) > iou_threshold);
        if !suppressed {
            kept.push(*c);
        }
    }
    kept
}

/// Greedy class-aware non-maximum suppression: sorts by descending score and drops every
/// detection whose IoU with an already kept detection of the same `class_id` is above
/// `iou_threshold`.
///
/// ```
/// use traffic_detect::{decode::non_max_suppression, BBox, ModelDetection};
/// let det = |x: f64, score: f32, class_id: usize| ModelDetection {
///     bbox: BBox::new(x, 0.0, x + 10.0, 10.0), score, class_id, class_scores: [0.0; 11] };
/// let kept = non_max_suppression(vec![det(0.0, 0.8, 2), det(1.0, 0.9, 2), det(1.0, 0.5, 7)], 0.45);
/// // The 0.8 box overlaps the 0.9 one of the same class (IoU 0.82); the class-7 box survives.
/// assert_eq!(kept.iter().map(|d| d.score).collect::<Vec<_>>(), vec![0.9, 0.5]);
/// ```
pub fn non_max_suppression(
    mut detections: Vec<ModelDetection>,
    iou_threshold: f64,
) -> Vec<ModelDetection> {
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<ModelDetection> = Vec::with_capacity(detections.len());
    for d in detections {
        let suppressed = kept
            .iter()
            .any(|k| k.class_id == d.class_id && k.bbox.iou(&d.bbox) > iou_threshold);
        if !suppressed {
            kept.push(d);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RoadUserClass;
    use approx::assert_relative_eq;

    #[test]
    fn layouts_are_recognised_from_shapes() {
        assert_eq!(OutputLayout::grid_cells(416, 416), 3549);
        assert_eq!(OutputLayout::grid_cells(640, 640), 8400);
        assert_eq!(
            OutputLayout::detect(&[1, 3549, 85], 416, 416).unwrap(),
            (OutputLayout::Yolox, 80)
        );
        assert_eq!(
            OutputLayout::detect(&[1, 25200, 85], 640, 640).unwrap(),
            (OutputLayout::Yolov5, 80)
        );
        assert_eq!(
            OutputLayout::detect(&[1, 84, 8400], 640, 640).unwrap(),
            (OutputLayout::Yolov8, 80)
        );
        // Non-square inputs: 640x384 has 80x48 + 40x24 + 20x12 = 5040 cells.
        assert_eq!(
            OutputLayout::detect(&[1, 15, 5040], 640, 384).unwrap(),
            (OutputLayout::Yolov8, 11)
        );
        for bad in [
            &[1, 3, 416, 416][..],
            &[1, 100, 85],
            &[1, 3549],
            &[1, -1, 85],
            &[1, 3549, 5],
        ] {
            let err = OutputLayout::detect(bad, 416, 416).unwrap_err();
            assert!(
                matches!(err, DetectError::UnsupportedOutput { .. }),
                "{bad:?}: {err}"
            );
        }
    }

    /// A zero YOLOX output for 64x64 (8x8 + 4x4 + 2x2 = 84 cells) and 3 classes.
    fn yolox_zeros() -> Vec<f32> {
        vec![0.0; 84 * 8]
    }

    #[test]
    fn yolox_grid_decode_of_one_cell() {
        let mut out = yolox_zeros();
        // Stride 16 block starts after the 64 stride-8 cells; cell (gx 3, gy 2) is row 64 + 2*4 + 3.
        let row = 64 + 2 * 4 + 3;
        let v = &mut out[row * 8..row * 8 + 8];
        v.copy_from_slice(&[0.5, 0.25, 2f32.ln(), 0.0, 0.9, 0.1, 0.5, 0.2]);
        let mut dec =
            Decoder::new(OutputLayout::Yolox, 3, 64, 64, DecodeConfig::default()).unwrap();
        let labels = LabelMap::from_text("person\ncar\nbus\n").unwrap();
        // Source image twice the input size: boxes scale by 1/r = 2.
        let lb = Letterbox::new(128, 128, 64, 64, false);
        let dets = dec.decode(&out, &lb, &labels).unwrap();
        // Only class 1 passes 0.3: score 0.9 * 0.5 = 0.45; class 2 gives 0.18.
        assert_eq!(dets.len(), 1);
        let d = dets[0];
        assert_eq!(d.class_id, 1);
        assert_relative_eq!(d.score, 0.45, epsilon = 1e-6);
        // centre ((0.5 + 3) * 16, (0.25 + 2) * 16) = (56, 36), size (2 * 16, 16) = (32, 16).
        let expected = BBox::new(40.0, 28.0, 72.0, 44.0).scaled(2.0);
        for (a, b) in d.bbox.to_xyxy().iter().zip(expected.to_xyxy()) {
            assert_relative_eq!(*a, b, epsilon = 1e-4);
        }
        let mut scores = [0.0f32; 11];
        scores[RoadUserClass::Pedestrian.index()] = 0.09;
        scores[RoadUserClass::Car.index()] = 0.45;
        scores[RoadUserClass::Bus.index()] = 0.18;
        for (a, b) in d.class_scores.iter().zip(scores) {
            assert_relative_eq!(*a, b, epsilon = 1e-6);
        }
    }

    #[test]
    fn multi_label_yields_one_candidate_per_class() {
        let mut out = yolox_zeros();
        out[..8].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.8, 0.6, 0.1]);
        let labels = LabelMap::from_text("a\nb\nc\n").unwrap();
        let lb = Letterbox::identity(64, 64);
        let mut multi =
            Decoder::new(OutputLayout::Yolox, 3, 64, 64, DecodeConfig::default()).unwrap();
        let dets = multi.decode(&out, &lb, &labels).unwrap();
        assert_eq!(
            dets.iter().map(|d| d.class_id).collect::<Vec<_>>(),
            vec![0, 1]
        );
        let config = DecodeConfig {
            multi_label: false,
            ..DecodeConfig::default()
        };
        let mut single = Decoder::new(OutputLayout::Yolox, 3, 64, 64, config).unwrap();
        let dets = single.decode(&out, &lb, &labels).unwrap();
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].class_id, 0);
    }

    #[test]
    fn yolov5_and_yolov8_read_decoded_boxes() {
        let labels = LabelMap::from_text("a\nb\n").unwrap();
        let lb = Letterbox::new(64, 32, 64, 64, true); // r = 1, pad_y = 16
        // YOLOv5: 3 * 84 rows of 7.
        let mut v5 = vec![0.0f32; 3 * 84 * 7];
        v5[7 * 10..7 * 11].copy_from_slice(&[20.0, 30.0, 10.0, 8.0, 0.8, 0.1, 0.9]);
        let mut dec =
            Decoder::new(OutputLayout::Yolov5, 2, 64, 64, DecodeConfig::default()).unwrap();
        let dets = dec.decode(&v5, &lb, &labels).unwrap();
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].class_id, 1);
        assert_relative_eq!(dets[0].score, 0.72, epsilon = 1e-6);
        assert_eq!(dets[0].bbox, BBox::new(15.0, 10.0, 25.0, 18.0));
        // YOLOv8: [6, 84] column-major candidates, column 5.
        let mut v8 = vec![0.0f32; 6 * 84];
        for (k, value) in [20.0, 30.0, 10.0, 8.0, 0.35, 0.05].into_iter().enumerate() {
            v8[k * 84 + 5] = value;
        }
        let mut dec =
            Decoder::new(OutputLayout::Yolov8, 2, 64, 64, DecodeConfig::default()).unwrap();
        let dets = dec.decode(&v8, &lb, &labels).unwrap();
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].class_id, 0);
        assert_eq!(dets[0].score, 0.35);
        assert_eq!(dets[0].bbox, BBox::new(15.0, 10.0, 25.0, 18.0));
        // A wrongly sized output is an error, not a panic.
        assert!(dec.decode(&v8[1..], &lb, &labels).is_err());
    }

    fn det(x: f64, score: f32, class_id: usize) -> ModelDetection {
        ModelDetection {
            bbox: BBox::new(x, 0.0, x + 10.0, 10.0),
            score,
            class_id,
            class_scores: [0.0; 11],
        }
    }

    #[test]
    fn nms_is_class_aware_and_strict() {
        // IoU of boxes shifted by 4 of 10: 6 / 14 = 0.4286 < 0.45 -> both kept;
        // shifted by 3: 7 / 13 = 0.538 -> suppressed.
        let kept = non_max_suppression(
            vec![det(0.0, 0.9, 0), det(4.0, 0.8, 0), det(3.0, 0.7, 0)],
            0.45,
        );
        assert_eq!(
            kept.iter().map(|d| d.score).collect::<Vec<_>>(),
            vec![0.9, 0.8]
        );
        let kept = non_max_suppression(vec![det(0.0, 0.9, 0), det(0.0, 0.8, 1)], 0.45);
        assert_eq!(kept.len(), 2);
        // IoU exactly at the threshold is kept (suppression needs IoU strictly above).
        let kept = non_max_suppression(vec![det(0.0, 0.9, 0), det(5.0, 0.8, 0)], 1.0 / 3.0);
        assert_eq!(kept.len(), 2);
    }

    #[test]
    fn invalid_thresholds_are_config_errors() {
        for config in [
            DecodeConfig {
                score_threshold: 1.5,
                ..DecodeConfig::default()
            },
            DecodeConfig {
                nms_iou: -0.1,
                ..DecodeConfig::default()
            },
        ] {
            let err = Decoder::new(OutputLayout::Yolox, 80, 416, 416, config).unwrap_err();
            assert!(matches!(err, DetectError::Config { .. }));
        }
    }
}
