//! A simulated detector: ground truth in, imperfect detections out (misses, false positives,
//! box jitter, class confusion), seeded per frame so any frame gives the same answer.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use traffic_detect::{BBox, Detection, RoadUserClass};

use crate::noise::mix64;
use crate::truth::FrameTruth;

/// Configures a [`SimulatedDetector`].
#[derive(Debug, Clone)]
pub struct SimulatedDetectorBuilder {
    miss_rate: f64,
    false_positives_per_frame: f64,
    jitter_px: f64,
    class_confusion: f64,
    max_occlusion: f64,
    min_box_px: f64,
    image_size: [u32; 2],
    seed: u64,
}

impl Default for SimulatedDetectorBuilder {
    fn default() -> Self {
        Self {
            miss_rate: 0.05,
            false_positives_per_frame: 0.1,
            jitter_px: 1.5,
            class_confusion: 0.08,
            max_occlusion: 0.8,
            min_box_px: 6.0,
            image_size: [1280, 720],
            seed: 0,
        }
    }
}

impl SimulatedDetectorBuilder {
    /// Probability of missing a fully visible object (0.05); partly occluded ones are missed
    /// more often, objects more occluded than `max_occlusion` always.
    pub fn miss_rate(mut self, p: f64) -> Self {
        self.miss_rate = p.clamp(0.0, 1.0);
        self
    }
    /// Mean number of false positives per frame (Poisson; 0.1).
    pub fn false_positives_per_frame(mut self, mean: f64) -> Self {
        self.false_positives_per_frame = mean.max(0.0);
        self
    }
    /// Same as [`SimulatedDetectorBuilder::false_positives_per_frame`] (the name the workspace
    /// contract uses): mean false positives per frame.
    pub fn false_positive_rate(self, mean_per_frame: f64) -> Self {
        self.false_positives_per_frame(mean_per_frame)
    }
    /// Standard deviation of the noise on each box edge, pixels (1.5).
    pub fn jitter_px(mut self, sigma: f64) -> Self {
        self.jitter_px = sigma.max(0.0);
        self
    }
    /// Probability of reporting a confusable class (car ↔ van / pickup, truck ↔ bus, bicycle ↔
    /// motorcycle; 0.08).
    pub fn class_confusion(mut self, p: f64) -> Self {
        self.class_confusion = p.clamp(0.0, 1.0);
        self
    }
    /// Occlusion ratio above which an object is never detected (0.8).
    pub fn max_occlusion(mut self, r: f64) -> Self {
        self.max_occlusion = r.clamp(0.0, 1.0);
        self
    }
    /// Boxes narrower or shorter than this are not detected, pixels (6).
    pub fn min_box_px(mut self, px: f64) -> Self {
        self.min_box_px = px.max(0.0);
        self
    }
    /// Image size, for clipping and false positives (1280×720).
    pub fn image_size(mut self, width: u32, height: u32) -> Self {
        self.image_size = [width.max(1), height.max(1)];
        self
    }
    /// Seed (0).
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Builds the detector.
    pub fn build(self) -> SimulatedDetector {
        SimulatedDetector { cfg: self }
    }
}

/// Turns [`FrameTruth`] into [`Detection`]s the way an imperfect detector would.
#[derive(Debug, Clone)]
pub struct SimulatedDetector {
    cfg: SimulatedDetectorBuilder,
}

/// Classes a detector plausibly mistakes `c` for.
fn confusable(c: RoadUserClass) -> &'static [RoadUserClass] {
    use RoadUserClass as C;
    match c {
        C::Car => &[C::WorkVan, C::PickupTruck],
        C::WorkVan => &[C::Car, C::SingleUnitTruck],
        C::PickupTruck => &[C::Car, C::WorkVan],
        C::SingleUnitTruck => &[C::ArticulatedTruck, C::WorkVan, C::Bus],
        C::ArticulatedTruck => &[C::SingleUnitTruck],
        C::Bus => &[C::SingleUnitTruck],
        C::Bicycle => &[C::Motorcycle],
        C::Motorcycle => &[C::Bicycle],
        C::MotorisedVehicle => &[C::Car],
        C::NonMotorisedVehicle => &[C::Bicycle],
        C::Pedestrian => &[],
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller.
    let u1: f64 = rng.random_range(1e-12..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl SimulatedDetector {
    /// A builder with the defaults.
    pub fn builder() -> SimulatedDetectorBuilder {
        SimulatedDetectorBuilder::default()
    }

    /// Detections for one frame; the same frame always gives the same detections.
    pub fn detect(&mut self, truth: &FrameTruth) -> Vec<Detection> {
        let c = &self.cfg;
        let mut rng =
            ChaCha8Rng::seed_from_u64(mix64(c.seed ^ mix64(truth.frame.wrapping_add(0xde7ec7))));
        let (wf, hf) = (f64::from(c.image_size[0]), f64::from(c.image_size[1]));
        let mut out = Vec::new();
        for o in &truth.objects {
            if o.occlusion > c.max_occlusion
                || o.bbox.width() < c.min_box_px
                || o.bbox.height() < c.min_box_px
            {
                continue;
            }
            // Misses grow with occlusion up to certainty at max_occlusion.
            let occ = if c.max_occlusion > 0.0 {
                o.occlusion / c.max_occlusion
            } else {
                0.0
            };
            let p_miss = c.miss_rate + (1.0 - c.miss_rate) * occ.powi(3);
            if rng.random_bool(p_miss.clamp(0.0, 1.0)) {
                continue;
            }
            let j = c.jitter_px;
            let b = o.bbox;
            let bbox = BBox::new(
                (b.x1 + j * normal(&mut rng)).clamp(0.0, wf),
                (b.y1 + j * normal(&mut rng)).clamp(0.0, hf),
                (b.x2 + j * normal(&mut rng)).clamp(0.0, wf),
                (b.y2 + j * normal(&mut rng)).clamp(0.0, hf),
            );
            if !bbox.is_valid() || bbox.width() < 1.0 || bbox.height() < 1.0 {
                continue;
            }
            let size = (b.width() * b.height()).sqrt();
            let score = (0.55
                + 0.4 * (1.0 - o.occlusion) * (size / 60.0).min(1.0)
                + 0.04 * normal(&mut rng))
            .clamp(0.05, 0.99) as f32;
            let alternatives = confusable(o.class);
            let confused = !alternatives.is_empty() && rng.random_bool(c.class_confusion);
            let (class, other) = if alternatives.is_empty() {
                (o.class, None)
            } else {
                let alt = alternatives[rng.random_range(0..alternatives.len())];
                if confused {
                    (alt, Some(o.class))
                } else {
                    (o.class, Some(alt))
                }
            };
            let mut d = Detection::new(bbox, score, class);
            if let Some(other) = other {
                // The runner-up class keeps part of the score, as real class heads do.
                let share: f32 = if confused {
                    rng.random_range(0.5..0.9)
                } else {
                    rng.random_range(0.0..0.3)
                };
                d.class_scores[other.index()] = score * share;
            }
            out.push(d);
        }
        // False positives: Poisson count, boxes on the lower two thirds (where the road is).
        let mut k = 0;
        let limit = (-c.false_positives_per_frame).exp();
        let mut p = rng.random_range(0.0..1.0f64);
        while p > limit && k < 50 {
            k += 1;
            p *= rng.random_range(0.0..1.0f64);
        }
        for _ in 0..k {
            let ped = rng.random_bool(0.3);
            let h = rng.random_range(20.0..120.0f64);
            let w = if ped {
                h * rng.random_range(0.3..0.5)
            } else {
                h * rng.random_range(1.0..2.2)
            };
            let x = rng.random_range(0.0..(wf - w).max(1.0));
            let y = rng.random_range(hf / 3.0..(hf - h).max(hf / 3.0 + 1.0));
            let class = if ped {
                RoadUserClass::Pedestrian
            } else {
                RoadUserClass::Car
            };
            let score = rng.random_range(0.3..0.6f64) as f32;
            out.push(Detection::new(
                BBox::new(x, y, (x + w).min(wf), (y + h).min(hf)),
                score,
                class,
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::truth::ObjectTruth;

    fn truth(n: usize) -> FrameTruth {
        let objects = (0..n)
            .map(|i| ObjectTruth {
                id: i as u64 + 1,
                class: RoadUserClass::Car,
                bbox: BBox::new(
                    100.0 + i as f64 * 50.0,
                    300.0,
                    140.0 + i as f64 * 50.0,
                    330.0,
                ),
                full_bbox: BBox::new(100.0, 300.0, 140.0, 330.0),
                occlusion: 0.0,
                truncation: 0.0,
                visible_pixels: 1200,
                position_m: [0.0, 0.0],
                speed_mps: 10.0,
                bbox_ground_point_m: None,
                acceleration_mps2: 0.0,
                heading_deg: 0.0,
                dimensions_m: [4.5, 1.8, 1.5],
                cuboid_image: [[0.0; 2]; 8],
                parked: false,
            })
            .collect();
        FrameTruth {
            frame: 3,
            time_s: 0.1,
            objects,
        }
    }

    #[test]
    fn rates_are_honoured() {
        let t = truth(20);
        let mut det = SimulatedDetector::builder()
            .miss_rate(0.25)
            .false_positives_per_frame(0.0)
            .class_confusion(0.2)
            .seed(9)
            .build();
        let (mut found, mut confused, mut frames) = (0usize, 0usize, 0usize);
        for f in 0..200 {
            let mut tf = t.clone();
            tf.frame = f;
            let d = det.detect(&tf);
            found += d.len();
            confused += d.iter().filter(|d| d.class != RoadUserClass::Car).count();
            frames += 1;
        }
        let recall = found as f64 / (frames * 20) as f64;
        assert!((recall - 0.75).abs() < 0.03, "recall {recall}");
        let conf = confused as f64 / found as f64;
        assert!((conf - 0.2).abs() < 0.03, "confusion {conf}");
        // Deterministic per frame.
        assert_eq!(det.detect(&t), det.detect(&t));
    }

    #[test]
    fn false_positive_count_is_poisson_mean() {
        let t = truth(0);
        let mut det = SimulatedDetector::builder()
            .false_positives_per_frame(0.5)
            .seed(1)
            .build();
        let total: usize = (0..2000)
            .map(|f| {
                let mut tf = t.clone();
                tf.frame = f;
                det.detect(&tf).len()
            })
            .sum();
        let mean = total as f64 / 2000.0;
        assert!((mean - 0.5).abs() < 0.05, "mean {mean}");
    }

    #[test]
    fn jitter_has_the_configured_spread() {
        let t = truth(1);
        let mut det = SimulatedDetector::builder()
            .miss_rate(0.0)
            .false_positives_per_frame(0.0)
            .jitter_px(2.0)
            .seed(5)
            .build();
        let mut sq = 0.0;
        let mut n = 0.0;
        for f in 0..2000 {
            let mut tf = t.clone();
            tf.frame = f;
            for d in det.detect(&tf) {
                sq += (d.bbox.x1 - 100.0).powi(2);
                n += 1.0;
            }
        }
        let sd = (sq / n).sqrt();
        assert!((sd - 2.0).abs() < 0.1, "sd {sd}");
    }
}
