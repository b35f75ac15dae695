//! Road-user detection for Traffic-Net: boxes, the 11-class MIO-TCD road-user taxonomy, and an
//! ONNX Runtime detector for YOLO-family models (YOLOX, YOLOv5, YOLOv8/11) with letterboxing,
//! output decoding and class-aware NMS.
//!
//! The types ([`BBox`], [`RoadUserClass`], [`Detection`], [`LabelMap`]) and the decoding / NMS
//! functions compile without ONNX Runtime (`default-features = false`); the detector
//! (`OnnxDetector`) needs the default feature `onnx`.
//!
//! Boxes and their ground reference point (bottom centre):
//!
//! ```
//! use traffic_detect::{BBox, Detection, RoadUserClass};
//! let a = BBox::new(0.0, 0.0, 10.0, 10.0);
//! let b = BBox::new(5.0, 0.0, 15.0, 10.0);
//! assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-12);
//! let car = Detection::new(a, 0.9, RoadUserClass::Car);
//! assert_eq!(car.ground_point(), [5.0, 10.0]);
//! assert!(car.class.is_vehicle());
//! ```
//!
//! Mapping a model's labels to the taxonomy (COCO by default, or a label file):
//!
//! ```
//! use traffic_detect::{LabelMap, RoadUserClass};
//! let coco = LabelMap::default();
//! assert_eq!(coco.class(7), Some(RoadUserClass::SingleUnitTruck)); // COCO "truck"
//! let custom = LabelMap::from_text("car\nvan: work_van\nsign: -\n")?;
//! assert_eq!(custom.class(1), Some(RoadUserClass::WorkVan));
//! # Ok::<(), traffic_detect::DetectError>(())
//! ```

mod bbox;
mod class;
mod detection;
mod error;
mod label_map;

pub use bbox::BBox;
pub use class::RoadUserClass;
pub use detection::{Detection, ModelDetection};
pub use error::DetectError;
pub use label_map::{COCO_NAMES, LabelMap};

pub mod decode;
#[cfg(feature = "onnx")]
mod detector;
#[cfg(feature = "onnx")]
pub mod letterbox;
#[cfg(feature = "onnx")]
mod runtime;

pub use decode::OutputLayout;
#[cfg(feature = "onnx")]
pub use detector::{Device, OnnxDetector, OnnxDetectorBuilder};
#[cfg(feature = "onnx")]
pub use image::RgbImage;
