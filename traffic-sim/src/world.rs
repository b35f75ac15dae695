//! The static world laid out from a [`SceneConfig`]: road geometry, junctions, and the
//! procedurally placed buildings, trees and road clutter (seeded).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::{Polyline, convex_hull, in_convex, quads_overlap, rect_corners};
use crate::scene::{RoadConfig, SceneConfig};

/// A road with its centreline geometry.
#[derive(Debug, Clone)]
pub(crate) struct RoadGeom {
    pub cfg: RoadConfig,
    pub line: Polyline,
    /// +1 when forward lanes lie right of the centreline (right-hand traffic), −1 otherwise.
    pub side: f64,
    /// Carriageway edges as signed offsets: `d_min ≤ d ≤ d_max`.
    pub d_min: f64,
    pub d_max: f64,
    /// How far from the centreline the road (incl. pavements) reaches.
    pub reach: f64,
    /// Stretches of arc length where lane markings stop (junction boxes): (s_centre, half_len).
    pub clear_zones: Vec<(f64, f64)>,
    /// Stop-line positions: (s, forward lanes?) - the line sits across the lanes approaching s.
    pub stop_lines: Vec<(f64, bool)>,
    /// Zebra crossings on this road: (s of the middle, width along the road).
    pub zebras: Vec<(f64, f64)>,
}

impl RoadGeom {
    /// Signed offset range of the forward carriageway side (excluding parking).
    pub fn forward_range(&self) -> (f64, f64) {
        let w = f64::from(self.cfg.lanes_forward) * self.cfg.lane_width_m;
        if self.side > 0.0 { (0.0, w) } else { (-w, 0.0) }
    }

    /// Lateral offset of the centre of forward lane `i` (0 = next to the centreline).
    pub fn forward_lane_offset(&self, i: u32) -> f64 {
        self.side * (f64::from(i) + 0.5) * self.cfg.lane_width_m
    }

    /// Lateral offset of the centre of backward lane `i` (in the road's own `d`).
    pub fn backward_lane_offset(&self, i: u32) -> f64 {
        -self.side * (f64::from(i) + 0.5) * self.cfg.lane_width_m
    }

    /// Lateral offset of the middle of the parking lane / shoulder on the forward (`true`) or
    /// backward side.
    pub fn parking_offset(&self, forward: bool) -> f64 {
        let c = &self.cfg;
        if forward {
            self.side * (f64::from(c.lanes_forward) * c.lane_width_m + c.parking_width_m / 2.0)
        } else {
            -self.side * (f64::from(c.lanes_backward) * c.lane_width_m + c.parking_width_m / 2.0)
        }
    }
}

/// Roof styles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Roof {
    /// Pitched roof, ridge along the length.
    Gable,
    /// Flat roof with gravel and plant boxes.
    Flat,
    /// Four slopes.
    Hip,
}

#[derive(Debug, Clone)]
pub(crate) struct Building {
    pub centre: [f64; 2],
    pub dir: [f64; 2],
    pub length: f64,
    pub width: f64,
    pub roof: Roof,
    pub colour: [f64; 3],
    pub seed: u64,
    pub corners: [[f64; 2]; 4],
    /// Footprint swept along the satellite sun's shadow direction.
    pub shadow: Vec<[f64; 2]>,
    /// Axis-aligned bounds of footprint and shadow.
    pub bounds: [f64; 4],
}

#[derive(Debug, Clone)]
pub(crate) struct Tree {
    pub centre: [f64; 2],
    pub radius: f64,
    pub height: f64,
    pub colour: [f64; 3],
    pub seed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ClutterKind {
    Manhole,
    Patch,
    Stain,
    Drain,
    /// Square utility cover on a pavement.
    Cover,
    /// Soil square with a grating around a street tree.
    TreePit,
}

#[derive(Debug, Clone)]
pub(crate) struct Clutter {
    pub kind: ClutterKind,
    pub centre: [f64; 2],
    pub dir: [f64; 2],
    pub size: [f64; 2],
    pub tone: f64,
}

/// The static world.
#[derive(Debug, Clone)]
pub(crate) struct World {
    pub seed: u64,
    pub roads: Vec<RoadGeom>,
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub clutter: Vec<Clutter>,
    /// Ground direction in which satellite shadows fall (unit), and shadow length per metre of
    /// height.
    pub sat_shadow_dir: [f64; 2],
    pub sat_shadow_per_m: f64,
    /// Sun direction in satellite axes (x, y, z up), unit, for roof shading.
    pub sat_sun: [f64; 3],
    /// Largest x distance at which a tree (crown or shadow) can cover a point.
    pub tree_reach: f64,
}

/// A unit vector towards the sun in satellite metres (x right, y down, z up).
pub(crate) fn sun_vector(azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    // Heading convention: azimuth a points to (cos a, −sin a) on the image.
    [e.cos() * a.cos(), -e.cos() * a.sin(), e.sin()]
}

impl World {
    pub fn new(config: &SceneConfig, seed: u64) -> Self {
        let side = if config.left_hand_traffic { -1.0 } else { 1.0 };
        let mut roads: Vec<RoadGeom> = config
            .roads
            .iter()
            .map(|cfg| {
                let fwd = cfg.half_width_forward_m();
                let bwd = cfg.half_width_backward_m();
                let (d_min, d_max) = if side > 0.0 { (-bwd, fwd) } else { (-fwd, bwd) };
                RoadGeom {
                    cfg: cfg.clone(),
                    line: Polyline::new(cfg.centreline_m.clone()),
                    side,
                    d_min,
                    d_max,
                    reach: d_max.max(-d_min) + cfg.kerb_width_m + cfg.pavement_width_m + 0.5,
                    clear_zones: Vec::new(),
                    stop_lines: Vec::new(),
                    zebras: Vec::new(),
                }
            })
            .collect();
        for c in &config.crossings {
            if let Some(r) = roads.get_mut(c.road) {
                r.zebras.push((c.at_m, c.width_m));
            }
        }
        // Junctions: where two centrelines cross, markings stop inside the other road's width.
        for a in 0..roads.len() {
            for b in 0..roads.len() {
                if a == b {
                    continue;
                }
                for (sa, _sb) in roads[a].line.crossings(&roads[b].line) {
                    let other = &roads[b];
                    let half = other.d_max.max(-other.d_min) + other.cfg.kerb_width_m + 1.0;
                    roads[a].clear_zones.push((sa, half));
                    roads[a].stop_lines.push((sa - half, true));
                    roads[a].stop_lines.push((sa + half, false));
                }
            }
        }

        let l = &config.lighting;
        let sun = sun_vector(l.satellite_sun_azimuth_deg, l.satellite_sun_elevation_deg);
        let horiz = sun[0].hypot(sun[1]).max(1e-9);
        let sat_shadow_dir = [-sun[0] / horiz, -sun[1] / horiz];
        let sat_shadow_per_m = 1.0 / l.satellite_sun_elevation_deg.to_radians().tan().max(0.05);

        let mut world = World {
            seed,
            roads,
            buildings: Vec::new(),
            trees: Vec::new(),
            clutter: Vec::new(),
            sat_shadow_dir,
            sat_shadow_per_m,
            sat_sun: sun,
            tree_reach: 0.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5ce7e);
        world.place_buildings(config, &mut rng);
        world.place_trees(config, &mut rng);
        world.place_bushes(config, &mut rng);
        world
            .trees
            .sort_by(|a, b| a.centre[0].total_cmp(&b.centre[0]));
        world.tree_reach = world
            .trees
            .iter()
            .map(|t| {
                t.radius * 1.3 + world.sat_shadow_dir[0].abs() * t.height * world.sat_shadow_per_m
            })
            .fold(0.0, f64::max);
        world.place_clutter(config, &mut rng);
        world
    }

    /// Distance from `p` to the nearest road's pavement edge (negative inside a road's reach).
    fn clearance(&self, p: [f64; 2]) -> f64 {
        let mut best = f64::INFINITY;
        for r in &self.roads {
            if let Some(pr) = r.line.project(p, r.reach + 60.0) {
                let half = if pr.d >= 0.0 { r.d_max } else { -r.d_min };
                let edge = half + r.cfg.kerb_width_m + r.cfg.pavement_width_m;
                best = best.min(pr.d.abs() - edge);
            }
        }
        best
    }

    fn place_buildings(&mut self, config: &SceneConfig, rng: &mut ChaCha8Rng) {
        let [w, h] = config.extent_m;
        let margin = 30.0;
        let palette = [
            [0.55, 0.29, 0.22],
            [0.36, 0.37, 0.41],
            [0.45, 0.33, 0.27],
            [0.27, 0.27, 0.29],
            [0.62, 0.60, 0.56],
            [0.50, 0.40, 0.33],
        ];
        let mut tries = 0;
        while (self.buildings.len() as u32) < config.scenery.buildings
            && tries < config.scenery.buildings * 60
        {
            tries += 1;
            let length = rng.random_range(8.0..22.0);
            let width = rng.random_range(6.0..12.0);
            // Most buildings front a road a few metres behind the pavement; the rest anywhere.
            let c = if !self.roads.is_empty() && rng.random_bool(0.75) {
                let r = &self.roads[rng.random_range(0..self.roads.len())];
                let s = rng.random_range(0.0..r.line.length());
                let front = rng.random_bool(0.5);
                let half = if front { r.d_max } else { -r.d_min };
                let off = half
                    + r.cfg.kerb_width_m
                    + r.cfg.pavement_width_m
                    + 2.5
                    + width / 2.0
                    + rng.random_range(0.0..7.0);
                r.line.point_offset(s, if front { off } else { -off })
            } else {
                [
                    rng.random_range(-margin..w + margin),
                    rng.random_range(-margin..h + margin),
                ]
            };
            if c[0] < -margin || c[1] < -margin || c[0] > w + margin || c[1] > h + margin {
                continue;
            }
            // Align with the nearest road so streets look built up.
            let dir = self
                .roads
                .iter()
                .filter_map(|r| {
                    r.line
                        .project(c, 80.0)
                        .map(|p| (p.d.abs(), r.line.tangent(p.s)))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, t)| {
                    let jitter: f64 = rng.random_range(-0.08..0.08);
                    let (s, co) = jitter.sin_cos();
                    [t[0] * co - t[1] * s, t[0] * s + t[1] * co]
                })
                .unwrap_or_else(|| {
                    let a: f64 = rng.random_range(0.0..std::f64::consts::PI);
                    [a.cos(), a.sin()]
                });
            let corners = rect_corners(c, dir, length, width);
            // Keep 2 m clear of pavements (sample the outline every metre).
            let mut ok = true;
            'edges: for i in 0..4 {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                let n = ((a[0] - b[0]).hypot(a[1] - b[1]).ceil() as usize).max(1);
                for k in 0..=n {
                    let t = k as f64 / n as f64;
                    let p = [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
                    if self.clearance(p) < 2.0 {
                        ok = false;
                        break 'edges;
                    }
                }
            }
            if !ok || self.clearance(c) < 2.0 {
                continue;
            }
            let grown = rect_corners(c, dir, length + 3.0, width + 3.0);
            if self
                .buildings
                .iter()
                .any(|b| quads_overlap(&grown, &b.corners))
            {
                continue;
            }
            let height = rng.random_range(4.5..13.0);
            let roof = match rng.random_range(0..10) {
                0..=4 => Roof::Gable,
                5..=7 => Roof::Hip,
                _ => Roof::Flat,
            };
            let colour = if roof == Roof::Flat {
                [0.58, 0.58, 0.56]
            } else {
                palette[rng.random_range(0..palette.len())]
            };
            let shift = [
                self.sat_shadow_dir[0] * height * self.sat_shadow_per_m,
                self.sat_shadow_dir[1] * height * self.sat_shadow_per_m,
            ];
            let mut pts: Vec<[f64; 2]> = corners.to_vec();
            pts.extend(corners.iter().map(|p| [p[0] + shift[0], p[1] + shift[1]]));
            let shadow = convex_hull(pts);
            let bounds = bounds_of(&shadow);
            self.buildings.push(Building {
                centre: c,
                dir,
                length,
                width,
                roof,
                colour,
                seed: rng.random(),
                corners,
                shadow,
                bounds,
            });
        }
    }

    fn place_bushes(&mut self, config: &SceneConfig, rng: &mut ChaCha8Rng) {
        let [w, h] = config.extent_m;
        let margin = 30.0;
        let mut placed = 0;
        let mut tries = 0;
        while placed < config.scenery.bushes && tries < config.scenery.bushes * 20 {
            tries += 1;
            let c = [
                rng.random_range(-margin..w + margin),
                rng.random_range(-margin..h + margin),
            ];
            let radius = rng.random_range(0.35..1.3);
            if self.clearance(c) < radius + 0.2 {
                continue;
            }
            if !self.is_free_for_tree(c, radius, 0.9) {
                continue;
            }
            let g = rng.random_range(0.0..1.0);
            self.trees.push(Tree {
                centre: c,
                radius,
                height: rng.random_range(0.6..1.8),
                colour: [0.12 + 0.12 * g, 0.24 + 0.1 * g, 0.08 + 0.04 * g],
                seed: rng.random(),
            });
            placed += 1;
        }
    }

    /// True when a canopy of `radius` at `c` clears every building and overlaps no placed tree by
    /// more than `overlap` (a fraction of the summed radii).
    fn is_free_for_tree(&self, c: [f64; 2], radius: f64, overlap: f64) -> bool {
        let clear_of_buildings = !self.buildings.iter().any(|b| {
            in_convex(
                &rect_corners(
                    b.centre,
                    b.dir,
                    b.length + 2.0 * radius,
                    b.width + 2.0 * radius,
                ),
                c,
            )
        });
        clear_of_buildings
            && !self.trees.iter().any(|t| {
                (t.centre[0] - c[0]).hypot(t.centre[1] - c[1]) < (t.radius + radius) * overlap
            })
    }

    fn place_trees(&mut self, config: &SceneConfig, rng: &mut ChaCha8Rng) {
        let [w, h] = config.extent_m;
        let margin = 30.0;
        let mut tries = 0;
        while (self.trees.len() as u32) < config.scenery.trees && tries < config.scenery.trees * 40
        {
            tries += 1;
            let c = [
                rng.random_range(-margin..w + margin),
                rng.random_range(-margin..h + margin),
            ];
            let radius = rng.random_range(1.6..3.8);
            // Trunks stand off the pavement; canopies may overhang it a little.
            if self.clearance(c) < radius * 0.6 {
                continue;
            }
            if !self.is_free_for_tree(c, radius, 0.8) {
                continue;
            }
            let g = rng.random_range(0.0..1.0);
            self.trees.push(Tree {
                centre: c,
                radius,
                height: rng.random_range(5.0..11.0),
                colour: [0.16 + 0.08 * g, 0.27 + 0.08 * g, 0.11 + 0.03 * g],
                seed: rng.random(),
            });
        }
    }

    fn place_clutter(&mut self, config: &SceneConfig, rng: &mut ChaCha8Rng) {
        let [w, h] = config.extent_m;
        for r in &self.roads {
            // Road length within (roughly) the extent.
            let len = r.line.length();
            let width = r.d_max - r.d_min;
            let count =
                (config.scenery.road_clutter_per_100m2 * len * width / 100.0).round() as usize;
            for _ in 0..count {
                let s = rng.random_range(0.0..len);
                let d = rng.random_range(r.d_min + 0.3..r.d_max - 0.3);
                let c = r.line.point_offset(s, d);
                if c[0] < -40.0 || c[1] < -40.0 || c[0] > w + 40.0 || c[1] > h + 40.0 {
                    continue;
                }
                let t = r.line.tangent(s);
                let kind = match rng.random_range(0..10) {
                    0..=2 => ClutterKind::Manhole,
                    3..=5 => ClutterKind::Patch,
                    6..=8 => ClutterKind::Stain,
                    _ => ClutterKind::Drain,
                };
                let (c, size) = match kind {
                    ClutterKind::Manhole => (c, [0.35, 0.35]),
                    ClutterKind::Patch => {
                        (c, [rng.random_range(0.8..4.5), rng.random_range(0.6..2.5)])
                    }
                    ClutterKind::Stain => {
                        (c, [rng.random_range(0.4..1.4), rng.random_range(0.3..1.0)])
                    }
                    ClutterKind::Drain | ClutterKind::Cover | ClutterKind::TreePit => {
                        // Drains sit against the kerb.
                        let dk = if d > 0.0 {
                            r.d_max - 0.25
                        } else {
                            r.d_min + 0.25
                        };
                        (r.line.point_offset(s, dk), [0.5, 0.3])
                    }
                };
                self.clutter.push(Clutter {
                    kind,
                    centre: c,
                    dir: t,
                    size,
                    tone: rng.random_range(-1.0..1.0),
                });
            }
            // Pavement furniture: utility covers and tree pits, about one per 8 m per side.
            if r.cfg.pavement_width_m > 0.5 {
                let count = (len / 8.0 * 2.0).round() as usize;
                for _ in 0..count {
                    let s = rng.random_range(0.0..len);
                    let side = rng.random_bool(0.5);
                    let base = if side { r.d_max } else { r.d_min };
                    let sgn = if side { 1.0 } else { -1.0 };
                    let across = r.cfg.kerb_width_m
                        + rng.random_range(0.5..(r.cfg.pavement_width_m - 0.5).max(0.6));
                    let c = r.line.point_offset(s, base + sgn * across);
                    if c[0] < -40.0 || c[1] < -40.0 || c[0] > w + 40.0 || c[1] > h + 40.0 {
                        continue;
                    }
                    let (kind, size) = if rng.random_bool(0.7) {
                        (
                            ClutterKind::Cover,
                            [rng.random_range(0.45..0.9), rng.random_range(0.45..0.7)],
                        )
                    } else {
                        (ClutterKind::TreePit, [1.2, 1.2])
                    };
                    self.clutter.push(Clutter {
                        kind,
                        centre: c,
                        dir: r.line.tangent(s),
                        size,
                        tone: rng.random_range(-1.0..1.0),
                    });
                }
            }
        }
        // Sorted by x so a pixel can find its neighbours by binary search.
        self.clutter
            .sort_by(|a, b| a.centre[0].total_cmp(&b.centre[0]));
    }

    /// Trees (sorted by x) that may cover a point at `x`, crown or shadow.
    pub fn trees_near(&self, x: f64) -> &[Tree] {
        let lo = self
            .trees
            .partition_point(|t| t.centre[0] < x - self.tree_reach);
        let hi = self
            .trees
            .partition_point(|t| t.centre[0] <= x + self.tree_reach);
        &self.trees[lo..hi]
    }

    /// Clutter items whose centre lies within 3 m in x of `x`.
    pub fn clutter_near(&self, x: f64) -> &[Clutter] {
        let lo = self.clutter.partition_point(|c| c.centre[0] < x - 3.0);
        let hi = self.clutter.partition_point(|c| c.centre[0] <= x + 3.0);
        &self.clutter[lo..hi]
    }
}

pub(crate) fn bounds_of(pts: &[[f64; 2]]) -> [f64; 4] {
    pts.iter().fold(
        [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ],
        |b, p| {
            [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ]
        },
    )
}
