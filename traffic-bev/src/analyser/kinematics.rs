//! The motion of one track on the ground: its bottom-centre point mapped to metres with its
//! uncertainty, the motion filter's speed, the heading, and the per-frame state they make.

use traffic_calib::Point2;
use traffic_detect::{BBox, RoadUserClass};

use super::builder::Settings;
use super::{HeadingSource, RoadUserState, TrackMemory, TrackObservation};
use crate::heading::{AngleBounceFilter, heading_deg, wrap_deg};
use crate::motion::MotionFilter;
use crate::road::RoadMask;
use crate::states::StateFlags;

/// A track's motion: what it is, where the filter has it, which way it heads.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct Kinematics {
    pub(super) class: RoadUserClass,
    pub(super) bbox: BBox,
    pub(super) filter: MotionFilter,
    pub(super) abf: AngleBounceFilter,
    pub(super) heading_source: Option<HeadingSource>,
    /// Footprint centre minus ground point of the latest bottom-centre cuboid fit, m.
    pub(super) centre_offset_m: Option<[f64; 2]>,
    /// The speed has been within the reporting bar (see `max_speed_sigma_kmh`).
    pub(super) speed_measured: bool,
    /// Position (m) and speed (m/s) last reported, for the events of a dropped track.
    pub(super) last: Option<([f64; 2], f64)>,
    /// The track had an observation this frame (usable or not).
    pub(super) seen: bool,
    /// The filter absorbed an observation this frame.
    pub(super) observed: bool,
    /// This frame's box was seen whole: no edge cut by the image border, no nearer road user
    /// overlapping it. Only such views may start a speeding episode: a cut or partly hidden box
    /// biases the ground point along the road, i.e. the speed.
    pub(super) whole_view: bool,
    /// Where the filter was last moved to a fit (re-synchronised), if no fit has updated it
    /// since.
    #[serde(default)]
    pub(super) resynced_at: Option<[f64; 2]>,
    /// The angle filter was started from a sure direction of motion (not a road-border tangent
    /// or a guess).
    #[serde(default)]
    pub(super) heading_from_motion: bool,
    /// Fits refused by the motion gate in a row (seen, but far from the prediction).
    #[serde(default)]
    pub(super) refused_fits: u32,
}

impl Kinematics {
    /// A track started from its first observation.
    pub(super) fn new(class: RoadUserClass, bbox: BBox, filter: MotionFilter) -> Self {
        Self {
            class,
            bbox,
            filter,
            abf: AngleBounceFilter::new(),
            heading_source: None,
            centre_offset_m: None,
            speed_measured: false,
            last: None,
            seen: true,
            observed: true,
            whole_view: false,
            resynced_at: None,
            heading_from_motion: false,
            refused_fits: 0,
        }
    }

    /// A frame without a usable observation: the filter predicts, except for a vehicle at rest,
    /// which stays where it stood (its last speed estimate, maybe spoilt by the traffic hiding
    /// it, is no motion to extrapolate).
    pub(super) fn miss(&mut self, at_rest: bool) {
        if at_rest {
            self.filter.count_miss();
        } else {
            self.filter.predict_missed();
        }
    }

    /// Clears the per-frame flags.
    pub(super) fn begin_frame(&mut self) {
        self.seen = false;
        self.observed = false;
        self.whole_view = false;
    }
}

/// A velocity direction this sure (one sigma, degrees) replaces the heading held before the
/// motion was measured.
const SURE_DIRECTION_SIGMA_DEG: f64 = 10.0;

/// A bottom-centre point mapped to BEV metres, with its covariance (m²).
#[derive(Debug, Clone, Copy)]
pub(super) struct GroundFix {
    pub(super) position_m: [f64; 2],
    pub(super) covariance_m2: [[f64; 2]; 2],
}

/// What an observation's ground point gives the filter.
#[derive(Debug, Clone, Copy)]
pub(super) enum GroundReading {
    /// A position to absorb.
    Fix(GroundFix),
    /// Observed and whole, but the point cannot be mapped (above the horizon, non-finite).
    Unmappable,
    /// Only predicted by the tracker, or cut by the image border: nothing to absorb.
    Unusable,
}

impl GroundReading {
    /// The ground point of an observation in metres, with the pixel noise carried through the
    /// local Jacobian of the mapping (so far road users count as noisier).
    pub(super) fn of(obs: &TrackObservation, settings: &Settings) -> Self {
        let g = Point2::new(obs.ground_point_px[0], obs.ground_point_px[1]);
        let cut = settings.image_size.is_some_and(|[w, h]| {
            let m = settings.border_margin_px;
            obs.bbox.x1 <= m || obs.bbox.x2 >= f64::from(w) - m || obs.bbox.y2 >= f64::from(h) - m
        });
        if !obs.observed || cut {
            return Self::Unusable;
        }
        let Ok((m, j)) = settings.mapper.camera_to_metres_with_jacobian(g) else {
            return Self::Unmappable;
        };
        let s2 = settings.pixel_sigma * settings.pixel_sigma;
        // R = σ² J Jᵀ, plus a small floor so an (almost) degenerate Jacobian stays invertible.
        let floor = 1e-4;
        let covariance_m2 = [
            [
                s2 * (j[0][0] * j[0][0] + j[0][1] * j[0][1]) + floor,
                s2 * (j[0][0] * j[1][0] + j[0][1] * j[1][1]),
            ],
            [
                s2 * (j[0][0] * j[1][0] + j[0][1] * j[1][1]),
                s2 * (j[1][0] * j[1][0] + j[1][1] * j[1][1]) + floor,
            ],
        ];
        Self::Fix(GroundFix {
            position_m: [m.x, m.y],
            covariance_m2,
        })
    }

    /// The position to absorb, if any.
    pub(super) fn fix(self) -> Option<GroundFix> {
        match self {
            Self::Fix(f) => Some(f),
            Self::Unmappable | Self::Unusable => None,
        }
    }
}

/// Speed, heading, cuboid and border distance of one track (no states yet).
/// (Pushed straight into `out`: the state is large, and a returned one is copied twice.)
#[allow(clippy::too_many_arguments)]
pub(super) fn report(
    t: &mut TrackMemory,
    id: u64,
    frame: u64,
    time_s: f64,
    settings: &Settings,
    road: Option<&RoadMask>,
    road_seeds: &mut Vec<Point2<f64>>,
    out: &mut Vec<RoadUserState>,
) {
    let warmup = settings.speed_warmup_frames;
    let min_heading_speed = settings.min_heading_speed_mps;
    let fp = &t.footprint;
    let standing = t.rest.is_at_rest();
    let t = &mut t.kinematics;
    let ground_m = t.filter.position_m();
    let velocity = t.filter.velocity_mps();
    let warm = t.filter.updates() >= warmup.max(1);
    let speed = warm.then(|| t.filter.speed()).filter(|s| {
        // No hysteresis: a reported speed is a promise of its bar. (Kept up to twice the bar,
        // the motorway's far field was reported with σ up to 6 km/h and a p95 error of 3.9.)
        t.speed_measured = s.sigma_kmh() <= settings.max_speed_sigma_kmh;
        t.speed_measured
    });
    let moving = speed.is_some_and(|s| s.mps >= min_heading_speed);
    // Heading: ABF on the filtered velocity's direction while moving. The first sure heading
    // from the motion replaces the one held before (a road-border tangent or a guess) instead
    // of being filtered against it: the filter passes no step near 90°, and a bus at the
    // junction whose tangent came from the cross street's kerb kept that heading, 90° off, for
    // good. (Not an unsure one, nor while the vehicle still counts as standing: a parked car's
    // speed spike when passing traffic corrupts its box would turn it across the kerb, and it
    // would no longer be parked.)
    let mut heading = t.abf.heading_deg();
    if moving {
        let direction = heading_deg(velocity[0], velocity[1]);
        if !t.heading_from_motion
            && !standing
            && direction_sigma_deg(&t.filter) <= SURE_DIRECTION_SIGMA_DEG
        {
            t.abf = AngleBounceFilter::with_heading(direction);
            t.heading_from_motion = true;
        }
        heading = Some(t.abf.update(direction));
        t.heading_source = Some(HeadingSource::Motion);
    }
    let ground_sat = settings
        .mapper
        .metres_to_satellite_px(Point2::new(ground_m[0], ground_m[1]));
    let radius_px = settings.tangent_radius_m / settings.mapper.metres_per_pixel();
    let tangent = match road {
        Some(road) if !moving && t.heading_source != Some(HeadingSource::Motion) => {
            road.boundary_tangent_deg(ground_sat, radius_px)
        }
        _ => None,
    };
    if let Some(tangent) = tangent {
        // A line has two senses: keep the one nearer the previous heading.
        let chosen = match heading {
            Some(h) if wrap_deg(tangent - h).abs() > 90.0 => wrap_deg(tangent + 180.0),
            _ => tangent,
        };
        heading = Some(chosen);
        t.abf = AngleBounceFilter::with_heading(chosen);
        t.heading_source = Some(HeadingSource::RoadBoundary);
    }
    if road_seeds.len() < settings.max_road_seeds
        && t.observed
        && (!fp.centre_mode || fp.checked)
        && moving
        && t.class.is_vehicle()
    {
        road_seeds.push(ground_sat);
    }
    let pedestrian = !t.class.is_vehicle();
    let cuboid_heading = heading.or(pedestrian.then_some(0.0));
    if let (true, Some(camera)) = (fp.centre_mode, &settings.camera) {
        // The filter runs on footprint centres: the cuboid stands there.
        // The cuboid takes the heading its fit found (consistent with its centre).
        let cuboid = cuboid_heading.and_then(|h| {
            let h = fp.fit_heading_deg.unwrap_or(h);
            settings
                .cuboids
                .build_with_camera(camera, ground_m, h, t.class)
                .ok()
        });
        // The reference point: the bottom centre of the cuboid's image, on the ground.
        let reference_m = cuboid
            .and_then(|c| {
                let xs = c.image_corners().map(|p| p[0]);
                let bottom = c
                    .image_corners()
                    .iter()
                    .map(|p| p[1])
                    .fold(f64::MIN, f64::max);
                let left = xs.iter().copied().fold(f64::MAX, f64::min);
                let right = xs.iter().copied().fold(f64::MIN, f64::max);
                settings
                    .mapper
                    .camera_to_metres(Point2::new(0.5 * (left + right), bottom))
                    .ok()
            })
            .map_or(ground_m, |p| [p.x, p.y]);
        let satellite = ground_sat;
        let road_border_distance_m = road_border_m(road, satellite, settings);
        out.push(RoadUserState {
            id,
            class: t.class,
            frame,
            time_s,
            position_m: ground_m,
            ground_point_m: reference_m,
            satellite_px: [satellite.x, satellite.y],
            velocity_mps: velocity,
            speed,
            heading_deg: heading,
            heading_source: heading.and(t.heading_source),
            cuboid,
            road_border_distance_m,
            states: StateFlags::default(),
            predicted: !t.observed,
        });
        return;
    }
    let cuboid = cuboid_heading.and_then(|h| {
        let g_img = settings
            .mapper
            .metres_to_camera(Point2::new(ground_m[0], ground_m[1]))
            .ok()?;
        let initial = t
            .centre_offset_m
            .map(|o| [ground_m[0] + o[0], ground_m[1] + o[1]]);
        settings
            .cuboids
            .fit_to_ground_point(
                &settings.mapper,
                [g_img.x, g_img.y],
                t.class,
                h,
                t.bbox.height(),
                initial,
            )
            .ok()
    });
    t.centre_offset_m = cuboid.map(|c| [c.centre_m[0] - ground_m[0], c.centre_m[1] - ground_m[1]]);
    let position_m = cuboid.map_or(ground_m, |c| c.centre_m);
    let satellite = settings
        .mapper
        .metres_to_satellite_px(Point2::new(position_m[0], position_m[1]));
    let road_border_distance_m = road_border_m(road, satellite, settings);
    out.push(RoadUserState {
        id,
        class: t.class,
        frame,
        time_s,
        position_m,
        ground_point_m: ground_m,
        satellite_px: [satellite.x, satellite.y],
        velocity_mps: velocity,
        speed,
        heading_deg: heading,
        heading_source: heading.and(t.heading_source),
        cuboid,
        road_border_distance_m,
        states: StateFlags::default(),
        predicted: !t.observed,
    });
}

/// Distance from a satellite pixel to the nearest road border, metres (none without a road).
fn road_border_m(
    road: Option<&RoadMask>,
    satellite: Point2<f64>,
    settings: &Settings,
) -> Option<f64> {
    road.and_then(|r| {
        r.nearest_boundary(satellite)
            .map(|(_, d)| d * settings.mapper.metres_per_pixel())
    })
}

/// The heading prior of a track's next cuboid fit and its one-sigma uncertainty, degrees: the
/// direction of the filtered velocity and its uncertainty, smoothed by the angle filter once the
/// speed is reported (the angle filter is fed every frame from then on).
pub(super) fn heading_prior(t: &Kinematics, min_heading_speed_mps: f64) -> (f64, f64) {
    let v = t.filter.velocity_mps();
    let direction = heading_deg(v[0], v[1]);
    let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if speed < min_heading_speed_mps.max(1e-6) {
        // At rest: the heading held from the motion.
        return (t.abf.heading_deg().unwrap_or(direction), 5.0);
    }
    // Before the speed is reported the angle filter is not fed: it holds the heading it was
    // started with (at the switch to footprint centres, when the direction was still a guess),
    // which was seen 70° off for two seconds on the curved preset while the velocity's own
    // direction had settled, and every fit then placed the footprint a metre short.
    let heading = if t.speed_measured {
        t.abf.heading_deg().unwrap_or(direction)
    } else {
        direction
    };
    (heading, direction_sigma_deg(&t.filter).clamp(1.0, 30.0))
}

/// The one-sigma uncertainty of the filtered velocity's direction, degrees (from the velocity
/// variance across the direction of motion); 180 at rest.
fn direction_sigma_deg(filter: &MotionFilter) -> f64 {
    let v = filter.velocity_mps();
    let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if speed <= 0.0 {
        return 180.0;
    }
    let p = filter.velocity_covariance();
    let (ux, uy) = (-v[1] / speed, v[0] / speed);
    let across = ux * ux * p[0][0] + 2.0 * ux * uy * p[0][1] + uy * uy * p[1][1];
    across.max(0.0).sqrt().atan2(speed).to_degrees()
}
