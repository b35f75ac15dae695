//! The common frame of the four traffic states: each state's rule says, per road user of the
//! frame, whether its enter and exit conditions hold; hysteresis per track and state turns
//! those into flags and entered/left events.

use traffic_detect::RoadUserClass;

use super::collision::CollisionRisk;
use super::congestion::Congestion;
use super::parked::Parked;
use super::speeding::Speeding;
use super::{IdMap, RoadUserState, TrackMemory};
use crate::cuboid::{SizePriors, floor_corners_m};
use crate::states::{Hysteresis, StateConfig, TrafficEvent, TrafficState, Transition};

/// One road user's conditions for one state this frame.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct Verdict {
    /// The state's entry condition holds.
    pub(super) enter: bool,
    /// The state's exit condition holds.
    pub(super) exit: bool,
    /// The entry condition may start the state on a frame without an observation (the rule
    /// vouches for the predicted position; see the collision rule).
    #[serde(default)]
    pub(super) enter_unseen: bool,
}

/// What a rule sees of the frame: the road users (sorted by id) and what is shared between
/// rules, index for index.
#[derive(Debug, Clone, Copy)]
pub(super) struct Frame<'a> {
    pub(super) users: &'a [RoadUserState],
    pub(super) time_s: f64,
    pub(super) cfg: &'a StateConfig,
    pub(super) priors: &'a SizePriors,
    /// Whether a road mask is set (without one, every place counts as next to the border).
    pub(super) road_known: bool,
    /// Whether a detector looked at this frame (false between the detections of a stride:
    /// every track is a prediction, and time-based memories hold instead of resetting).
    pub(super) detector_ran: bool,
    /// Footprint polygons, BEV metres.
    pub(super) prints: &'a [[[f64; 2]; 4]],
    /// Half the footprint diagonal of the road user's class, metres.
    pub(super) radius: &'a [f64],
    /// Whether each vehicle is parked after this frame (the parked rule's result; empty while
    /// the parked rule itself runs).
    pub(super) parked_now: &'a [bool],
}

/// The decision rule of one traffic state.
pub(super) trait StateRule {
    /// The state it decides.
    const STATE: TrafficState;

    /// Writes every road user's enter/exit conditions into `verdicts` (one per user, cleared
    /// to neither). Rules may update the per-track memory they own.
    fn judge(
        &mut self,
        frame: &Frame<'_>,
        tracks: &mut IdMap<TrackMemory>,
        verdicts: &mut [Verdict],
    );
}

/// A track's hysteresis in each state, in [`TrafficState::ALL`] order.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct StateMemory([Hysteresis; 4]);

impl StateMemory {
    /// Whether the track is in `state`.
    pub(super) fn active(&self, state: TrafficState) -> bool {
        self.0[state.index()].active
    }
}

/// The four rules and the buffers they share, reused from frame to frame.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct TrafficStates {
    parked: Parked,
    speeding: Speeding,
    collision: CollisionRisk,
    congestion: Congestion,
    /// Per state (in [`TrafficState::ALL`] order), per road user.
    verdicts: [Vec<Verdict>; 4],
    prints: Vec<[[f64; 2]; 4]>,
    radius: Vec<f64>,
    parked_now: Vec<bool>,
}

impl TrafficStates {
    /// Decides the traffic states of all road users of this frame, sets their flags and
    /// records transitions in `events`; on a frame without a detector
    /// (`detector_ran` false) every state holds, with its debouncing count.
    pub(super) fn classify(
        &mut self,
        users: &mut [RoadUserState],
        tracks: &mut IdMap<TrackMemory>,
        cfg: &StateConfig,
        (priors, road_known, detector_ran): (&SizePriors, bool, bool),
        (frame, time_s): (u64, f64),
        events: &mut Vec<TrafficEvent>,
    ) {
        let n = users.len();
        self.prints.clear();
        self.prints.extend(users.iter().map(|s| match &s.cuboid {
            Some(c) => c.floor_m,
            None => {
                let size = priors.get(s.class);
                floor_corners_m(s.position_m, 0.0, size.width_m, size.width_m)
            }
        }));
        // Half the footprint diagonal, per class (not per road user).
        let class_radius = RoadUserClass::ALL.map(|c| {
            let size = priors.get(c);
            0.5 * size.length_m.hypot(size.width_m)
        });
        self.radius.clear();
        self.radius
            .extend(users.iter().map(|s| class_radius[s.class.index()]));
        for v in &mut self.verdicts {
            v.clear();
            v.resize(n, Verdict::default());
        }
        let mut view = Frame {
            users,
            time_s,
            cfg,
            priors,
            road_known,
            detector_ran,
            prints: &self.prints,
            radius: &self.radius,
            parked_now: &[],
        };
        // Parked first: collision risk and congestion ignore parked vehicles.
        judge(&mut self.parked, &view, tracks, &mut self.verdicts);
        let parked = &self.verdicts[Parked::STATE.index()];
        self.parked_now.clear();
        self.parked_now
            .extend(users.iter().zip(parked.iter()).map(|(s, v)| {
                let mut h = tracks.get(&s.id).map_or(Hysteresis::default(), |t| {
                    t.states.0[TrafficState::Parked.index()]
                });
                h.step(v.enter, v.exit, cfg.enter_frames, cfg.exit_frames);
                h.active
            }));
        view.parked_now = &self.parked_now;
        judge(&mut self.speeding, &view, tracks, &mut self.verdicts);
        judge(&mut self.collision, &view, tracks, &mut self.verdicts);
        judge(&mut self.congestion, &view, tracks, &mut self.verdicts);
        // Step the hysteresis and emit events.
        for (k, s) in users.iter_mut().enumerate() {
            let Some(t) = tracks.get_mut(&s.id) else {
                continue;
            };
            for state in TrafficState::ALL {
                let i = state.index();
                if !detector_ran {
                    // Nothing was seen: neither evidence for a change nor against one.
                    s.states.set(state, t.states.0[i].active);
                    continue;
                }
                let v = self.verdicts[i][k];
                // A frame without an observation can keep a state but not start one, unless
                // the rule vouches for the predicted position.
                let enter = v.enter && (!s.predicted || v.enter_unseen);
                if let Some(transition) =
                    t.states.0[i].step(enter, v.exit, cfg.enter_frames, cfg.exit_frames)
                {
                    events.push(TrafficEvent {
                        state,
                        transition,
                        id: s.id,
                        class: s.class,
                        frame,
                        time_s,
                        position_m: s.position_m,
                        speed_mps: s.speed.map_or(0.0, |v| v.mps),
                        continues_id: (state == TrafficState::Parked
                            && transition == Transition::Entered)
                            .then(|| t.rest.continues_parked.take())
                            .flatten(),
                    });
                }
                s.states.set(state, t.states.0[i].active);
            }
        }
    }
}

/// Runs one rule into its state's verdicts.
fn judge<R: StateRule>(
    rule: &mut R,
    frame: &Frame<'_>,
    tracks: &mut IdMap<TrackMemory>,
    verdicts: &mut [Vec<Verdict>; 4],
) {
    rule.judge(frame, tracks, &mut verdicts[R::STATE.index()]);
}

/// A dropped track leaves every state it was in.
pub(super) fn close_states(
    id: u64,
    t: &TrackMemory,
    frame: u64,
    time_s: f64,
    events: &mut Vec<TrafficEvent>,
) {
    for state in TrafficState::ALL {
        if t.states.active(state) {
            let (position_m, speed_mps) = t
                .kinematics
                .last
                .unwrap_or((t.kinematics.filter.position_m(), 0.0));
            events.push(TrafficEvent {
                state,
                transition: Transition::Left,
                id,
                class: t.kinematics.class,
                frame,
                time_s,
                position_m,
                speed_mps,
                continues_id: None,
            });
        }
    }
}
