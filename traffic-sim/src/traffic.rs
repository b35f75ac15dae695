//! Road users: class sizes, routes, speed profiles, and the seeded generation of a whole clip's
//! traffic (random flow plus deliberate near-misses, occlusions and parking).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use traffic_detect::RoadUserClass;

use crate::SimError;
use crate::geometry::{Polyline, bezier, quads_overlap, rect_corners};
use crate::scene::SceneConfig;
use crate::world::World;

/// Real-world size of a road user of `class`: `[length, width, height]` in metres (length along
/// the direction of travel). Cyclists and motorcyclists include the rider.
pub fn class_dimensions_m(class: RoadUserClass) -> [f64; 3] {
    match class {
        RoadUserClass::Pedestrian => [0.35, 0.55, 1.75],
        RoadUserClass::Bicycle => [1.8, 0.6, 1.75],
        RoadUserClass::Motorcycle => [2.1, 0.8, 1.55],
        RoadUserClass::Car => [4.5, 1.8, 1.5],
        RoadUserClass::WorkVan => [5.3, 2.0, 2.3],
        RoadUserClass::PickupTruck => [5.5, 2.0, 1.85],
        RoadUserClass::SingleUnitTruck => [8.5, 2.5, 3.4],
        RoadUserClass::ArticulatedTruck => [16.5, 2.55, 4.0],
        RoadUserClass::Bus => [12.0, 2.55, 3.2],
        RoadUserClass::MotorisedVehicle => [3.4, 1.6, 1.8],
        RoadUserClass::NonMotorisedVehicle => [2.4, 1.3, 1.4],
    }
}

/// The weight of one class in the random vehicle mix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassShare {
    /// The class.
    pub class: RoadUserClass,
    /// Relative weight (any positive scale).
    pub share: f64,
}

/// Where a road user goes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Route {
    /// Along a lane of a road from its start to its end. `forward` picks the direction (with the
    /// centreline or against it); lane 0 is next to the centre line.
    Lane {
        /// Index into [`SceneConfig::roads`].
        road: usize,
        /// Direction of travel.
        forward: bool,
        /// Lane index from the centre line.
        lane: u32,
    },
    /// From a lane into the parking lane, ending in a bay whose middle is at `at_m` along the
    /// road's centreline (use with [`SpeedProfile::Park`]).
    ParkIn {
        /// Index into [`SceneConfig::roads`].
        road: usize,
        /// Side of the road (forward lanes' side or not).
        forward: bool,
        /// Centreline arc length of the bay, metres.
        at_m: f64,
    },
    /// Along a lane to the junction with another road, then into a lane of that road.
    Turn {
        /// Road the user comes from.
        from_road: usize,
        /// Direction on that road.
        from_forward: bool,
        /// Lane on that road.
        from_lane: u32,
        /// Road the user turns into.
        to_road: usize,
        /// Direction on that road.
        to_forward: bool,
        /// Lane on that road.
        to_lane: u32,
    },
    /// Along the pavement to a zebra crossing, across it, and on along the other pavement.
    Crossing {
        /// Index into [`SceneConfig::crossings`].
        crossing: usize,
        /// Start on the backward side instead of the forward side.
        reverse: bool,
        /// Offset along the road within the crossing, metres (0 = its middle).
        offset_m: f64,
    },
    /// Along a pavement of a road.
    Pavement {
        /// Index into [`SceneConfig::roads`].
        road: usize,
        /// Which side (the forward lanes' side or not); walks in that side's travel direction
        /// unless `against`.
        forward: bool,
        /// Walk against that side's traffic direction.
        against: bool,
    },
    /// An explicit path in satellite metres.
    Path {
        /// Vertices.
        points_m: Vec<[f64; 2]>,
    },
}

/// How fast a road user moves along its route over time (piecewise constant acceleration, so
/// positions and speeds are exact).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SpeedProfile {
    /// Constant speed.
    Constant {
        /// Speed, m/s.
        speed_mps: f64,
    },
    /// Start at `from_mps`, after `after_s` accelerate at `accel_mps2` to `to_mps`.
    Accelerate {
        /// Initial speed, m/s.
        from_mps: f64,
        /// Final speed, m/s.
        to_mps: f64,
        /// Acceleration, m/s².
        accel_mps2: f64,
        /// Seconds at the initial speed before accelerating.
        after_s: f64,
    },
    /// Start at `from_mps`, after `after_s` brake at `decel_mps2` to `to_mps` (0 stops for good).
    Brake {
        /// Initial speed, m/s.
        from_mps: f64,
        /// Final speed, m/s.
        to_mps: f64,
        /// Deceleration (positive), m/s².
        decel_mps2: f64,
        /// Seconds before braking.
        after_s: f64,
    },
    /// Drive `go_s` at `cruise_mps`, brake to a halt, wait `stop_s`, accelerate back, repeat.
    StopAndGo {
        /// Cruise speed, m/s.
        cruise_mps: f64,
        /// Acceleration, m/s².
        accel_mps2: f64,
        /// Deceleration (positive), m/s².
        decel_mps2: f64,
        /// Seconds at cruise speed per cycle.
        go_s: f64,
        /// Seconds stopped per cycle.
        stop_s: f64,
    },
    /// Slow to `turn_mps` for the curved part of a [`Route::Turn`], then back to cruise.
    Turn {
        /// Speed before and after the turn, m/s.
        cruise_mps: f64,
        /// Speed through the turn, m/s.
        turn_mps: f64,
        /// Acceleration and deceleration (positive), m/s².
        accel_mps2: f64,
    },
    /// Approach at `approach_mps`, brake at `decel_mps2` to stop exactly at the end of the route,
    /// and stay parked.
    Park {
        /// Approach speed, m/s.
        approach_mps: f64,
        /// Deceleration (positive), m/s².
        decel_mps2: f64,
    },
    /// Move at `speed_mps`, stop at `wait_at_m` along the route for `wait_s`, then move on
    /// (a pedestrian waiting at the kerb).
    Wait {
        /// Walking / driving speed, m/s.
        speed_mps: f64,
        /// Arc length of the waiting point along the route, metres.
        wait_at_m: f64,
        /// Seconds to wait.
        wait_s: f64,
    },
    /// Never moves (a parked vehicle, a standing pedestrian).
    Stationary,
}

/// One scripted road user.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorConfig {
    /// Class (sets the size).
    pub class: RoadUserClass,
    /// Where it goes.
    pub route: Route,
    /// How fast.
    pub profile: SpeedProfile,
    /// Time it starts at `start_m` along the route, seconds (may be negative: already under way
    /// when the clip starts).
    #[serde(default)]
    pub start_time_s: f64,
    /// Arc length along the route where it starts, metres.
    #[serde(default)]
    pub start_m: f64,
}

/// The traffic of a scene: random flow, deliberate situations and scripted road users.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrafficConfig {
    /// Speed limit, m/s (30 mph = 13.41 m/s); speeding events are measured against it.
    pub speed_limit_mps: f64,
    /// Mean arrivals of random vehicles per lane, per minute.
    pub vehicles_per_minute_per_lane: f64,
    /// Mean arrivals of pedestrians per crossing (and per pavement), per minute.
    pub pedestrians_per_minute: f64,
    /// Relative class weights of random vehicles.
    pub class_mix: Vec<ClassShare>,
    /// Fraction of random vehicles that drive 15–45 % above the limit.
    pub speeding_fraction: f64,
    /// Fraction with a stop-and-go profile.
    pub stop_and_go_fraction: f64,
    /// Fraction that brake to a lower speed.
    pub brake_fraction: f64,
    /// Fraction that accelerate.
    pub accelerate_fraction: f64,
    /// Fraction that turn at a junction (scenes with junctions).
    pub turn_fraction: f64,
    /// Deliberate pedestrian–vehicle near-misses at crossings.
    pub near_misses: u32,
    /// Footprint gap of a deliberate near-miss, metres.
    pub near_miss_gap_m: f64,
    /// Deliberate occlusions: a large vehicle in the near lane passing a car in the far lane.
    pub occlusions: u32,
    /// Vehicles that drive in and park in a parking lane during the clip.
    pub parking_vehicles: u32,
    /// Vehicles parked in a parking lane from the start.
    pub parked_vehicles: u32,
    /// Footprint gap below which a pedestrian and a vehicle count as a close encounter, metres.
    pub close_encounter_m: f64,
    /// Seconds of traffic simulated before the clip starts, so the road is not empty at frame 0.
    pub preroll_s: f64,
    /// Scripted road users, in addition to the random ones.
    pub actors: Vec<ActorConfig>,
}

impl Default for TrafficConfig {
    fn default() -> Self {
        use RoadUserClass as C;
        let mix = [
            (C::Car, 0.58),
            (C::WorkVan, 0.09),
            (C::PickupTruck, 0.06),
            (C::SingleUnitTruck, 0.05),
            (C::ArticulatedTruck, 0.03),
            (C::Bus, 0.04),
            (C::Motorcycle, 0.05),
            (C::Bicycle, 0.07),
            (C::MotorisedVehicle, 0.02),
            (C::NonMotorisedVehicle, 0.01),
        ];
        Self {
            speed_limit_mps: 13.41,
            vehicles_per_minute_per_lane: 7.0,
            pedestrians_per_minute: 3.0,
            class_mix: mix
                .iter()
                .map(|&(class, share)| ClassShare { class, share })
                .collect(),
            speeding_fraction: 0.2,
            stop_and_go_fraction: 0.06,
            brake_fraction: 0.08,
            accelerate_fraction: 0.08,
            turn_fraction: 0.0,
            near_misses: 2,
            near_miss_gap_m: 0.5,
            occlusions: 1,
            parking_vehicles: 1,
            parked_vehicles: 2,
            close_encounter_m: 1.0,
            preroll_s: 20.0,
            actors: Vec::new(),
        }
    }
}

impl TrafficConfig {
    /// Checks rates, fractions and the indices in scripted routes.
    pub fn validate(&self, scene: &SceneConfig) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::InvalidConfig(format!("traffic: {m}")));
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !(self.speed_limit_mps.is_finite() && self.speed_limit_mps > 0.0) {
            return bad(format!(
                "speed_limit_mps must be positive, got {}",
                self.speed_limit_mps
            ));
        }
        for (name, v, max) in [
            (
                "vehicles_per_minute_per_lane",
                self.vehicles_per_minute_per_lane,
                120.0,
            ),
            ("pedestrians_per_minute", self.pedestrians_per_minute, 120.0),
            ("near_miss_gap_m", self.near_miss_gap_m, 5.0),
            ("close_encounter_m", self.close_encounter_m, 50.0),
            ("preroll_s", self.preroll_s, 600.0),
        ] {
            if !(nonneg(v) && v <= max) {
                return bad(format!("{name} must be in [0, {max}], got {v}"));
            }
        }
        for (name, v) in [
            ("speeding_fraction", self.speeding_fraction),
            ("stop_and_go_fraction", self.stop_and_go_fraction),
            ("brake_fraction", self.brake_fraction),
            ("accelerate_fraction", self.accelerate_fraction),
            ("turn_fraction", self.turn_fraction),
        ] {
            if !(nonneg(v) && v <= 1.0) {
                return bad(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        if self.class_mix.iter().any(|c| !nonneg(c.share)) {
            return bad("class_mix shares must be non-negative".into());
        }
        let roads = scene.roads.len();
        for (i, a) in self.actors.iter().enumerate() {
            let road_ok = |r: usize| r < roads;
            let ok = match &a.route {
                Route::Lane { road, .. }
                | Route::ParkIn { road, .. }
                | Route::Pavement { road, .. } => road_ok(*road),
                Route::Turn {
                    from_road, to_road, ..
                } => road_ok(*from_road) && road_ok(*to_road) && from_road != to_road,
                Route::Crossing { crossing, .. } => *crossing < scene.crossings.len(),
                Route::Path { points_m } => {
                    points_m.len() >= 2 && points_m.iter().flatten().all(|v| v.is_finite())
                }
            };
            if !ok {
                return bad(format!(
                    "actors[{i}].route {:?} refers to a road or crossing that does not exist",
                    a.route
                ));
            }
            if !(a.start_time_s.is_finite() && a.start_m.is_finite()) {
                return bad(format!(
                    "actors[{i}] start_time_s and start_m must be finite"
                ));
            }
        }
        Ok(())
    }
}

/// One segment of piecewise-constant acceleration, from time `t`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MotionSeg {
    pub t: f64,
    pub s: f64,
    pub v: f64,
    pub a: f64,
}

/// Arc length and speed over time, exact.
#[derive(Debug, Clone)]
pub(crate) struct Motion {
    pub segs: Vec<MotionSeg>,
}

impl Motion {
    /// (arc length, speed, acceleration) at time `t`; `None` before the start.
    pub fn at(&self, t: f64) -> Option<(f64, f64, f64)> {
        let first = self.segs.first()?;
        if t < first.t {
            return None;
        }
        let i = self.segs.partition_point(|g| g.t <= t).saturating_sub(1);
        let g = self.segs[i];
        let dt = t - g.t;
        Some((
            g.s + g.v * dt + 0.5 * g.a * dt * dt,
            (g.v + g.a * dt).max(0.0),
            g.a,
        ))
    }

    /// First time the arc length reaches `s` (None if never).
    pub fn time_at_s(&self, s: f64) -> Option<f64> {
        for (i, g) in self.segs.iter().enumerate() {
            let end = self.segs.get(i + 1).map(|n| n.t);
            if s < g.s {
                return Some(g.t);
            }
            // Solve s = g.s + v dt + a dt²/2 for the smallest dt ≥ 0.
            let ds = s - g.s;
            let dt = if g.a.abs() < 1e-12 {
                if g.v <= 0.0 { None } else { Some(ds / g.v) }
            } else {
                let disc = g.v * g.v + 2.0 * g.a * ds;
                if disc < 0.0 {
                    None
                } else {
                    let r = (-g.v + disc.sqrt()) / g.a;
                    (r >= 0.0).then_some(r)
                }
            };
            if let Some(dt) = dt
                && end.is_none_or(|e| g.t + dt <= e)
            {
                return Some(g.t + dt);
            }
        }
        None
    }
}

/// Builds a [`Motion`] step by step.
struct MotionBuilder {
    segs: Vec<MotionSeg>,
    t: f64,
    s: f64,
    v: f64,
}

impl MotionBuilder {
    fn new(t: f64, s: f64, v: f64) -> Self {
        Self {
            segs: Vec::new(),
            t,
            s,
            v,
        }
    }
    fn hold_for(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        self.segs.push(MotionSeg {
            t: self.t,
            s: self.s,
            v: self.v,
            a: 0.0,
        });
        self.t += dt;
        self.s += self.v * dt;
    }
    fn hold_until_s(&mut self, s: f64) {
        if s > self.s && self.v > 0.0 {
            self.hold_for((s - self.s) / self.v);
        }
    }
    fn ramp_to(&mut self, v1: f64, accel: f64) {
        let accel = accel.abs().max(1e-6);
        let dv = v1 - self.v;
        if dv.abs() < 1e-12 {
            return;
        }
        let dt = dv.abs() / accel;
        self.segs.push(MotionSeg {
            t: self.t,
            s: self.s,
            v: self.v,
            a: accel * dv.signum(),
        });
        self.s += (self.v + v1) / 2.0 * dt;
        self.t += dt;
        self.v = v1;
    }
    fn finish(mut self) -> Motion {
        self.segs.push(MotionSeg {
            t: self.t,
            s: self.s,
            v: self.v,
            a: 0.0,
        });
        Motion { segs: self.segs }
    }
}

/// Compiles a profile into a motion starting at `t0`, `s0` on a path of `length` whose curved
/// part (for turns) is `turn_span`; `horizon_s` bounds repeating profiles.
pub(crate) fn compile_profile(
    profile: &SpeedProfile,
    t0: f64,
    s0: f64,
    length: f64,
    turn_span: Option<(f64, f64)>,
    horizon_s: f64,
) -> Motion {
    let pos = |v: f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
    match profile {
        SpeedProfile::Constant { speed_mps } => {
            MotionBuilder::new(t0, s0, pos(*speed_mps)).finish()
        }
        SpeedProfile::Accelerate {
            from_mps,
            to_mps,
            accel_mps2,
            after_s,
        } => {
            let mut b = MotionBuilder::new(t0, s0, pos(*from_mps));
            b.hold_for(*after_s);
            b.ramp_to(pos(*to_mps), *accel_mps2);
            b.finish()
        }
        SpeedProfile::Brake {
            from_mps,
            to_mps,
            decel_mps2,
            after_s,
        } => {
            let mut b = MotionBuilder::new(t0, s0, pos(*from_mps));
            b.hold_for(*after_s);
            b.ramp_to(pos(*to_mps), *decel_mps2);
            b.finish()
        }
        SpeedProfile::StopAndGo {
            cruise_mps,
            accel_mps2,
            decel_mps2,
            go_s,
            stop_s,
        } => {
            let cruise = pos(*cruise_mps);
            let mut b = MotionBuilder::new(t0, s0, cruise);
            let cycle = go_s.max(0.1) + stop_s.max(0.0);
            while b.t < horizon_s && b.s < length && cycle > 0.0 && cruise > 0.0 {
                b.hold_for(go_s.max(0.1));
                b.ramp_to(0.0, *decel_mps2);
                b.hold_for(*stop_s);
                b.ramp_to(cruise, *accel_mps2);
            }
            b.finish()
        }
        SpeedProfile::Turn {
            cruise_mps,
            turn_mps,
            accel_mps2,
        } => {
            let (cruise, turn) = (pos(*cruise_mps), pos(*turn_mps).min(pos(*cruise_mps)));
            let mut b = MotionBuilder::new(t0, s0, cruise);
            if let Some((sa, sb)) = turn_span {
                let brake_len =
                    (cruise * cruise - turn * turn) / (2.0 * accel_mps2.abs().max(1e-6));
                b.hold_until_s(sa - brake_len);
                b.ramp_to(turn, *accel_mps2);
                b.hold_until_s(sb);
                b.ramp_to(cruise, *accel_mps2);
            }
            b.finish()
        }
        SpeedProfile::Park {
            approach_mps,
            decel_mps2,
        } => {
            let v = pos(*approach_mps);
            let mut b = MotionBuilder::new(t0, s0, v);
            let brake_len = v * v / (2.0 * decel_mps2.abs().max(1e-6));
            b.hold_until_s(length - brake_len);
            b.ramp_to(0.0, *decel_mps2);
            b.finish()
        }
        SpeedProfile::Wait {
            speed_mps,
            wait_at_m,
            wait_s,
        } => {
            let v = pos(*speed_mps);
            let stop_accel = 1.5;
            let mut b = MotionBuilder::new(t0, s0, v);
            b.hold_until_s(wait_at_m - v * v / (2.0 * stop_accel));
            b.ramp_to(0.0, stop_accel);
            b.hold_for(*wait_s);
            b.ramp_to(v, stop_accel);
            b.finish()
        }
        SpeedProfile::Stationary => MotionBuilder::new(t0, s0, 0.0).finish(),
    }
}

/// What kind of situation created an actor (for the event truth).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Origin {
    Random,
    Scripted,
    NearMiss,
    Occlusion,
    Parked,
    Parking,
}

/// A road user with its whole trajectory.
#[derive(Debug, Clone)]
pub(crate) struct Actor {
    pub id: u64,
    pub class: RoadUserClass,
    /// Length, width, height, metres.
    pub dims: [f64; 3],
    pub colour: [f64; 3],
    pub colour2: [f64; 3],
    pub path: Polyline,
    pub motion: Motion,
    /// Time it leaves the end of its path (∞ if it stops on it).
    pub t_exit: f64,
    pub parks: bool,
    pub origin: Origin,
}

/// State of an actor at one instant.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ActorState {
    pub position: [f64; 2],
    pub dir: [f64; 2],
    pub speed: f64,
    pub accel: f64,
}

impl Actor {
    pub fn state(&self, t: f64) -> Option<ActorState> {
        if t >= self.t_exit {
            return None;
        }
        let (s, v, a) = self.motion.at(t)?;
        let len = self.path.length();
        if s > len + 1e-9 {
            return None;
        }
        let s = s.min(len);
        Some(ActorState {
            position: self.path.point(s),
            dir: self.path.tangent(s - 1e-9),
            speed: v,
            accel: a,
        })
    }

    fn footprint(&self, st: &ActorState, grow_l: f64, grow_w: f64) -> [[f64; 2]; 4] {
        rect_corners(
            st.position,
            st.dir,
            self.dims[0] + grow_l,
            self.dims[1] + grow_w,
        )
    }
}

fn exit_time(motion: &Motion, length: f64) -> f64 {
    motion.time_at_s(length + 1e-6).unwrap_or(f64::INFINITY)
}

/// Builds the path polyline of a route.
pub(crate) fn route_path(
    world: &World,
    scene: &SceneConfig,
    route: &Route,
) -> Option<(Polyline, Option<(f64, f64)>)> {
    match route {
        Route::Lane {
            road,
            forward,
            lane,
        } => {
            let r = world.roads.get(*road)?;
            Some((lane_line(r, *forward, *lane), None))
        }
        Route::ParkIn {
            road,
            forward,
            at_m,
        } => {
            let r = world.roads.get(*road)?;
            if r.cfg.parking_width_m <= 0.0 {
                return None;
            }
            let outer = if *forward {
                r.cfg.lanes_forward
            } else {
                r.cfg.lanes_backward
            }
            .checked_sub(1)?;
            let lane = lane_line(r, *forward, outer);
            let bay = r.parking_offset(*forward);
            let bay_line = r.line.offset(bay, !*forward);
            let bay_point = r.line.point_offset(*at_m, bay);
            let s_bay = bay_line.project(bay_point, 50.0)?.s;
            let s_lane = lane.project(bay_point, 50.0)?.s;
            // Leave the lane 16 m before the bay and slide in along a smooth S-curve.
            let (s_leave, s_join) = (s_lane - 16.0, s_bay - 4.0);
            if s_leave <= 0.0 {
                return None;
            }
            let mut pts = lane.slice(0.0, s_leave);
            let (p0, t0) = (lane.point(s_leave), lane.tangent(s_leave));
            let (p3, t3) = (bay_line.point(s_join), bay_line.tangent(s_join));
            let k = 4.0;
            let curve = bezier(
                p0,
                [p0[0] + t0[0] * k, p0[1] + t0[1] * k],
                [p3[0] - t3[0] * k, p3[1] - t3[1] * k],
                p3,
                24,
            );
            pts.extend(curve.into_iter().skip(1));
            pts.push(bay_line.point(s_bay));
            Some((Polyline::new(pts), None))
        }
        Route::Turn {
            from_road,
            from_forward,
            from_lane,
            to_road,
            to_forward,
            to_lane,
        } => {
            let (ra, rb) = (world.roads.get(*from_road)?, world.roads.get(*to_road)?);
            let a = lane_line(ra, *from_forward, *from_lane);
            let b = lane_line(rb, *to_forward, *to_lane);
            // Where the two lane lines cross; the turn cuts the corner around it.
            let (sa, sb) = a.crossings(&b).first().copied()?;
            let radius = 6.0 + f64::from(*from_lane + *to_lane) * 2.0;
            let (s_leave, s_join) = (sa - radius, sb + radius);
            if s_leave <= 0.0 || s_join >= b.length() {
                return None;
            }
            let mut pts = a.slice(0.0, s_leave);
            let (p0, t0) = (a.point(s_leave), a.tangent(s_leave));
            let (p3, t3) = (b.point(s_join), b.tangent(s_join));
            let k = radius * 0.55;
            let curve = bezier(
                p0,
                [p0[0] + t0[0] * k, p0[1] + t0[1] * k],
                [p3[0] - t3[0] * k, p3[1] - t3[1] * k],
                p3,
                32,
            );
            pts.extend(curve.into_iter().skip(1));
            let turn_start = s_leave;
            let tail = b.slice(s_join, b.length());
            pts.extend(tail.into_iter().skip(1));
            let path = Polyline::new(pts);
            let turn_end = path
                .project(p3, 1.0)
                .map(|p| p.s)
                .unwrap_or(turn_start + radius * 1.6);
            Some((path, Some((turn_start, turn_end))))
        }
        Route::Crossing {
            crossing,
            reverse,
            offset_m,
        } => {
            let c = scene.crossings.get(*crossing)?;
            let r = world.roads.get(c.road)?;
            let kerb = r.cfg.kerb_width_m;
            let walk = kerb + (r.cfg.pavement_width_m * 0.5).max(0.6);
            let (d_a, d_b) = (r.d_max + walk, r.d_min - walk);
            let (d_from, d_to) = if *reverse { (d_b, d_a) } else { (d_a, d_b) };
            let s = c.at_m + offset_m.clamp(-c.width_m / 2.0, c.width_m / 2.0);
            // Approach along the pavement, cross, and walk away on the other side.
            let dir = if *reverse { -1.0 } else { 1.0 };
            let pts = vec![
                r.line.point_offset(s - dir * 25.0, d_from),
                r.line.point_offset(s, d_from),
                r.line.point_offset(s, d_to),
                r.line.point_offset(s + dir * 25.0, d_to),
            ];
            Some((Polyline::new(pts), None))
        }
        Route::Pavement {
            road,
            forward,
            against,
        } => {
            let r = world.roads.get(*road)?;
            let walk = r.cfg.kerb_width_m + (r.cfg.pavement_width_m * 0.5).max(0.6);
            let d = if (r.side > 0.0) == *forward {
                r.d_max + walk
            } else {
                r.d_min - walk
            };
            let with_centre = (*forward) != *against;
            Some((r.line.offset(d, !with_centre), None))
        }
        Route::Path { points_m } => Some((Polyline::new(points_m.clone()), None)),
    }
}

fn lane_line(r: &crate::world::RoadGeom, forward: bool, lane: u32) -> Polyline {
    let n = if forward {
        r.cfg.lanes_forward
    } else {
        r.cfg.lanes_backward
    };
    let lane = lane.min(n.saturating_sub(1));
    let d = if forward {
        r.forward_lane_offset(lane)
    } else {
        r.backward_lane_offset(lane)
    };
    r.line.offset(d, !forward)
}

const BODY_COLOURS: [[f64; 3]; 10] = [
    [0.92, 0.92, 0.9],
    [0.75, 0.76, 0.78],
    [0.12, 0.12, 0.13],
    [0.14, 0.2, 0.42],
    [0.6, 0.1, 0.1],
    [0.42, 0.43, 0.45],
    [0.25, 0.4, 0.65],
    [0.18, 0.33, 0.22],
    [0.85, 0.7, 0.15],
    [0.5, 0.32, 0.2],
];

fn colours_for(class: RoadUserClass, rng: &mut ChaCha8Rng) -> ([f64; 3], [f64; 3]) {
    let pick = |rng: &mut ChaCha8Rng| BODY_COLOURS[rng.random_range(0..BODY_COLOURS.len())];
    match class {
        RoadUserClass::Pedestrian => {
            let tops = [
                [0.7, 0.15, 0.15],
                [0.15, 0.3, 0.6],
                [0.85, 0.85, 0.8],
                [0.2, 0.2, 0.2],
                [0.85, 0.6, 0.2],
                [0.3, 0.55, 0.3],
            ];
            let legs = [
                [0.15, 0.17, 0.3],
                [0.1, 0.1, 0.1],
                [0.45, 0.38, 0.3],
                [0.3, 0.3, 0.32],
            ];
            (
                tops[rng.random_range(0..tops.len())],
                legs[rng.random_range(0..legs.len())],
            )
        }
        RoadUserClass::Bus => ([0.75, 0.12, 0.1], [0.9, 0.9, 0.88]),
        RoadUserClass::WorkVan => ([0.93, 0.93, 0.92], pick(rng)),
        RoadUserClass::Bicycle | RoadUserClass::Motorcycle => (pick(rng), [0.2, 0.25, 0.4]),
        _ => (pick(rng), [0.85, 0.85, 0.85]),
    }
}

/// Generates every road user of a clip.
pub(crate) struct TrafficBuilder<'a> {
    world: &'a World,
    scene: &'a SceneConfig,
    rng: ChaCha8Rng,
    pub actors: Vec<Actor>,
    next_id: u64,
    duration: f64,
    fps: f64,
}

impl<'a> TrafficBuilder<'a> {
    pub fn new(world: &'a World, scene: &'a SceneConfig, seed: u64) -> Self {
        Self {
            world,
            scene,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7aff1c),
            actors: Vec::new(),
            next_id: 1,
            duration: scene.duration_s,
            fps: scene.fps,
        }
    }

    /// Makes an actor (not yet added); `None` if the route is impossible in this scene.
    fn make(
        &mut self,
        class: RoadUserClass,
        route: &Route,
        profile: &SpeedProfile,
        t0: f64,
        s0: f64,
        origin: Origin,
    ) -> Option<Actor> {
        let (path, span) = route_path(self.world, self.scene, route)?;
        let horizon = self.duration + 5.0;
        let motion = compile_profile(profile, t0, s0, path.length(), span, horizon);
        let t_exit = exit_time(&motion, path.length());
        let (colour, colour2) = colours_for(class, &mut self.rng);
        Some(Actor {
            id: 0,
            class,
            dims: class_dimensions_m(class),
            colour,
            colour2,
            path,
            motion,
            t_exit,
            parks: matches!(
                profile,
                SpeedProfile::Park { .. } | SpeedProfile::Stationary
            ),
            origin,
        })
    }

    /// True if `a` would overlap an accepted actor during the clip.
    fn conflicts(&self, a: &Actor) -> bool {
        let dt = 1.0 / self.fps;
        let a_ped = a.class == RoadUserClass::Pedestrian;
        for b in &self.actors {
            let b_ped = b.class == RoadUserClass::Pedestrian;
            if a_ped && b_ped {
                continue;
            }
            let t_start = a.motion.segs[0].t.max(b.motion.segs[0].t).max(0.0);
            let t_end = a.t_exit.min(b.t_exit).min(self.duration);
            if t_end <= t_start {
                continue;
            }
            let reach = (a.dims[0].hypot(a.dims[1]) + b.dims[0].hypot(b.dims[1])) / 2.0 + 2.0;
            let (gl, gw) = if a_ped || b_ped {
                (0.2, 0.2)
            } else {
                (1.6, 0.3)
            };
            let mut k = (t_start / dt).ceil() as i64;
            loop {
                let t = k as f64 * dt;
                if t > t_end {
                    break;
                }
                k += 1;
                let (Some(sa), Some(sb)) = (a.state(t), b.state(t)) else {
                    continue;
                };
                let dx = sa.position[0] - sb.position[0];
                let dy = sa.position[1] - sb.position[1];
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                if quads_overlap(&a.footprint(&sa, gl, gw), &b.footprint(&sb, gl, gw)) {
                    return true;
                }
            }
        }
        false
    }

    /// Adds `actor` if it conflicts with nobody; returns its id.
    fn try_add(&mut self, mut actor: Actor, force: bool) -> Option<u64> {
        if !force && self.conflicts(&actor) {
            return None;
        }
        actor.id = self.next_id;
        self.next_id += 1;
        let id = actor.id;
        self.actors.push(actor);
        Some(id)
    }

    fn random_vehicle_class(&mut self, allow_bike: bool) -> RoadUserClass {
        let mix: Vec<ClassShare> = self
            .scene
            .traffic
            .class_mix
            .iter()
            .copied()
            .filter(|c| {
                c.class != RoadUserClass::Pedestrian
                    && (allow_bike || c.class != RoadUserClass::Bicycle)
            })
            .collect();
        let total: f64 = mix.iter().map(|c| c.share).sum();
        if total <= 0.0 {
            return RoadUserClass::Car;
        }
        let mut x = self.rng.random_range(0.0..total);
        for c in &mix {
            if x < c.share {
                return c.class;
            }
            x -= c.share;
        }
        RoadUserClass::Car
    }

    fn random_profile(&mut self, class: RoadUserClass) -> SpeedProfile {
        let t = &self.scene.traffic;
        let limit = t.speed_limit_mps;
        let rng = &mut self.rng;
        let mut v = limit * rng.random_range(0.7..0.97);
        if class == RoadUserClass::Bicycle {
            v = rng.random_range(3.5..7.0f64).min(limit);
        } else if class == RoadUserClass::NonMotorisedVehicle {
            v = rng.random_range(1.5..3.0f64).min(limit);
        } else if rng.random_bool(t.speeding_fraction) {
            v = limit * rng.random_range(1.15..1.45);
        }
        let u: f64 = rng.random_range(0.0..1.0);
        let (sg, br, ac) = (
            t.stop_and_go_fraction,
            t.brake_fraction,
            t.accelerate_fraction,
        );
        if u < sg {
            SpeedProfile::StopAndGo {
                cruise_mps: v * 0.6,
                accel_mps2: 1.5,
                decel_mps2: 2.5,
                go_s: rng.random_range(3.0..6.0),
                stop_s: rng.random_range(1.5..4.0),
            }
        } else if u < sg + br {
            SpeedProfile::Brake {
                from_mps: v,
                to_mps: v * rng.random_range(0.3..0.6),
                decel_mps2: rng.random_range(1.5..3.5),
                after_s: rng.random_range(12.0..25.0),
            }
        } else if u < sg + br + ac {
            SpeedProfile::Accelerate {
                from_mps: v * 0.5,
                to_mps: v,
                accel_mps2: rng.random_range(1.0..2.5),
                after_s: rng.random_range(10.0..22.0),
            }
        } else {
            SpeedProfile::Constant { speed_mps: v }
        }
    }

    /// All lanes as (road, forward, lane).
    fn lanes(&self) -> Vec<(usize, bool, u32)> {
        let mut v = Vec::new();
        for (i, r) in self.world.roads.iter().enumerate() {
            for l in 0..r.cfg.lanes_forward {
                v.push((i, true, l));
            }
            for l in 0..r.cfg.lanes_backward {
                v.push((i, false, l));
            }
        }
        v
    }

    fn camera_ground(&self) -> [f64; 2] {
        self.scene.camera.position_m
    }

    /// Generates everything, in priority order.
    pub fn build(mut self) -> Vec<Actor> {
        let scene = self.scene;
        let traffic = &scene.traffic;
        let preroll = traffic.preroll_s;
        // 1. Scripted actors always go in.
        for a in &traffic.actors {
            if let Some(actor) = self.make(
                a.class,
                &a.route,
                &a.profile,
                a.start_time_s,
                a.start_m,
                Origin::Scripted,
            ) {
                self.try_add(actor, true);
            }
        }
        // 2. Near-misses at crossings.
        for i in 0..traffic.near_misses {
            if scene.crossings.is_empty() {
                break;
            }
            let when =
                self.duration * (f64::from(i) + 1.0) / (f64::from(traffic.near_misses) + 1.5);
            self.add_near_miss(i as usize % scene.crossings.len(), when, i % 2 == 1);
        }
        // 3. Deliberate occlusions.
        for i in 0..traffic.occlusions {
            let when = self.duration * (f64::from(i) + 0.7) / (f64::from(traffic.occlusions) + 1.0);
            self.add_occlusion(when);
        }
        // 4. Parked and parking vehicles.
        let parking_roads: Vec<usize> = self
            .world
            .roads
            .iter()
            .enumerate()
            .filter(|(_, r)| r.cfg.parking_width_m > 0.0)
            .map(|(i, _)| i)
            .collect();
        if !parking_roads.is_empty() {
            for k in 0..traffic.parked_vehicles {
                for _ in 0..20 {
                    let road = parking_roads[self.rng.random_range(0..parking_roads.len())];
                    let forward = self.rng.random_bool(0.5);
                    let Some(at) = self.bay_in_view(road, forward) else {
                        continue;
                    };
                    let class = if k % 3 == 2 {
                        RoadUserClass::WorkVan
                    } else {
                        RoadUserClass::Car
                    };
                    let r = &self.world.roads[road];
                    let bay = r.parking_offset(forward);
                    let p = r.line.point_offset(at, bay);
                    let t = r.line.tangent(at);
                    let dir = if forward { t } else { [-t[0], -t[1]] };
                    let route = Route::Path {
                        points_m: vec![[p[0] - dir[0] * 0.5, p[1] - dir[1] * 0.5], p],
                    };
                    if let Some(actor) = self.make(
                        class,
                        &route,
                        &SpeedProfile::Stationary,
                        -preroll,
                        0.5,
                        Origin::Parked,
                    ) && self.try_add(actor, false).is_some()
                    {
                        break;
                    }
                }
            }
            for k in 0..traffic.parking_vehicles {
                for attempt in 0..20 {
                    let road = parking_roads[self.rng.random_range(0..parking_roads.len())];
                    let forward = self.rng.random_bool(0.5);
                    let Some(at) = self.bay_in_view(road, forward) else {
                        continue;
                    };
                    let arrive = self.duration * (0.15 + 0.2 * f64::from(k)) + f64::from(attempt);
                    let route = Route::ParkIn {
                        road,
                        forward,
                        at_m: at,
                    };
                    let profile = SpeedProfile::Park {
                        approach_mps: 8.0,
                        decel_mps2: 1.8,
                    };
                    let Some(probe) = self.make(
                        RoadUserClass::Car,
                        &route,
                        &profile,
                        0.0,
                        0.0,
                        Origin::Parking,
                    ) else {
                        continue;
                    };
                    // Shift so that it comes to rest at `arrive`.
                    let rest = probe.motion.segs.last().map(|g| g.t).unwrap_or(0.0);
                    if let Some(actor) = self.make(
                        RoadUserClass::Car,
                        &route,
                        &profile,
                        arrive - rest,
                        0.0,
                        Origin::Parking,
                    ) && self.try_add(actor, false).is_some()
                    {
                        break;
                    }
                }
            }
        }
        // 5. Pedestrians on crossings and pavements.
        let ped_rate = traffic.pedestrians_per_minute / 60.0;
        if ped_rate > 0.0 {
            for c in 0..scene.crossings.len() {
                let mut t = -preroll;
                loop {
                    t += exp_sample(&mut self.rng, ped_rate);
                    if t > self.duration {
                        break;
                    }
                    let route = Route::Crossing {
                        crossing: c,
                        reverse: self.rng.random_bool(0.5),
                        offset_m: self.rng.random_range(-1.2..1.2),
                    };
                    let v = self.rng.random_range(1.1..1.6);
                    if let Some(a) = self.make(
                        RoadUserClass::Pedestrian,
                        &route,
                        &SpeedProfile::Constant { speed_mps: v },
                        t,
                        0.0,
                        Origin::Random,
                    ) {
                        self.try_add(a, false);
                    }
                }
            }
            for road in 0..self.world.roads.len() {
                if self.world.roads[road].cfg.pavement_width_m <= 0.0 {
                    continue;
                }
                let mut t = -preroll * 3.0;
                loop {
                    t += exp_sample(&mut self.rng, ped_rate);
                    if t > self.duration {
                        break;
                    }
                    let route = Route::Pavement {
                        road,
                        forward: self.rng.random_bool(0.5),
                        against: self.rng.random_bool(0.5),
                    };
                    let v = self.rng.random_range(1.0..1.6);
                    // Start somewhere before the scene so walkers enter from the edges.
                    let (path, _) = match route_path(self.world, self.scene, &route) {
                        Some(p) => p,
                        None => continue,
                    };
                    let s0 = self.entry_s(&path);
                    if let Some(a) = self.make(
                        RoadUserClass::Pedestrian,
                        &route,
                        &SpeedProfile::Constant { speed_mps: v },
                        t,
                        s0,
                        Origin::Random,
                    ) {
                        self.try_add(a, false);
                    }
                }
            }
        }
        // 6. Random vehicles.
        let rate = traffic.vehicles_per_minute_per_lane / 60.0;
        if rate > 0.0 {
            for (road, forward, lane) in self.lanes() {
                let outer = lane + 1
                    == if forward {
                        self.world.roads[road].cfg.lanes_forward
                    } else {
                        self.world.roads[road].cfg.lanes_backward
                    };
                let has_junction = !self.world.roads[road].clear_zones.is_empty();
                let mut t = -preroll;
                loop {
                    t += exp_sample(&mut self.rng, rate);
                    if t > self.duration {
                        break;
                    }
                    let class = self.random_vehicle_class(outer);
                    let mut profile = self.random_profile(class);
                    let mut route = Route::Lane {
                        road,
                        forward,
                        lane,
                    };
                    if has_junction
                        && self.rng.random_bool(traffic.turn_fraction)
                        && let Some(turn) = self.random_turn(road, forward, lane)
                    {
                        route = turn;
                        let cruise = match profile {
                            SpeedProfile::Constant { speed_mps } => speed_mps,
                            _ => traffic.speed_limit_mps * 0.85,
                        };
                        profile = SpeedProfile::Turn {
                            cruise_mps: cruise,
                            turn_mps: 4.5,
                            accel_mps2: 2.0,
                        };
                    }
                    let (path, _) = match route_path(self.world, self.scene, &route) {
                        Some(p) => p,
                        None => continue,
                    };
                    let s0 = self.entry_s(&path);
                    // A few tries with a short delay, like a driver waiting for a gap.
                    for retry in 0..4 {
                        let start = t + f64::from(retry) * 1.5;
                        if let Some(a) =
                            self.make(class, &route, &profile, start, s0, Origin::Random)
                            && self.try_add(a, false).is_some()
                        {
                            break;
                        }
                    }
                }
            }
        }
        self.actors
    }

    /// Arc length where a path enters a region of interest: 40 m outside the satellite extent.
    fn entry_s(&self, path: &Polyline) -> f64 {
        let [w, h] = self.scene.extent_m;
        let margin = 40.0;
        let inside = |p: [f64; 2]| {
            p[0] > -margin && p[1] > -margin && p[0] < w + margin && p[1] < h + margin
        };
        let len = path.length();
        let mut s = 0.0;
        while s < len {
            if inside(path.point(s)) {
                return s;
            }
            s += 2.0;
        }
        0.0
    }

    /// A bay position (road arc length) on the given side, in front of the camera and away from
    /// crossings and junctions.
    fn bay_in_view(&mut self, road: usize, forward: bool) -> Option<f64> {
        let r = &self.world.roads[road];
        let cam = self.camera_ground();
        let pan = self.scene.camera.pan_deg.to_radians();
        let look = [pan.cos(), -pan.sin()];
        for _ in 0..40 {
            let s = self.rng.random_range(0.0..r.line.length());
            let p = r.line.point_offset(s, r.parking_offset(forward));
            let rel = [p[0] - cam[0], p[1] - cam[1]];
            let ahead = rel[0] * look[0] + rel[1] * look[1];
            let dist = rel[0].hypot(rel[1]);
            if !(12.0..50.0).contains(&ahead) || ahead < dist * 0.9 {
                continue;
            }
            let near_zebra = self
                .scene
                .crossings
                .iter()
                .any(|c| c.road == road && (c.at_m - s).abs() < 12.0);
            let near_junction = r
                .clear_zones
                .iter()
                .any(|&(sc, half)| (sc - s).abs() < half + 10.0);
            if !near_zebra && !near_junction {
                return Some(s);
            }
        }
        None
    }

    fn random_turn(&mut self, road: usize, forward: bool, lane: u32) -> Option<Route> {
        let others: Vec<usize> = (0..self.world.roads.len()).filter(|&j| j != road).collect();
        if others.is_empty() {
            return None;
        }
        let to_road = others[self.rng.random_range(0..others.len())];
        let rb = &self.world.roads[to_road];
        let to_forward = if rb.cfg.lanes_forward == 0 {
            false
        } else if rb.cfg.lanes_backward == 0 {
            true
        } else {
            self.rng.random_bool(0.5)
        };
        let n = if to_forward {
            rb.cfg.lanes_forward
        } else {
            rb.cfg.lanes_backward
        };
        Some(Route::Turn {
            from_road: road,
            from_forward: forward,
            from_lane: lane,
            to_road,
            to_forward,
            to_lane: self.rng.random_range(0..n),
        })
    }

    fn add_near_miss(&mut self, crossing: usize, when: f64, from_far_side: bool) {
        let c = self.scene.crossings[crossing].clone();
        let r = &self.world.roads[c.road];
        // The vehicle uses the outer lane on the pedestrian's starting side, so the pedestrian
        // waits at the edge of the first lane they would step into.
        let reverse = from_far_side;
        let ped_route = Route::Crossing {
            crossing,
            reverse,
            offset_m: 0.0,
        };
        let ped_starts_high_d = !reverse;
        let forward_is_high_d = r.side > 0.0;
        let forward = ped_starts_high_d == forward_is_high_d;
        let n = if forward {
            r.cfg.lanes_forward
        } else {
            r.cfg.lanes_backward
        };
        if n == 0 {
            return;
        }
        let lane = n - 1;
        let veh_route = Route::Lane {
            road: c.road,
            forward,
            lane,
        };
        let class = RoadUserClass::Car;
        let v = self.scene.traffic.speed_limit_mps * 0.9;
        let Some((veh_path, _)) = route_path(self.world, self.scene, &veh_route) else {
            return;
        };
        let Some((ped_path, _)) = route_path(self.world, self.scene, &ped_route) else {
            return;
        };
        let cross_point = r.line.point(c.at_m);
        let Some(s_x) = veh_path.project(cross_point, 30.0).map(|p| p.s) else {
            return;
        };
        let veh_t0 = when - s_x / v;
        let lane_d = if forward {
            r.forward_lane_offset(lane)
        } else {
            r.backward_lane_offset(lane)
        };
        let dims_v = class_dimensions_m(class);
        let dims_p = class_dimensions_m(RoadUserClass::Pedestrian);
        let gap = self.scene.traffic.near_miss_gap_m;
        // Waiting point: the pedestrian's near edge is `gap` from the car's side.
        let toward = if ped_starts_high_d { 1.0 } else { -1.0 };
        let wait_d = lane_d + toward * (dims_v[1] / 2.0 + gap + dims_p[0] / 2.0);
        let wait_point = r.line.point_offset(c.at_m, wait_d);
        let Some(wait_s) = ped_path.project(wait_point, 5.0).map(|p| p.s) else {
            return;
        };
        let speed = 1.4;
        let profile = SpeedProfile::Wait {
            speed_mps: speed,
            wait_at_m: wait_s,
            wait_s: 3.0,
        };
        let probe = compile_profile(
            &profile,
            0.0,
            0.0,
            ped_path.length(),
            None,
            self.duration + 5.0,
        );
        // Time at which the pedestrian comes to rest at the kerb-side waiting point.
        let rest = probe.segs.get(2).map(|g| g.t).unwrap_or(0.0);
        let ped_t0 = when - 1.2 - rest;
        if let Some(car) = self.make(
            class,
            &veh_route,
            &SpeedProfile::Constant { speed_mps: v },
            veh_t0,
            0.0,
            Origin::NearMiss,
        ) {
            self.try_add(car, true);
        }
        if let Some(ped) = self.make(
            RoadUserClass::Pedestrian,
            &ped_route,
            &profile,
            ped_t0,
            0.0,
            Origin::NearMiss,
        ) {
            self.try_add(ped, true);
        }
    }

    fn add_occlusion(&mut self, when: f64) {
        // Needs a road with lanes both ways; the lane nearest to the camera gets the big vehicle.
        let cam = self.camera_ground();
        let pan = self.scene.camera.pan_deg.to_radians();
        let Some((road, r)) = self
            .world
            .roads
            .iter()
            .enumerate()
            .find(|(_, r)| r.cfg.lanes_forward > 0 && r.cfg.lanes_backward > 0)
        else {
            return;
        };
        // Meeting point: where the camera's view direction crosses the road (or 25 m ahead).
        let ahead = [cam[0] + 25.0 * pan.cos(), cam[1] - 25.0 * pan.sin()];
        let Some(meet) = r.line.project(ahead, 200.0) else {
            return;
        };
        let cam_proj = r.line.project(cam, 500.0);
        let cam_high_d = cam_proj.map(|p| p.d > 0.0).unwrap_or(true);
        let forward_is_high_d = r.side > 0.0;
        let near_forward = cam_high_d == forward_is_high_d;
        let (n_near, n_far) = if near_forward {
            (r.cfg.lanes_forward, r.cfg.lanes_backward)
        } else {
            (r.cfg.lanes_backward, r.cfg.lanes_forward)
        };
        let near_route = Route::Lane {
            road,
            forward: near_forward,
            lane: n_near - 1,
        };
        let far_route = Route::Lane {
            road,
            forward: !near_forward,
            lane: n_far - 1,
        };
        let meet_point = r.line.point(meet.s);
        let big = if self.rng.random_bool(0.5) {
            RoadUserClass::Bus
        } else {
            RoadUserClass::SingleUnitTruck
        };
        let (v_big, v_car) = (
            self.scene.traffic.speed_limit_mps * 0.75,
            self.scene.traffic.speed_limit_mps * 0.85,
        );
        for (route, class, v) in [
            (near_route, big, v_big),
            (far_route, RoadUserClass::Car, v_car),
        ] {
            let Some((path, _)) = route_path(self.world, self.scene, &route) else {
                continue;
            };
            let Some(sx) = path.project(meet_point, 30.0).map(|p| p.s) else {
                continue;
            };
            let t0 = when - sx / v;
            if let Some(a) = self.make(
                class,
                &route,
                &SpeedProfile::Constant { speed_mps: v },
                t0,
                0.0,
                Origin::Occlusion,
            ) {
                self.try_add(a, false);
            }
        }
    }
}

fn exp_sample(rng: &mut ChaCha8Rng, rate: f64) -> f64 {
    let u: f64 = rng.random_range(1e-12..1.0);
    -u.ln() / rate
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerate_profile_is_exact() {
        let p = SpeedProfile::Accelerate {
            from_mps: 5.0,
            to_mps: 15.0,
            accel_mps2: 2.0,
            after_s: 1.0,
        };
        let m = compile_profile(&p, 10.0, 3.0, 1000.0, None, 100.0);
        assert!(m.at(9.9).is_none());
        let (s, v, _) = m.at(10.5).unwrap();
        assert!((s - 5.5).abs() < 1e-12 && (v - 5.0).abs() < 1e-12);
        // t = 13: 1 s at 5 m/s, then 2 s at 2 m/s²: s = 3 + 5 + 5·2 + 4 = 22, v = 9.
        let (s, v, a) = m.at(13.0).unwrap();
        assert!((s - 22.0).abs() < 1e-12 && (v - 9.0).abs() < 1e-12 && (a - 2.0).abs() < 1e-12);
        // After reaching 15 m/s at t = 16 (s = 3 + 5 + 50 = 58) it cruises.
        let (s, v, _) = m.at(17.0).unwrap();
        assert!((s - 73.0).abs() < 1e-9 && (v - 15.0).abs() < 1e-12);
        assert!((m.time_at_s(58.0).unwrap() - 16.0).abs() < 1e-9);
    }

    #[test]
    fn park_profile_stops_at_the_end() {
        let p = SpeedProfile::Park {
            approach_mps: 8.0,
            decel_mps2: 2.0,
        };
        let m = compile_profile(&p, 0.0, 0.0, 100.0, None, 100.0);
        let (s, v, _) = m.at(50.0).unwrap();
        assert!((s - 100.0).abs() < 1e-9 && v == 0.0);
        // Brakes over 16 m, i.e. from s = 84 at t = 10.5 for 4 s.
        let (s, v, _) = m.at(12.5).unwrap();
        assert!((s - (84.0 + 8.0 * 2.0 - 4.0)).abs() < 1e-9 && (v - 4.0).abs() < 1e-12);
    }

    #[test]
    fn turn_and_park_routes_have_the_right_geometry() {
        use crate::geometry::heading_deg;
        let scene = SceneConfig::intersection();
        let world = World::new(&scene, 1);
        // Eastbound on road 0 (heading 0°), turning into northbound road 1 (heading 90°).
        let route = Route::Turn {
            from_road: 0,
            from_forward: true,
            from_lane: 0,
            to_road: 1,
            to_forward: false,
            to_lane: 0,
        };
        let (path, span) = route_path(&world, &scene, &route).unwrap();
        let (a, b) = span.unwrap();
        assert!(b > a);
        assert!(heading_deg(path.tangent(1.0)).abs() < 1e-6);
        assert!((heading_deg(path.tangent(path.length() - 1.0)) - 90.0).abs() < 1e-6);
        // Northbound lane of the vertical road lies right of travel: x = 50 + 1.75.
        let end = path.point(path.length() - 1.0);
        assert!((end[0] - 51.75).abs() < 1e-6, "{end:?}");

        let urban = SceneConfig::urban_straight();
        let world = World::new(&urban, 1);
        let (path, _) = route_path(
            &world,
            &urban,
            &Route::ParkIn {
                road: 0,
                forward: true,
                at_m: 130.0,
            },
        )
        .unwrap();
        let end = path.point(path.length());
        // Bay middle: x = −80 + 130, y = 40 + 3.5 + 2.2 / 2.
        assert!(
            (end[0] - 50.0).abs() < 1e-6 && (end[1] - 44.6).abs() < 1e-6,
            "{end:?}"
        );
        assert!(heading_deg(path.tangent(path.length() - 0.1)).abs() < 1e-6);

        let mut lht = SceneConfig::urban_straight();
        lht.left_hand_traffic = true;
        let world = World::new(&lht, 1);
        let (path, _) = route_path(
            &world,
            &lht,
            &Route::Lane {
                road: 0,
                forward: true,
                lane: 0,
            },
        )
        .unwrap();
        // Driving on the left: eastbound traffic keeps to the north (smaller y).
        assert!((path.point(10.0)[1] - 38.25).abs() < 1e-9);
    }

    #[test]
    fn stop_and_go_stops_and_resumes() {
        let p = SpeedProfile::StopAndGo {
            cruise_mps: 6.0,
            accel_mps2: 2.0,
            decel_mps2: 3.0,
            go_s: 4.0,
            stop_s: 2.0,
        };
        let m = compile_profile(&p, 0.0, 0.0, 1000.0, None, 60.0);
        // go 4 s, brake 2 s, stand 2 s, accelerate 3 s.
        assert_eq!(m.at(7.0).unwrap().1, 0.0);
        assert!((m.at(9.5).unwrap().1 - 3.0).abs() < 1e-12);
        assert!((m.at(12.0).unwrap().1 - 6.0).abs() < 1e-12);
    }
}
