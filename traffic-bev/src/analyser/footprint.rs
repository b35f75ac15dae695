//! The 3D reading of a track's boxes: once its heading is known, the motion filter runs on
//! the footprint centres of cuboid fits instead of bottom-centre points, after replaying the
//! boxes seen so far through the fit.

use std::collections::VecDeque;

use traffic_calib::{CameraModel, Point2};
use traffic_detect::{BBox, RoadUserClass};

use super::TrackMemory;
use super::builder::Settings;
use super::kinematics::heading_prior;
use crate::box_fit::{BoxFitRequest, fit_box_cheap};
use crate::cuboid::CuboidBuilder;
use crate::heading::AngleBounceFilter;
use crate::motion::MotionFilter;

/// A track's cuboid-fit memory.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct Footprint {
    /// The filter runs on footprint centres from cuboid fits (not on bottom-centre points).
    pub(super) centre_mode: bool,
    /// While on bottom-centre points: this track's boxes so far (`None` = no usable box that
    /// frame), replayed through the cuboid fit once the heading is known.
    pub(super) history: VecDeque<Option<BoxObservation>>,
    /// Heading of the latest cuboid fit, degrees.
    pub(super) fit_heading_deg: Option<f64>,
    /// This frame's cuboid fit was over-determined and not cut by the image border.
    pub(super) checked: bool,
    /// Observations to wait before the next try at switching to footprint centres.
    switch_cooldown: u32,
}

impl Footprint {
    /// A track on bottom-centre points whose history starts with its first box.
    pub(super) fn new(first: &BoxView<'_>) -> Self {
        Self {
            centre_mode: false,
            history: VecDeque::from([Some(BoxObservation::new(first))]),
            fit_heading_deg: None,
            checked: false,
            switch_cooldown: 0,
        }
    }
}

/// A box as the cuboid fit takes it.
#[derive(Debug, Clone, Copy)]
pub(super) struct BoxView<'a> {
    pub(super) bbox: BBox,
    pub(super) class: RoadUserClass,
    pub(super) edge_weights: [f64; 4],
    /// Boxes of nearer road users overlapping this one.
    pub(super) occluders: &'a [[f64; 4]],
    /// The image less its border margin, when the image size is known.
    pub(super) image_region: Option<[f64; 4]>,
}

/// A [`BoxView`] kept in a track's history for the replay.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct BoxObservation {
    bbox: BBox,
    class: RoadUserClass,
    edge_weights: [f64; 4],
    occluders: Vec<[f64; 4]>,
    image_region: Option<[f64; 4]>,
}

impl BoxObservation {
    fn new(v: &BoxView<'_>) -> Self {
        Self {
            bbox: v.bbox,
            class: v.class,
            edge_weights: v.edge_weights,
            occluders: v.occluders.to_vec(),
            image_region: v.image_region,
        }
    }

    fn view(&self) -> BoxView<'_> {
        BoxView {
            bbox: self.bbox,
            class: self.class,
            edge_weights: self.edge_weights,
            occluders: &self.occluders,
            image_region: self.image_region,
        }
    }
}

/// Frames of box history kept for the replay (at least the speed warm-up).
const MAX_HISTORY: usize = 40;
/// Box edges a cuboid fit must keep to count as an observation.
const MIN_FIT_EDGES: usize = 2;
/// Squared Mahalanobis distance above which a cuboid-fit centre is rejected (a miss).
const GATE_DISTANCE2: f64 = 25.0;
/// Consecutive misses after which the gate opens again (the track re-synchronises).
const GATE_MAX_MISSES: u32 = 5;
/// Observations between two tries at switching a track to footprint centres.
const SWITCH_RETRY_FRAMES: u32 = 10;
/// Updates on bottom-centre points before the heading may be trusted for cuboid fits.
const HEADING_UPDATES: u32 = 5;

/// A frame of a track on footprint centres: its box through the cuboid fit, gated against
/// the prediction, into the motion filter.
pub(super) fn absorb_centre(
    t: &mut TrackMemory,
    camera: &CameraModel,
    settings: &Settings,
    box_obs: &BoxView<'_>,
    observed: bool,
) {
    let at_rest = t.rest.is_at_rest();
    let (fp, k) = (&mut t.footprint, &mut t.kinematics);
    k.seen = true;
    k.class = box_obs.class;
    k.bbox = box_obs.bbox;
    let (heading, heading_sigma) = heading_prior(k, settings.min_heading_speed_mps);
    let fit = if observed {
        fit_centre(
            camera,
            &settings.cuboids,
            box_obs,
            (heading, heading_sigma),
            k.filter.predicted_position_m(),
            settings.pixel_sigma,
            settings.box_outlier_px,
        )
    } else {
        None
    };
    match fit {
        Some(CentreFit {
            centre_m: centre,
            covariance_m2: r,
            heading_deg: fitted_heading,
            checked,
        }) => {
            k.filter.predict();
            // Gate: a fit far outside the prediction (a wrong edge the fit could not tell) is a
            // miss, unless the track has been missing for a while: then the track moves to the
            // fit (re-synchronises) without taking the jump as motion.
            let plausible = k
                .filter
                .innovation_distance2(centre, r)
                .is_some_and(|d2| d2 <= GATE_DISTANCE2);
            let taken = if plausible {
                k.resynced_at = None;
                k.refused_fits = 0;
                k.filter.update_with_covariance(centre, r).is_ok()
            } else if k.filter.missed() < GATE_MAX_MISSES {
                k.refused_fits = k.refused_fits.saturating_add(1);
                false
            } else if let Some(velocity) = k.resynced_at.and_then(|before| {
                contradicting_velocity(&k.filter, before, centre, settings.motion.dt_s)
            }) {
                // Moved to its fits twice with no plausible step between, and they move
                // otherwise than the filter does: the motion is not this road user's (the
                // track went over to another one, e.g. from a car to the bus it passed, going
                // the other way). Measure it again from here, starting from the fits' motion,
                // unreported until it is measured.
                match MotionFilter::with_covariance(&settings.motion, centre, r) {
                    Ok(mut fresh) => {
                        fresh.set_velocity(velocity);
                        k.filter = fresh;
                        k.speed_measured = false;
                        k.resynced_at = None;
                        true
                    }
                    Err(_) => false,
                }
            } else {
                let moved = k.filter.resync_position(centre, r).is_ok();
                if moved && k.refused_fits >= DOUBTED_AFTER_REFUSED_FITS {
                    // The gate refused the fits it saw, not frames it missed: the filter's
                    // motion is what went wrong (a van in a 90° turn at the junction kept its
                    // velocity through every re-synchronisation and was reported 10–15 km/h
                    // slow for two seconds). Let the next fits measure the velocity again.
                    k.filter.widen_velocity(DOUBTED_VELOCITY_SIGMA_MPS);
                }
                k.resynced_at = moved.then_some(centre);
                moved
            };
            if taken {
                k.observed = true;
                fp.fit_heading_deg = Some(fitted_heading);
                fp.checked = checked;
            } else {
                // As `predict_missed`, the prediction already made.
                k.filter.count_miss();
            }
        }
        None => {
            k.refused_fits = 0;
            k.miss(at_rest);
        }
    }
}

/// Fits refused by the gate in a row after which a re-synchronisation doubts the velocity too.
const DOUBTED_AFTER_REFUSED_FITS: u32 = GATE_MAX_MISSES - 1;
/// The least one-sigma velocity uncertainty per axis after such a re-synchronisation, m/s: the
/// speed goes unreported until the fits have measured it again within the bar. (Widening after
/// every re-synchronisation also widened it after a car was hidden through a curve, whose first
/// fits then came with a stale heading, and its speed overshot 8 km/h.)
const DOUBTED_VELOCITY_SIGMA_MPS: f64 = 2.0;

/// The gap between the velocity two re-synchronisations imply and the filter's, m/s, beyond
/// which the filter's motion is taken for another road user's: 54 km/h, well above what box
/// fits a few frames apart scatter by (pedestrians' and turning buses' jumped up to 12 m/s on the
/// traffic-sim presets, and restarting those cost a lane at the junction), below what a track
/// shows that went over to a road user driving the other way (29 m/s on urban seed 41).
const CONTRADICTED_VELOCITY_MPS: f64 = 15.0;

/// The velocity the fits a track was moved to imply, `before` and now `now` (the filter's
/// misses in between), when it is more than [`CONTRADICTED_VELOCITY_MPS`] from the filter's.
fn contradicting_velocity(
    filter: &MotionFilter,
    before: [f64; 2],
    now: [f64; 2],
    dt_s: f64,
) -> Option<[f64; 2]> {
    let elapsed_s = f64::from(filter.missed().saturating_add(1)) * dt_s;
    let observed = [
        (now[0] - before[0]) / elapsed_s,
        (now[1] - before[1]) / elapsed_s,
    ];
    let v = filter.velocity_mps();
    ((observed[0] - v[0]).hypot(observed[1] - v[1]) > CONTRADICTED_VELOCITY_MPS).then_some(observed)
}

/// Once a track on bottom-centre points has a trustworthy heading, re-runs its motion filter
/// from the start of its box history on cuboid-fit footprint centres, and keeps it on them.
pub(super) fn switch_to_centres(t: &mut TrackMemory, camera: &CameraModel, settings: &Settings) {
    let (mapper, cuboids, motion) = (&settings.mapper, &settings.cuboids, &settings.motion);
    let (sigma_px, outlier_px) = (settings.pixel_sigma, settings.box_outlier_px);
    let min_heading_speed_mps = settings.min_heading_speed_mps;
    let (fp, k) = (&mut t.footprint, &mut t.kinematics);
    if fp.centre_mode || k.filter.updates() < HEADING_UPDATES {
        return;
    }
    if fp.switch_cooldown > 0 {
        fp.switch_cooldown -= 1;
        return;
    }
    let speed = k.filter.speed();
    if speed.mps < min_heading_speed_mps.max(1e-6) || speed.sigma_mps > 0.25 * speed.mps {
        return;
    }
    let (heading, heading_sigma) = heading_prior(k, min_heading_speed_mps);
    let mut filter: Option<MotionFilter> = None;
    // The boxes before the first one a fit could use (hidden or cut) are dropped if this try
    // fails: they would be tried in vain again.
    let mut unusable = fp.history.len();
    for (i, entry) in fp.history.iter().enumerate() {
        match filter.as_mut() {
            None => {
                let Some(obs) = entry else { continue };
                let obs = &obs.view();
                let g = obs.bbox.ground_point();
                let Ok(start) = mapper.camera_to_metres(Point2::new(g[0], g[1])) else {
                    continue;
                };
                if let Some(CentreFit {
                    centre_m: centre,
                    covariance_m2: r,
                    ..
                }) = fit_centre(
                    camera,
                    cuboids,
                    obs,
                    (heading, heading_sigma),
                    [start.x, start.y],
                    sigma_px,
                    outlier_px,
                ) {
                    filter = MotionFilter::with_covariance(motion, centre, r).ok();
                    if filter.is_some() {
                        unusable = i;
                    }
                }
            }
            Some(f) => {
                let fit = entry.as_ref().and_then(|obs| {
                    fit_centre(
                        camera,
                        cuboids,
                        &obs.view(),
                        (heading, heading_sigma),
                        f.predicted_position_m(),
                        sigma_px,
                        outlier_px,
                    )
                });
                match fit {
                    Some(CentreFit {
                        centre_m: centre,
                        covariance_m2: r,
                        ..
                    }) => {
                        f.predict();
                        if f.update_with_covariance(centre, r).is_err() {
                            f.predict_missed();
                        }
                    }
                    None => {
                        f.predict_missed();
                    }
                }
            }
        }
    }
    // The replayed filter must have absorbed enough boxes and be nearly as current as the
    // bottom-centre one; otherwise try again a little later (boxes hidden in dense traffic).
    match filter.filter(|f| {
        f.updates() >= HEADING_UPDATES && f.missed() <= k.filter.missed().saturating_add(2)
    }) {
        Some(f) => {
            k.filter = f;
            fp.centre_mode = true;
            // The reference point is now the footprint centre: measure motion from here on.
            t.rest.forget_reference_points();
            fp.history.clear();
            k.centre_offset_m = None;
            k.abf = AngleBounceFilter::with_heading(heading);
        }
        None => {
            fp.switch_cooldown = SWITCH_RETRY_FRAMES;
            fp.history.drain(..unusable);
        }
    }
}

/// Appends a frame to a track's box history, dropping the oldest beyond [`MAX_HISTORY`] (whose
/// occluder buffer the new entry reuses).
pub(super) fn push_history(
    history: &mut VecDeque<Option<BoxObservation>>,
    entry: Option<&BoxView<'_>>,
) {
    let oldest = if history.len() >= MAX_HISTORY {
        history.pop_front().flatten()
    } else {
        None
    };
    history.push_back(entry.map(|v| match oldest {
        Some(mut o) => {
            o.occluders.clear();
            o.occluders.extend_from_slice(v.occluders);
            BoxObservation {
                bbox: v.bbox,
                class: v.class,
                edge_weights: v.edge_weights,
                occluders: o.occluders,
                image_region: v.image_region,
            }
        }
        None => BoxObservation::new(v),
    }));
    while history.len() > MAX_HISTORY {
        history.pop_front();
    }
}

/// The footprint centre of a box through the cuboid fit, with its covariance (m²) and the
/// fitted heading (degrees), and whether the fit was over-determined and uncut.
pub(super) fn fit_centre(
    camera: &CameraModel,
    cuboids: &CuboidBuilder,
    obs: &BoxView<'_>,
    (heading_deg, heading_sigma_deg): (f64, f64),
    initial_centre_m: [f64; 2],
    sigma_px: f64,
    outlier_px: f64,
) -> Option<CentreFit> {
    let size = cuboids.size_priors().get(obs.class);
    let b = obs.bbox;
    let fit = fit_box_cheap(
        camera,
        &BoxFitRequest {
            bbox: [b.x1, b.y1, b.x2, b.y2],
            size_m: [size.length_m, size.width_m, size.height_m],
            heading_deg,
            heading_sigma_deg,
            initial_centre_m,
            edge_weights: obs.edge_weights,
            occluders: obs.occluders,
            image_region: obs.image_region,
            sigma_px,
            outlier_px,
        },
    )
    .ok()?;
    let edges = fit.edges_used.iter().filter(|&&u| u).count();
    if edges < MIN_FIT_EDGES {
        return None;
    }
    let mut r = fit.covariance_m2;
    // A small floor keeps a near-degenerate fit from pinning the filter.
    r[0][0] += 1e-4;
    r[1][1] += 1e-4;
    // Two edges fix two unknowns with nothing left to check them by; with three or more, and
    // none on the image border, the centre is trusted as a road seed too.
    let checked = edges >= 3 && obs.edge_weights.iter().all(|&w| w > 0.0);
    Some(CentreFit {
        centre_m: fit.centre_m,
        covariance_m2: r,
        heading_deg: fit.heading_deg,
        checked,
    })
}

/// A cuboid-fit observation for the motion filter.
pub(super) struct CentreFit {
    pub(super) centre_m: [f64; 2],
    pub(super) covariance_m2: [[f64; 2]; 2],
    pub(super) heading_deg: f64,
    /// Over-determined (three or more edges) and not cut by the image border.
    pub(super) checked: bool,
}

#[cfg(test)]
mod tests {
    use crate::analyser::test_support::cuboid_bbox;
    use crate::analyser::{BevAnalyser, RoadUserState, TrackObservation};
    use crate::box_fit::BevCamera;
    use traffic_calib::CameraModel;
    use traffic_detect::RoadUserClass;

    #[test]
    fn with_a_camera_the_footprint_centre_is_tracked_not_the_bottom_centre() {
        let mapper = crate::box_fit::tests::camera_mapper();
        let cam = CameraModel::from_mapper(&mapper).unwrap();
        let build = |camera: bool| {
            let b = BevAnalyser::builder(mapper.clone())
                .fps(25.0)
                .image_size(1280, 720);
            let b = if camera { b } else { b.camera_model(None) };
            b.build().unwrap()
        };
        let (mut with, mut without) = (build(true), build(false));
        assert!(with.camera().is_some() && without.camera().is_none());
        // A bus driving north-east (heading 30°) at 12 m/s, 20 m to 40 m in front of the camera.
        let heading = 30f64;
        let dir = crate::heading_direction(heading);
        let centre = |k: u64| {
            let d = 12.0 * k as f64 / 25.0;
            [40.0 + d * dir[0], 66.0 + d * dir[1]]
        };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for k in 0..50u64 {
            let bbox = cuboid_bbox(&cam, RoadUserClass::Bus, centre(k), heading);
            let obs = [TrackObservation::new(7, RoadUserClass::Bus, bbox)];
            a = with.update(&obs);
            b = without.update(&obs);
        }
        let truth = centre(49);
        let err =
            |s: &RoadUserState| (s.position_m[0] - truth[0]).hypot(s.position_m[1] - truth[1]);
        assert!(
            err(&a[0]) < 0.05,
            "with camera: {:?} vs {truth:?}",
            a[0].position_m
        );
        let speed = a[0].speed.unwrap();
        assert!((speed.mps - 12.0).abs() < 0.1, "{speed:?}");
        assert!((a[0].heading_deg.unwrap() - heading).abs() < 0.5);
        // The cuboid's roof is the projection of the top face, above the floor.
        let c = a[0].cuboid.unwrap();
        assert!(
            c.roof_image
                .iter()
                .zip(&c.floor_image)
                .all(|(r, f)| r[1] < f[1])
        );
        // The bottom-centre reading, even with its own footprint fit, lands further off (the
        // box's horizontal middle includes the roof and the sides).
        assert!(
            err(&b[0]) > 0.1 && err(&b[0]) > 3.0 * err(&a[0]),
            "{:?} vs {truth:?} (with the camera {:?})",
            b[0].position_m,
            a[0].position_m
        );
    }
}
