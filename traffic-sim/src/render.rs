//! Camera-frame rendering: a static background (the ground texture seen through the camera
//! model incl. distortion, under the camera's light) computed once, and per frame the road
//! users as shaded cuboids, ray-cast per pixel so occlusion order and visible extents are exact.

use image::RgbImage;
use nalgebra::Point2;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::geometry::{convex_hull, in_convex};
use crate::noise::mix64;
use crate::scene::SceneConfig;
use crate::texture::{ground_colour, to_u8};
use crate::world::{World, sun_vector};
use traffic_detect::RoadUserClass;

/// Per-pixel geometry of the fixed camera: viewing ray and ground point of each pixel centre.
pub(crate) struct PixelLookup {
    pub width: usize,
    pub height: usize,
    /// Unit ray direction (world metres, satellite axes, z up).
    pub rays: Vec<[f32; 3]>,
    /// Ground point of the ray in metres (NaN above the horizon).
    pub ground: Vec<[f32; 2]>,
}

impl PixelLookup {
    pub fn new(camera: &Camera) -> Self {
        let [w, h] = camera.size();
        let (width, height) = (w as usize, h as usize);
        let mut rays = vec![[0f32; 3]; width * height];
        let mut ground = vec![[f32::NAN; 2]; width * height];
        let c = camera.centre_m();
        let d = camera.distortion();
        rays.par_chunks_mut(width)
            .zip(ground.par_chunks_mut(width))
            .enumerate()
            .for_each(|(y, (ray_row, ground_row))| {
                for x in 0..width {
                    // The lens model is closed form from observed to corrected pixel.
                    let q = d.undistort(Point2::new(x as f64 + 0.5, y as f64 + 0.5));
                    let r = camera.ray_undistorted(q);
                    ray_row[x] = [r[0] as f32, r[1] as f32, r[2] as f32];
                    if r[2] < -1e-9 {
                        let t = -c[2] / r[2];
                        ground_row[x] = [(c[0] + t * r[0]) as f32, (c[1] + t * r[1]) as f32];
                    }
                }
            });
        Self {
            width,
            height,
            rays,
            ground,
        }
    }
}

/// The camera's colour response: gain, gamma and white balance.
#[derive(Clone, Copy)]
pub(crate) struct CameraLight {
    gain: f64,
    gamma: f64,
    tint: [f64; 3],
    pub sun: [f64; 3],
}

impl CameraLight {
    pub fn new(scene: &SceneConfig) -> Self {
        let l = &scene.lighting;
        Self {
            gain: l.camera_gain,
            gamma: l.camera_gamma,
            tint: l.camera_tint,
            sun: sun_vector(l.camera_sun_azimuth_deg, l.camera_sun_elevation_deg),
        }
    }

    #[inline]
    fn apply(&self, c: [f64; 3]) -> [f64; 3] {
        [
            self.gain * self.tint[0] * c[0].max(0.0).powf(self.gamma),
            self.gain * self.tint[1] * c[1].max(0.0).powf(self.gamma),
            self.gain * self.tint[2] * c[2].max(0.0).powf(self.gamma),
        ]
    }
}

fn bilinear(img: &RgbImage, x: f64, y: f64) -> Option<[f64; 3]> {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let (fx, fy) = (x - 0.5, y - 0.5);
    if fx < 0.0 || fy < 0.0 || fx > w - 1.0 || fy > h - 1.0 {
        return None;
    }
    let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
    let (x1, y1) = (
        (x0 + 1).min(img.width() - 1),
        (y0 + 1).min(img.height() - 1),
    );
    let (tx, ty) = (fx - f64::from(x0), fy - f64::from(y0));
    let p = |x: u32, y: u32| img.get_pixel(x, y).0;
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    let mut out = [0.0; 3];
    for k in 0..3 {
        let top = f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * tx;
        let bot = f64::from(c[k]) + (f64::from(d[k]) - f64::from(c[k])) * tx;
        out[k] = (top + (bot - top) * ty) / 255.0;
    }
    Some(out)
}

/// Renders the static background: ground (satellite raster inside the extent, the procedural
/// texture beyond it), anti-aliased by footprint-adaptive supersampling, plus sky and haze.
pub(crate) fn render_background(
    world: &World,
    scene: &SceneConfig,
    camera: &Camera,
    lookup: &PixelLookup,
    satellite: &RgbImage,
) -> RgbImage {
    let (w, h) = (lookup.width, lookup.height);
    let iota = scene.metres_per_pixel;
    let light = CameraLight::new(scene);
    let haze = [0.74, 0.77, 0.82];
    let cam_c = camera.centre_m();
    let half = scene.lighting.haze_half_distance_m;
    let mut img = RgbImage::new(w as u32, h as u32);
    let [ex, ey] = scene.extent_m;
    img.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            let g = lookup.ground[i];
            let colour = if g[0].is_nan() {
                // Sky: brighter towards the horizon.
                let elev = f64::from(lookup.rays[i][2]).clamp(0.0, 1.0);
                let top = [0.38, 0.55, 0.8];
                let t = (elev * 2.5).min(1.0);
                [
                    haze[0] + (top[0] - haze[0]) * t,
                    haze[1] + (top[1] - haze[1]) * t,
                    haze[2] + (top[2] - haze[2]) * t,
                ]
            } else {
                let g = [f64::from(g[0]), f64::from(g[1])];
                // Local ground Jacobian from the neighbours, for supersampling and footprint.
                let nx = if x + 1 < w {
                    lookup.ground[i + 1]
                } else {
                    lookup.ground[i - 1]
                };
                let ny = if y + 1 < h {
                    lookup.ground[i + w]
                } else {
                    lookup.ground[i - w]
                };
                let sgn_x = if x + 1 < w { 1.0 } else { -1.0 };
                let sgn_y = if y + 1 < h { 1.0 } else { -1.0 };
                let gx = if nx[0].is_nan() {
                    [0.0, 0.0]
                } else {
                    [
                        (f64::from(nx[0]) - g[0]) * sgn_x,
                        (f64::from(nx[1]) - g[1]) * sgn_x,
                    ]
                };
                let gy = if ny[0].is_nan() {
                    gx
                } else {
                    [
                        (f64::from(ny[0]) - g[0]) * sgn_y,
                        (f64::from(ny[1]) - g[1]) * sgn_y,
                    ]
                };
                let foot = gx[0].hypot(gx[1]).max(gy[0].hypot(gy[1])).min(50.0);
                let n = ((foot / iota).ceil() as usize).clamp(1, 4);
                let mut acc = [0.0; 3];
                for sy in 0..n {
                    for sx in 0..n {
                        let (a, b) = (
                            (sx as f64 + 0.5) / n as f64 - 0.5,
                            (sy as f64 + 0.5) / n as f64 - 0.5,
                        );
                        let p = [g[0] + a * gx[0] + b * gy[0], g[1] + a * gx[1] + b * gy[1]];
                        let c = if p[0] >= 0.0 && p[1] >= 0.0 && p[0] < ex && p[1] < ey {
                            bilinear(satellite, p[0] / iota, p[1] / iota)
                                .unwrap_or_else(|| ground_colour(world, p, foot.max(iota)))
                        } else {
                            ground_colour(world, p, (foot / n as f64).max(iota))
                        };
                        acc = [acc[0] + c[0], acc[1] + c[1], acc[2] + c[2]];
                    }
                }
                let mut k = 1.0 / (n * n) as f64;
                // Where the camera resolves finer than the satellite, add ground-locked detail
                // below the satellite's resolution (grain a real camera sees up close).
                let fine = (1.0 - foot / iota).clamp(0.0, 1.0);
                if fine > 0.0 {
                    let grain = crate::noise::fbm(world.seed ^ 0xf1, g[0], g[1], 0.3, 3) - 0.5;
                    k *= 1.0 + 0.25 * fine * grain;
                }
                let c = light.apply([acc[0] * k, acc[1] * k, acc[2] * k]);
                let dist = (g[0] - cam_c[0]).hypot(g[1] - cam_c[1]);
                let fog = if half > 0.0 {
                    1.0 - 0.5f64.powf(dist / half)
                } else {
                    0.0
                };
                [
                    c[0] + (haze[0] - c[0]) * fog,
                    c[1] + (haze[1] - c[1]) * fog,
                    c[2] + (haze[2] - c[2]) * fog,
                ]
            };
            // Mild vignetting.
            let (u, v) = (
                (x as f64 + 0.5) / w as f64 - 0.5,
                (y as f64 + 0.5) / h as f64 - 0.5,
            );
            let vig = 1.0 - 0.35 * (u * u + v * v);
            row[x * 3] = to_u8(colour[0] * vig);
            row[x * 3 + 1] = to_u8(colour[1] * vig);
            row[x * 3 + 2] = to_u8(colour[2] * vig);
        }
    });
    img
}

/// A road user posed for one frame.
#[derive(Debug, Clone)]
pub(crate) struct PosedObject {
    pub class: RoadUserClass,
    /// Footprint centre, metres.
    pub centre: [f64; 2],
    /// Unit heading on the ground (satellite axes).
    pub dir: [f64; 2],
    /// Length, width, height.
    pub dims: [f64; 3],
    pub colour: [f64; 3],
    pub colour2: [f64; 3],
    /// Pixel rows/columns (inclusive) that its silhouette may touch, clipped to the image.
    pub rect: Option<[usize; 4]>,
    /// Cast shadow on the ground (metres) and its pixel rectangle.
    pub shadow: Vec<[f64; 2]>,
    pub shadow_rect: Option<[usize; 4]>,
}

/// Visibility statistics of one object in one frame.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Coverage {
    /// Pixels where it is the nearest surface.
    pub visible: u32,
    /// Pixels its silhouette covers regardless of occluders.
    pub full: u32,
    /// Visible pixel extent: min x, min y, max x, max y (inclusive).
    pub vis_rect: [u32; 4],
}

/// Ray–box intersection in the object's frame: entry distance and face (axis, side).
#[inline]
fn ray_box(o: [f64; 3], d: [f64; 3], half: [f64; 2], height: f64) -> Option<(f64, usize, f64)> {
    let lo = [-half[0], -half[1], 0.0];
    let hi = [half[0], half[1], height];
    let mut t_near = 0.0f64;
    let mut t_far = f64::INFINITY;
    let mut axis = 3;
    let mut side = 0.0;
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[k];
        let (t1, t2) = ((lo[k] - o[k]) * inv, (hi[k] - o[k]) * inv);
        let (tn, tf) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        if tn > t_near {
            t_near = tn;
            axis = k;
            side = if d[k] > 0.0 { -1.0 } else { 1.0 };
        }
        t_far = t_far.min(tf);
        if t_near > t_far {
            return None;
        }
    }
    (axis < 3).then_some((t_near, axis, side))
}

const SKIN: [f64; 3] = [0.78, 0.6, 0.48];
const GLASS: [f64; 3] = [0.1, 0.12, 0.16];
const TYRE: [f64; 3] = [0.06, 0.06, 0.06];

/// Albedo of a hit point in the object frame (u forward, v right, z up).
fn albedo(o: &PosedObject, axis: usize, side: f64, u: f64, v: f64, z: f64) -> [f64; 3] {
    let [l, w, h] = o.dims;
    let (hl, hw) = (l / 2.0, w / 2.0);
    let zr = z / h;
    match o.class {
        RoadUserClass::Pedestrian => {
            if zr > 0.86 {
                if axis == 2 || (axis == 0 && side < 0.0) {
                    [0.15, 0.1, 0.08]
                } else {
                    SKIN
                }
            } else if zr > 0.5 {
                o.colour
            } else {
                o.colour2
            }
        }
        RoadUserClass::Bicycle | RoadUserClass::Motorcycle => {
            if zr > 0.88 {
                [0.2, 0.2, 0.22] // helmet
            } else if zr > 0.5 {
                o.colour
            } else if axis == 1 && {
                let r = 0.33;
                let wheel = |c: f64| (u - c).hypot(z - r) < r;
                wheel(hl - 0.4) || wheel(-hl + 0.4)
            } {
                TYRE
            } else {
                o.colour2
            }
        }
        RoadUserClass::Bus => {
            if axis == 2 {
                return scale(o.colour2, 0.9);
            }
            if zr > 0.42
                && zr < 0.86
                && ((axis == 1 && u.abs() < hl - 0.6) || (axis == 0 && v.abs() < hw - 0.2))
            {
                return GLASS;
            }
            if zr > 0.86 {
                return o.colour2;
            }
            if axis == 1 && wheel_hit(u, z, &[hl - 2.5, -hl + 3.0], 0.5) {
                return TYRE;
            }
            o.colour
        }
        RoadUserClass::SingleUnitTruck | RoadUserClass::ArticulatedTruck => {
            let cab = 2.3;
            let in_cab = u > hl - cab;
            if !in_cab {
                // Box body / trailer, with a dark gap above the chassis.
                if zr < 0.3 {
                    if axis == 1 && wheel_hit(u, z, &[-hl + 1.2, -hl + 2.4, hl - cab - 1.5], 0.5) {
                        return TYRE;
                    }
                    return [0.15, 0.15, 0.15];
                }
                if o.class == RoadUserClass::ArticulatedTruck && (u - (hl - cab - 0.3)).abs() < 0.3
                {
                    return [0.1, 0.1, 0.1];
                }
                return o.colour2;
            }
            if zr > 0.45
                && zr < 0.75
                && (axis == 0 && side > 0.0 || axis == 1 && u > hl - cab + 0.5)
                && z < h * 0.75
            {
                return GLASS;
            }
            if zr > 0.78 && axis != 2 {
                return [0.1, 0.1, 0.1]; // above the cab: the box front, in shade
            }
            if axis == 1 && zr < 0.3 && wheel_hit(u, z, &[hl - 1.2], 0.5) {
                return TYRE;
            }
            o.colour
        }
        RoadUserClass::NonMotorisedVehicle => {
            let plank = ((z * 6.0).fract() < 0.12) as u8 as f64;
            scale([0.45, 0.32, 0.2], 1.0 - 0.3 * plank)
        }
        _ => {
            // Cars, vans, pickups, other motor vehicles.
            if axis == 2 {
                if o.class == RoadUserClass::PickupTruck && u < -0.05 * l {
                    return [0.12, 0.12, 0.12]; // open load bed
                }
                return scale(o.colour, 1.05);
            }
            if zr < 0.42 {
                if axis == 1 && wheel_hit(u, z, &[hl - 0.8, -hl + 0.8], 0.33) {
                    return TYRE;
                }
                if zr < 0.12 {
                    return scale(o.colour, 0.4);
                }
                if axis == 0 && zr > 0.25 && zr < 0.35 && (v.abs() - 0.7 * hw).abs() < 0.15 * hw {
                    return if side > 0.0 {
                        [0.95, 0.93, 0.8]
                    } else {
                        [0.7, 0.05, 0.05]
                    };
                }
                return o.colour;
            }
            let glass_band = zr > 0.58 && zr < 0.93;
            let glass_u = match o.class {
                RoadUserClass::WorkVan => u > 0.25 * l,
                RoadUserClass::PickupTruck => u > -0.05 * l && u < 0.3 * l,
                _ => u > -0.35 * l && u < 0.3 * l,
            };
            if glass_band && ((axis == 1 && glass_u) || (axis == 0 && v.abs() < hw - 0.15)) {
                return GLASS;
            }
            o.colour
        }
    }
}

#[inline]
fn wheel_hit(u: f64, z: f64, centres: &[f64], r: f64) -> bool {
    centres.iter().any(|&c| (u - c).hypot(z - r) < r)
}

#[inline]
fn scale(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Pixel bounds of a set of projected points, padded and clipped to the image.
fn pixel_rect(pts: &[Point2<f64>], w: usize, h: usize, pad: f64) -> Option<[usize; 4]> {
    if pts.is_empty() {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts {
        x0 = x0.min(p.x);
        y0 = y0.min(p.y);
        x1 = x1.max(p.x);
        y1 = y1.max(p.y);
    }
    let (x0, y0, x1, y1) = (x0 - pad, y0 - pad, x1 + pad, y1 + pad);
    if x1 < 0.0 || y1 < 0.0 || x0 >= w as f64 || y0 >= h as f64 {
        return None;
    }
    Some([
        x0.max(0.0).floor() as usize,
        y0.max(0.0).floor() as usize,
        (x1.min(w as f64 - 1.0)).ceil() as usize,
        (y1.min(h as f64 - 1.0)).ceil() as usize,
    ])
}

/// The 8 cuboid corners in world metres: floor front-left, front-right, rear-right, rear-left,
/// then the roof in the same order (left/right relative to the heading, seen from above on the
/// satellite image).
pub(crate) fn cuboid_corners(centre: [f64; 2], dir: [f64; 2], dims: [f64; 3]) -> [[f64; 3]; 8] {
    let floor = crate::geometry::rect_corners(centre, dir, dims[0], dims[1]);
    let mut out = [[0.0; 3]; 8];
    for i in 0..4 {
        out[i] = [floor[i][0], floor[i][1], 0.0];
        out[i + 4] = [floor[i][0], floor[i][1], dims[2]];
    }
    out
}

/// Points along the 12 cuboid edges (`n` per edge), for silhouette extents under distortion.
pub(crate) fn edge_samples(c: &[[f64; 3]; 8], n: usize) -> Vec<[f64; 3]> {
    const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (1, 2),
        (2, 3),
        (3, 0),
        (4, 5),
        (5, 6),
        (6, 7),
        (7, 4),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
    let mut out = Vec::with_capacity(12 * (n + 1));
    for (a, b) in EDGES {
        for k in 0..=n {
            let t = k as f64 / n as f64;
            out.push([
                c[a][0] + (c[b][0] - c[a][0]) * t,
                c[a][1] + (c[b][1] - c[a][1]) * t,
                c[a][2] + (c[b][2] - c[a][2]) * t,
            ]);
        }
    }
    out
}

impl PosedObject {
    /// Computes the pixel rectangles; `None` if any corner is behind the camera.
    pub fn prepare(&mut self, camera: &Camera, light: &CameraLight, shadows: bool) -> bool {
        let [w, h] = camera.size();
        let corners = cuboid_corners(self.centre, self.dir, self.dims);
        if corners.iter().any(|c| camera.to_camera_frame(*c)[2] <= 0.2) {
            return false;
        }
        let pts: Vec<Point2<f64>> = edge_samples(&corners, 8)
            .iter()
            .filter_map(|p| camera.project(*p))
            .collect();
        self.rect = pixel_rect(&pts, w as usize, h as usize, 2.0);
        if shadows && light.sun[2] > 0.05 {
            let k = 1.0 / light.sun[2];
            let shift = [
                -light.sun[0] * k * self.dims[2],
                -light.sun[1] * k * self.dims[2],
            ];
            let mut g: Vec<[f64; 2]> = corners[..4].iter().map(|c| [c[0], c[1]]).collect();
            g.extend(
                corners[..4]
                    .iter()
                    .map(|c| [c[0] + shift[0], c[1] + shift[1]]),
            );
            self.shadow = convex_hull(g);
            let pts: Vec<Point2<f64>> = self
                .shadow
                .iter()
                .filter_map(|p| camera.project([p[0], p[1], 0.0]))
                .collect();
            self.shadow_rect = if pts.len() == self.shadow.len() {
                pixel_rect(&pts, w as usize, h as usize, 3.0)
            } else {
                None
            };
        }
        true
    }
}

/// Renders the road users over the background into `out` (same size), adds sensor noise, and
/// returns per-object coverage. With `out = None` only the coverage is computed.
pub(crate) fn render_objects(
    background: &RgbImage,
    lookup: &PixelLookup,
    camera: &Camera,
    light: &CameraLight,
    objects: &[PosedObject],
    out: Option<&mut RgbImage>,
    noise: Option<(u64, f64)>,
) -> Vec<Coverage> {
    let (w, h) = (lookup.width, lookup.height);
    let cam = camera.centre_m();
    // Per object: camera position in the object frame and its axes.
    struct Prep {
        o: [f64; 3],
        dir: [f64; 2],
        right: [f64; 2],
        half: [f64; 2],
        height: f64,
    }
    let preps: Vec<Prep> = objects
        .iter()
        .map(|ob| {
            let right = [-ob.dir[1], ob.dir[0]];
            let rel = [cam[0] - ob.centre[0], cam[1] - ob.centre[1]];
            Prep {
                o: [
                    rel[0] * ob.dir[0] + rel[1] * ob.dir[1],
                    rel[0] * right[0] + rel[1] * right[1],
                    cam[2],
                ],
                dir: ob.dir,
                right,
                half: [ob.dims[0] / 2.0, ob.dims[1] / 2.0],
                height: ob.dims[2],
            }
        })
        .collect();

    let row_job = |y: usize, row: Option<&mut [u8]>| -> Vec<(usize, Coverage)> {
        let mut stats: Vec<(usize, Coverage)> = Vec::new();
        let active: Vec<usize> = objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.rect.is_some_and(|r| y >= r[1] && y <= r[3]))
            .map(|(i, _)| i)
            .collect();
        let shadowing: Vec<usize> = objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.shadow_rect.is_some_and(|r| y >= r[1] && y <= r[3]))
            .map(|(i, _)| i)
            .collect();
        let mut row = row;
        if let Some(r) = row.as_deref_mut() {
            r.copy_from_slice(&background.as_raw()[y * w * 3..(y + 1) * w * 3]);
        }
        if !active.is_empty() || (!shadowing.is_empty() && row.is_some()) {
            // Columns covered by this row's objects and shadows.
            let (x_min, x_max) = active
                .iter()
                .chain(&shadowing)
                .flat_map(|&i| objects[i].rect.into_iter().chain(objects[i].shadow_rect))
                .fold(None, |span: Option<(usize, usize)>, r| {
                    Some(span.map_or((r[0], r[2]), |(lo, hi)| (lo.min(r[0]), hi.max(r[2]))))
                })
                .unwrap_or((0, 0));
            let x_max = x_max.min(w - 1);
            for x in x_min..=x_max {
                let pi = y * w + x;
                let rd = lookup.rays[pi];
                let d = [f64::from(rd[0]), f64::from(rd[1]), f64::from(rd[2])];
                let mut best: Option<(f64, usize, usize, f64)> = None;
                for &i in &active {
                    let r = objects[i].rect.unwrap_or([0; 4]);
                    if x < r[0] || x > r[2] {
                        continue;
                    }
                    let p = &preps[i];
                    let dl = [
                        d[0] * p.dir[0] + d[1] * p.dir[1],
                        d[0] * p.right[0] + d[1] * p.right[1],
                        d[2],
                    ];
                    if let Some((t, axis, side)) = ray_box(p.o, dl, p.half, p.height) {
                        let entry = match stats.iter_mut().find(|(k, _)| *k == i) {
                            Some(e) => e,
                            None => {
                                stats.push((
                                    i,
                                    Coverage {
                                        vis_rect: [u32::MAX, y as u32, 0, y as u32],
                                        ..Coverage::default()
                                    },
                                ));
                                stats.last_mut().unwrap_or_else(|| unreachable!())
                            }
                        };
                        entry.1.full += 1;
                        if best.is_none_or(|b| t < b.0) {
                            best = Some((t, i, axis, side));
                        }
                    }
                }
                if let Some((t, i, axis, side)) = best {
                    if let Some(e) = stats.iter_mut().find(|(k, _)| *k == i) {
                        e.1.visible += 1;
                        e.1.vis_rect[0] = e.1.vis_rect[0].min(x as u32);
                        e.1.vis_rect[2] = e.1.vis_rect[2].max(x as u32);
                    }
                    if let Some(r) = row.as_deref_mut() {
                        let ob = &objects[i];
                        let p = &preps[i];
                        let dl = [
                            d[0] * p.dir[0] + d[1] * p.dir[1],
                            d[0] * p.right[0] + d[1] * p.right[1],
                            d[2],
                        ];
                        let hit = [p.o[0] + dl[0] * t, p.o[1] + dl[1] * t, p.o[2] + dl[2] * t];
                        let base = albedo(ob, axis, side, hit[0], hit[1], hit[2]);
                        // Face normal in world axes.
                        let n = match axis {
                            0 => [p.dir[0] * side, p.dir[1] * side, 0.0],
                            1 => [p.right[0] * side, p.right[1] * side, 0.0],
                            _ => [0.0, 0.0, 1.0],
                        };
                        let lambert =
                            (n[0] * light.sun[0] + n[1] * light.sun[1] + n[2] * light.sun[2])
                                .max(0.0);
                        let mut shade = 0.42 + 0.68 * lambert;
                        // Edges slightly darker, so faces read as a solid.
                        let edge = match axis {
                            0 => (p.half[1] - hit[1].abs()).min(p.height - hit[2]),
                            1 => (p.half[0] - hit[0].abs()).min(p.height - hit[2]),
                            _ => (p.half[0] - hit[0].abs()).min(p.half[1] - hit[1].abs()),
                        };
                        if edge < 0.05 {
                            shade *= 0.8;
                        }
                        let c = light.apply(scale(base, shade));
                        r[x * 3] = to_u8(c[0]);
                        r[x * 3 + 1] = to_u8(c[1]);
                        r[x * 3 + 2] = to_u8(c[2]);
                    }
                } else if let Some(r) = row.as_deref_mut() {
                    let g = lookup.ground[pi];
                    if !g[0].is_nan() && !shadowing.is_empty() {
                        let gp = [f64::from(g[0]), f64::from(g[1])];
                        let shaded = shadowing.iter().any(|&i| {
                            let sr = objects[i].shadow_rect.unwrap_or([0; 4]);
                            x >= sr[0] && x <= sr[2] && in_convex(&objects[i].shadow, gp)
                        });
                        if shaded {
                            for k in 0..3 {
                                r[x * 3 + k] = (f64::from(r[x * 3 + k]) * 0.55) as u8;
                            }
                        }
                    }
                }
            }
        }
        if let (Some(r), Some((seed, sigma))) = (row, noise)
            && sigma > 0.0
        {
            // One hash per pixel: six 10-bit uniforms, pairs summed (triangular, var 1/6).
            let k = sigma * 6.0f64.sqrt();
            let base = (y as u64) << 32;
            for x in 0..w {
                let hsh = mix64(seed ^ (base | x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
                for c in 0..3 {
                    let a = ((hsh >> (20 * c)) & 0x3ff) as f64 / 1023.0;
                    let b = ((hsh >> (20 * c + 10)) & 0x3ff) as f64 / 1023.0;
                    let n = (a + b - 1.0) * k;
                    let v = f64::from(r[x * 3 + c]) + n;
                    // `+ 0.5` and truncation round as `round()` does here (v ≥ 0 after the
                    // clamp) without its libm call (no SSE4.1 in the x86-64 baseline): the
                    // call was 9% of the demo's time.
                    r[x * 3 + c] = (v.clamp(0.0, 255.0) + 0.5) as u8;
                }
            }
        }
        stats
    };

    let per_row: Vec<Vec<(usize, Coverage)>> = match out {
        Some(img) => img
            .par_chunks_mut(w * 3)
            .enumerate()
            .map(|(y, row)| row_job(y, Some(row)))
            .collect(),
        None => (0..h).into_par_iter().map(|y| row_job(y, None)).collect(),
    };
    let mut cov = vec![
        Coverage {
            vis_rect: [u32::MAX, u32::MAX, 0, 0],
            ..Coverage::default()
        };
        objects.len()
    ];
    for row in per_row {
        for (i, c) in row {
            let t = &mut cov[i];
            t.full += c.full;
            if c.visible > 0 {
                t.visible += c.visible;
                t.vis_rect[0] = t.vis_rect[0].min(c.vis_rect[0]);
                t.vis_rect[1] = t.vis_rect[1].min(c.vis_rect[1]);
                t.vis_rect[2] = t.vis_rect[2].max(c.vis_rect[2]);
                t.vis_rect[3] = t.vis_rect[3].max(c.vis_rect[3]);
            }
        }
    }
    cov
}
