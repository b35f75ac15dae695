//! The simulation: world, camera, satellite image and traffic of one seed, rendered on demand.

use image::{Rgb, RgbImage};
use traffic_calib::{
    CALIBRATION_VERSION, Calibration, CalibrationMethod, Homography, RadialDistortion,
};
use traffic_detect::{BBox, RoadUserClass};

use crate::SimError;
use crate::camera::Camera;
use crate::geometry::{heading_deg, in_convex, quad_distance, rect_corners};
use crate::render::{
    CameraLight, PixelLookup, PosedObject, cuboid_corners, edge_samples, render_background,
    render_objects,
};
use crate::scene::SceneConfig;
use crate::texture::render_satellite;
use crate::traffic::{Actor, Origin, TrafficBuilder};
use crate::truth::{
    CloseEncounter, Frame, FrameTruth, ObjectTruth, ParkedEvent, RoadUserState, SceneEvents,
    SpeedingEvent,
};
use crate::world::World;

/// Per posed object: actor index, speed, acceleration, ground direction.
type PoseMeta = (usize, f64, f64, [f64; 2]);

/// A synthetic traffic clip with exact ground truth, deterministic for a seed.
///
/// Building it lays out the world, renders the satellite image and the camera's static
/// background, and plans every road user's trajectory; frames are then rendered on demand, in
/// any order.
pub struct Simulation {
    config: SceneConfig,
    seed: u64,
    camera: Camera,
    satellite: RgbImage,
    background: RgbImage,
    lookup: PixelLookup,
    light: CameraLight,
    actors: Vec<Actor>,
    events: SceneEvents,
}

impl std::fmt::Debug for Simulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("scene", &self.config.name)
            .field("seed", &self.seed)
            .field("road_users", &self.actors.len())
            .finish_non_exhaustive()
    }
}

impl Simulation {
    /// Builds the scene for `seed`; fails on an invalid configuration.
    pub fn new(config: SceneConfig, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        let camera = Camera::new(&config.camera, config.metres_per_pixel)?;
        let world = World::new(&config, seed);
        let satellite = render_satellite(&world, config.extent_m, config.metres_per_pixel);
        let lookup = PixelLookup::new(&camera);
        let background = render_background(&world, &config, &camera, &lookup, &satellite);
        let light = CameraLight::new(&config);
        let actors = TrafficBuilder::new(&world, &config, seed).build();
        let mut sim = Self {
            config,
            seed,
            camera,
            satellite,
            background,
            lookup,
            light,
            actors,
            events: SceneEvents {
                speed_limit_mps: 0.0,
                close_encounter_m: 0.0,
                parked: Vec::new(),
                speeding: Vec::new(),
                close_encounters: Vec::new(),
            },
        };
        sim.events = sim.compute_events();
        Ok(sim)
    }

    /// The scene description.
    pub fn config(&self) -> &SceneConfig {
        &self.config
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The camera (K, pose, distortion, projections).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The satellite image: the ground texture at ι metres per pixel, top-down.
    pub fn satellite_image(&self) -> &RgbImage {
        &self.satellite
    }

    /// The camera view with no road users and no noise (what background extraction should
    /// converge to).
    pub fn background_image(&self) -> &RgbImage {
        &self.background
    }

    /// ι, metres per satellite pixel.
    pub fn metres_per_pixel(&self) -> f64 {
        self.config.metres_per_pixel
    }

    /// Frame rate, frames per second.
    pub fn fps(&self) -> f64 {
        self.config.fps
    }

    /// Number of frames in the clip.
    pub fn frame_count(&self) -> u64 {
        self.config.frame_count()
    }

    /// Camera image width and height.
    pub fn camera_size(&self) -> [u32; 2] {
        self.camera.size()
    }

    /// `G`: undistorted camera pixel → satellite pixel (exact).
    pub fn camera_to_satellite(&self) -> Homography {
        self.camera.camera_to_satellite()
    }

    /// The camera's radial distortion (exact).
    pub fn distortion(&self) -> RadialDistortion {
        self.camera.distortion()
    }

    /// The exact calibration of this scene's camera against its satellite image (method
    /// `synthetic`): what an automatic or manual calibration should recover.
    pub fn calibration(&self) -> Calibration {
        Calibration {
            version: CALIBRATION_VERSION,
            camera_to_satellite: self.camera.camera_to_satellite(),
            distortion: self.camera.distortion(),
            metres_per_pixel: self.config.metres_per_pixel,
            camera_size: self.camera.size(),
            satellite_size: [self.satellite.width(), self.satellite.height()],
            method: CalibrationMethod::Synthetic,
            quality: None,
            distortion_source: traffic_calib::DistortionSource::Given,
        }
    }

    /// The scripted and observed traffic events of the whole clip.
    pub fn events(&self) -> &SceneEvents {
        &self.events
    }

    fn time(&self, frame: u64) -> f64 {
        frame as f64 / self.config.fps
    }

    fn check(&self, frame: u64) -> Result<(), SimError> {
        let count = self.frame_count();
        if frame >= count {
            return Err(SimError::FrameOutOfRange { frame, count });
        }
        Ok(())
    }

    fn is_parked(a: &Actor, speed: f64) -> bool {
        a.parks && speed == 0.0
    }

    /// Every road user present at `frame` (in view or not), in id order.
    pub fn road_users(&self, frame: u64) -> Result<Vec<RoadUserState>, SimError> {
        self.check(frame)?;
        let t = self.time(frame);
        Ok(self
            .actors
            .iter()
            .filter_map(|a| {
                let st = a.state(t)?;
                Some(RoadUserState {
                    id: a.id,
                    class: a.class,
                    position_m: st.position,
                    speed_mps: st.speed,
                    heading_deg: heading_deg(st.dir),
                    dimensions_m: a.dims,
                    in_view: self.in_view(st.position),
                    parked: Self::is_parked(a, st.speed),
                })
            })
            .collect())
    }

    fn in_view(&self, p: [f64; 2]) -> bool {
        let [w, h] = self.camera.size();
        self.camera
            .project([p[0], p[1], 0.0])
            .is_some_and(|q| q.x >= 0.0 && q.y >= 0.0 && q.x < f64::from(w) && q.y < f64::from(h))
    }

    fn posed(&self, t: f64) -> (Vec<PosedObject>, Vec<PoseMeta>) {
        let mut objs = Vec::new();
        let mut meta = Vec::new();
        for (i, a) in self.actors.iter().enumerate() {
            let Some(st) = a.state(t) else { continue };
            let mut o = PosedObject {
                class: a.class,
                centre: st.position,
                dir: st.dir,
                dims: a.dims,
                colour: a.colour,
                colour2: a.colour2,
                rect: None,
                shadow: Vec::new(),
                shadow_rect: None,
            };
            if o.prepare(&self.camera, &self.light, self.config.render.shadows)
                && (o.rect.is_some() || o.shadow_rect.is_some())
            {
                objs.push(o);
                meta.push((i, st.speed, st.accel, st.dir));
            }
        }
        (objs, meta)
    }

    fn assemble_truth(
        &self,
        frame: u64,
        objs: &[PosedObject],
        meta: &[PoseMeta],
        cov: &[crate::render::Coverage],
    ) -> FrameTruth {
        let [w, h] = self.camera.size();
        let (wf, hf) = (f64::from(w), f64::from(h));
        let cam = self.camera.centre_m();
        let mut objects: Vec<(f64, ObjectTruth)> = Vec::new();
        for (k, o) in objs.iter().enumerate() {
            let c = cov[k];
            if c.full == 0 {
                continue;
            }
            let (ai, speed, accel, dir) = meta[k];
            let a = &self.actors[ai];
            let corners = cuboid_corners(o.centre, o.dir, o.dims);
            let mut cuboid_image = [[0.0; 2]; 8];
            for (j, p) in corners.iter().enumerate() {
                if let Some(q) = self.camera.project(*p) {
                    cuboid_image[j] = [q.x, q.y];
                }
            }
            let samples: Vec<_> = edge_samples(&corners, 16)
                .iter()
                .filter_map(|p| self.camera.project(*p))
                .collect();
            let full_bbox = samples.iter().fold(
                BBox::new(
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ),
                |b, p| BBox::new(b.x1.min(p.x), b.y1.min(p.y), b.x2.max(p.x), b.y2.max(p.y)),
            );
            let clipped = BBox::new(
                full_bbox.x1.max(0.0),
                full_bbox.y1.max(0.0),
                full_bbox.x2.min(wf),
                full_bbox.y2.min(hf),
            );
            let bbox = if c.visible > 0 {
                BBox::new(
                    f64::from(c.vis_rect[0]),
                    f64::from(c.vis_rect[1]),
                    f64::from(c.vis_rect[2] + 1),
                    f64::from(c.vis_rect[3] + 1),
                )
            } else {
                clipped
            };
            let full_area = full_bbox.area().max(1e-9);
            let truncation = (1.0 - clipped.area() / full_area).clamp(0.0, 1.0);
            let dist = (o.centre[0] - cam[0]).hypot(o.centre[1] - cam[1]);
            objects.push((
                dist,
                ObjectTruth {
                    id: a.id,
                    class: a.class,
                    bbox,
                    full_bbox,
                    occlusion: 1.0 - f64::from(c.visible) / f64::from(c.full),
                    truncation,
                    visible_pixels: c.visible,
                    position_m: o.centre,
                    speed_mps: speed,
                    bbox_ground_point_m: self
                        .camera
                        .ground_point_m(nalgebra::Point2::new((bbox.x1 + bbox.x2) / 2.0, bbox.y2)),
                    acceleration_mps2: accel,
                    heading_deg: heading_deg(dir),
                    dimensions_m: o.dims,
                    cuboid_image,
                    parked: Self::is_parked(a, speed),
                },
            ));
        }
        objects.sort_by(|a, b| a.0.total_cmp(&b.0));
        FrameTruth {
            frame,
            time_s: self.time(frame),
            objects: objects.into_iter().map(|(_, o)| o).collect(),
        }
    }

    /// Renders frame `frame` into `image` (which must have the camera's size) and returns its
    /// truth; allocation-free apart from the truth.
    pub fn render_into(&self, frame: u64, image: &mut RgbImage) -> Result<FrameTruth, SimError> {
        self.check(frame)?;
        let [w, h] = self.camera.size();
        if image.width() != w || image.height() != h {
            return Err(SimError::BufferSize {
                got_w: image.width(),
                got_h: image.height(),
                want_w: w,
                want_h: h,
            });
        }
        let (objs, meta) = self.posed(self.time(frame));
        let noise_seed =
            crate::noise::mix64(self.seed ^ 0x6015e ^ frame.wrapping_mul(0x2545_f491_4f6c_dd1d));
        let cov = render_objects(
            &self.background,
            &self.lookup,
            &self.camera,
            &self.light,
            &objs,
            Some(image),
            Some((noise_seed, self.config.render.noise_sigma)),
        );
        Ok(self.assemble_truth(frame, &objs, &meta, &cov))
    }

    /// Renders frame `frame` and returns it with its truth.
    pub fn frame(&self, frame: u64) -> Result<Frame, SimError> {
        let [w, h] = self.camera.size();
        let mut camera_image = RgbImage::new(w, h);
        let truth = self.render_into(frame, &mut camera_image)?;
        Ok(Frame {
            camera_image,
            truth,
        })
    }

    /// All frames in order, rendered one by one.
    pub fn frames(&self) -> impl Iterator<Item = Result<Frame, SimError>> + '_ {
        (0..self.frame_count()).map(|i| self.frame(i))
    }

    /// The truth of frame `frame` without producing the image (visibility is still ray-cast).
    pub fn truth(&self, frame: u64) -> Result<FrameTruth, SimError> {
        self.check(frame)?;
        let (objs, meta) = self.posed(self.time(frame));
        let cov = render_objects(
            &self.background,
            &self.lookup,
            &self.camera,
            &self.light,
            &objs,
            None,
            None,
        );
        Ok(self.assemble_truth(frame, &objs, &meta, &cov))
    }

    /// The BEV frame: the satellite image with every road user drawn as its footprint (class
    /// colour, darker outline, a bright nose marking the heading).
    pub fn bev_frame(&self, frame: u64) -> Result<RgbImage, SimError> {
        let mut img = self.satellite.clone();
        self.draw_bev(frame, &mut img)?;
        Ok(img)
    }

    /// Draws the road users of `frame` onto a satellite-sized image.
    pub fn draw_bev(&self, frame: u64, image: &mut RgbImage) -> Result<(), SimError> {
        self.check(frame)?;
        let iota = self.config.metres_per_pixel;
        let t = self.time(frame);
        let (w, h) = (image.width() as i64, image.height() as i64);
        for a in &self.actors {
            let Some(st) = a.state(t) else { continue };
            let c = rect_corners(st.position, st.dir, a.dims[0], a.dims[1]);
            let px: Vec<[f64; 2]> = c.iter().map(|p| [p[0] / iota, p[1] / iota]).collect();
            let inner = rect_corners(
                st.position,
                st.dir,
                (a.dims[0] - 2.0 * 0.15).max(0.05),
                (a.dims[1] - 2.0 * 0.15).max(0.05),
            );
            let inner_px: Vec<[f64; 2]> =
                inner.iter().map(|p| [p[0] / iota, p[1] / iota]).collect();
            let nose = [
                st.position[0] + st.dir[0] * a.dims[0] * 0.3,
                st.position[1] + st.dir[1] * a.dims[0] * 0.3,
            ];
            let colour = class_colour(a.class);
            let (x0, x1) = (
                px.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
                px.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            );
            let (y0, y1) = (
                px.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
                px.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
            );
            for y in (y0.floor() as i64).max(0)..=(y1.ceil() as i64).min(h - 1) {
                for x in (x0.floor() as i64).max(0)..=(x1.ceil() as i64).min(w - 1) {
                    let p = [x as f64 + 0.5, y as f64 + 0.5];
                    if !in_convex(&px, p) {
                        continue;
                    }
                    let m = [p[0] * iota, p[1] * iota];
                    let ahead = (m[0] - nose[0]) * st.dir[0] + (m[1] - nose[1]) * st.dir[1] > 0.0;
                    let col = if !in_convex(&inner_px, p) {
                        [colour[0] / 3, colour[1] / 3, colour[2] / 3]
                    } else if ahead {
                        [255, 255, 255]
                    } else {
                        colour
                    };
                    image.put_pixel(x as u32, y as u32, Rgb(col));
                }
            }
        }
        Ok(())
    }

    fn compute_events(&self) -> SceneEvents {
        let traffic = &self.config.traffic;
        let limit = traffic.speed_limit_mps;
        let close = traffic.close_encounter_m;
        let n = self.frame_count();
        let mut parked = Vec::new();
        for a in self
            .actors
            .iter()
            .filter(|a| a.parks && a.class.is_vehicle())
        {
            let Some(last) = a.motion.segs.last() else {
                continue;
            };
            if last.v != 0.0 || last.t > self.config.duration_s {
                continue;
            }
            let since_s = if a.origin == Origin::Parked {
                a.motion.segs[0].t
            } else {
                last.t
            };
            let pos = a.path.point(last.s.min(a.path.length()));
            parked.push(ParkedEvent {
                id: a.id,
                class: a.class,
                since_s,
                since_frame: (since_s.max(0.0) * self.config.fps).ceil() as u64,
                position_m: pos,
                drives_in: a.origin != Origin::Parked,
                in_view: self.in_view(pos),
            });
        }
        let mut speeding: Vec<SpeedingEvent> = Vec::new();
        let mut open_speed: std::collections::HashMap<u64, SpeedingEvent> =
            std::collections::HashMap::new();
        let mut encounters: Vec<CloseEncounter> = Vec::new();
        let mut open_enc: std::collections::HashMap<(u64, u64), CloseEncounter> =
            std::collections::HashMap::new();
        for f in 0..n {
            let t = self.time(f);
            let states: Vec<(&Actor, crate::traffic::ActorState)> = self
                .actors
                .iter()
                .filter_map(|a| a.state(t).map(|s| (a, s)))
                .filter(|(_, s)| self.in_view(s.position))
                .collect();
            for (a, s) in &states {
                if a.class.is_vehicle() && s.speed > limit {
                    let e = open_speed.entry(a.id).or_insert(SpeedingEvent {
                        id: a.id,
                        class: a.class,
                        start_frame: f,
                        end_frame: f,
                        max_speed_mps: 0.0,
                    });
                    e.end_frame = f;
                    e.max_speed_mps = e.max_speed_mps.max(s.speed);
                }
            }
            open_speed.retain(|_, e| {
                if e.end_frame < f {
                    speeding.push(e.clone());
                    false
                } else {
                    true
                }
            });
            for (p, ps) in states
                .iter()
                .filter(|(a, _)| a.class == RoadUserClass::Pedestrian)
            {
                let pq = rect_corners(ps.position, ps.dir, p.dims[0], p.dims[1]);
                for (v, vs) in states.iter().filter(|(a, _)| a.class.is_vehicle()) {
                    if Self::is_parked(v, vs.speed) {
                        continue;
                    }
                    let centre =
                        (ps.position[0] - vs.position[0]).hypot(ps.position[1] - vs.position[1]);
                    if centre > close + 20.0 {
                        continue;
                    }
                    let gap = quad_distance(
                        &pq,
                        &rect_corners(vs.position, vs.dir, v.dims[0], v.dims[1]),
                    );
                    if gap < close {
                        let e = open_enc.entry((p.id, v.id)).or_insert(CloseEncounter {
                            pedestrian_id: p.id,
                            vehicle_id: v.id,
                            start_frame: f,
                            end_frame: f,
                            min_gap_m: f64::INFINITY,
                            min_centre_distance_m: f64::INFINITY,
                            frame_of_min: f,
                            deliberate: p.origin == Origin::NearMiss
                                && v.origin == Origin::NearMiss,
                        });
                        e.end_frame = f;
                        if gap < e.min_gap_m {
                            e.min_gap_m = gap;
                            e.frame_of_min = f;
                        }
                        e.min_centre_distance_m = e.min_centre_distance_m.min(centre);
                    }
                }
            }
            open_enc.retain(|_, e| {
                if e.end_frame < f {
                    encounters.push(e.clone());
                    false
                } else {
                    true
                }
            });
        }
        speeding.extend(open_speed.into_values());
        encounters.extend(open_enc.into_values());
        speeding.sort_by_key(|e| (e.start_frame, e.id));
        encounters.sort_by_key(|e| (e.start_frame, e.pedestrian_id, e.vehicle_id));
        SceneEvents {
            speed_limit_mps: limit,
            close_encounter_m: close,
            parked,
            speeding,
            close_encounters: encounters,
        }
    }
}

/// The BEV drawing colour of a class.
fn class_colour(c: RoadUserClass) -> [u8; 3] {
    match c {
        RoadUserClass::Pedestrian => [255, 64, 64],
        RoadUserClass::Bicycle => [255, 160, 0],
        RoadUserClass::Motorcycle => [255, 220, 0],
        RoadUserClass::Car => [40, 120, 255],
        RoadUserClass::WorkVan => [0, 200, 220],
        RoadUserClass::PickupTruck => [90, 200, 90],
        RoadUserClass::SingleUnitTruck => [170, 90, 255],
        RoadUserClass::ArticulatedTruck => [220, 60, 220],
        RoadUserClass::Bus => [255, 110, 160],
        RoadUserClass::MotorisedVehicle => [150, 150, 255],
        RoadUserClass::NonMotorisedVehicle => [200, 150, 100],
    }
}
