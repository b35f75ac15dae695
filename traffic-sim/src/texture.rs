//! The procedural ground texture: a colour for every ground point in metres, and the satellite
//! image sampled from it. Every feature is a pure function of position and seed, at several
//! scales, so the texture has non-repetitive structure for feature matching.

use image::RgbImage;
use rayon::prelude::*;

use crate::geometry::in_convex;
use crate::noise::{fbm, hash2, value_noise};
use crate::world::{ClutterKind, RoadGeom, Roof, World};

type Rgb = [f64; 3];

const WHITE_PAINT: Rgb = [0.88, 0.88, 0.85];

#[inline]
fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    let t = t.clamp(0.0, 1.0);
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale(a: Rgb, k: f64) -> Rgb {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[inline]
fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Anti-aliased coverage of a band `|x − centre| < width/2` for a pixel of size `px`.
#[inline]
fn band(x: f64, centre: f64, width: f64, px: f64) -> f64 {
    ((width / 2.0 - (x - centre).abs()) / px + 0.5).clamp(0.0, 1.0)
}

/// Coverage of dashes of length `dash` every `dash + gap` along `s`.
#[inline]
fn dashes(s: f64, dash: f64, gap: f64, px: f64) -> f64 {
    let u = s.rem_euclid(dash + gap);
    let inside = u.min(dash - u);
    if u > dash {
        // In the gap: distance to the nearest dash end.
        let out = (u - dash).min(dash + gap - u);
        return (0.5 - out / px).clamp(0.0, 1.0);
    }
    (inside / px + 0.5).clamp(0.0, 1.0)
}

fn asphalt(w: &World, p: [f64; 2], px: f64) -> Rgb {
    let s = w.seed;
    let broad = fbm(s ^ 0xa1, p[0], p[1], 14.0, 3) - 0.5;
    let mid = fbm(s ^ 0xa2, p[0], p[1], 1.6, 3) - 0.5;
    let grain = value_noise(s ^ 0xa3, p[0] / px.max(0.02), p[1] / px.max(0.02)) - 0.5;
    let mut v = 0.34 + 0.12 * broad + 0.07 * mid + 0.05 * grain;
    // Cracks: thin level lines of a noise field, only where a second field allows them.
    let crack_field = fbm(s ^ 0xa4, p[0], p[1], 6.0, 4);
    let crack_mask = fbm(s ^ 0xa5, p[0], p[1], 25.0, 2);
    if crack_mask > 0.55 {
        let c = band(crack_field, 0.5, 0.012, 0.004 * px / 0.1);
        v *= 1.0 - 0.35 * c;
    }
    [v * 0.97, v * 0.985, v * 1.03]
}

/// Paint coverage of the markings of `road` at (s, d), before wear.
fn markings(r: &RoadGeom, s: f64, d: f64, px: f64) -> f64 {
    let c = &r.cfg;
    let lw = c.lane_width_m;
    let side = r.side;
    let mut cov: f64 = 0.0;

    for &(at, width) in &r.zebras {
        if (s - at).abs() < width / 2.0 + px {
            let along = band(s, at, width, px);
            // Stripes 0.5 m wide every metre across the whole carriageway.
            let u = (d - r.d_min).rem_euclid(1.0);
            let stripe = band(u, 0.75, 0.5, px).max(band(u + 1.0, 0.75, 0.5, px));
            let inside = band(d, (r.d_min + r.d_max) / 2.0, r.d_max - r.d_min - 0.3, px);
            return along * stripe * inside;
        }
    }
    for &(s_stop, forward) in &r.stop_lines {
        let (s_mid, (d0, d1)) = if forward {
            (s_stop - 0.2, r.forward_range())
        } else {
            let w = f64::from(c.lanes_backward) * lw;
            (s_stop + 0.2, if side > 0.0 { (-w, 0.0) } else { (0.0, w) })
        };
        if d1 > d0 {
            cov = cov.max(band(s, s_mid, 0.4, px) * band(d, (d0 + d1) / 2.0, d1 - d0 - 0.2, px));
        }
    }
    if r.clear_zones
        .iter()
        .any(|&(sc, half)| (s - sc).abs() < half)
    {
        return cov;
    }
    let nf = f64::from(c.lanes_forward);
    let nb = f64::from(c.lanes_backward);
    let thin = 0.12;
    // Centre line between the two directions.
    if c.lanes_forward > 0 && c.lanes_backward > 0 {
        use crate::scene::CentreLine;
        cov = cov.max(match c.centre_line {
            CentreLine::None => 0.0,
            CentreLine::Dashed => band(d, 0.0, thin, px) * dashes(s, c.dash_m, c.gap_m, px),
            CentreLine::Solid => band(d, 0.0, thin, px),
            CentreLine::Double => band(d, -0.12, 0.1, px).max(band(d, 0.12, 0.1, px)),
        });
    }
    // Lane separators within each direction.
    for i in 1..c.lanes_forward {
        let x = side * f64::from(i) * lw;
        cov = cov.max(band(d, x, 0.15, px) * dashes(s, c.dash_m, c.gap_m, px));
    }
    for i in 1..c.lanes_backward {
        let x = -side * f64::from(i) * lw;
        cov = cov.max(band(d, x, 0.15, px) * dashes(s + 1.3, c.dash_m, c.gap_m, px));
    }
    // Edge lines / parking lane boundary.
    let fwd_edge = side * nf * lw;
    let bwd_edge = -side * nb * lw;
    if c.edge_lines {
        let inset = 0.15;
        if c.lanes_forward > 0 {
            cov = cov.max(band(d, fwd_edge - side * inset, 0.2, px));
            if c.lanes_backward == 0 {
                cov = cov.max(band(d, side * inset, 0.2, px));
            }
        }
        if c.lanes_backward > 0 {
            cov = cov.max(band(d, bwd_edge + side * inset, 0.2, px));
            if c.lanes_forward == 0 {
                cov = cov.max(band(d, -side * inset, 0.2, px));
            }
        }
    }
    if c.parking_width_m > 0.0 {
        for (edge, dir) in [(fwd_edge, side), (bwd_edge, -side)] {
            cov = cov.max(band(d, edge, 0.1, px));
            // Bay separators every 6 m across the parking lane.
            let across = band(
                d,
                edge + dir * c.parking_width_m / 2.0,
                c.parking_width_m - 0.2,
                px,
            );
            let u = (s + 2.0).rem_euclid(6.0);
            cov = cov.max(across * band(u.min(6.0 - u), 0.0, 0.2, px));
        }
    }
    cov
}

fn kerb(r: &RoadGeom, s: f64, px: f64, w: &World, p: [f64; 2]) -> Rgb {
    let joint = band((s).rem_euclid(1.0), 0.5, 0.03, px);
    let v = 0.64 + 0.05 * (fbm(w.seed ^ 0xb1, p[0], p[1], 2.0, 2) - 0.5) - 0.2 * joint;
    let _ = r;
    [v, v, v * 0.98]
}

fn pavement(r: &RoadGeom, s: f64, d: f64, px: f64, w: &World, p: [f64; 2]) -> Rgb {
    let seed = w.seed;
    let (slab_s, slab_d) = (0.9, 0.6);
    let (is, id) = (
        (s / slab_s).floor() as i64,
        (d.abs() / slab_d).floor() as i64,
    );
    let us = s.rem_euclid(slab_s);
    let ud = d.abs().rem_euclid(slab_d);
    let joint =
        band(us.min(slab_s - us), 0.0, 0.04, px).max(band(ud.min(slab_d - ud), 0.0, 0.04, px));
    let tone = hash2(seed ^ 0xc1, is, id) - 0.5;
    let stain = fbm(seed ^ 0xc2, p[0], p[1], 3.0, 3);
    let mut v = 0.56 + 0.07 * tone - 0.08 * smoothstep(0.6, 0.8, stain);
    v *= 1.0 - 0.25 * joint;
    let _ = r;
    [v * 1.01, v, v * 0.96]
}

fn grass(w: &World, p: [f64; 2], px: f64) -> Rgb {
    let s = w.seed;
    let hue = fbm(s ^ 0xd1, p[0], p[1], 9.0, 3);
    let clump = fbm(s ^ 0xd2, p[0], p[1], 0.9, 3) - 0.5;
    let dirt = fbm(s ^ 0xd3, p[0], p[1], 22.0, 3);
    let grain = value_noise(s ^ 0xd4, p[0] / px.max(0.02), p[1] / px.max(0.02)) - 0.5;
    let green: Rgb = [0.24, 0.37, 0.15];
    let dry: Rgb = [0.42, 0.44, 0.22];
    let mut c = mix(green, dry, smoothstep(0.4, 0.75, hue));
    c = mix(c, [0.40, 0.34, 0.25], smoothstep(0.66, 0.74, dirt));
    scale(c, 1.0 + 0.35 * clump + 0.12 * grain)
}

fn roof(w: &World, b: &crate::world::Building, p: [f64; 2], px: f64) -> Rgb {
    let right = [-b.dir[1], b.dir[0]];
    let rel = [p[0] - b.centre[0], p[1] - b.centre[1]];
    let u = rel[0] * b.dir[0] + rel[1] * b.dir[1];
    let v = rel[0] * right[0] + rel[1] * right[1];
    let (hl, hw) = (b.length / 2.0, b.width / 2.0);
    let sun = w.sat_sun;
    let seed = b.seed;
    let pitch = 0.6_f64; // ~34°: the horizontal part of a slope normal
    let shade = |nx: f64, ny: f64| {
        // Slope normal (horizontal part along the given ground direction, plus up).
        let n = [nx * pitch.sin(), ny * pitch.sin(), pitch.cos()];
        0.55 + 0.55 * (n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]).max(0.0)
    };
    let edge = (hl - u.abs()).min(hw - v.abs());
    let mut c = b.colour;
    match b.roof {
        Roof::Flat => {
            let gravel = value_noise(seed, p[0] / px.max(0.02), p[1] / px.max(0.02)) - 0.5;
            let stain = fbm(seed ^ 1, p[0], p[1], 4.0, 3) - 0.5;
            c = scale(c, 1.0 + 0.08 * gravel + 0.18 * stain);
            if edge < 0.35 {
                c = scale(c, 1.15);
            }
            // Plant boxes: two or three light rectangles with a dark shadow side.
            let n_units = 2 + (seed % 2) as i64;
            for k in 0..n_units {
                let cu = (hash2(seed, k, 1) - 0.5) * (b.length - 4.0);
                let cv = (hash2(seed, k, 2) - 0.5) * (b.width - 3.0);
                let (du, dv) = (u - cu, v - cv);
                if du.abs() < 0.9 && dv.abs() < 0.6 {
                    c = [0.75, 0.76, 0.77];
                    if du.abs() < 0.3 && dv.abs() < 0.3 {
                        c = [0.3, 0.3, 0.32];
                    }
                } else if du.abs() < 0.9 + 0.7 && dv.abs() < 0.6 && du * w.sat_shadow_dir[0] >= 0.0
                {
                    c = scale(c, 0.65);
                }
            }
        }
        Roof::Gable | Roof::Hip => {
            let along_ridge = if b.roof == Roof::Hip { hl - hw } else { hl };
            let side_face = b.roof == Roof::Gable || v.abs() >= u.abs() - (hl - hw).max(0.0);
            let (nx, ny, slope_pos) = if side_face || u.abs() <= along_ridge {
                let sgn = v.signum();
                (right[0] * sgn, right[1] * sgn, hw - v.abs())
            } else {
                let sgn = u.signum();
                (b.dir[0] * sgn, b.dir[1] * sgn, hl - u.abs())
            };
            c = scale(c, shade(nx, ny));
            // Tile courses parallel to the eaves.
            let course = band(slope_pos.rem_euclid(0.33), 0.16, 0.05, px);
            c = scale(c, 1.0 - 0.12 * course);
            let weather = fbm(seed ^ 2, p[0], p[1], 3.0, 3) - 0.5;
            c = scale(c, 1.0 + 0.2 * weather);
            // Ridge.
            if (b.roof == Roof::Gable && v.abs() < 0.12)
                || (b.roof == Roof::Hip && v.abs() < 0.12 && u.abs() < along_ridge)
            {
                c = scale(b.colour, 0.75);
            }
            // Chimney.
            let cu = (hash2(seed, 7, 1) - 0.5) * (b.length - 3.0);
            if (u - cu).abs() < 0.45 && (v - 0.9).abs() < 0.45 {
                c = [0.42, 0.26, 0.2];
            }
            // Skylight on some roofs.
            if seed.is_multiple_of(3) {
                let su = (hash2(seed, 8, 1) - 0.5) * (b.length - 3.0);
                if (u - su).abs() < 0.5 && (v + hw / 2.0).abs() < 0.35 {
                    c = [0.2, 0.24, 0.3];
                }
            }
        }
    }
    if edge < 0.12 {
        c = scale(c, 0.7);
    }
    c
}

/// Paints the clutter items (manholes, patches, stains, drains, covers, tree pits) over `colour`.
fn draw_clutter(w: &World, p: [f64; 2], px: f64, mut colour: Rgb) -> Rgb {
    for c in w.clutter_near(p[0]) {
        let rel = [p[0] - c.centre[0], p[1] - c.centre[1]];
        if rel[1].abs() > 3.0 {
            continue;
        }
        let u = rel[0] * c.dir[0] + rel[1] * c.dir[1];
        let v = -rel[0] * c.dir[1] + rel[1] * c.dir[0];
        let inside = u.abs() < c.size[0] / 2.0 && v.abs() < c.size[1] / 2.0;
        match c.kind {
            ClutterKind::Manhole => {
                let rr = u.hypot(v);
                if rr < c.size[0] {
                    let ring = band(rr, c.size[0] - 0.04, 0.05, px);
                    let grid = band((u * 8.0).rem_euclid(1.0), 0.5, 0.25, px * 8.0);
                    colour = scale([0.22, 0.22, 0.23], 1.0 - 0.3 * ring + 0.15 * grid);
                }
            }
            ClutterKind::Patch => {
                if inside {
                    let seam = ((c.size[0] / 2.0 - u.abs()).min(c.size[1] / 2.0 - v.abs()) < 0.06)
                        as u8 as f64;
                    colour = scale(colour, 1.0 + 0.22 * c.tone - 0.25 * seam);
                }
            }
            ClutterKind::Stain => {
                let e = (u / c.size[0]).hypot(v / c.size[1]);
                let wobble = fbm(w.seed ^ 0xe2, p[0], p[1], 0.5, 2) - 0.5;
                if e + 0.5 * wobble < 0.5 {
                    colour = scale(colour, 0.72 + 0.1 * c.tone);
                }
            }
            ClutterKind::Drain => {
                if inside {
                    let slot = band((u * 10.0).rem_euclid(1.0), 0.5, 0.4, px * 10.0);
                    colour = scale([0.3, 0.3, 0.3], 1.0 - 0.6 * slot);
                }
            }
            ClutterKind::Cover => {
                if inside {
                    let frame = (c.size[0] / 2.0 - u.abs()).min(c.size[1] / 2.0 - v.abs()) < 0.05;
                    colour = if frame {
                        [0.62, 0.62, 0.6]
                    } else {
                        scale([0.3, 0.31, 0.32], 1.0 + 0.2 * c.tone)
                    };
                }
            }
            ClutterKind::TreePit => {
                if inside {
                    let ring = (c.size[0] / 2.0 - u.abs()).min(c.size[1] / 2.0 - v.abs()) < 0.12;
                    colour = if ring {
                        [0.2, 0.2, 0.21]
                    } else {
                        scale(
                            [0.33, 0.25, 0.18],
                            0.9 + 0.2 * fbm(w.seed ^ 0xe4, p[0], p[1], 0.3, 2),
                        )
                    };
                }
            }
        }
    }
    colour
}

/// The ground colour at `p` (satellite metres) under the satellite's light; `px` is the pixel
/// footprint in metres, used to anti-alias lines.
pub(crate) fn ground_colour(w: &World, p: [f64; 2], px: f64) -> Rgb {
    // Carriageway membership and the nearest off-road band.
    let mut on_road: Option<(usize, f64, f64)> = None;
    let mut road_hits = 0;
    let mut off_road: Option<(usize, f64, f64, f64)> = None; // road, s, d, distance past the edge
    for (i, r) in w.roads.iter().enumerate() {
        let Some(pr) = r.line.project(p, r.reach) else {
            continue;
        };
        if pr.d >= r.d_min && pr.d <= r.d_max {
            road_hits += 1;
            if on_road.is_none() {
                on_road = Some((i, pr.s, pr.d));
            }
        } else {
            let past = if pr.d > r.d_max {
                pr.d - r.d_max
            } else {
                r.d_min - pr.d
            };
            if off_road.is_none_or(|o| past < o.3) {
                off_road = Some((i, pr.s, pr.d, past));
            }
        }
    }

    let mut colour;
    let mut is_roof = false;
    if let Some((i, s, d)) = on_road {
        let r = &w.roads[i];
        colour = asphalt(w, p, px);
        // Tyre tracks: slightly darker, polished bands in every lane.
        let lw = r.cfg.lane_width_m;
        let lane_pos = (d - r.d_min).rem_euclid(lw) - lw / 2.0;
        let track = band(lane_pos.abs(), 0.85, 0.45, 0.3);
        colour = scale(
            colour,
            1.0 - 0.06 * track * fbm(w.seed ^ 0xe1, p[0], p[1], 5.0, 2),
        );
        colour = draw_clutter(w, p, px, colour);
        // Junction boxes (on two carriageways at once) carry no markings.
        if road_hits == 1 {
            let paint = markings(r, s, d, px);
            if paint > 0.0 {
                let wear = fbm(w.seed ^ 0xe3, p[0], p[1], 0.7, 3);
                let worn = 1.0 - 0.65 * smoothstep(0.45, 0.7, wear);
                colour = mix(colour, WHITE_PAINT, paint * worn);
            }
        }
    } else if let Some((i, s, d, past)) = off_road.filter(|o| {
        let r = &w.roads[o.0];
        o.3 < r.cfg.kerb_width_m + r.cfg.pavement_width_m
    }) {
        let r = &w.roads[i];
        colour = if past < r.cfg.kerb_width_m {
            kerb(r, s, px, w, p)
        } else {
            draw_clutter(w, p, px, pavement(r, s, d, px, w, p))
        };
    } else {
        colour = grass(w, p, px);
    }

    for b in &w.buildings {
        if p[0] < b.bounds[0] || p[0] > b.bounds[2] || p[1] < b.bounds[1] || p[1] > b.bounds[3] {
            continue;
        }
        if in_convex(&b.corners, p) {
            colour = roof(w, b, p, px);
            is_roof = true;
            break;
        }
    }
    let mut canopy = false;
    for t in w.trees_near(p[0]) {
        let rel = [p[0] - t.centre[0], p[1] - t.centre[1]];
        let reach = t.radius * 1.3;
        if rel[0].abs() > reach || rel[1].abs() > reach {
            continue;
        }
        let rr = rel[0].hypot(rel[1]);
        let edge = t.radius * (0.85 + 0.3 * fbm(t.seed, p[0], p[1], 1.2, 2));
        if rr < edge {
            let clump = fbm(t.seed ^ 3, p[0], p[1], 0.7, 3) - 0.5;
            // Sunlit side of the crown is lighter.
            let lit = -(rel[0] * w.sat_shadow_dir[0] + rel[1] * w.sat_shadow_dir[1]) / t.radius;
            colour = scale(t.colour, 1.0 + 0.6 * clump + 0.25 * lit);
            canopy = true;
        }
    }
    if !is_roof && !canopy && in_shadow(w, p) {
        colour = [colour[0] * 0.42, colour[1] * 0.45, colour[2] * 0.55];
    }
    colour
}

fn in_shadow(w: &World, p: [f64; 2]) -> bool {
    for b in &w.buildings {
        if p[0] < b.bounds[0] || p[0] > b.bounds[2] || p[1] < b.bounds[1] || p[1] > b.bounds[3] {
            continue;
        }
        if in_convex(&b.shadow, p) {
            return true;
        }
    }
    for t in w.trees_near(p[0]) {
        let len = t.height * w.sat_shadow_per_m;
        let c = [
            t.centre[0] + w.sat_shadow_dir[0] * len,
            t.centre[1] + w.sat_shadow_dir[1] * len,
        ];
        let rel = [p[0] - c[0], p[1] - c[1]];
        if rel[0].abs() > t.radius * 1.3 || rel[1].abs() > t.radius * 1.3 {
            continue;
        }
        let edge = t.radius
            * (0.85
                + 0.3
                    * fbm(
                        t.seed,
                        p[0] - c[0] + t.centre[0],
                        p[1] - c[1] + t.centre[1],
                        1.2,
                        2,
                    ));
        if rel[0].hypot(rel[1]) < edge {
            return true;
        }
    }
    false
}

/// Converts a colour in [0, 1] to 8-bit.
#[inline]
pub(crate) fn to_u8(c: f64) -> u8 {
    (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// Renders the satellite image of `extent_m` at `metres_per_pixel`.
pub(crate) fn render_satellite(w: &World, extent_m: [f64; 2], metres_per_pixel: f64) -> RgbImage {
    let width = (extent_m[0] / metres_per_pixel).round().max(1.0) as u32;
    let height = (extent_m[1] / metres_per_pixel).round().max(1.0) as u32;
    let mut img = RgbImage::new(width, height);
    img.par_chunks_mut(width as usize * 3)
        .enumerate()
        .for_each(|(y, row)| {
            let py = (y as f64 + 0.5) * metres_per_pixel;
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let p = [(x as f64 + 0.5) * metres_per_pixel, py];
                let c = ground_colour(w, p, metres_per_pixel);
                px[0] = to_u8(c[0]);
                px[1] = to_u8(c[1]);
                px[2] = to_u8(c[2]);
            }
        });
    img
}
