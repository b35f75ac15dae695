//! Plane geometry in satellite metres (x right, y down): polylines with arc length, offsets,
//! nearest-point queries and oriented rectangles.

/// A polyline parametrised by arc length.
#[derive(Debug, Clone)]
pub(crate) struct Polyline {
    pub points: Vec<[f64; 2]>,
    /// Cumulative arc length at each point.
    pub cumulative: Vec<f64>,
    /// Bounding box of each segment: min x, min y, max x, max y.
    seg_boxes: Vec<[f64; 4]>,
}

/// Nearest point on a polyline.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projection {
    /// Arc length of the foot point.
    pub s: f64,
    /// Signed lateral offset, positive to the right of the direction of travel as seen on the
    /// satellite image.
    pub d: f64,
}

impl Polyline {
    /// Arc lengths (on `self`, on `other`) where two polylines cross, in the order of
    /// `self`'s segments.
    pub(crate) fn crossings(&self, other: &Polyline) -> Vec<(f64, f64)> {
        let (a, b) = (self, other);
        let mut out = Vec::new();
        for i in 0..a.points.len().saturating_sub(1) {
            for j in 0..b.points.len().saturating_sub(1) {
                let (p, p2, q, q2) = (a.points[i], a.points[i + 1], b.points[j], b.points[j + 1]);
                let r = [p2[0] - p[0], p2[1] - p[1]];
                let s = [q2[0] - q[0], q2[1] - q[1]];
                let den = r[0] * s[1] - r[1] * s[0];
                if den.abs() < 1e-12 {
                    continue;
                }
                let qp = [q[0] - p[0], q[1] - p[1]];
                let t = (qp[0] * s[1] - qp[1] * s[0]) / den;
                let u = (qp[0] * r[1] - qp[1] * r[0]) / den;
                if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
                    let la = r[0].hypot(r[1]);
                    let lb = s[0].hypot(s[1]);
                    out.push((a.cumulative[i] + t * la, b.cumulative[j] + u * lb));
                }
            }
        }
        out
    }

    pub fn new(points: Vec<[f64; 2]>) -> Self {
        let mut cumulative = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                let q = points[i - 1];
                acc += (p[0] - q[0]).hypot(p[1] - q[1]);
            }
            cumulative.push(acc);
        }
        let seg_boxes = points
            .windows(2)
            .map(|w| {
                [
                    w[0][0].min(w[1][0]),
                    w[0][1].min(w[1][1]),
                    w[0][0].max(w[1][0]),
                    w[0][1].max(w[1][1]),
                ]
            })
            .collect();
        Self {
            points,
            cumulative,
            seg_boxes,
        }
    }

    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    fn segment_at(&self, s: f64) -> usize {
        let n = self.points.len();
        if n < 2 {
            return 0;
        }
        match self
            .cumulative
            .binary_search_by(|c| c.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        }
    }

    /// Unit direction of the segment containing arc length `s`.
    pub fn tangent(&self, s: f64) -> [f64; 2] {
        if self.points.len() < 2 {
            return [1.0, 0.0];
        }
        let i = self.segment_at(s);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-12);
        [(b[0] - a[0]) / len, (b[1] - a[1]) / len]
    }

    /// The point at arc length `s` (clamped to the ends, extrapolated linearly beyond them).
    pub fn point(&self, s: f64) -> [f64; 2] {
        if self.points.len() < 2 {
            return self.points.first().copied().unwrap_or([0.0, 0.0]);
        }
        let i = self.segment_at(s);
        let t = self.tangent(s);
        let a = self.points[i];
        let ds = s - self.cumulative[i];
        [a[0] + t[0] * ds, a[1] + t[1] * ds]
    }

    /// The point at arc length `s` and lateral offset `d` (positive right of travel).
    pub fn point_offset(&self, s: f64, d: f64) -> [f64; 2] {
        let p = self.point(s);
        let t = self.tangent(s);
        // Right of travel on an image with y down is (−t_y, t_x).
        [p[0] - t[1] * d, p[1] + t[0] * d]
    }

    /// Nearest point, considering only segments within `max_dist` (None if there is none).
    pub fn project(&self, p: [f64; 2], max_dist: f64) -> Option<Projection> {
        let mut best: Option<(f64, Projection)> = None;
        for (i, b) in self.seg_boxes.iter().enumerate() {
            if p[0] < b[0] - max_dist
                || p[0] > b[2] + max_dist
                || p[1] < b[1] - max_dist
                || p[1] > b[3] + max_dist
            {
                continue;
            }
            let (a, c) = (self.points[i], self.points[i + 1]);
            let (vx, vy) = (c[0] - a[0], c[1] - a[1]);
            let len2 = vx * vx + vy * vy;
            if len2 <= 0.0 {
                continue;
            }
            let len = len2.sqrt();
            let (wx, wy) = (p[0] - a[0], p[1] - a[1]);
            let mut t = (wx * vx + wy * vy) / len2;
            let first = i == 0;
            let last = i + 2 == self.points.len();
            // Open ends extend the first and last segments so roads run on past their vertices.
            if !first {
                t = t.max(0.0);
            }
            if !last {
                t = t.min(1.0);
            }
            let (fx, fy) = (a[0] + vx * t, a[1] + vy * t);
            let dist = (p[0] - fx).hypot(p[1] - fy);
            if dist > max_dist {
                continue;
            }
            // Signed offset: cross product of the direction and the offset vector.
            let cross = (vx * (p[1] - a[1]) - vy * (p[0] - a[0])) / len;
            let proj = Projection {
                s: self.cumulative[i] + t * len,
                d: if (0.0..=1.0).contains(&t) {
                    cross
                } else {
                    cross.signum() * dist.max(cross.abs())
                },
            };
            if best.as_ref().is_none_or(|(bd, _)| dist < *bd) {
                best = Some((dist, proj));
            }
        }
        best.map(|(_, p)| p)
    }

    /// A polyline offset sideways by `d` (positive right), optionally reversed.
    pub fn offset(&self, d: f64, reverse: bool) -> Polyline {
        let n = self.points.len();
        let mut pts = Vec::with_capacity(n);
        for i in 0..n {
            // Average the normals of the two adjacent segments (miter without the length fix;
            // presets bend gently).
            let t_prev = if i > 0 {
                unit(sub(self.points[i], self.points[i - 1]))
            } else {
                None
            };
            let t_next = if i + 1 < n {
                unit(sub(self.points[i + 1], self.points[i]))
            } else {
                None
            };
            let t = match (t_prev, t_next) {
                (Some(a), Some(b)) => unit([a[0] + b[0], a[1] + b[1]]).unwrap_or(a),
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => [1.0, 0.0],
            };
            let p = self.points[i];
            pts.push([p[0] - t[1] * d, p[1] + t[0] * d]);
        }
        if reverse {
            pts.reverse();
        }
        Polyline::new(pts)
    }

    /// The part of the polyline between arc lengths `s0` and `s1` (s0 < s1).
    pub fn slice(&self, s0: f64, s1: f64) -> Vec<[f64; 2]> {
        let mut pts = vec![self.point(s0)];
        for (p, &c) in self.points.iter().zip(&self.cumulative) {
            if c > s0 && c < s1 {
                pts.push(*p);
            }
        }
        pts.push(self.point(s1));
        pts
    }
}

pub(crate) fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

pub(crate) fn unit(v: [f64; 2]) -> Option<[f64; 2]> {
    let n = v[0].hypot(v[1]);
    (n > 1e-12).then(|| [v[0] / n, v[1] / n])
}

/// Points of a cubic Bézier curve, `steps + 1` of them.
pub(crate) fn bezier(
    p0: [f64; 2],
    p1: [f64; 2],
    p2: [f64; 2],
    p3: [f64; 2],
    steps: usize,
) -> Vec<[f64; 2]> {
    (0..=steps)
        .map(|i| {
            let t = i as f64 / steps as f64;
            let u = 1.0 - t;
            let (b0, b1, b2, b3) = (u * u * u, 3.0 * u * u * t, 3.0 * u * t * t, t * t * t);
            [
                b0 * p0[0] + b1 * p1[0] + b2 * p2[0] + b3 * p3[0],
                b0 * p0[1] + b1 * p1[1] + b2 * p2[1] + b3 * p3[1],
            ]
        })
        .collect()
}

/// Points of a circular arc (centre, radius, start and end angle in image radians, i.e. measured
/// with y down), `steps + 1` of them.
pub(crate) fn arc(centre: [f64; 2], radius: f64, a0: f64, a1: f64, steps: usize) -> Vec<[f64; 2]> {
    (0..=steps)
        .map(|i| {
            let a = a0 + (a1 - a0) * i as f64 / steps as f64;
            [centre[0] + radius * a.cos(), centre[1] + radius * a.sin()]
        })
        .collect()
}

/// The four corners of an oriented rectangle: centre, unit direction of its length, length, width.
/// Order: front-left, front-right, rear-right, rear-left (left/right of the direction as seen on
/// the satellite image).
pub(crate) fn rect_corners(c: [f64; 2], dir: [f64; 2], length: f64, width: f64) -> [[f64; 2]; 4] {
    let (hl, hw) = (length / 2.0, width / 2.0);
    // Right of travel on the image: (−dir_y, dir_x).
    let right = [-dir[1], dir[0]];
    let at = |a: f64, b: f64| {
        [
            c[0] + dir[0] * a + right[0] * b,
            c[1] + dir[1] * a + right[1] * b,
        ]
    };
    [at(hl, -hw), at(hl, hw), at(-hl, hw), at(-hl, -hw)]
}

/// Separating-axis test of two convex quadrilaterals.
pub(crate) fn quads_overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let (p, q) = (poly[i], poly[(i + 1) % 4]);
            let axis = [-(q[1] - p[1]), q[0] - p[0]];
            let range = |r: &[[f64; 2]; 4]| {
                r.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        let x = v[0] * axis[0] + v[1] * axis[1];
                        (lo.min(x), hi.max(x))
                    })
            };
            let (a0, a1) = range(a);
            let (b0, b1) = range(b);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

/// Smallest distance between two convex quadrilaterals (0 if they overlap).
pub(crate) fn quad_distance(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    if quads_overlap(a, b) {
        return 0.0;
    }
    let mut best = f64::INFINITY;
    for (p, q) in [(a, b), (b, a)] {
        for v in p.iter() {
            for i in 0..4 {
                best = best.min(point_segment_distance(*v, q[i], q[(i + 1) % 4]));
            }
        }
    }
    best
}

pub(crate) fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (vx, vy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = vx * vx + vy * vy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * vx + (p[1] - a[1]) * vy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - vx * t).hypot(p[1] - a[1] - vy * t)
}

/// Heading in degrees per the workspace convention: 0° = +x, counter-clockwise positive as seen
/// on the satellite image (y down), range (−180, 180].
pub(crate) fn heading_deg(dir: [f64; 2]) -> f64 {
    let h = (-dir[1]).atan2(dir[0]).to_degrees();
    if h <= -180.0 { h + 360.0 } else { h }
}

/// Point-in-convex-polygon test (vertices in either winding).
pub(crate) fn in_convex(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = poly.len();
    let mut sign = 0.0;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let c = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if c != 0.0 {
            if sign == 0.0 {
                sign = c.signum();
            } else if c.signum() != sign {
                return false;
            }
        }
    }
    true
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up sense.
pub(crate) fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut lower: Vec<[f64; 2]> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<[f64; 2]> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_gives_arc_length_and_signed_offset() {
        let pl = Polyline::new(vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]);
        let p = pl.project([4.0, 2.0], 5.0).unwrap();
        // Travelling +x on an image with y down, +y is to the right.
        assert!((p.s - 4.0).abs() < 1e-12 && (p.d - 2.0).abs() < 1e-12);
        let q = pl.project([12.0, 5.0], 5.0).unwrap();
        // Travelling +y (down the image), +x is to the left.
        assert!((q.s - 15.0).abs() < 1e-12 && (q.d + 2.0).abs() < 1e-12);
        let back = pl.point_offset(q.s, q.d);
        assert!((back[0] - 12.0).abs() < 1e-12 && (back[1] - 5.0).abs() < 1e-12);
        assert!(pl.project([50.0, 50.0], 5.0).is_none());
    }

    #[test]
    fn headings_follow_the_convention() {
        assert!((heading_deg([1.0, 0.0]) - 0.0).abs() < 1e-12);
        assert!((heading_deg([0.0, -1.0]) - 90.0).abs() < 1e-12);
        assert!((heading_deg([-1.0, 0.0]) - 180.0).abs() < 1e-12);
        assert!((heading_deg([0.0, 1.0]) + 90.0).abs() < 1e-12);
    }

    #[test]
    fn quad_tests() {
        let a = rect_corners([0.0, 0.0], [1.0, 0.0], 4.0, 2.0);
        let b = rect_corners([5.0, 0.0], [1.0, 0.0], 4.0, 2.0);
        assert!(!quads_overlap(&a, &b));
        assert!((quad_distance(&a, &b) - 1.0).abs() < 1e-12);
        let c = rect_corners([3.0, 0.5], [0.0, 1.0], 4.0, 2.0);
        assert!(quads_overlap(&a, &c));
        assert!(in_convex(&a, [1.9, 0.9]) && !in_convex(&a, [2.1, 0.0]));
        let hull = convex_hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
        ]);
        assert_eq!(hull.len(), 4);
    }
}
