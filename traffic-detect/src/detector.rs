//! The ONNX Runtime detector.

use std::path::{Path, PathBuf};

use image::RgbImage;
use ndarray::{Array4, ArrayView4, ArrayViewD, Axis};
use ort::ep::{self, ExecutionProvider};
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use serde::{Deserialize, Serialize};

use crate::decode::{DecodeConfig, Decoder, Letterbox, OutputLayout};
use crate::letterbox::{Letterboxer, Preprocess};
use crate::{DetectError, Detection, LabelMap, ModelDetection, runtime};

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    /// CUDA when the loaded ONNX Runtime build has it and it starts, otherwise CPU (logged).
    #[default]
    Auto,
    /// CPU only.
    Cpu,
    /// CUDA, or an error when it is unavailable.
    Cuda,
}

/// Batch size for models with a dynamic batch dimension.
const DEFAULT_MAX_BATCH: usize = 8;

/// Configures and builds an [`OnnxDetector`]; every setting has a default.
#[derive(Debug, Clone)]
#[must_use]
pub struct OnnxDetectorBuilder {
    model_path: PathBuf,
    runtime_library: Option<PathBuf>,
    decode: DecodeConfig,
    input_size: Option<(u32, u32)>,
    bgr: Option<bool>,
    scale_0_1: Option<bool>,
    centred: Option<bool>,
    label_map: Option<LabelMap>,
    layout: Option<OutputLayout>,
    device: Device,
    intra_threads: Option<usize>,
    max_batch: usize,
}

impl OnnxDetectorBuilder {
    fn new(model_path: PathBuf) -> Self {
        Self {
            model_path,
            runtime_library: None,
            decode: DecodeConfig::default(),
            input_size: None,
            bgr: None,
            scale_0_1: None,
            centred: None,
            label_map: None,
            layout: None,
            device: Device::Auto,
            intra_threads: None,
            max_batch: DEFAULT_MAX_BATCH,
        }
    }

    /// Keep detections scoring strictly above this (default 0.3).
    pub fn score_threshold(mut self, threshold: f32) -> Self {
        self.decode.score_threshold = threshold;
        self
    }

    /// Per-class NMS: suppress boxes overlapping a better one by IoU strictly above this (default 0.45).
    pub fn nms_iou(mut self, iou: f64) -> Self {
        self.decode.nms_iou = iou;
        self
    }

    /// One detection per class above threshold per box (default, true) or only the best class (false).
    pub fn multi_label(mut self, multi_label: bool) -> Self {
        self.decode.multi_label = multi_label;
        self
    }

    /// At most this many detections per image (default 300).
    pub fn max_detections(mut self, max: usize) -> Self {
        self.decode.max_detections = max;
        self
    }

    /// Model input width and height in pixels; needed only when the model's input size is dynamic
    /// (default then 640 × 640), an error when it contradicts a fixed size.
    pub fn input_size(mut self, width: u32, height: u32) -> Self {
        self.input_size = Some((width, height));
        self
    }

    /// BGR channel order (default: true for YOLOX, false for YOLOv5/v8).
    pub fn bgr(mut self, bgr: bool) -> Self {
        self.bgr = Some(bgr);
        self
    }

    /// Scale pixel values to 0..1 (default: false for YOLOX, true for YOLOv5/v8).
    pub fn scale_0_1(mut self, scale: bool) -> Self {
        self.scale_0_1 = Some(scale);
        self
    }

    /// Centre the letterboxed image (default: false for YOLOX, true for YOLOv5/v8).
    pub fn centred(mut self, centred: bool) -> Self {
        self.centred = Some(centred);
        self
    }

    /// The model's labels and their road-user classes (default COCO-80).
    pub fn label_map(mut self, label_map: LabelMap) -> Self {
        self.label_map = Some(label_map);
        self
    }

    /// Force an output layout instead of recognising it from the output shape (e.g. `Yolov5` for
    /// a YOLOX export with decoding inside the graph).
    pub fn layout(mut self, layout: OutputLayout) -> Self {
        self.layout = Some(layout);
        self
    }

    /// Execution device (default [`Device::Auto`]).
    pub fn device(mut self, device: Device) -> Self {
        self.device = device;
        self
    }

    /// Threads ONNX Runtime uses inside an operator (default: its own choice, one per core).
    pub fn intra_threads(mut self, threads: usize) -> Self {
        self.intra_threads = Some(threads);
        self
    }

    /// Frames per inference call for models with a dynamic batch dimension (default 8).
    pub fn max_batch(mut self, frames: usize) -> Self {
        self.max_batch = frames;
        self
    }

    /// The ONNX Runtime library to load, instead of looking for it (see the crate docs).
    pub fn runtime_library(mut self, path: impl Into<PathBuf>) -> Self {
        self.runtime_library = Some(path.into());
        self
    }

    /// Loads ONNX Runtime and the model, checks the input and output shapes, and recognises the
    /// output layout.
    pub fn build(self) -> Result<OnnxDetector, DetectError> {
        let path = &self.model_path;
        if !path.is_file() {
            return Err(DetectError::ModelNotFound { path: path.clone() });
        }
        self.decode.validate()?;
        if self.max_batch == 0 {
            return Err(DetectError::Config {
                reason: "max_batch must be at least 1".into(),
            });
        }
        let env = runtime::environment(self.runtime_library.as_deref())?;
        let (mut session, device) = create_session(&env, path, self.device, self.intra_threads)?;

        let invalid = |reason: String| DetectError::InvalidModel {
            path: path.clone(),
            reason,
        };
        let [input] = session.inputs() else {
            return Err(invalid(format!(
                "expected one image input, the model has {}",
                session.inputs().len()
            )));
        };
        let input_name = input.name().to_string();
        let (input_shape, input_ty) = tensor_info(input.dtype())
            .ok_or_else(|| invalid(format!("input '{input_name}' is not a tensor")))?;
        if input_ty != TensorElementType::Float32
            || input_shape.len() != 4
            || !(input_shape[1] == 3 || input_shape[1] < 0)
        {
            return Err(invalid(format!(
                "input '{input_name}' must be float32 [batch, 3, height, width], it is {input_ty:?} {input_shape:?}"
            )));
        }
        let fixed = |d: i64| u32::try_from(d).ok().filter(|&d| d > 0);
        let (input_width, input_height) = match (
            fixed(input_shape[3]),
            fixed(input_shape[2]),
            self.input_size,
        ) {
            (Some(w), Some(h), Some(size)) if size != (w, h) => {
                return Err(DetectError::Config {
                    reason: format!(
                        "input size {}x{} given, but the model's input is fixed at {w}x{h}",
                        size.0, size.1
                    ),
                });
            }
            (Some(w), Some(h), _) => (w, h),
            (_, _, Some((w, h))) if w > 0 && h > 0 => (w, h),
            (_, _, Some((w, h))) => {
                return Err(DetectError::Config {
                    reason: format!("input size {w}x{h} must be positive"),
                });
            }
            (_, _, None) => (640, 640),
        };
        let model_batch = usize::try_from(input_shape[0]).ok().filter(|&b| b > 0);

        let Some(output) = session.outputs().first() else {
            return Err(invalid("the model has no outputs".into()));
        };
        let output_name = output.name().to_string();
        let mut output_shape = tensor_info(output.dtype())
            .map(|(s, _)| s)
            .ok_or_else(|| invalid(format!("output '{output_name}' is not a tensor")))?;
        if output_shape.iter().skip(1).any(|&d| d <= 0) {
            // Dynamic output dimensions: learn them from one run on a blank input.
            let batch = model_batch.unwrap_or(1);
            let blank =
                Array4::<f32>::zeros((batch, 3, input_height as usize, input_width as usize));
            let outputs = run_session(&mut session, blank.view())?;
            output_shape = outputs.1;
        }
        if let Some(first) = output_shape.first_mut() {
            *first = 1;
        }
        let (detected_layout, classes) =
            OutputLayout::detect(&output_shape, input_width, input_height)?;
        let layout = self.layout.unwrap_or(detected_layout);
        let label_map = self.label_map.unwrap_or_default();
        label_map.check_class_count(classes)?;
        let decoder = Decoder::new(layout, classes, input_width, input_height, self.decode)?;
        let defaults = match layout {
            OutputLayout::Yolox => Preprocess::YOLOX,
            OutputLayout::Yolov5 | OutputLayout::Yolov8 => Preprocess::ULTRALYTICS,
        };
        let preprocess = Preprocess {
            bgr: self.bgr.unwrap_or(defaults.bgr),
            scale_0_1: self.scale_0_1.unwrap_or(defaults.scale_0_1),
            centred: self.centred.unwrap_or(defaults.centred),
        };
        log::info!(
            "detector {}: {layout:?} layout, {classes} classes, input {input_width}x{input_height}, batch {}, {device:?}",
            path.display(),
            model_batch.map_or("dynamic".to_string(), |b| b.to_string()),
        );
        Ok(OnnxDetector {
            session,
            model_path: self.model_path,
            input_name,
            output_name,
            input_width,
            input_height,
            model_batch,
            max_batch: self.max_batch,
            preprocess,
            decoder,
            label_map,
            letterboxer: Letterboxer::new(),
            input: Array4::zeros((0, 3, input_height as usize, input_width as usize)),
            device,
        })
    }
}

fn tensor_info(ty: &ValueType) -> Option<(Vec<i64>, TensorElementType)> {
    match ty {
        ValueType::Tensor { ty, shape, .. } => Some((shape.to_vec(), *ty)),
        _ => None,
    }
}

fn create_session(
    env: &ort::environment::Environment,
    path: &Path,
    device: Device,
    intra_threads: Option<usize>,
) -> Result<(Session, Device), DetectError> {
    let invalid = |reason: String| DetectError::InvalidModel {
        path: path.to_path_buf(),
        reason,
    };
    let new_builder = || -> Result<_, DetectError> {
        let mut builder = Session::builder(env).map_err(|e| invalid(e.to_string()))?;
        if let Some(n) = intra_threads {
            builder = builder
                .with_intra_threads(n)
                .map_err(|e| invalid(e.to_string()))?;
        }
        Ok(builder)
    };
    let want_cuda = match device {
        Device::Cpu => false,
        Device::Cuda => true,
        Device::Auto => {
            let available = ep::CUDA::is_available().unwrap_or(false);
            if !available {
                log::info!("ONNX Runtime build has no CUDA execution provider; running on CPU");
            }
            available
        }
    };
    if want_cuda {
        let cuda = new_builder()?
            .with_execution_providers([ep::CUDA::default().build().error_on_failure()]);
        let attempt = match cuda {
            Ok(mut builder) => builder.commit_from_file(path).map_err(|e| e.to_string()),
            Err(e) => Err(e.to_string()),
        };
        match attempt {
            Ok(session) => return Ok((session, Device::Cuda)),
            Err(e) if device == Device::Cuda => {
                return Err(DetectError::Config {
                    reason: format!("CUDA execution provider requested but unavailable: {e}"),
                });
            }
            Err(e) => log::warn!("CUDA execution provider failed to start ({e}); running on CPU"),
        }
    }
    let session = new_builder()?
        .commit_from_file(path)
        .map_err(|e| invalid(e.to_string()))?;
    Ok((session, Device::Cpu))
}

/// The error of a failed ONNX Runtime call during inference.
fn inference_error(e: ort::Error) -> DetectError {
    DetectError::Inference {
        reason: e.to_string(),
    }
}

/// Runs the model on one tensor; returns the first output's values and shape.
fn run_session(
    session: &mut Session,
    input: ArrayView4<'_, f32>,
) -> Result<(Vec<f32>, Vec<i64>), DetectError> {
    let tensor = TensorRef::from_array_view(input).map_err(inference_error)?;
    let outputs = session.run(ort::inputs![tensor]).map_err(inference_error)?;
    let output = outputs[0]
        .try_extract_array::<f32>()
        .map_err(inference_error)?;
    let shape = output.shape().iter().map(|&d| d as i64).collect();
    Ok((output.iter().copied().collect(), shape))
}

/// The first output of a run as one contiguous slice of `batch ×` [`Decoder::output_len`]
/// values, or an error naming the shape it has instead.
fn output_values<'a>(
    output: &'a ArrayViewD<'_, f32>,
    batch: usize,
    decoder: &Decoder,
) -> Result<&'a [f32], DetectError> {
    let expected = batch * decoder.output_len();
    match output.as_slice() {
        Some(values) if values.len() == expected => Ok(values),
        _ => Err(DetectError::Inference {
            reason: format!(
                "output {:?} has {} values (contiguous: {}), expected {expected} for a batch of {batch}",
                output.shape(),
                output.len(),
                output.is_standard_layout()
            ),
        }),
    }
}

/// A YOLO-family object detector running an ONNX model through ONNX Runtime.
///
/// Letterboxes each frame ([`Preprocess`]), runs the model (frames batched when the model's batch
/// dimension is dynamic, one at a time when it is fixed at 1), decodes the output layout it
/// recognised at build time, and applies the score threshold and class-aware NMS. Boxes come back
/// in original-image pixels, not clipped.
pub struct OnnxDetector {
    session: Session,
    model_path: PathBuf,
    input_name: String,
    output_name: String,
    input_width: u32,
    input_height: u32,
    model_batch: Option<usize>,
    max_batch: usize,
    preprocess: Preprocess,
    decoder: Decoder,
    label_map: LabelMap,
    letterboxer: Letterboxer,
    /// The batch's input tensor, `[batch, 3, height, width]`, reused between calls.
    input: Array4<f32>,
    device: Device,
}

impl std::fmt::Debug for OnnxDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxDetector")
            .field("model_path", &self.model_path)
            .field(
                "input",
                &(&self.input_name, self.input_width, self.input_height),
            )
            .field("output", &self.output_name)
            .field("layout", &self.decoder.layout())
            .field("classes", &self.decoder.classes())
            .field("device", &self.device)
            .finish_non_exhaustive()
    }
}

impl OnnxDetector {
    /// A builder for the model at `model_path` with default settings.
    pub fn builder(model_path: impl Into<PathBuf>) -> OnnxDetectorBuilder {
        OnnxDetectorBuilder::new(model_path.into())
    }

    /// The model at `model_path` with default settings.
    pub fn new(model_path: impl Into<PathBuf>) -> Result<Self, DetectError> {
        Self::builder(model_path).build()
    }

    /// Road users in `image` (model classes the label map does not map are dropped), best first.
    pub fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, DetectError> {
        let all = self.detect_all(image)?;
        Ok(self.to_road_users(&all))
    }

    /// Road users in each of `images`, one list per image.
    pub fn detect_batch(
        &mut self,
        images: &[&RgbImage],
    ) -> Result<Vec<Vec<Detection>>, DetectError> {
        let all = self.detect_all_batch(images)?;
        Ok(all.iter().map(|d| self.to_road_users(d)).collect())
    }

    /// Every detection of every model class in `image` (COCO "dog" too), best first.
    pub fn detect_all(&mut self, image: &RgbImage) -> Result<Vec<ModelDetection>, DetectError> {
        let mut all = self.detect_all_batch(&[image])?;
        Ok(all.pop().unwrap_or_default())
    }

    /// Every detection of every model class in each of `images`.
    pub fn detect_all_batch(
        &mut self,
        images: &[&RgbImage],
    ) -> Result<Vec<Vec<ModelDetection>>, DetectError> {
        for (index, image) in images.iter().enumerate() {
            let (width, height) = image.dimensions();
            if width == 0 || height == 0 {
                return Err(DetectError::EmptyImage {
                    index,
                    width,
                    height,
                });
            }
        }
        let chunk = self.model_batch.unwrap_or(self.max_batch);
        let mut results = Vec::with_capacity(images.len());
        for frames in images.chunks(chunk) {
            // A model with a fixed batch larger than the frames at hand gets blank padding frames.
            let batch = self.model_batch.unwrap_or(frames.len());
            self.reshape_input(batch);
            let mut boxes = Vec::with_capacity(frames.len());
            for (image, tensor) in frames.iter().zip(self.input.outer_iter_mut()) {
                let lb = self
                    .letterboxer
                    .letterbox_into_array(image, self.preprocess, tensor)?;
                boxes.push(lb);
            }
            for mut blank in self.input.outer_iter_mut().skip(frames.len()) {
                blank.fill(0.0);
            }
            // Decoded straight from ONNX Runtime's output buffer: no copy of the raw output.
            let tensor = TensorRef::from_array_view(self.input.view()).map_err(inference_error)?;
            let outputs = self
                .session
                .run(ort::inputs![tensor])
                .map_err(inference_error)?;
            let output = outputs[0]
                .try_extract_array::<f32>()
                .map_err(inference_error)?;
            let values = output_values(&output, batch, &self.decoder)?;
            let out_len = self.decoder.output_len();
            for (lb, image_output) in boxes.iter().zip(values.chunks_exact(out_len)) {
                results.push(self.decoder.decode(image_output, lb, &self.label_map)?);
            }
        }
        Ok(results)
    }

    /// Makes the input tensor `[batch, 3, height, width]`, allocating only when the batch changes.
    fn reshape_input(&mut self, batch: usize) {
        if self.input.len_of(Axis(0)) != batch {
            self.input = Array4::zeros((
                batch,
                3,
                self.input_height as usize,
                self.input_width as usize,
            ));
        }
    }

    /// Runs the model on an already-preprocessed planar input (`n × 3 × H × W` values for `n` images,
    /// filled as [`OnnxDetector::preprocess`] says) and returns the raw output, `n ×`
    /// [`Decoder::output_len`] values. For benchmarks and custom pipelines.
    pub fn infer_raw(&mut self, input: &[f32]) -> Result<Vec<f32>, DetectError> {
        let per_image = self.input_len();
        if input.is_empty() || !input.len().is_multiple_of(per_image) {
            return Err(DetectError::Config {
                reason: format!(
                    "input has {} values, not a multiple of 3x{}x{} = {per_image}",
                    input.len(),
                    self.input_height,
                    self.input_width
                ),
            });
        }
        let n = input.len() / per_image;
        let chunk = self.model_batch.unwrap_or(self.max_batch);
        let (h, w) = (self.input_height as usize, self.input_width as usize);
        let out_len = self.decoder.output_len();
        let mut output = Vec::with_capacity(n * out_len);
        for frames in input.chunks(chunk * per_image) {
            let count = frames.len() / per_image;
            let batch = self.model_batch.unwrap_or(count);
            let shape = (batch, 3, h, w);
            let view = if batch == count {
                // The caller's values are the whole batch: run on them without a copy.
                ArrayView4::from_shape(shape, frames).map_err(|e| DetectError::Config {
                    reason: format!("input is not a {batch}x3x{h}x{w} tensor: {e}"),
                })?
            } else {
                // A fixed batch larger than the frames left: copy them and pad with blanks.
                self.reshape_input(batch);
                let Some(padded) = self.input.as_slice_mut() else {
                    return Err(DetectError::Inference {
                        reason: "the detector's input tensor is not contiguous".into(),
                    });
                };
                padded[..frames.len()].copy_from_slice(frames);
                padded[frames.len()..].fill(0.0);
                self.input.view()
            };
            let tensor = TensorRef::from_array_view(view).map_err(inference_error)?;
            let outputs = self
                .session
                .run(ort::inputs![tensor])
                .map_err(inference_error)?;
            let values = outputs[0]
                .try_extract_array::<f32>()
                .map_err(inference_error)?;
            let values = output_values(&values, batch, &self.decoder)?;
            output.extend_from_slice(&values[..count * out_len]);
        }
        Ok(output)
    }

    /// Decodes one image's raw output (from [`OnnxDetector::infer_raw`]) given its letterbox.
    pub fn decode_raw(
        &mut self,
        output: &[f32],
        letterbox: &Letterbox,
    ) -> Result<Vec<ModelDetection>, DetectError> {
        self.decoder.decode(output, letterbox, &self.label_map)
    }

    fn to_road_users(&self, all: &[ModelDetection]) -> Vec<Detection> {
        all.iter()
            .filter_map(|d| self.label_map.to_detection(d))
            .collect()
    }

    fn input_len(&self) -> usize {
        3 * self.input_width as usize * self.input_height as usize
    }

    /// The label map in use.
    pub fn label_map(&self) -> &LabelMap {
        &self.label_map
    }

    /// The output layout being decoded.
    pub fn layout(&self) -> OutputLayout {
        self.decoder.layout()
    }

    /// Model input `(width, height)` in pixels.
    pub fn input_size(&self) -> (u32, u32) {
        (self.input_width, self.input_height)
    }

    /// How input tensors are filled.
    pub fn preprocess(&self) -> Preprocess {
        self.preprocess
    }

    /// The thresholds in use.
    pub fn decode_config(&self) -> &DecodeConfig {
        self.decoder.config()
    }

    /// Where inference runs ([`Device::Cpu`] or [`Device::Cuda`]).
    pub fn device(&self) -> Device {
        self.device
    }

    /// The model's fixed batch size, `None` when it is dynamic.
    pub fn model_batch(&self) -> Option<usize> {
        self.model_batch
    }
}
