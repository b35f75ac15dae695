//! Calibration without a satellite image, from what a highway operator has: lane lines, lines
//! across the road and a few known distances on the ground. The vanishing points of the two
//! line families make the ground plane affine-correct, the distances (and the right angle
//! between the families) make it metric ([`GroundRectification`]); the result is written as an
//! ordinary [`Calibration`] whose "satellite image" is a synthesised top view of the road, so
//! everything downstream (`run`, the bird's-eye view, speeds in metres) works unchanged.

use std::path::Path;

use nalgebra::Matrix3;
use serde::Deserialize;

use crate::{
    CalibError, Calibration, CalibrationMethod, DistanceSegment, GroundRectification, Homography,
    Point2, RadialDistortion, vanishing_point,
};

/// A known ground distance between two image points, as `lines.json` gives it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct KnownDistance {
    /// First image point, pixels.
    pub p1: [f64; 2],
    /// Second image point, pixels.
    pub p2: [f64; 2],
    /// Their distance on the ground, metres.
    pub metres: f64,
}

/// The content of a `lines.json`: image lines (homogeneous `[a, b, c]`, `a x + b y + c = 0` in
/// pixels) along and across the road, and known distances.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadLines {
    /// Width and height of the camera image the lines were drawn on.
    pub image_size: [u32; 2],
    /// Lines along the road (lane dividers, kerbs): at least two.
    pub along_road: Vec<[f64; 3]>,
    /// Lines across the road (stop lines, crossings, gantries): at least two.
    pub across_road: Vec<[f64; 3]>,
    /// Known ground distances: at least two, along and across the road.
    pub distances: Vec<KnownDistance>,
}

/// The top view the calibration maps into: at most this many pixels on its longer side.
const TOP_VIEW_MAX_SIDE_PX: f64 = 2000.0;
/// ... and no finer than this, metres per pixel.
const TOP_VIEW_FINEST_M_PER_PX: f64 = 0.05;
/// The top view reaches at most this far (metres) from the nearest ground the camera sees: the
/// far field of a low camera stretches to the horizon, where the ground is not resolved.
const TOP_VIEW_MAX_RANGE_M: f64 = 250.0;

impl RoadLines {
    /// Reads and checks a `lines.json`.
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibError::Io {
            action: "reading",
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks the text of a `lines.json`.
    pub fn from_json_str(json: &str) -> Result<Self, CalibError> {
        Self::parse(json, "lines JSON")
    }

    fn parse(json: &str, origin: &str) -> Result<Self, CalibError> {
        let lines: RoadLines = serde_json::from_str(json).map_err(|e| CalibError::InvalidInput {
            what: "lines file",
            message: format!(
                "{origin}: {e}; expected {{\"image_size\": [w, h], \"along_road\": [[a, b, c], ...], \"across_road\": [[a, b, c], ...], \"distances\": [{{\"p1\": [x, y], \"p2\": [x, y], \"metres\": d}}, ...]}}"
            ),
        })?;
        lines.validate()?;
        Ok(lines)
    }

    fn validate(&self) -> Result<(), CalibError> {
        let bad = |message: String| CalibError::InvalidInput {
            what: "lines file",
            message,
        };
        if self.image_size[0] == 0 || self.image_size[1] == 0 {
            return Err(bad(format!(
                "image_size {:?} has no pixels",
                self.image_size
            )));
        }
        for (name, lines) in [
            ("along_road", &self.along_road),
            ("across_road", &self.across_road),
        ] {
            if lines.len() < 2 {
                return Err(bad(format!(
                    "{name} has {} line(s); give at least 2 (their crossing is the vanishing point)",
                    lines.len()
                )));
            }
            if let Some(l) = lines
                .iter()
                .find(|l| !l.iter().all(|v| v.is_finite()) || (l[0] == 0.0 && l[1] == 0.0))
            {
                return Err(bad(format!(
                    "{name} line {l:?} is not a line (a and b both 0, or not finite)"
                )));
            }
        }
        let [w, h] = self.image_size.map(f64::from);
        let inside = |p: [f64; 2]| {
            p[0].is_finite()
                && p[1].is_finite()
                && (-1.0..=w + 1.0).contains(&p[0])
                && (-1.0..=h + 1.0).contains(&p[1])
        };
        for (i, d) in self.distances.iter().enumerate() {
            if !(d.metres.is_finite() && d.metres > 0.0) {
                return Err(bad(format!(
                    "distance {} (from 1): {} metres is not a length > 0",
                    i + 1,
                    d.metres
                )));
            }
            for p in [d.p1, d.p2] {
                if !inside(p) {
                    return Err(bad(format!(
                        "distance {} (from 1): point [{}, {}] lies outside the {}×{} image",
                        i + 1,
                        p[0],
                        p[1],
                        self.image_size[0],
                        self.image_size[1]
                    )));
                }
            }
            if d.p1 == d.p2 {
                return Err(bad(format!(
                    "distance {} (from 1): p1 and p2 are the same point",
                    i + 1
                )));
            }
        }
        Ok(())
    }

    /// The vanishing points and the metric rectification of the ground.
    pub fn rectification(&self) -> Result<GroundRectification, CalibError> {
        self.validate()?;
        let along = vanishing_point(&self.along_road)?;
        let across = vanishing_point(&self.across_road)?;
        let segments: Vec<DistanceSegment> = self
            .distances
            .iter()
            .map(|d| DistanceSegment {
                p1: d.p1,
                p2: d.p2,
                distance_m: d.metres,
            })
            .collect();
        GroundRectification::fit(&segments, self.image_size, along, across)
    }

    /// A calibration of the camera onto a synthesised top view of its ground: north-up means
    /// "along the road is up", ι chosen so the view fits 2000 pixels (never finer than
    /// 5 cm per pixel). Method [`CalibrationMethod::LaneLines`]; no lens distortion (draw the
    /// lines on an undistorted frame).
    pub fn calibration(&self) -> Result<Calibration, CalibError> {
        let rect = self.rectification()?;
        let [w, hgt] = self.image_size.map(f64::from);
        let bottom = Point2::new(w / 2.0, hgt - 0.5);
        // The rectification's rigid frame may be mirrored (a camera sees the ground unmirrored):
        // flip it then, so the top view is the ground as seen from above.
        let mirrored = rect
            .homography()
            .jacobian(bottom)
            .map(|j| j.determinant() < 0.0)
            .unwrap_or(false);
        let flip = Matrix3::new(
            if mirrored { -1.0 } else { 1.0 },
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let h = flip * rect.homography().matrix();
        let ground = Homography::from_matrix(h)?;
        // The ground the camera sees: a grid over the image, points below the horizon (the side
        // of the bottom row's centre) only.
        let to_ground = |p: Point2<f64>| ground.apply(p).ok();
        let side = ground.depth_sign(bottom);
        let Some(near) = to_ground(bottom) else {
            return Err(CalibError::EstimationFailed(
                "the bottom of the image does not map to the ground: the along- and across-road lines give a horizon below the image".into(),
            ));
        };
        // Rotate so that the along-road direction points up (−y) in the top view.
        let along = vanishing_point(&self.along_road)?;
        let towards = if along[2].abs() > 1e-12 {
            Point2::new(along[0] / along[2], along[1] / along[2])
        } else {
            Point2::new(w / 2.0, -1e6)
        };
        let step = Point2::new(
            bottom.x + 0.01 * (towards.x - bottom.x),
            bottom.y + 0.01 * (towards.y - bottom.y),
        );
        let dir = to_ground(step)
            .map(|s| s - near)
            .filter(|d| d.norm() > 0.0)
            .unwrap_or(nalgebra::Vector2::new(0.0, -1.0));
        let angle = (-dir.x).atan2(-dir.y);
        let (s, c) = angle.sin_cos();
        let rotate = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        let mut pts = Vec::new();
        for i in 0..=32 {
            for j in 0..=32 {
                let p = Point2::new(w * f64::from(i) / 32.0, hgt * f64::from(j) / 32.0);
                if ground.depth_sign(p) != side {
                    continue;
                }
                if let Some(g) = to_ground(p)
                    && (g - near).norm() <= TOP_VIEW_MAX_RANGE_M
                {
                    let r = rotate * nalgebra::Vector3::new(g.x, g.y, 1.0);
                    pts.push((r.x, r.y));
                }
            }
        }
        let bbox = |pts: &[(f64, f64)]| {
            pts.iter().fold(
                (f64::MAX, f64::MAX, f64::MIN, f64::MIN),
                |(x0, y0, x1, y1), &(x, y)| (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
            )
        };
        let (gx0, gy0, gx1, gy1) = bbox(&pts);
        if pts.len() < 4 || gx1 <= gx0 || gy1 <= gy0 {
            return Err(CalibError::EstimationFailed(
                "the camera's ground region is empty under the fitted rectification; check the lines".into(),
            ));
        }
        // The road is where the lines are: the view spans them (and the known distances) with
        // a margin, within what the camera sees, instead of the whole stretched far field.
        let mut road = Vec::new();
        let mut add = |p: Point2<f64>| {
            if ground.depth_sign(p) == side
                && let Some(g) = to_ground(p)
                && (g - near).norm() <= TOP_VIEW_MAX_RANGE_M
            {
                let r = rotate * nalgebra::Vector3::new(g.x, g.y, 1.0);
                road.push((r.x, r.y));
            }
        };
        for l in self.along_road.iter().chain(&self.across_road) {
            for k in 0..=32 {
                let t = f64::from(k) / 32.0;
                // Points of the line inside the image, along its longer image extent.
                let p = if l[0].abs() > l[1].abs() {
                    let y = t * hgt;
                    Point2::new(-(l[1] * y + l[2]) / l[0], y)
                } else {
                    let x = t * w;
                    Point2::new(x, -(l[0] * x + l[2]) / l[1])
                };
                if p.x >= 0.0 && p.x <= w && p.y >= 0.0 && p.y <= hgt {
                    add(p);
                }
            }
        }
        for d in &self.distances {
            add(Point2::new(d.p1[0], d.p1[1]));
            add(Point2::new(d.p2[0], d.p2[1]));
        }
        let (rx0, ry0, rx1, ry1) = bbox(&road);
        let margin = 15.0;
        let (x0, y0, x1, y1) = if road.len() >= 2 {
            (
                (rx0 - margin).max(gx0),
                (ry0 - margin).max(gy0),
                (rx1 + margin).min(gx1),
                (ry1 + margin).min(gy1),
            )
        } else {
            (gx0, gy0, gx1, gy1)
        };
        let iota = ((x1 - x0).max(y1 - y0) / TOP_VIEW_MAX_SIDE_PX).max(TOP_VIEW_FINEST_M_PER_PX);
        let to_px = Matrix3::new(
            1.0 / iota,
            0.0,
            -x0 / iota,
            0.0,
            1.0 / iota,
            -y0 / iota,
            0.0,
            0.0,
            1.0,
        );
        let g = Homography::from_matrix(to_px * rotate * h)?;
        let size = [
            ((x1 - x0) / iota).ceil() as u32,
            ((y1 - y0) / iota).ceil() as u32,
        ];
        Calibration::new(
            g,
            RadialDistortion::none(self.image_size[0], self.image_size[1]),
            iota,
            self.image_size,
            size,
            CalibrationMethod::LaneLines,
        )
    }
}
