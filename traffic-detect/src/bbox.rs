//! Axis-aligned boxes in image pixels.

use serde::{Deserialize, Serialize};

/// An axis-aligned box in image pixels, corners `(x1, y1)` (top-left) and `(x2, y2)` (bottom-right).
///
/// Pixel coordinates have x to the right and y downwards. Serialises as
/// `{"x1": .., "y1": .., "x2": .., "y2": ..}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BBox {
    /// Left edge, pixels.
    pub x1: f64,
    /// Top edge, pixels.
    pub y1: f64,
    /// Right edge, pixels.
    pub x2: f64,
    /// Bottom edge, pixels.
    pub y2: f64,
}

impl BBox {
    /// A box from its corners (xyxy order), taken as given (see [`BBox::is_valid`]).
    pub const fn new(x1: f64, y1: f64, x2: f64, y2: f64) -> Self {
        Self { x1, y1, x2, y2 }
    }

    /// A box from its centre and size (the `cx, cy, w, h` layout YOLO models emit).
    pub fn from_cxcywh(cx: f64, cy: f64, w: f64, h: f64) -> Self {
        Self::new(cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)
    }

    /// A box from its top-left corner and size (the MOTChallenge `left, top, width, height` layout).
    pub fn from_xywh(x: f64, y: f64, w: f64, h: f64) -> Self {
        Self::new(x, y, x + w, y + h)
    }

    /// Width `x2 − x1` in pixels (negative for an inverted box).
    pub fn width(&self) -> f64 {
        self.x2 - self.x1
    }

    /// Height `y2 − y1` in pixels (negative for an inverted box).
    pub fn height(&self) -> f64 {
        self.y2 - self.y1
    }

    /// Area in square pixels; 0 for an empty or inverted box.
    pub fn area(&self) -> f64 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// Area of the overlap with `other` in square pixels (0 when they do not overlap).
    pub fn intersection_area(&self, other: &BBox) -> f64 {
        let w = self.x2.min(other.x2) - self.x1.max(other.x1);
        let h = self.y2.min(other.y2) - self.y1.max(other.y1);
        w.max(0.0) * h.max(0.0)
    }

    /// Intersection over union with `other`, in `[0, 1]`; 0 when the union is empty.
    pub fn iou(&self, other: &BBox) -> f64 {
        let inter = self.intersection_area(other);
        let union = self.area() + other.area() - inter;
        if union > 0.0 && union.is_finite() {
            (inter / union).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// Centre `[x, y]` in pixels.
    pub fn centre(&self) -> [f64; 2] {
        [0.5 * (self.x1 + self.x2), 0.5 * (self.y1 + self.y2)]
    }

    /// The ground reference point `[x, y]`: the bottom centre of the box, where a road user
    /// touches the road (the paper's reference location for mapping to the bird's-eye view).
    pub fn ground_point(&self) -> [f64; 2] {
        [0.5 * (self.x1 + self.x2), self.y2]
    }

    /// True when all corners are finite and the box has positive width and height.
    pub fn is_valid(&self) -> bool {
        [self.x1, self.y1, self.x2, self.y2]
            .iter()
            .all(|v| v.is_finite())
            && self.x2 > self.x1
            && self.y2 > self.y1
    }

    /// The box clipped to an image of `width` × `height` pixels (corners limited to `[0, width]`
    /// and `[0, height]`).
    pub fn clipped(&self, width: f64, height: f64) -> BBox {
        BBox::new(
            self.x1.clamp(0.0, width),
            self.y1.clamp(0.0, height),
            self.x2.clamp(0.0, width),
            self.y2.clamp(0.0, height),
        )
    }

    /// The box with every coordinate multiplied by `factor` (e.g. `1 / r` to undo a letterbox scale).
    pub fn scaled(&self, factor: f64) -> BBox {
        BBox::new(
            self.x1 * factor,
            self.y1 * factor,
            self.x2 * factor,
            self.y2 * factor,
        )
    }

    /// Corners as `[x1, y1, x2, y2]`.
    pub fn to_xyxy(&self) -> [f64; 4] {
        [self.x1, self.y1, self.x2, self.y2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn iou_of_known_overlaps() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        // Half overlap along x: intersection 50, union 150.
        let b = BBox::new(5.0, 0.0, 15.0, 10.0);
        assert_relative_eq!(a.iou(&b), 50.0 / 150.0, epsilon = 1e-12);
        // Contained box: intersection 25, union 100.
        let c = BBox::new(2.0, 2.0, 7.0, 7.0);
        assert_relative_eq!(a.iou(&c), 0.25, epsilon = 1e-12);
        assert_relative_eq!(a.iou(&a), 1.0, epsilon = 1e-12);
        // Touching edges do not overlap.
        assert_eq!(a.iou(&BBox::new(10.0, 0.0, 20.0, 10.0)), 0.0);
        // Disjoint.
        assert_eq!(a.iou(&BBox::new(30.0, 30.0, 40.0, 41.0)), 0.0);
    }

    #[test]
    fn degenerate_boxes_have_zero_iou_and_are_invalid() {
        let empty = BBox::new(3.0, 3.0, 3.0, 3.0);
        assert_eq!(empty.area(), 0.0);
        assert_eq!(empty.iou(&empty), 0.0);
        assert!(!empty.is_valid());
        let inverted = BBox::new(5.0, 5.0, 1.0, 1.0);
        assert_eq!(inverted.area(), 0.0);
        assert!(!inverted.is_valid());
        assert!(!BBox::new(0.0, 0.0, f64::NAN, 1.0).is_valid());
        assert!(!BBox::new(0.0, 0.0, f64::INFINITY, 1.0).is_valid());
        assert!(BBox::new(0.0, 0.0, 1.0, 1.0).is_valid());
    }

    #[test]
    fn geometry_accessors() {
        let b = BBox::new(10.0, 20.0, 50.0, 100.0);
        assert_eq!(b.width(), 40.0);
        assert_eq!(b.height(), 80.0);
        assert_eq!(b.area(), 3200.0);
        assert_eq!(b.centre(), [30.0, 60.0]);
        assert_eq!(b.ground_point(), [30.0, 100.0]);
        assert_eq!(BBox::from_cxcywh(30.0, 60.0, 40.0, 80.0), b);
        assert_eq!(BBox::from_xywh(10.0, 20.0, 40.0, 80.0), b);
        assert_eq!(b.scaled(0.5), BBox::new(5.0, 10.0, 25.0, 50.0));
        assert_eq!(
            BBox::new(-5.0, 10.0, 700.0, 500.0).clipped(640.0, 480.0),
            BBox::new(0.0, 10.0, 640.0, 480.0)
        );
    }

    #[test]
    fn serde_round_trip_uses_corner_names() {
        let b = BBox::new(1.5, 2.0, 3.25, 4.0);
        let json = serde_json::to_string(&b).unwrap();
        assert_eq!(json, r#"{"x1":1.5,"y1":2.0,"x2":3.25,"y2":4.0}"#);
        assert_eq!(serde_json::from_str::<BBox>(&json).unwrap(), b);
    }

    fn arb_box() -> impl Strategy<Value = BBox> {
        (
            -100.0..100.0f64,
            -100.0..100.0f64,
            0.1..50.0f64,
            0.1..50.0f64,
        )
            .prop_map(|(x, y, w, h)| BBox::from_xywh(x, y, w, h))
    }

    proptest! {
        #[test]
        fn iou_is_symmetric_and_bounded(a in arb_box(), b in arb_box()) {
            let ab = a.iou(&b);
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - b.iou(&a)).abs() < 1e-12);
            prop_assert!((a.iou(&a) - 1.0).abs() < 1e-12);
        }

        #[test]
        fn iou_is_invariant_to_translation_and_scale(a in arb_box(), b in arb_box(),
                dx in -50.0..50.0f64, s in 0.1..10.0f64) {
            let t = |q: &BBox| BBox::new((q.x1 + dx) * s, q.y1 * s, (q.x2 + dx) * s, q.y2 * s);
            prop_assert!((a.iou(&b) - t(&a).iou(&t(&b))).abs() < 1e-9);
        }
    }
}
