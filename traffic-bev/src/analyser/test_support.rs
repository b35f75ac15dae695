//! Test helpers shared by the analyser's parts: a top-view analyser and road users on it.

use traffic_calib::{CameraModel, Homography, RadialDistortion};
use traffic_detect::{BBox, RoadUserClass};

use super::{BevAnalyser, BevAnalyserBuilder, TrackObservation};
use crate::BevMapper;
use crate::road::RoadMask;
use crate::states::StateConfig;

pub(super) const IOTA: f64 = 0.05; // metres per pixel of the top view

/// A top-view camera: camera pixels = satellite pixels.
pub(super) fn analyser(states: StateConfig) -> BevAnalyserBuilder {
    let mapper = BevMapper::new(
        Homography::identity(),
        RadialDistortion::none(2000, 2000),
        IOTA,
    )
    .unwrap();
    BevAnalyser::builder(mapper).fps(10.0).states(states)
}

/// A box whose bottom centre is at BEV metres (x, y).
pub(super) fn car(id: u64, x_m: f64, y_m: f64) -> TrackObservation {
    let (x, y) = (x_m / IOTA, y_m / IOTA);
    TrackObservation::new(
        id,
        RoadUserClass::Car,
        BBox::new(x - 40.0, y - 20.0, x + 40.0, y),
    )
}

pub(super) fn pedestrian(id: u64, x_m: f64, y_m: f64) -> TrackObservation {
    let (x, y) = (x_m / IOTA, y_m / IOTA);
    TrackObservation::new(
        id,
        RoadUserClass::Pedestrian,
        BBox::new(x - 5.0, y - 30.0, x + 5.0, y),
    )
}

/// Road on rows 0..=1000 px (y ≤ 50 m) of a 2000×2000 satellite image.
pub(super) fn road_up_to_y_50m() -> RoadMask {
    RoadMask::from_vec(
        2000,
        2000,
        (0..2000 * 2000).map(|i| i / 2000 <= 1000).collect(),
    )
    .unwrap()
}

/// An analyser over [`road_up_to_y_50m`] where 3 s at rest make a vehicle parked.
pub(super) fn parked_after_3s() -> BevAnalyser {
    let cfg = StateConfig {
        parked_after_s: 3.0,
        ..StateConfig::default()
    };
    analyser(cfg).road(road_up_to_y_50m()).build().unwrap()
}

/// The observed box of a road user's cuboid (class size prior) seen by the pinhole camera.
pub(super) fn cuboid_bbox(
    cam: &CameraModel,
    class: RoadUserClass,
    centre: [f64; 2],
    heading: f64,
) -> BBox {
    let size = crate::SizePriors::default().get(class);
    let size = [size.length_m, size.width_m, size.height_m];
    let b = crate::box_fit::tests::cuboid_box(cam, centre, heading, size);
    BBox::new(b[0], b[1], b[2], b[3])
}
