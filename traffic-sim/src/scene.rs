//! The scene description: road geometry in metres, markings, crossings, scenery, lighting, the
//! camera and the traffic, all serde with defaults, plus four presets.

use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::camera::CameraConfig;
use crate::traffic::TrafficConfig;

/// A whole synthetic scene: everything [`Simulation::new`](crate::Simulation::new) needs besides
/// the seed.
///
/// Coordinates are satellite metres: x to the right (east), y down (south) on the satellite
/// image, origin at its top-left corner; a satellite pixel is `metres / metres_per_pixel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// A short name, e.g. `"urban_straight"`.
    pub name: String,
    /// Width and height of the area covered by the satellite image, metres.
    pub extent_m: [f64; 2],
    /// ι: metres per satellite pixel.
    pub metres_per_pixel: f64,
    /// Camera frame rate, frames per second.
    pub fps: f64,
    /// Length of the simulated clip, seconds.
    pub duration_s: f64,
    /// Drive on the left (UK) instead of the right.
    pub left_hand_traffic: bool,
    /// Roads (their centrelines may run past the extent).
    pub roads: Vec<RoadConfig>,
    /// Pedestrian crossings on the roads.
    pub crossings: Vec<CrossingConfig>,
    /// Procedural buildings, trees and clutter.
    pub scenery: SceneryConfig,
    /// The fixed traffic camera.
    pub camera: CameraConfig,
    /// Sun and colour of the satellite image and of the camera.
    pub lighting: LightingConfig,
    /// Road users.
    pub traffic: TrafficConfig,
    /// Rendering options.
    pub render: RenderConfig,
}

/// How a road's centre line is marked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreLine {
    /// No centre line (e.g. one-way carriageways).
    None,
    /// A dashed line.
    Dashed,
    /// A solid line.
    Solid,
    /// Two solid lines.
    Double,
}

/// One road: a centreline polyline with lanes on either side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoadConfig {
    /// Centreline vertices in satellite metres; "forward" lanes run from the first vertex to the
    /// last. Vertices about a metre apart (or fewer on straights) are plenty.
    pub centreline_m: Vec<[f64; 2]>,
    /// Lanes in the direction of the polyline.
    pub lanes_forward: u32,
    /// Lanes against it.
    pub lanes_backward: u32,
    /// Width of one lane, metres.
    pub lane_width_m: f64,
    /// Parking lane (urban) or hard shoulder (motorway) outside the outer lane on both sides,
    /// metres; 0 for none.
    pub parking_width_m: f64,
    /// Kerb stone width, metres (0: no kerb, e.g. a motorway verge).
    pub kerb_width_m: f64,
    /// Pavement (sidewalk) width beyond the kerb, metres; 0 for a grass verge.
    pub pavement_width_m: f64,
    /// Centre-line marking.
    pub centre_line: CentreLine,
    /// Length of a lane-line dash, metres.
    pub dash_m: f64,
    /// Gap between dashes, metres.
    pub gap_m: f64,
    /// Solid edge lines along the outer lanes.
    pub edge_lines: bool,
}

impl Default for RoadConfig {
    fn default() -> Self {
        Self {
            centreline_m: vec![[0.0, 40.0], [120.0, 40.0]],
            lanes_forward: 1,
            lanes_backward: 1,
            lane_width_m: 3.5,
            parking_width_m: 0.0,
            kerb_width_m: 0.3,
            pavement_width_m: 3.0,
            centre_line: CentreLine::Dashed,
            dash_m: 3.0,
            gap_m: 6.0,
            edge_lines: false,
        }
    }
}

impl RoadConfig {
    /// Width of the carriageway on the forward lanes' side of the centreline, metres.
    pub fn half_width_forward_m(&self) -> f64 {
        f64::from(self.lanes_forward) * self.lane_width_m + self.parking_width_m
    }

    /// Width of the carriageway on the backward lanes' side of the centreline, metres.
    pub fn half_width_backward_m(&self) -> f64 {
        f64::from(self.lanes_backward) * self.lane_width_m + self.parking_width_m
    }
}

/// A zebra crossing across a road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CrossingConfig {
    /// Index into [`SceneConfig::roads`].
    pub road: usize,
    /// Arc length along the road's centreline of the crossing's middle, metres.
    pub at_m: f64,
    /// Width of the crossing along the road, metres.
    pub width_m: f64,
}

impl Default for CrossingConfig {
    fn default() -> Self {
        Self {
            road: 0,
            at_m: 70.0,
            width_m: 4.0,
        }
    }
}

/// How much procedural scenery to place off the roads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneryConfig {
    /// Number of buildings to try to place.
    pub buildings: u32,
    /// Number of trees to try to place.
    pub trees: u32,
    /// Number of bushes to try to place (small, hard-edged crowns: features at 1–2 m scale).
    pub bushes: u32,
    /// Repaired patches, manholes and stains on the asphalt, per 100 m² of road.
    pub road_clutter_per_100m2: f64,
}

impl Default for SceneryConfig {
    fn default() -> Self {
        Self {
            buildings: 14,
            trees: 24,
            bushes: 120,
            road_clutter_per_100m2: 2.0,
        }
    }
}

/// Sun and colour settings; the camera deliberately sees the scene under a different light than
/// the satellite did (feature matching must cope, SPEC §traffic-sim).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightingConfig {
    /// Sun azimuth for the satellite image, degrees in the heading convention.
    pub satellite_sun_azimuth_deg: f64,
    /// Sun elevation for the satellite image, degrees (sets shadow lengths).
    pub satellite_sun_elevation_deg: f64,
    /// Sun azimuth for the camera (shading of road users and their shadows), degrees.
    pub camera_sun_azimuth_deg: f64,
    /// Sun elevation for the camera, degrees.
    pub camera_sun_elevation_deg: f64,
    /// Overall brightness factor of the camera relative to the satellite.
    pub camera_gain: f64,
    /// Gamma applied to the camera's ground colours (>1 darkens mid-tones).
    pub camera_gamma: f64,
    /// Per-channel (RGB) white-balance factors of the camera.
    pub camera_tint: [f64; 3],
    /// Distance over which haze halves the contrast in the camera, metres (0: none).
    pub haze_half_distance_m: f64,
}

impl Default for LightingConfig {
    fn default() -> Self {
        Self {
            satellite_sun_azimuth_deg: 135.0,
            satellite_sun_elevation_deg: 50.0,
            camera_sun_azimuth_deg: -60.0,
            camera_sun_elevation_deg: 35.0,
            camera_gain: 0.92,
            camera_gamma: 1.15,
            camera_tint: [1.06, 1.0, 0.9],
            haze_half_distance_m: 400.0,
        }
    }
}

/// Rendering options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Standard deviation of per-frame sensor noise, grey levels (0: none).
    pub noise_sigma: f64,
    /// Draw the road users' cast shadows on the ground in the camera view.
    pub shadows: bool,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            noise_sigma: 3.0,
            shadows: true,
        }
    }
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self::urban_straight()
    }
}

impl SceneConfig {
    /// A straight two-lane urban street with parking lanes, pavements and a zebra crossing, seen
    /// from a pole beside it. ι = 0.1 m/px, 30 fps, 90 s.
    pub fn urban_straight() -> Self {
        use crate::camera::CameraConfig;
        Self {
            name: "urban_straight".into(),
            extent_m: [120.0, 80.0],
            metres_per_pixel: 0.1,
            fps: 30.0,
            duration_s: 90.0,
            left_hand_traffic: false,
            roads: vec![RoadConfig {
                centreline_m: vec![[-80.0, 40.0], [220.0, 40.0]],
                parking_width_m: 2.2,
                ..RoadConfig::default()
            }],
            crossings: vec![CrossingConfig {
                road: 0,
                at_m: 150.0,
                width_m: 4.0,
            }],
            scenery: SceneryConfig::default(),
            camera: CameraConfig {
                position_m: [28.0, 50.5],
                height_m: 8.0,
                pan_deg: 22.0,
                tilt_deg: 24.0,
                ..CameraConfig::default()
            },
            lighting: LightingConfig::default(),
            traffic: TrafficConfig::default(),
            render: RenderConfig::default(),
        }
    }

    /// A four-way junction of two two-lane roads with zebra crossings on two arms.
    pub fn intersection() -> Self {
        use crate::camera::CameraConfig;
        let traffic = TrafficConfig {
            turn_fraction: 0.35,
            parked_vehicles: 1,
            parking_vehicles: 0,
            ..TrafficConfig::default()
        };
        Self {
            name: "intersection".into(),
            extent_m: [100.0, 100.0],
            metres_per_pixel: 0.1,
            fps: 30.0,
            duration_s: 90.0,
            left_hand_traffic: false,
            roads: vec![
                RoadConfig {
                    centreline_m: vec![[-100.0, 50.0], [200.0, 50.0]],
                    ..RoadConfig::default()
                },
                RoadConfig {
                    centreline_m: vec![[50.0, -100.0], [50.0, 200.0]],
                    ..RoadConfig::default()
                },
            ],
            crossings: vec![
                CrossingConfig {
                    road: 0,
                    at_m: 164.0,
                    width_m: 4.0,
                },
                CrossingConfig {
                    road: 1,
                    at_m: 164.0,
                    width_m: 4.0,
                },
            ],
            scenery: SceneryConfig {
                buildings: 12,
                trees: 16,
                ..SceneryConfig::default()
            },
            camera: CameraConfig {
                position_m: [34.0, 68.0],
                height_m: 10.0,
                pan_deg: 40.0,
                tilt_deg: 30.0,
                ..CameraConfig::default()
            },
            lighting: LightingConfig::default(),
            traffic,
            render: RenderConfig::default(),
        }
    }

    /// A two-lane road bending through a 90° curve of 45 m radius (no crossing).
    pub fn curved() -> Self {
        use crate::camera::CameraConfig;
        use crate::geometry::arc;
        // Straight in from the left, quarter circle, straight out to the top.
        let centre = [40.0, 15.0];
        let radius = 45.0;
        let mut pts = vec![[-100.0, 60.0]];
        // Millimetre vertices keep the JSON form short and exact.
        pts.extend(
            arc(centre, radius, std::f64::consts::FRAC_PI_2, 0.0, 60)
                .into_iter()
                .map(|p| {
                    [
                        (p[0] * 1000.0).round() / 1000.0,
                        (p[1] * 1000.0).round() / 1000.0,
                    ]
                }),
        );
        pts.push([85.0, -150.0]);
        let traffic = TrafficConfig {
            parking_vehicles: 0,
            parked_vehicles: 0,
            ..TrafficConfig::default()
        };
        Self {
            name: "curved".into(),
            extent_m: [110.0, 90.0],
            metres_per_pixel: 0.1,
            fps: 30.0,
            duration_s: 90.0,
            left_hand_traffic: false,
            roads: vec![RoadConfig {
                centreline_m: pts,
                ..RoadConfig::default()
            }],
            crossings: vec![],
            scenery: SceneryConfig::default(),
            camera: CameraConfig {
                position_m: [18.0, 76.0],
                height_m: 9.0,
                pan_deg: 30.0,
                tilt_deg: 22.0,
                k1: 0.12,
                k2: 0.02,
                ..CameraConfig::default()
            },
            lighting: LightingConfig::default(),
            traffic,
            render: RenderConfig::default(),
        }
    }

    /// A motorway: two three-lane carriageways with hard shoulders and a grass central
    /// reservation, from a high pole; 70 mph limit, no pedestrians.
    pub fn motorway() -> Self {
        use crate::camera::CameraConfig;
        let road = |y: f64, reverse: bool| {
            let (a, b) = ([-150.0, y], [350.0, y]);
            RoadConfig {
                centreline_m: if reverse { vec![b, a] } else { vec![a, b] },
                lanes_forward: 3,
                lanes_backward: 0,
                lane_width_m: 3.65,
                parking_width_m: 0.0,
                kerb_width_m: 0.0,
                pavement_width_m: 0.0,
                centre_line: CentreLine::None,
                dash_m: 2.0,
                gap_m: 7.0,
                edge_lines: true,
            }
        };
        // Each carriageway's centreline is its inner edge; lanes lie to its right.
        let traffic = TrafficConfig {
            speed_limit_mps: 31.29, // 70 mph
            pedestrians_per_minute: 0.0,
            near_misses: 0,
            parking_vehicles: 0,
            parked_vehicles: 0,
            vehicles_per_minute_per_lane: 10.0,
            ..TrafficConfig::default()
        };
        Self {
            name: "motorway".into(),
            extent_m: [200.0, 90.0],
            metres_per_pixel: 0.15,
            fps: 25.0,
            duration_s: 60.0,
            left_hand_traffic: false,
            roads: vec![road(47.0, false), road(43.0, true)],
            crossings: vec![],
            scenery: SceneryConfig {
                buildings: 4,
                trees: 30,
                bushes: 160,
                road_clutter_per_100m2: 0.6,
            },
            camera: CameraConfig {
                position_m: [20.0, 63.0],
                height_m: 14.0,
                pan_deg: 12.0,
                tilt_deg: 16.0,
                ..CameraConfig::default()
            },
            lighting: LightingConfig::default(),
            traffic,
            render: RenderConfig::default(),
        }
    }

    /// All presets by name: `urban_straight`, `intersection`, `curved`, `motorway`.
    pub fn preset(name: &str) -> Result<Self, SimError> {
        match name {
            "urban_straight" | "urban" | "straight" => Ok(Self::urban_straight()),
            "intersection" => Ok(Self::intersection()),
            "curved" => Ok(Self::curved()),
            "motorway" => Ok(Self::motorway()),
            other => Err(SimError::InvalidConfig(format!(
                "unknown scene preset {other:?}; choose urban_straight, intersection, curved or motorway"
            ))),
        }
    }

    /// Parses a scene from JSON (missing fields take their defaults).
    pub fn from_json_str(json: &str) -> Result<Self, SimError> {
        let c: Self = serde_json::from_str(json)
            .map_err(|e| SimError::InvalidConfig(format!("scene JSON does not parse: {e}")))?;
        c.validate()?;
        Ok(c)
    }

    /// The scene as pretty JSON.
    pub fn to_json_string(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks sizes, rates and indices; the error names the field and what to do.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::InvalidConfig(m));
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(self.extent_m[0]) && pos(self.extent_m[1])) {
            return bad(format!(
                "extent_m must be two positive sizes in metres, got {:?}",
                self.extent_m
            ));
        }
        if !(pos(self.metres_per_pixel) && self.metres_per_pixel <= 5.0) {
            return bad(format!(
                "metres_per_pixel must be in (0, 5], got {}",
                self.metres_per_pixel
            ));
        }
        let px =
            (self.extent_m[0] / self.metres_per_pixel) * (self.extent_m[1] / self.metres_per_pixel);
        if px > 64.0e6 {
            return bad(format!(
                "satellite image would have {px:.0} pixels (extent {:?} m at {} m/px); use a coarser metres_per_pixel or a smaller extent",
                self.extent_m, self.metres_per_pixel
            ));
        }
        if !(pos(self.fps) && self.fps <= 1000.0) {
            return bad(format!("fps must be in (0, 1000], got {}", self.fps));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 3600.0) {
            return bad(format!(
                "duration_s must be in (0, 3600], got {}",
                self.duration_s
            ));
        }
        for (i, r) in self.roads.iter().enumerate() {
            if r.centreline_m.len() < 2 || r.centreline_m.iter().flatten().any(|v| !v.is_finite()) {
                return bad(format!(
                    "roads[{i}].centreline_m needs at least two finite points"
                ));
            }
            if r.lanes_forward + r.lanes_backward == 0 || r.lanes_forward + r.lanes_backward > 12 {
                return bad(format!("roads[{i}] needs 1..=12 lanes in total"));
            }
            if !(pos(r.lane_width_m) && r.lane_width_m < 10.0) {
                return bad(format!(
                    "roads[{i}].lane_width_m must be in (0, 10), got {}",
                    r.lane_width_m
                ));
            }
            for (name, v) in [
                ("parking_width_m", r.parking_width_m),
                ("kerb_width_m", r.kerb_width_m),
                ("pavement_width_m", r.pavement_width_m),
            ] {
                if !(v.is_finite() && (0.0..20.0).contains(&v)) {
                    return bad(format!("roads[{i}].{name} must be in [0, 20), got {v}"));
                }
            }
            if !(pos(r.dash_m) && pos(r.gap_m)) {
                return bad(format!("roads[{i}].dash_m and gap_m must be positive"));
            }
        }
        for (i, c) in self.crossings.iter().enumerate() {
            if c.road >= self.roads.len() {
                return bad(format!(
                    "crossings[{i}].road = {} but there are {} roads",
                    c.road,
                    self.roads.len()
                ));
            }
            if !(pos(c.width_m) && c.at_m.is_finite()) {
                return bad(format!(
                    "crossings[{i}] needs a finite at_m and a positive width_m"
                ));
            }
        }
        self.camera.validate()?;
        self.traffic.validate(self)?;
        let l = &self.lighting;
        if !(l.camera_gain.is_finite() && l.camera_gain > 0.0 && pos(l.camera_gamma))
            || l.camera_tint.iter().any(|v| !v.is_finite() || *v < 0.0)
        {
            return bad(
                "lighting: camera_gain, camera_gamma must be positive and camera_tint non-negative"
                    .into(),
            );
        }
        if !(self.render.noise_sigma.is_finite() && (0.0..=64.0).contains(&self.render.noise_sigma))
        {
            return bad(format!(
                "render.noise_sigma must be in [0, 64], got {}",
                self.render.noise_sigma
            ));
        }
        Ok(())
    }

    /// Number of frames in the clip.
    pub fn frame_count(&self) -> u64 {
        (self.duration_s * self.fps).floor() as u64
    }
}
