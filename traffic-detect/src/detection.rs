//! Detections in the road-user taxonomy and raw model detections.

use serde::{Deserialize, Serialize};

use crate::{BBox, RoadUserClass};

/// One detected road user: a box, a confidence and a class of the taxonomy, plus the per-class
/// scores (used by the tracker's class vector).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Box in original-image pixels.
    pub bbox: BBox,
    /// Confidence in `[0, 1]` of the detection as `class`.
    pub score: f32,
    /// The road-user class.
    pub class: RoadUserClass,
    /// Score per taxonomy class, indexed by [`RoadUserClass::index`].
    pub class_scores: [f32; RoadUserClass::COUNT],
}

impl Detection {
    /// A detection whose `class_scores` are one-hot: `score` at `class`, 0 elsewhere.
    pub fn new(bbox: BBox, score: f32, class: RoadUserClass) -> Self {
        let mut class_scores = [0.0; RoadUserClass::COUNT];
        class_scores[class.index()] = score;
        Self {
            bbox,
            score,
            class,
            class_scores,
        }
    }

    /// The ground reference point (bottom centre of the box), pixels.
    pub fn ground_point(&self) -> [f64; 2] {
        self.bbox.ground_point()
    }
}

/// A detection in the model's own label space, before mapping to the taxonomy.
///
/// Produced by the decoder for every model class (COCO "dog" as much as "car"); convert with
/// [`crate::LabelMap::to_detection`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelDetection {
    /// Box in original-image pixels (not clipped to the image).
    pub bbox: BBox,
    /// Confidence in `[0, 1]` (objectness × class score where the model has objectness).
    pub score: f32,
    /// The model's class id (row of its label list).
    pub class_id: usize,
    /// The box's scores in the taxonomy: for each road-user class the highest score of
    /// any model class the label map sends there (0 for classes no model class maps to).
    pub class_scores: [f32; RoadUserClass::COUNT],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_is_one_hot_and_ground_point_is_bottom_centre() {
        let d = Detection::new(BBox::new(10.0, 20.0, 30.0, 60.0), 0.75, RoadUserClass::Bus);
        let mut expected = [0.0f32; 11];
        expected[2] = 0.75;
        assert_eq!(d.class_scores, expected);
        assert_eq!(d.ground_point(), [20.0, 60.0]);
    }
}
