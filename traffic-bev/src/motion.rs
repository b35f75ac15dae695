use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::BevError;
use crate::error::check_positive;

type Mat6 = SMatrix<f64, 6, 6>;
type Vec6 = SVector<f64, 6>;

/// Metres per second → kilometres per hour.
pub const MPS_TO_KMH: f64 = 3.6;
/// Metres per second → miles per hour (1 mile = 1609.344 m).
pub const MPS_TO_MPH: f64 = 3600.0 / 1609.344;

/// A speed with its one-sigma uncertainty from the motion filter's covariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Speed {
    /// Speed, metres per second.
    pub mps: f64,
    /// One-sigma uncertainty of the speed, metres per second.
    pub sigma_mps: f64,
}

impl Speed {
    /// Speed in km/h.
    pub fn kmh(&self) -> f64 {
        self.mps * MPS_TO_KMH
    }
    /// Speed in mph.
    pub fn mph(&self) -> f64 {
        self.mps * MPS_TO_MPH
    }
    /// Uncertainty in km/h.
    pub fn sigma_kmh(&self) -> f64 {
        self.sigma_mps * MPS_TO_KMH
    }
    /// Uncertainty in mph.
    pub fn sigma_mph(&self) -> f64 {
        self.sigma_mps * MPS_TO_MPH
    }
}

/// Tuning of the constant-acceleration motion filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionConfig {
    /// Time between frames, seconds (`t_w = 1/fps`).
    pub dt_s: f64,
    /// Power spectral density of the white jerk driving the model, m²/s⁵.
    pub jerk_psd: f64,
    /// Position noise of one observation when no per-observation covariance is given, metres.
    pub measurement_sigma_m: f64,
    /// Prior uncertainty of the velocity of a new track, m/s.
    pub initial_velocity_sigma_mps: f64,
    /// Prior uncertainty of the acceleration of a new track, m/s².
    pub initial_acceleration_sigma_mps2: f64,
    /// Missed observations the filter predicts through before its track counts as lost.
    pub max_predicted_frames: u32,
    /// Missed observations a vehicle at rest is held where it stood (not extrapolated) before
    /// its track counts as lost: parked cars hide behind passing traffic for seconds.
    #[serde(default = "default_max_held_frames")]
    pub max_held_frames: u32,
}

fn default_max_held_frames() -> u32 {
    75
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            dt_s: 1.0 / 25.0,
            jerk_psd: 0.5,
            measurement_sigma_m: 0.3,
            initial_velocity_sigma_mps: 15.0,
            initial_acceleration_sigma_mps2: 3.0,
            max_predicted_frames: 25,
            max_held_frames: default_max_held_frames(),
        }
    }
}

impl MotionConfig {
    /// The defaults for a camera at `fps` frames per second.
    pub fn for_fps(fps: f64) -> Result<Self, BevError> {
        check_positive("fps", fps)?;
        Ok(Self {
            dt_s: 1.0 / fps,
            ..Self::default()
        })
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), BevError> {
        check_positive("dt_s", self.dt_s)?;
        check_positive("jerk_psd", self.jerk_psd)?;
        check_positive("measurement_sigma_m", self.measurement_sigma_m)?;
        check_positive(
            "initial_velocity_sigma_mps",
            self.initial_velocity_sigma_mps,
        )?;
        check_positive(
            "initial_acceleration_sigma_mps2",
            self.initial_acceleration_sigma_mps2,
        )?;
        Ok(())
    }
}

/// An observed position must be finite.
fn check_observation(position_m: [f64; 2]) -> Result<(), BevError> {
    if position_m[0].is_finite() && position_m[1].is_finite() {
        Ok(())
    } else {
        Err(BevError::NonFinitePoint {
            what: "BEV observation",
            x: position_m[0],
            y: position_m[1],
        })
    }
}

/// Factor on the acceleration per frame without an observation.
const MISSED_ACCELERATION_DECAY: f64 = 0.8;

/// Constant-acceleration Kalman filter on one road user's BEV position (paper eq.
/// transition-materix): state `[x, y, vx, vy, ax, ay]` in metres, m/s and m/s², observation
/// `[x, y]`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionFilter {
    state: Vec6,
    covariance: Mat6,
    transition: Mat6,
    process_noise: Mat6,
    measurement_sigma_m: f64,
    updates: u32,
    missed: u32,
}

impl MotionFilter {
    /// Starts a filter at the first observed position (metres), at rest with a wide velocity prior.
    pub fn new(config: &MotionConfig, position_m: [f64; 2]) -> Result<Self, BevError> {
        config.validate()?;
        let r = config.measurement_sigma_m * config.measurement_sigma_m;
        Self::with_covariance(config, position_m, [[r, 0.0], [0.0, r]])
    }

    /// As [`MotionFilter::new`], with the first observation's 2×2 position covariance (m²).
    pub fn with_covariance(
        config: &MotionConfig,
        position_m: [f64; 2],
        covariance_m2: [[f64; 2]; 2],
    ) -> Result<Self, BevError> {
        config.validate()?;
        let dt = config.dt_s;
        let mut transition = Mat6::identity();
        for axis in 0..2 {
            transition[(axis, axis + 2)] = dt;
            transition[(axis, axis + 4)] = 0.5 * dt * dt;
            transition[(axis + 2, axis + 4)] = dt;
        }
        // Discrete white-jerk noise: q·∫ Φ(τ) b bᵀ Φ(τ)ᵀ dτ for each axis.
        let q = config.jerk_psd;
        let (d2, d3, d4, d5) = (dt * dt, dt.powi(3), dt.powi(4), dt.powi(5));
        let block = [
            [d5 / 20.0, d4 / 8.0, d3 / 6.0],
            [d4 / 8.0, d3 / 3.0, d2 / 2.0],
            [d3 / 6.0, d2 / 2.0, dt],
        ];
        let mut process_noise = Mat6::zeros();
        for axis in 0..2 {
            for i in 0..3 {
                for j in 0..3 {
                    process_noise[(axis + 2 * i, axis + 2 * j)] = q * block[i][j];
                }
            }
        }
        let mut covariance = Mat6::zeros();
        for i in 0..2 {
            for j in 0..2 {
                covariance[(i, j)] = covariance_m2[i][j];
            }
        }
        let v2 = config.initial_velocity_sigma_mps.powi(2);
        let a2 = config.initial_acceleration_sigma_mps2.powi(2);
        for axis in 0..2 {
            covariance[(axis + 2, axis + 2)] = v2;
            covariance[(axis + 4, axis + 4)] = a2;
        }
        let mut state = Vec6::zeros();
        state[0] = position_m[0];
        state[1] = position_m[1];
        if !(state[0].is_finite() && state[1].is_finite()) {
            return Err(BevError::NonFinitePoint {
                what: "first BEV position",
                x: position_m[0],
                y: position_m[1],
            });
        }
        Ok(Self {
            state,
            covariance,
            transition,
            process_noise,
            measurement_sigma_m: config.measurement_sigma_m,
            updates: 1,
            missed: 0,
        })
    }

    /// Sets the velocity estimate (its uncertainty stays as it is): a restarted filter's
    /// first guess from the observations, so that it need not catch up from rest.
    pub(crate) fn set_velocity(&mut self, velocity_mps: [f64; 2]) {
        if velocity_mps.iter().all(|v| v.is_finite()) {
            self.state[2] = velocity_mps[0];
            self.state[3] = velocity_mps[1];
        }
    }

    /// Advances the state by one frame (`x ← A x`, `P ← A P Aᵀ + Q`).
    pub fn predict(&mut self) {
        // `A` is the identity plus dt and dt²/2 above the diagonal of each axis: applied row by
        // row it costs a tenth of two dense 6×6 products (same sums, in the same order).
        let a = &self.transition;
        let (dt, h) = (a[(0, 2)], a[(0, 4)]);
        let (dt1, h1) = (a[(1, 3)], a[(1, 5)]);
        let (dv, dv1) = (a[(2, 4)], a[(3, 5)]);
        let x = &mut self.state;
        for (axis, dt, h, dv) in [(0, dt, h, dv), (1, dt1, h1, dv1)] {
            x[axis] = x[axis] + dt * x[axis + 2] + h * x[axis + 4];
            x[axis + 2] += dv * x[axis + 4];
        }
        // B = A P (rows), then A P Aᵀ = B Aᵀ (columns).
        let p = &mut self.covariance;
        for (axis, dt, h, dv) in [(0, dt, h, dv), (1, dt1, h1, dv1)] {
            for c in 0..6 {
                p[(axis, c)] = p[(axis, c)] + dt * p[(axis + 2, c)] + h * p[(axis + 4, c)];
                p[(axis + 2, c)] += dv * p[(axis + 4, c)];
            }
        }
        for (axis, dt, h, dv) in [(0, dt, h, dv), (1, dt1, h1, dv1)] {
            for r in 0..6 {
                p[(r, axis)] = p[(r, axis)] + dt * p[(r, axis + 2)] + h * p[(r, axis + 4)];
                p[(r, axis + 2)] += dv * p[(r, axis + 4)];
            }
        }
        *p += self.process_noise;
    }

    /// The position one frame ahead (`A x`), without changing the filter.
    pub fn predicted_position_m(&self) -> [f64; 2] {
        let a = &self.transition;
        let x = &self.state;
        [
            x[0] + a[(0, 2)] * x[2] + a[(0, 4)] * x[4],
            x[1] + a[(1, 3)] * x[3] + a[(1, 5)] * x[5],
        ]
    }

    /// Predicts one frame without an observation (a miss); returns the number of consecutive
    /// misses so far.
    pub fn predict_missed(&mut self) -> u32 {
        self.predict();
        self.count_miss();
        self.missed
    }

    /// Counts a miss after a [`MotionFilter::predict`] whose observation was then refused.
    ///
    /// Unobserved, the acceleration decays towards zero: extrapolated for a second, an
    /// acceleration estimate from a few noisy frames sends a hidden road user off at
    /// hundreds of km/h, while real traffic rarely keeps accelerating that long.
    pub(crate) fn count_miss(&mut self) {
        self.missed = self.missed.saturating_add(1);
        self.state[4] *= MISSED_ACCELERATION_DECAY;
        self.state[5] *= MISSED_ACCELERATION_DECAY;
    }

    /// Moves the (already predicted) position to an observed one and forgets the
    /// acceleration, keeping the velocity: a re-synchronisation after the track lost its road
    /// user, where absorbing the jump as a Kalman update would turn it into a burst of speed.
    pub(crate) fn resync_position(
        &mut self,
        position_m: [f64; 2],
        covariance_m2: [[f64; 2]; 2],
    ) -> Result<(), BevError> {
        check_observation(position_m)?;
        let p = &mut self.covariance;
        for i in 0..6 {
            for j in [0, 1, 4, 5] {
                if i != j {
                    p[(i, j)] = 0.0;
                    p[(j, i)] = 0.0;
                }
            }
        }
        for i in 0..2 {
            for j in 0..2 {
                p[(i, j)] = covariance_m2[i][j];
            }
        }
        self.state[0] = position_m[0];
        self.state[1] = position_m[1];
        self.state[4] = 0.0;
        self.state[5] = 0.0;
        self.updates = self.updates.saturating_add(1);
        self.missed = 0;
        Ok(())
    }

    /// Makes the velocity at least `sigma_mps` uncertain on each axis, its estimate kept and its
    /// correlations with the rest of the state scaled along (so the covariance stays positive
    /// semi-definite: a congruence with a diagonal scaling).
    pub(crate) fn widen_velocity(&mut self, sigma_mps: f64) {
        let p = &mut self.covariance;
        for axis in 2..4 {
            let var = p[(axis, axis)];
            if var < sigma_mps * sigma_mps {
                let scale = sigma_mps / var.max(1e-12).sqrt();
                for j in 0..6 {
                    if j != axis {
                        p[(axis, j)] *= scale;
                        p[(j, axis)] *= scale;
                    }
                }
                p[(axis, axis)] = sigma_mps * sigma_mps;
            }
        }
    }

    /// Corrects the (already predicted) state with an observed position (metres) whose noise is
    /// the configured isotropic `measurement_sigma_m`.
    pub fn update(&mut self, position_m: [f64; 2]) -> Result<(), BevError> {
        let r = self.measurement_sigma_m * self.measurement_sigma_m;
        self.update_with_covariance(position_m, [[r, 0.0], [0.0, r]])
    }

    /// Corrects the (already predicted) state with an observed position and its 2×2 covariance.
    pub fn update_with_covariance(
        &mut self,
        position_m: [f64; 2],
        covariance_m2: [[f64; 2]; 2],
    ) -> Result<(), BevError> {
        check_observation(position_m)?;
        let p = &self.covariance;
        let s = Matrix2::new(
            p[(0, 0)] + covariance_m2[0][0],
            p[(0, 1)] + covariance_m2[0][1],
            p[(1, 0)] + covariance_m2[1][0],
            p[(1, 1)] + covariance_m2[1][1],
        );
        let Some(s_inv) = s.try_inverse() else {
            return Err(BevError::NotEnoughData(format!(
                "innovation covariance {s:?} is singular; give a positive-definite observation covariance"
            )));
        };
        let innovation = Vector2::new(position_m[0] - self.state[0], position_m[1] - self.state[1]);
        // P Hᵀ is the first two columns of P.
        let pht = p.fixed_columns::<2>(0).into_owned();
        let gain = pht * s_inv;
        self.state += gain * innovation;
        self.covariance -= gain * pht.transpose();
        self.covariance = (self.covariance + self.covariance.transpose()) * 0.5;
        self.updates = self.updates.saturating_add(1);
        self.missed = 0;
        Ok(())
    }

    /// The squared Mahalanobis distance of an observed position (metres, with its 2×2
    /// covariance) from the current (already predicted) state; `None` if it cannot be formed.
    /// Above ~16 (four sigmas) the observation is unlikely to belong to this track.
    pub fn innovation_distance2(
        &self,
        position_m: [f64; 2],
        covariance_m2: [[f64; 2]; 2],
    ) -> Option<f64> {
        let p = &self.covariance;
        let s = Matrix2::new(
            p[(0, 0)] + covariance_m2[0][0],
            p[(0, 1)] + covariance_m2[0][1],
            p[(1, 0)] + covariance_m2[1][0],
            p[(1, 1)] + covariance_m2[1][1],
        );
        let innovation = Vector2::new(position_m[0] - self.state[0], position_m[1] - self.state[1]);
        let d2 = (innovation.transpose() * s.try_inverse()? * innovation)[0];
        d2.is_finite().then_some(d2)
    }

    /// Filtered position, metres.
    pub fn position_m(&self) -> [f64; 2] {
        [self.state[0], self.state[1]]
    }

    /// Filtered velocity, m/s.
    pub fn velocity_mps(&self) -> [f64; 2] {
        [self.state[2], self.state[3]]
    }

    /// Filtered acceleration, m/s².
    pub fn acceleration_mps2(&self) -> [f64; 2] {
        [self.state[4], self.state[5]]
    }

    /// The full state `[x, y, vx, vy, ax, ay]`.
    pub fn state(&self) -> [f64; 6] {
        self.state.into()
    }

    /// The 2×2 velocity covariance, (m/s)².
    pub fn velocity_covariance(&self) -> [[f64; 2]; 2] {
        let p = &self.covariance;
        [[p[(2, 2)], p[(2, 3)]], [p[(3, 2)], p[(3, 3)]]]
    }

    /// The 2×2 position covariance, m².
    pub fn position_covariance(&self) -> [[f64; 2]; 2] {
        let p = &self.covariance;
        [[p[(0, 0)], p[(0, 1)]], [p[(1, 0)], p[(1, 1)]]]
    }

    /// Speed `|v|` with its one-sigma uncertainty, the covariance of `v` projected on the
    /// direction of motion (first-order propagation of `|v|`).
    pub fn speed(&self) -> Speed {
        let (vx, vy) = (self.state[2], self.state[3]);
        // (Not `hypot`: a libm call, several times slower; velocities are far from overflow.)
        let mps = (vx * vx + vy * vy).sqrt();
        let p = &self.covariance;
        let (pxx, pxy, pyy) = (p[(2, 2)], p[(2, 3)], p[(3, 3)]);
        let var = if mps > 1e-9 {
            let (ux, uy) = (vx / mps, vy / mps);
            ux * ux * pxx + 2.0 * ux * uy * pxy + uy * uy * pyy
        } else {
            // At rest the direction is unknown: the mean of the two axes' variances.
            0.5 * (pxx + pyy)
        };
        Speed {
            mps,
            sigma_mps: var.max(0.0).sqrt(),
        }
    }

    /// Number of observations the filter has absorbed (the first position counts).
    pub fn updates(&self) -> u32 {
        self.updates
    }

    /// Consecutive frames predicted without an observation.
    pub fn missed(&self) -> u32 {
        self.missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn unit_conversions() {
        let s = Speed {
            mps: 10.0,
            sigma_mps: 1.0,
        };
        assert!((s.kmh() - 36.0).abs() < 1e-12);
        assert!((s.mph() - 22.369_362_920_544_02).abs() < 1e-9);
        assert!((s.sigma_kmh() - 3.6).abs() < 1e-12);
    }

    #[test]
    fn noiseless_constant_acceleration_is_tracked_exactly() {
        // x(t) = 3 + 8 t + 0.5·1.5 t², y(t) = 20 − 4 t: the model class contains it exactly.
        let config = MotionConfig::for_fps(25.0).unwrap();
        let pos = |t: f64| [3.0 + 8.0 * t + 0.75 * t * t, 20.0 - 4.0 * t];
        let mut f = MotionFilter::new(&config, pos(0.0)).unwrap();
        for k in 1..=250 {
            f.predict();
            f.update(pos(k as f64 / 25.0)).unwrap();
        }
        let t = 10.0;
        let v = f.velocity_mps();
        assert!((v[0] - (8.0 + 1.5 * t)).abs() < 1e-3, "{v:?}");
        assert!((v[1] + 4.0).abs() < 1e-3, "{v:?}");
        let a = f.acceleration_mps2();
        assert!((a[0] - 1.5).abs() < 1e-2 && a[1].abs() < 1e-2, "{a:?}");
        let want = (23.0f64).hypot(4.0);
        assert!((f.speed().mps - want).abs() < 1e-3);
    }

    #[test]
    fn noisy_constant_speed_converges_and_sigma_is_honest() {
        let config = MotionConfig::for_fps(25.0).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.3).unwrap();
        let truth_speed = 13.89; // 50 km/h along a diagonal
        let (ux, uy) = (0.6, -0.8);
        let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
        let mut errors = Vec::new();
        let mut sigmas = Vec::new();
        for k in 1..=500 {
            let t = k as f64 / 25.0;
            let z = [
                truth_speed * ux * t + noise.sample(&mut rng),
                truth_speed * uy * t + noise.sample(&mut rng),
            ];
            f.predict();
            f.update(z).unwrap();
            if k > 100 {
                errors.push(f.speed().mps - truth_speed);
                sigmas.push(f.speed().sigma_mps);
            }
        }
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        let sigma = sigmas.iter().sum::<f64>() / sigmas.len() as f64;
        // 0.3 m position noise at 25 fps: well under 1 km/h once converged.
        assert!(rms < 0.3, "rms speed error {rms} m/s");
        // The reported σ is within a factor two of the actual scatter.
        assert!(
            sigma > 0.5 * rms && sigma < 2.5 * rms,
            "σ {sigma} vs rms {rms}"
        );
    }

    #[test]
    fn prediction_through_misses_extrapolates_and_grows_uncertainty() {
        let config = MotionConfig::for_fps(10.0).unwrap();
        let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
        for k in 1..=100 {
            f.predict();
            f.update([2.0 * k as f64 / 10.0, 0.0]).unwrap();
        }
        let before = f.position_covariance()[0][0];
        for n in 1..=5 {
            assert_eq!(f.predict_missed(), n);
        }
        let p = f.position_m();
        assert!((p[0] - 21.0).abs() < 1e-3 && p[1].abs() < 1e-6, "{p:?}");
        assert!(f.position_covariance()[0][0] > before);
        f.predict();
        f.update([2.2 * 1.0 + 20.0, 0.0]).unwrap();
        assert_eq!(f.missed(), 0);
    }

    #[test]
    fn an_acceleration_fades_while_unobserved() {
        // 2 s at 3 m/s² from 10 m/s, observed exactly, then a second hidden: extrapolating
        // the acceleration would add 3 m/s (11 km/h) to a speed nobody measured.
        let config = MotionConfig::for_fps(25.0).unwrap();
        let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
        for k in 1..=50 {
            let t = k as f64 / 25.0;
            f.predict();
            f.update([10.0 * t + 1.5 * t * t, 0.0]).unwrap();
        }
        let seen = f.speed().mps;
        assert!((seen - 16.0).abs() < 0.5, "{seen} m/s after 2 s at 3 m/s²");
        for _ in 0..25 {
            f.predict_missed();
        }
        let gained = f.speed().mps - seen;
        assert!(gained < 0.8, "{gained} m/s gained unobserved");
        assert!(f.acceleration_mps2()[0].abs() < 0.05);
    }

    #[test]
    fn a_resync_moves_the_position_and_keeps_the_velocity() {
        let config = MotionConfig::for_fps(25.0).unwrap();
        let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
        for k in 1..=50 {
            f.predict();
            f.update([10.0 * k as f64 / 25.0, 0.0]).unwrap();
        }
        f.predict();
        let v = f.velocity_mps();
        f.resync_position([50.0, 3.0], [[0.04, 0.0], [0.0, 0.04]])
            .unwrap();
        assert_eq!(f.position_m(), [50.0, 3.0]);
        assert!(
            (f.velocity_mps()[0] - v[0]).abs() < 1e-9,
            "{:?}",
            f.velocity_mps()
        );
        assert_eq!(f.acceleration_mps2(), [0.0, 0.0]);
        assert_eq!(f.position_covariance(), [[0.04, 0.0], [0.0, 0.04]]);
        let eig = f.covariance.symmetric_eigenvalues();
        assert!(eig.iter().all(|&e| e > 0.0), "{eig:?}");
        // The next frames go on from there at the kept speed.
        f.predict();
        f.update([50.4, 3.0]).unwrap();
        assert!((f.speed().mps - 10.0).abs() < 0.2, "{}", f.speed().mps);
        assert!(
            f.resync_position([f64::NAN, 0.0], [[1.0, 0.0], [0.0, 1.0]])
                .is_err()
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let config = MotionConfig::default();
        assert!(MotionFilter::new(&config, [f64::NAN, 0.0]).is_err());
        let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
        assert!(f.update([0.0, f64::INFINITY]).is_err());
        assert!(MotionConfig::for_fps(0.0).is_err());
        let bad = MotionConfig {
            jerk_psd: -1.0,
            ..MotionConfig::default()
        };
        assert!(MotionFilter::new(&bad, [0.0, 0.0]).is_err());
    }

    proptest! {
        #[test]
        fn covariance_stays_symmetric_positive(
            zs in proptest::collection::vec(
                (-50.0..50.0f64, -50.0..50.0f64, any::<bool>(), 0.0..4.0f64),
                1..80,
            ),
            fps in 5.0..60.0f64,
        ) {
            let config = MotionConfig::for_fps(fps).unwrap();
            let mut f = MotionFilter::new(&config, [0.0, 0.0]).unwrap();
            for (x, y, observed, widen) in zs {
                if observed {
                    f.predict();
                    f.update([x, y]).unwrap();
                } else {
                    f.predict_missed();
                }
                // A re-synchronisation that doubts the velocity (a quarter of the steps).
                if widen > 3.0 {
                    let sigma = widen - 2.0;
                    f.widen_velocity(sigma);
                    let p = f.covariance;
                    prop_assert!(p[(2, 2)] >= sigma * sigma * (1.0 - 1e-12));
                    prop_assert!(p[(3, 3)] >= sigma * sigma * (1.0 - 1e-12));
                }
                let p = f.covariance;
                prop_assert!((p - p.transpose()).norm() <= 1e-9 * p.norm().max(1.0));
                let eig = p.symmetric_eigenvalues();
                prop_assert!(eig.iter().all(|&e| e > -1e-9), "{eig:?}");
                prop_assert!(f.speed().sigma_mps.is_finite());
            }
        }
    }
}
