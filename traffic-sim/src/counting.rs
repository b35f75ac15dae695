//! Counting truth: a cross-section across each carriageway where the camera sees it, zones on
//! both sides of it, and exactly when each road user crossed a line or stayed in a zone.

use crate::geometry::Polyline;
use crate::sim::Simulation;
use crate::{RoadUserState, SimError};
use serde::{Deserialize, Serialize};
use traffic_detect::RoadUserClass;

/// A counting line across one road, kerb to kerb, where the camera sees all of it.
///
/// It runs from the backward lanes' kerb to the forward lanes' kerb, so traffic in the forward
/// lanes crosses it from its right side to its left (looking from the first point to the last
/// on the satellite image): the workspace's *forward* direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrossSection {
    /// Index of the road in the scene.
    pub road: usize,
    /// A name such as `"road 0 at 62 m"`.
    pub name: String,
    /// Arc length along the road's centreline, metres.
    pub at_m: f64,
    /// The line, satellite metres.
    pub points: [[f64; 2]; 2],
    /// Compass names of the forward and the backward direction (`"eastbound"`, …).
    pub directions: [String; 2],
    /// One sub-line per lane: `(id, points)`, ids `"<direction> <n>"` with lane 1 next to the
    /// centreline.
    pub lanes: Vec<(String, [[f64; 2]; 2])>,
    /// Zones on the carriageway before and after the line (along the forward direction):
    /// `(name, ring)`.
    pub zones: Vec<(String, Vec<[f64; 2]>)>,
}

/// A road user crossing a line, from the scripted trajectories.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthCrossing {
    /// Road-user id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// When, seconds (interpolated between frames).
    pub time_s: f64,
    /// Where, satellite metres.
    pub point: [f64; 2],
    /// From the line's right side to its left.
    pub forward: bool,
    /// Whether the camera saw its footprint centre on both frames around the crossing.
    pub in_view: bool,
}

/// A road user's stay in a zone, from the scripted trajectories (frame resolution).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthVisit {
    /// Road-user id.
    pub id: u64,
    /// Class.
    pub class: RoadUserClass,
    /// First frame time inside, seconds.
    pub entered_s: f64,
    /// First frame time outside again (or the last frame's), seconds.
    pub exited_s: f64,
}

fn compass(t: [f64; 2]) -> &'static str {
    // Satellite metres: x east, y south.
    let bearing = (-t[1]).atan2(t[0]).to_degrees();
    let names = [
        "eastbound",
        "northeastbound",
        "northbound",
        "northwestbound",
        "westbound",
        "southwestbound",
        "southbound",
        "southeastbound",
    ];
    names[((bearing / 45.0).round().rem_euclid(8.0)) as usize % 8]
}

/// `cross(b − a, p − a)`: positive on the displayed right of `a → b` (y down).
fn cross(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

// The truth's geometry is written apart from traffic-bev's counting geometry on purpose: the
// truth must not share the code it checks.
fn intersect(p0: [f64; 2], p1: [f64; 2], a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let r = [p1[0] - p0[0], p1[1] - p0[1]];
    let s = [b[0] - a[0], b[1] - a[1]];
    let den = r[0] * s[1] - r[1] * s[0];
    if den == 0.0 {
        return None;
    }
    let q = [a[0] - p0[0], a[1] - p0[1]];
    let u = (q[0] * s[1] - q[1] * s[0]) / den;
    let v = (q[0] * r[1] - q[1] * r[0]) / den;
    ((0.0..=1.0).contains(&v) && u > 0.0 && u <= 1.0).then_some(u)
}

fn inside(ring: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = ring.len();
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (ring[i], ring[j]);
        if (a[1] > p[1]) != (b[1] > p[1])
            && p[0] < a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        {
            inside = !inside;
        }
        j = i;
    }
    inside
}

impl Simulation {
    /// A cross-section of every road whose whole carriageway the camera sees somewhere away
    /// from other roads and zebra crossings, near the middle of the image; with a 12 m zone
    /// on either side of it (where those are on the carriageway in view, cut to it otherwise).
    pub fn cross_sections(&self) -> Vec<CrossSection> {
        let cfg = self.config();
        let [w, h] = self.camera_size();
        let (w, h) = (f64::from(w), f64::from(h));
        let side = if cfg.left_hand_traffic { -1.0 } else { 1.0 };
        let lines: Vec<Polyline> = cfg
            .roads
            .iter()
            .map(|r| Polyline::new(r.centreline_m.clone()))
            .collect();
        let seen = |p: [f64; 2], margin: f64| {
            self.camera()
                .project([p[0], p[1], 0.0])
                .map(|q| {
                    q.x >= margin * w
                        && q.x <= (1.0 - margin) * w
                        && q.y >= margin * h
                        && q.y <= (1.0 - margin) * h
                })
                .unwrap_or(false)
        };
        let mut out = Vec::new();
        for (ri, road) in cfg.roads.iter().enumerate() {
            let line = &lines[ri];
            let (back, fwd) = (road.half_width_backward_m(), road.half_width_forward_m());
            let ends = |s: f64| {
                [
                    line.point_offset(s, -side * back),
                    line.point_offset(s, side * fwd),
                ]
            };
            // Clear of the roads that cross this one (a junction), not of the carriageway
            // beside it.
            let clear_of_others = |p: [f64; 2], t: [f64; 2]| {
                cfg.roads.iter().enumerate().all(|(k, other)| {
                    k == ri || {
                        let reach = other
                            .half_width_forward_m()
                            .max(other.half_width_backward_m());
                        lines[k].project(p, reach + 14.0).is_none_or(|q| {
                            let u = lines[k].tangent(q.s);
                            (u[0] * t[0] + u[1] * t[1]).abs() > 0.8
                        })
                    }
                })
            };
            let clear_of_crossings = |s: f64| {
                cfg.crossings
                    .iter()
                    .filter(|c| c.road == ri)
                    .all(|c| (s - c.at_m).abs() >= c.width_m / 2.0 + 3.0)
            };
            let mut best: Option<(f64, f64)> = None;
            let mut s = 0.0;
            while s <= line.length() {
                let [a, b] = ends(s);
                let mid = line.point(s);
                if seen(a, 0.04)
                    && seen(b, 0.04)
                    && clear_of_crossings(s)
                    && [a, b, mid]
                        .into_iter()
                        .all(|p| clear_of_others(p, line.tangent(s)))
                    && let Some(q) = self.camera().project([mid[0], mid[1], 0.0])
                {
                    let cost = (q.x / w - 0.5).abs() + (q.y / h - 0.6).abs();
                    if best.is_none_or(|(c, _)| cost < c) {
                        best = Some((cost, s));
                    }
                }
                s += 1.0;
            }
            let Some((_, s)) = best else { continue };
            let t = line.tangent(s);
            let forward_name = compass(t);
            let backward_name = compass([-t[0], -t[1]]);
            // Lane n of either direction spans offsets (n−1)·w … n·w from the centreline, on
            // its side; each sub-line runs the way the section does (backward kerb → forward).
            let mut lanes = Vec::new();
            for (count, sign, name, forward) in [
                (road.lanes_forward, side, forward_name, true),
                (road.lanes_backward, -side, backward_name, false),
            ] {
                for i in 0..count {
                    let near = sign * f64::from(i) * road.lane_width_m;
                    let far = sign * f64::from(i + 1) * road.lane_width_m;
                    let (a, b) = if forward { (near, far) } else { (far, near) };
                    lanes.push((
                        format!("{name} {}", i + 1),
                        [line.point_offset(s, a), line.point_offset(s, b)],
                    ));
                }
            }
            let zone = |s0: f64, s1: f64| {
                vec![
                    line.point_offset(s0, -side * back),
                    line.point_offset(s1, -side * back),
                    line.point_offset(s1, side * fwd),
                    line.point_offset(s0, side * fwd),
                ]
            };
            let zones = vec![
                (format!("road {ri} before"), zone(s - 14.0, s - 2.0)),
                (format!("road {ri} after"), zone(s + 2.0, s + 14.0)),
            ];
            out.push(CrossSection {
                road: ri,
                name: format!("road {ri} at {s:.0} m"),
                at_m: s,
                points: ends(s),
                directions: [forward_name.to_owned(), backward_name.to_owned()],
                lanes,
                zones,
            });
        }
        out
    }

    /// A zone on every arm of every junction (where two roads' centrelines cross): the
    /// carriageway from 2 m to 12 m beyond the other road's kerb, named by where the arm leads
    /// (`"west arm"`, …; `"road 1 west arm"` when a scene has several junctions). The zones of
    /// turning-movement counts.
    pub fn junction_arms(&self) -> Vec<(String, Vec<[f64; 2]>)> {
        let cfg = self.config();
        let side = if cfg.left_hand_traffic { -1.0 } else { 1.0 };
        let lines: Vec<Polyline> = cfg
            .roads
            .iter()
            .map(|r| Polyline::new(r.centreline_m.clone()))
            .collect();
        let mut arms = Vec::new();
        for (a, road) in cfg.roads.iter().enumerate() {
            for (b, other) in cfg.roads.iter().enumerate() {
                if a == b {
                    continue;
                }
                let kerb = other
                    .half_width_forward_m()
                    .max(other.half_width_backward_m());
                for (s, _) in lines[a].crossings(&lines[b]) {
                    for dir in [1.0, -1.0] {
                        let (s0, s1) = (s + dir * (kerb + 2.0), s + dir * (kerb + 12.0));
                        let t = lines[a].tangent(s);
                        let name = compass([dir * t[0], dir * t[1]]).trim_end_matches("bound");
                        let (back, fwd) =
                            (road.half_width_backward_m(), road.half_width_forward_m());
                        arms.push((
                            format!("{name} arm"),
                            vec![
                                lines[a].point_offset(s0, -side * back),
                                lines[a].point_offset(s1, -side * back),
                                lines[a].point_offset(s1, side * fwd),
                                lines[a].point_offset(s0, side * fwd),
                            ],
                        ));
                    }
                }
            }
        }
        // Several junctions: say which road an arm is on.
        let mut names: Vec<&str> = arms.iter().map(|(n, _)| n.as_str()).collect();
        names.sort_unstable();
        let repeated = names.windows(2).any(|w| w[0] == w[1]);
        if repeated {
            for (k, (name, _)) in arms.iter_mut().enumerate() {
                *name = format!("arm {} {name}", k + 1);
            }
        }
        arms
    }

    fn trajectories(&self) -> Result<Vec<(f64, Vec<RoadUserState>)>, SimError> {
        (0..self.frame_count())
            .map(|f| Ok((f as f64 / self.fps(), self.road_users(f)?)))
            .collect()
    }

    /// Every crossing of the polyline `points` by a road user's footprint centre, in time
    /// order (a road user that crosses back counts again: this is what happened, not a count).
    pub fn truth_crossings(&self, points: &[[f64; 2]]) -> Result<Vec<TruthCrossing>, SimError> {
        let frames = self.trajectories()?;
        let mut out = Vec::new();
        for pair in frames.windows(2) {
            let ((t0, before), (t1, after)) = (&pair[0], &pair[1]);
            for u1 in after {
                let Some(u0) = before.iter().find(|u| u.id == u1.id) else {
                    continue;
                };
                for seg in points.windows(2) {
                    let (a, b) = (seg[0], seg[1]);
                    if let Some(f) = intersect(u0.position_m, u1.position_m, a, b) {
                        out.push(TruthCrossing {
                            id: u1.id,
                            class: u1.class,
                            time_s: t0 + f * (t1 - t0),
                            point: [
                                u0.position_m[0] + f * (u1.position_m[0] - u0.position_m[0]),
                                u0.position_m[1] + f * (u1.position_m[1] - u0.position_m[1]),
                            ],
                            forward: cross(a, b, u0.position_m) > 0.0,
                            in_view: u0.in_view && u1.in_view,
                        });
                        break;
                    }
                }
            }
        }
        Ok(out)
    }

    /// Every stay of a road user's footprint centre in the polygon `ring`, in order of entry.
    pub fn truth_visits(&self, ring: &[[f64; 2]]) -> Result<Vec<TruthVisit>, SimError> {
        let frames = self.trajectories()?;
        let mut open: Vec<TruthVisit> = Vec::new();
        let mut out = Vec::new();
        let last_t = frames.last().map_or(0.0, |f| f.0);
        for (t, users) in &frames {
            let mut still = Vec::new();
            for u in users {
                let is_in = inside(ring, u.position_m);
                match open.iter().position(|v| v.id == u.id) {
                    Some(k) if is_in => still.push(open.swap_remove(k)),
                    Some(k) => {
                        let mut v = open.swap_remove(k);
                        v.exited_s = *t;
                        out.push(v);
                    }
                    None if is_in => still.push(TruthVisit {
                        id: u.id,
                        class: u.class,
                        entered_s: *t,
                        exited_s: last_t,
                    }),
                    None => {}
                }
            }
            // Road users gone from the scene while inside left at this frame.
            for mut v in open.drain(..) {
                v.exited_s = *t;
                out.push(v);
            }
            open = still;
        }
        out.extend(open);
        out.sort_by(|a, b| a.entered_s.total_cmp(&b.entered_s));
        Ok(out)
    }
}
