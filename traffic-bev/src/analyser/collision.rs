//! Collision risk: a pedestrian close to a vehicle that is not parked (set 𝒟).

use super::rules::{Frame, StateRule, Verdict};
use super::{IdMap, TrackMemory};
use crate::states::{TrafficState, polygon_gap};

/// Frames a pedestrian may have been unseen and still start a collision risk on its predicted
/// position: a pedestrian closest to a vehicle is often the one it hides from the camera (at the
/// junction preset, most of the risks missed over 10 seeds were passed while the pedestrian was
/// behind the car, unseen for 10–12 frames), and a walker's position half a second on is known to
/// a few decimetres. Only a pedestrian whose speed is measured, against a seen vehicle whose speed
/// is measured: precision / recall there 0.92 / 0.79 → 0.89 / 0.86.
const RISK_HIDDEN_FRAMES: u32 = 15;

/// The collision-risk rule.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct CollisionRisk;

impl StateRule for CollisionRisk {
    const STATE: TrafficState = TrafficState::CollisionRisk;

    fn judge(
        &mut self,
        frame: &Frame<'_>,
        tracks: &mut IdMap<TrackMemory>,
        verdicts: &mut [Verdict],
    ) {
        let (users, cfg) = (frame.users, frame.cfg);
        let (prints, radius, parked_now) = (frame.prints, frame.radius, frame.parked_now);
        let n = users.len();
        for k in 0..n {
            if users[k].class.is_vehicle() {
                verdicts[k].exit = true;
                continue;
            }
            let p = users[k].position_m;
            // A pedestrian unseen this frame (hidden, most often by the very vehicle it is
            // close to) may start a risk only against a vehicle that is seen and whose speed
            // is measured: two predicted positions together, or a poorly tracked turning bus,
            // started risks the script did not have.
            let hidden = users[k].predicted;
            let mut nearest = f64::INFINITY;
            let mut nearest_seen = f64::INFINITY;
            for j in 0..n {
                if j == k || !users[j].class.is_vehicle() || parked_now[j] {
                    continue;
                }
                let q = users[j].position_m;
                let (dx, dy, reach) = (
                    p[0] - q[0],
                    p[1] - q[1],
                    radius[j] + cfg.collision_exit_distance_m,
                );
                if dx * dx + dy * dy > reach * reach {
                    continue;
                }
                // Body-to-vehicle gap: the pedestrian's footprint against the vehicle's.
                let gap = polygon_gap(&prints[k], &prints[j]);
                nearest = nearest.min(gap);
                if !(hidden && (users[j].predicted || users[j].speed.is_none())) {
                    nearest_seen = nearest_seen.min(gap);
                }
            }
            verdicts[k].enter = nearest_seen < cfg.collision_distance_m;
            verdicts[k].exit = nearest > cfg.collision_exit_distance_m;
            verdicts[k].enter_unseen = hidden
                && users[k].speed.is_some()
                && tracks
                    .get(&users[k].id)
                    .is_some_and(|t| t.kinematics.filter.missed() <= RISK_HIDDEN_FRAMES);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::analyser::test_support::{analyser, car, pedestrian};
    use crate::states::{StateConfig, TrafficState};

    #[test]
    fn collision_risk_when_a_pedestrian_comes_close_to_a_moving_car() {
        let mut bev = analyser(StateConfig::default()).build().unwrap();
        let mut first = None;
        for k in 0..100u64 {
            let t = k as f64 / 10.0;
            // Top view: a box's bottom centre is the footprint's south edge. The car (4.5 × 1.8 m)
            // drives east at 3 m/s with its south side on y = 20 m; the pedestrian (0.5 m square)
            // stands with its north side on y = 20.9 m: a 0.9 m gap once the car is alongside.
            let out = bev.update(&[car(1, 10.0 + 3.0 * t, 20.0), pedestrian(2, 30.0, 21.4)]);
            let ped = out.iter().find(|s| s.id == 2).unwrap();
            if ped.states.collision_risk && first.is_none() {
                first = Some(k);
            }
        }
        // The gap drops under 1 m as the car's front (x + 2.25 m) nears the pedestrian's west
        // side (29.75 m), t ≈ 5.2–5.5 s; plus 3 confirming frames. Not while the car is far.
        let k = first.expect("no collision risk");
        assert!((50..=60).contains(&k), "risk from frame {k}");
        let events = bev.drain_events();
        assert!(
            events
                .iter()
                .all(|e| e.id == 2 && e.state == TrafficState::CollisionRisk)
        );
    }

    /// A pedestrian walking beside the road is hidden by the car overtaking it (no detection
    /// from t = 7 s) just as the gap drops under 1 m (t ≈ 7.25 s): its predicted position
    /// starts the risk against the seen car; not when the car is unseen too.
    #[test]
    fn a_pedestrian_hidden_by_the_car_beside_it_is_at_risk() {
        let risk_frames = |car_seen_while_hidden: bool| {
            let mut bev = analyser(StateConfig::default()).build().unwrap();
            let mut frames = Vec::new();
            for k in 0..85u64 {
                let t = k as f64 / 10.0;
                let hidden = k >= 70;
                let mut obs = Vec::new();
                if !hidden || car_seen_while_hidden {
                    obs.push(car(1, 2.0 + 3.0 * t, 20.0));
                }
                if !hidden {
                    obs.push(pedestrian(2, 20.0 + t, 21.4));
                }
                let out = bev.update(&obs);
                if out.iter().any(|s| s.id == 2 && s.states.collision_risk) {
                    frames.push(k);
                }
            }
            frames
        };
        let seen = risk_frames(true);
        assert!(
            seen.first().is_some_and(|&k| (75..=79).contains(&k)),
            "risk frames {seen:?}"
        );
        assert!(risk_frames(false).is_empty());
    }
}
