//! The counting lines and zones drawn where people look: on the BEV video's satellite
//! background, on every camera frame, and on the report's satellite image.

use super::{CountSpace, CountingPlan};
use crate::render;
use image::{Rgb, RgbImage};
use traffic_calib::{Calibration, Point2};

/// Counting lines are drawn yellow, zones cyan.
const LINE_COLOUR: Rgb<u8> = Rgb([255, 214, 0]);
const ZONE_COLOUR: Rgb<u8> = Rgb([0, 220, 255]);

/// Points per segment of a shape mapped into the camera (lens distortion bends straight lines).
const CAMERA_SAMPLES_PER_SEGMENT: usize = 24;

/// One shape to draw: its points, whether it is a zone (closed), its name.
#[derive(Debug, Clone)]
pub(crate) struct Shape {
    pub(crate) points: Vec<[f64; 2]>,
    pub(crate) zone: bool,
    pub(crate) label: String,
}

/// The plan's shapes in camera pixels and in satellite pixels (where they can be mapped).
#[derive(Debug, Clone, Default)]
pub(crate) struct ZoneOverlay {
    pub(crate) camera: Vec<Shape>,
    pub(crate) satellite: Vec<Shape>,
}

fn shapes(plan: &CountingPlan) -> Vec<Shape> {
    let lines = plan.lines.iter().map(|l| Shape {
        points: l.points().to_vec(),
        zone: false,
        label: l.name().to_owned(),
    });
    let zones = plan.zones.iter().map(|z| Shape {
        points: z.ring().to_vec(),
        zone: true,
        label: z.name().to_owned(),
    });
    lines.chain(zones).collect()
}

/// Densified so the shape follows the lens in the camera image.
fn densify(points: &[[f64; 2]], closed: bool) -> Vec<[f64; 2]> {
    let mut ring = points.to_vec();
    if closed && let Some(&first) = points.first() {
        ring.push(first);
    }
    let mut out = Vec::new();
    for w in ring.windows(2) {
        for k in 0..CAMERA_SAMPLES_PER_SEGMENT {
            let t = k as f64 / CAMERA_SAMPLES_PER_SEGMENT as f64;
            out.push([
                w[0][0] + t * (w[1][0] - w[0][0]),
                w[0][1] + t * (w[1][1] - w[0][1]),
            ]);
        }
    }
    if let Some(&last) = ring.last() {
        out.push(last);
    }
    out
}

impl ZoneOverlay {
    /// The plan in both images; a point that does not map (behind the camera) ends its run.
    pub(crate) fn new(plan: &CountingPlan, calibration: Option<&Calibration>) -> Self {
        let mut overlay = Self::default();
        for shape in shapes(plan) {
            match (plan.space, calibration) {
                (CountSpace::Metres, Some(cal)) => {
                    let camera: Vec<[f64; 2]> = densify(&shape.points, shape.zone)
                        .into_iter()
                        .filter_map(|p| cal.metres_to_camera(Point2::new(p[0], p[1])).ok())
                        .filter(|q| q.x.is_finite() && q.y.is_finite())
                        .map(|q| [q.x, q.y])
                        .collect();
                    overlay.camera.push(Shape {
                        points: camera,
                        zone: shape.zone,
                        label: shape.label.clone(),
                    });
                    let mpp = cal.metres_per_pixel;
                    overlay.satellite.push(Shape {
                        points: shape
                            .points
                            .iter()
                            .map(|p| [p[0] / mpp, p[1] / mpp])
                            .collect(),
                        ..shape
                    });
                }
                _ => overlay.camera.push(Shape {
                    points: densify(&shape.points, shape.zone),
                    ..shape
                }),
            }
        }
        overlay
    }

    /// Draws the camera shapes on a camera frame.
    pub(crate) fn draw_camera(&self, img: &mut RgbImage) {
        draw(img, &self.camera, 1.0, false);
    }

    /// Draws the satellite shapes on a satellite image scaled by `scale`.
    pub(crate) fn draw_satellite(&self, img: &mut RgbImage, scale: f64) {
        draw(img, &self.satellite, scale, true);
    }
}

/// Satellite shapes are the plan's vertices (zones filled, `polygons`); camera shapes are
/// densified polylines, closed already, drawn without fill (every frame).
fn draw(img: &mut RgbImage, shapes: &[Shape], scale: f64, polygons: bool) {
    for s in shapes {
        let colour = if s.zone { ZONE_COLOUR } else { LINE_COLOUR };
        let pts: Vec<[f64; 2]> = s
            .points
            .iter()
            .map(|p| [p[0] * scale, p[1] * scale])
            .collect();
        if s.zone && polygons {
            render::fill_polygon(img, &pts, colour, 0.15);
            render::draw_polygon(img, &pts, colour, 1);
        } else {
            for w in pts.windows(2) {
                render::draw_line(img, w[0], w[1], colour, 2);
            }
        }
        if let Some(p) = pts.first() {
            render::draw_label(img, p[0] + 3.0, p[1] + 3.0, &s.label, colour, 1);
        }
    }
}
