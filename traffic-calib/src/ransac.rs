//! RANSAC (paper eq. voting-cond, voting, iter_count) generic over the model, with a sequential
//! probability ratio test (SPRT) to drop bad models early and local optimisation of every new best
//! model (LO-RANSAC).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::calibration::median_sorted;
use crate::fit::{check_orientation, flatness, four_point};
use crate::{CalibError, CalibrationQuality, Homography, Point2};

/// A model RANSAC can estimate from data indexed `0..len()`.
pub trait Estimator {
    /// The fitted model.
    type Model: Clone;
    /// Size γ of a minimal sample (4 for a homography).
    fn sample_size(&self) -> usize;
    /// Number of data points.
    fn len(&self) -> usize;
    /// True when there is no data.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Cheap rejection of a sample before fitting (e.g. collinear points).
    fn sample_is_degenerate(&self, _sample: &[usize]) -> bool {
        false
    }
    /// The model through a minimal sample, if one exists.
    fn fit_sample(&self, sample: &[usize]) -> Option<Self::Model>;
    /// A least-squares model through many points (local optimisation); `current` is the model
    /// they are inliers of.
    fn fit_inliers(&self, inliers: &[usize], current: &Self::Model) -> Option<Self::Model>;
    /// The final, most accurate fit through the inliers (e.g. with nonlinear refinement);
    /// defaults to [`Estimator::fit_inliers`].
    fn polish(&self, inliers: &[usize], current: &Self::Model) -> Option<Self::Model> {
        self.fit_inliers(inliers, current)
    }
    /// Weighted final fit (`weights[k]` for `indices[k]`, in (0, 1]); defaults to
    /// [`Estimator::polish`] ignoring the weights.
    fn polish_weighted(
        &self,
        indices: &[usize],
        _weights: &[f64],
        current: &Self::Model,
    ) -> Option<Self::Model> {
        self.polish(indices, current)
    }
    /// The residual of point `index` under `model`, in the units of the threshold.
    fn residual(&self, model: &Self::Model, index: usize) -> f64;
}

/// RANSAC settings; [`RansacConfig::default`] suits homographies between pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacConfig {
    threshold: f64,
    confidence: f64,
    max_iterations: usize,
    seed: u64,
    local_optimisation: bool,
    sprt: bool,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            threshold: 3.0,
            confidence: 0.999,
            max_iterations: 10_000,
            seed: 0,
            local_optimisation: true,
            sprt: true,
        }
    }
}

impl RansacConfig {
    /// The defaults: τ_z = 3, ρ = 0.999, at most 10 000 iterations, seed 0, local optimisation
    /// and SPRT on.
    pub fn new() -> Self {
        Self::default()
    }
    /// Inlier threshold τ_z on the residual (pixels for a homography).
    pub fn threshold(mut self, threshold: f64) -> Self {
        self.threshold = threshold;
        self
    }
    /// Probability ρ that at least one all-inlier sample is drawn (drives ζ).
    pub fn confidence(mut self, confidence: f64) -> Self {
        self.confidence = confidence;
        self
    }
    /// Upper bound on the iterations whatever ζ says.
    pub fn max_iterations(mut self, max_iterations: usize) -> Self {
        self.max_iterations = max_iterations;
        self
    }
    /// Seed of the sampler: the same seed and data give the same result.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Refit every new best model on its inliers, and polish the final one.
    pub fn local_optimisation(mut self, on: bool) -> Self {
        self.local_optimisation = on;
        self
    }
    /// Reject bad models after a few points with Wald's sequential test (Matas & Chum 2005).
    pub fn sprt(mut self, on: bool) -> Self {
        self.sprt = on;
        self
    }

    fn validate(&self) -> Result<(), CalibError> {
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(CalibError::InvalidInput {
                what: "RANSAC threshold",
                message: format!("must be a positive distance, got {}", self.threshold),
            });
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(CalibError::InvalidInput {
                what: "RANSAC confidence",
                message: format!("must lie strictly between 0 and 1, got {}", self.confidence),
            });
        }
        if self.max_iterations == 0 {
            return Err(CalibError::InvalidInput {
                what: "RANSAC max_iterations",
                message: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// What RANSAC found.
#[derive(Debug, Clone)]
pub struct RansacResult<M> {
    /// The best model (after local optimisation when enabled).
    pub model: M,
    /// `inliers[i]` is true when point i's residual is below the threshold.
    pub inliers: Vec<bool>,
    /// Residual of every point under `model`.
    pub residuals: Vec<f64>,
    /// Number of inliers.
    pub inlier_count: usize,
    /// `inlier_count / len`.
    pub inlier_ratio: f64,
    /// Root-mean-square residual of the inliers.
    pub rms_error: f64,
    /// Median residual of the inliers.
    pub median_error: f64,
    /// Samples drawn.
    pub iterations: usize,
}

impl<M> RansacResult<M> {
    /// The inlier figures as calibration quality (residuals taken as satellite pixels).
    pub fn quality(&self) -> CalibrationQuality {
        CalibrationQuality::from_errors(&self.residuals, &self.inliers)
    }
}

/// ζ = log(1 − ρ) / log(1 − p), p = ε^γ·(1 − α) the chance that a sample is all inliers and its
/// model survives the SPRT (α = 0 without it); paper eq. iter_count.
fn required_iterations(confidence: f64, inlier_ratio: f64, gamma: usize, sprt_alpha: f64) -> f64 {
    let p = inlier_ratio.powi(gamma as i32) * (1.0 - sprt_alpha);
    if p >= 1.0 {
        return 1.0;
    }
    if p <= 0.0 {
        return f64::INFINITY;
    }
    ((1.0 - confidence).ln() / (1.0 - p).ln()).ceil().max(1.0)
}

/// State of the SPRT: δ = chance a point fits a bad model, ε = chance it fits a good one.
struct Sprt {
    delta: f64,
    epsilon: f64,
    threshold_a: f64,
    rejected: usize,
    delta_sum: f64,
}

/// Cost of fitting one minimal model in units of one residual evaluation (measured roughly; only
/// the order of magnitude matters for A).
const MODEL_COST_IN_RESIDUALS: f64 = 30.0;

impl Sprt {
    fn new(epsilon: f64) -> Self {
        let mut s = Self {
            delta: 0.01,
            epsilon,
            threshold_a: 1.0,
            rejected: 0,
            delta_sum: 0.0,
        };
        s.update_threshold();
        s
    }

    /// A from A = t_M·C + 1 + ln A (Matas & Chum 2005, eq. 8) by fixed-point iteration.
    fn update_threshold(&mut self) {
        let (d, e) = (self.delta, self.epsilon.max(self.delta * 1.5).min(0.999));
        let c = (1.0 - d) * ((1.0 - d) / (1.0 - e)).ln() + d * (d / e).ln();
        let k = MODEL_COST_IN_RESIDUALS / c.max(1e-12);
        let mut a = k + 1.0;
        for _ in 0..20 {
            a = k + 1.0 + a.ln();
        }
        self.threshold_a = a;
    }

    /// Probability α ≈ 1/A of rejecting a good model.
    fn alpha(&self) -> f64 {
        1.0 / self.threshold_a
    }
}

fn draw_sample(rng: &mut ChaCha8Rng, n: usize, sample: &mut [usize]) {
    for k in 0..sample.len() {
        loop {
            let i = rng.random_range(0..n);
            if !sample[..k].contains(&i) {
                sample[k] = i;
                break;
            }
        }
    }
}

struct Score {
    inliers: usize,
    /// Sum of squared inlier residuals: breaks ties between equal counts.
    sse: f64,
}

fn full_score<E: Estimator>(est: &E, model: &E::Model, t2: f64) -> Score {
    let mut s = Score {
        inliers: 0,
        sse: 0.0,
    };
    for i in 0..est.len() {
        let r = est.residual(model, i);
        if r * r < t2 {
            s.inliers += 1;
            s.sse += r * r;
        }
    }
    s
}

fn inlier_indices<E: Estimator>(est: &E, model: &E::Model, t2: f64) -> Vec<usize> {
    (0..est.len())
        .filter(|&i| {
            let r = est.residual(model, i);
            r * r < t2
        })
        .collect()
}

fn better(a: &Score, b: &Score) -> bool {
    a.inliers > b.inliers || (a.inliers == b.inliers && a.sse < b.sse)
}

/// Iterated least squares on the inliers: refit, re-collect, until the set stops growing.
fn local_optimise<E: Estimator>(
    est: &E,
    model: E::Model,
    score: Score,
    t2: f64,
) -> (E::Model, Score) {
    let (mut model, mut score) = (model, score);
    for _ in 0..4 {
        let inliers = inlier_indices(est, &model, t2);
        if inliers.len() <= est.sample_size() {
            break;
        }
        let Some(candidate) = est.fit_inliers(&inliers, &model) else {
            break;
        };
        let s = full_score(est, &candidate, t2);
        if !better(&s, &score) {
            break;
        }
        let grew = s.inliers > score.inliers;
        model = candidate;
        score = s;
        if !grew {
            break;
        }
    }
    (model, score)
}

/// Runs RANSAC: draws minimal samples, votes with threshold τ_z, adapts the iteration count ζ to
/// the best inlier ratio so far, and returns the best model with its inliers and residual figures.
///
/// Deterministic for a given seed. Fails when there are fewer points than a minimal sample, on
/// an invalid configuration, or when no sample yields a model.
pub fn ransac<E: Estimator>(
    estimator: &E,
    config: &RansacConfig,
) -> Result<RansacResult<E::Model>, CalibError> {
    config.validate()?;
    let n = estimator.len();
    let gamma = estimator.sample_size();
    if n < gamma {
        return Err(CalibError::TooFewPoints {
            what: "data points for RANSAC",
            needed: gamma,
            got: n,
        });
    }
    let t2 = config.threshold * config.threshold;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut sample = vec![0usize; gamma];
    // The SPRT assumes points arrive in random order; data often comes sorted (e.g. by match
    // score), so verify in a seeded random permutation.
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let mut best: Option<(E::Model, Score)> = None;
    let mut sprt = Sprt::new(0.1);
    let mut zeta = config.max_iterations as f64;
    let mut iterations = 0usize;
    while (iterations as f64) < zeta && iterations < config.max_iterations {
        iterations += 1;
        draw_sample(&mut rng, n, &mut sample);
        if estimator.sample_is_degenerate(&sample) {
            continue;
        }
        let Some(model) = estimator.fit_sample(&sample) else {
            continue;
        };
        let best_inliers = best.as_ref().map_or(0, |(_, s)| s.inliers);
        // Evaluate with the SPRT and a bail-out once the best count is out of reach.
        let mut score = Score {
            inliers: 0,
            sse: 0.0,
        };
        let mut lambda = 1.0;
        let (up, down) = (
            sprt.delta / sprt.epsilon,
            (1.0 - sprt.delta) / (1.0 - sprt.epsilon),
        );
        let mut rejected_at = None;
        for (k, &i) in order.iter().enumerate() {
            let r = estimator.residual(&model, i);
            if r * r < t2 {
                score.inliers += 1;
                score.sse += r * r;
                lambda *= up;
            } else {
                lambda *= down;
            }
            // The SPRT only starts once there is a best model: its first guess of the inlier
            // ratio (0.1) would otherwise reject every model of data with fewer inliers
            // than that, leaving no model at all.
            if config.sprt && best.is_some() && lambda > sprt.threshold_a {
                rejected_at = Some(k + 1);
                break;
            }
            if score.inliers + (n - k - 1) < best_inliers {
                rejected_at = Some(k + 1);
                break;
            }
        }
        if let Some(tested) = rejected_at {
            if config.sprt && lambda > sprt.threshold_a {
                // Re-estimate δ from the models the test rejected.
                sprt.rejected += 1;
                sprt.delta_sum += score.inliers as f64 / tested as f64;
                let delta = (sprt.delta_sum / sprt.rejected as f64).clamp(1e-4, 0.5);
                if (delta - sprt.delta).abs() > 0.05 * sprt.delta {
                    sprt.delta = delta;
                    sprt.update_threshold();
                }
            }
            continue;
        }
        let is_better = best.as_ref().is_none_or(|(_, b)| better(&score, b));
        if !is_better {
            continue;
        }
        let (model, score) = if config.local_optimisation {
            local_optimise(estimator, model, score, t2)
        } else {
            (model, score)
        };
        let ratio = score.inliers as f64 / n as f64;
        if ratio > sprt.epsilon {
            sprt.epsilon = ratio;
            sprt.update_threshold();
        }
        let alpha = if config.sprt { sprt.alpha() } else { 0.0 };
        zeta = required_iterations(config.confidence, ratio, gamma, alpha);
        best = Some((model, score));
    }
    let Some((mut model, _)) = best else {
        return Err(CalibError::EstimationFailed(format!(
            "RANSAC found no model in {iterations} samples of {n} points: every sample was degenerate (collinear or inconsistent)"
        )));
    };
    if config.local_optimisation {
        // Final least squares on the geometric error over a band of 1.5 τ_z, twice (re-collecting
        // the band with the refined model): a hard cut at τ_z drops the true inliers in the noise
        // tail and pulls the fit towards its own residuals (MAGSAC's σ-marginalisation addresses
        // the same bias). On the benchmark pairs this matches least squares on the true inliers.
        let band = POLISH_BAND * config.threshold;
        for _ in 0..2 {
            let (idx, w): (Vec<usize>, Vec<f64>) = (0..n)
                .filter_map(|i| {
                    let u = estimator.residual(&model, i) / band;
                    (u < 1.0).then_some((i, 1.0))
                })
                .unzip();
            if idx.len() < gamma {
                break;
            }
            match estimator.polish_weighted(&idx, &w, &model) {
                Some(m) => model = m,
                None => break,
            }
        }
    }
    let residuals: Vec<f64> = (0..n).map(|i| estimator.residual(&model, i)).collect();
    let inliers: Vec<bool> = residuals.iter().map(|r| r * r < t2).collect();
    let mut kept: Vec<f64> = residuals
        .iter()
        .zip(&inliers)
        .filter(|(_, k)| **k)
        .map(|(r, _)| *r)
        .collect();
    kept.sort_by(f64::total_cmp);
    let inlier_count = kept.len();
    let rms_error = if inlier_count == 0 {
        f64::NAN
    } else {
        (kept.iter().map(|r| r * r).sum::<f64>() / inlier_count as f64).sqrt()
    };
    Ok(RansacResult {
        model,
        inlier_ratio: inlier_count as f64 / n as f64,
        median_error: median_sorted(&kept),
        rms_error,
        inlier_count,
        inliers,
        residuals,
        iterations,
    })
}

/// Homography estimation between two point sets for [`ransac`]: residual = forward transfer
/// error |G·srcᵢ − dstᵢ| in target pixels.
#[derive(Debug, Clone, Copy)]
pub struct HomographyEstimator<'a> {
    src: &'a [Point2<f64>],
    dst: &'a [Point2<f64>],
}

impl<'a> HomographyEstimator<'a> {
    /// Pairs `src[i] ↔ dst[i]`; fails on different lengths or non-finite coordinates.
    pub fn new(src: &'a [Point2<f64>], dst: &'a [Point2<f64>]) -> Result<Self, CalibError> {
        if src.len() != dst.len() {
            return Err(CalibError::LengthMismatch {
                what: "homography correspondences",
                left: src.len(),
                right: dst.len(),
            });
        }
        crate::fit::check_finite_pairs(src, dst)?;
        Ok(Self { src, dst })
    }

    fn gather(&self, idx: &[usize]) -> (Vec<Point2<f64>>, Vec<Point2<f64>>) {
        (
            idx.iter().map(|&i| self.src[i]).collect(),
            idx.iter().map(|&i| self.dst[i]).collect(),
        )
    }
}

/// Width of the reweighted final fit's band, in units of the inlier threshold.
const POLISH_BAND: f64 = 1.5;

/// Minimal-sample flatness below which a sample is skipped (its model would be ill-conditioned).
const SAMPLE_FLATNESS_TOL: f64 = 1e-3;

fn det3(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)
}

impl Estimator for HomographyEstimator<'_> {
    type Model = Homography;

    fn sample_size(&self) -> usize {
        4
    }

    fn len(&self) -> usize {
        self.src.len()
    }

    fn sample_is_degenerate(&self, s: &[usize]) -> bool {
        let (p, q) = (
            [
                self.src[s[0]],
                self.src[s[1]],
                self.src[s[2]],
                self.src[s[3]],
            ],
            [
                self.dst[s[0]],
                self.dst[s[1]],
                self.dst[s[2]],
                self.dst[s[3]],
            ],
        );
        let mut sign = 0.0;
        for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
            if flatness(&p[i], &p[j], &p[k]) < SAMPLE_FLATNESS_TOL
                || flatness(&q[i], &q[j], &q[k]) < SAMPLE_FLATNESS_TOL
            {
                return true;
            }
            // Oriented constraint: a homography of points on one side of its horizon keeps (or
            // flips, all alike) the orientation of every triangle.
            let s = (det3(&p[i], &p[j], &p[k]) * det3(&q[i], &q[j], &q[k])).signum();
            if sign == 0.0 {
                sign = s;
            } else if s != sign {
                return true;
            }
        }
        false
    }

    fn fit_sample(&self, s: &[usize]) -> Option<Homography> {
        let p = [
            self.src[s[0]],
            self.src[s[1]],
            self.src[s[2]],
            self.src[s[3]],
        ];
        let q = [
            self.dst[s[0]],
            self.dst[s[1]],
            self.dst[s[2]],
            self.dst[s[3]],
        ];
        Homography::from_matrix(four_point(&p, &q)?).ok()
    }

    fn fit_inliers(&self, inliers: &[usize], _current: &Homography) -> Option<Homography> {
        let (src, dst) = self.gather(inliers);
        Homography::from_correspondences(&src, &dst).ok()
    }

    fn polish(&self, inliers: &[usize], current: &Homography) -> Option<Homography> {
        let (src, dst) = self.gather(inliers);
        let start =
            Homography::from_correspondences(&src, &dst).unwrap_or_else(|_| current.clone());
        let refined = start.refine(&src, &dst).ok()?;
        check_orientation(&refined, &src).ok()?;
        Some(refined)
    }

    fn polish_weighted(
        &self,
        indices: &[usize],
        weights: &[f64],
        current: &Homography,
    ) -> Option<Homography> {
        let (src, dst) = self.gather(indices);
        let refined = current.refine_weighted(&src, &dst, Some(weights)).ok()?;
        Some(refined)
    }

    #[inline]
    fn residual(&self, model: &Homography, i: usize) -> f64 {
        let h = model.matrix();
        let (p, q) = (self.src[i], self.dst[i]);
        let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
        if w.abs() < 1e-300 {
            return f64::INFINITY;
        }
        let u = (h[(0, 0)] * p.x + h[(0, 1)] * p.y + h[(0, 2)]) / w;
        let v = (h[(1, 0)] * p.x + h[(1, 1)] * p.y + h[(1, 2)]) / w;
        ((u - q.x) * (u - q.x) + (v - q.y) * (v - q.y)).sqrt()
    }
}

/// RANSAC for a homography `src → dst` (see [`ransac`] and [`HomographyEstimator`]).
pub fn ransac_homography(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
    config: &RansacConfig,
) -> Result<RansacResult<Homography>, CalibError> {
    ransac(&HomographyEstimator::new(src, dst)?, config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    type Synthetic = (Vec<Point2<f64>>, Vec<Point2<f64>>, Vec<bool>, Homography);

    /// 500 pairs: inliers = truth + N(0, 1 px) per coordinate on the target, outliers uniform
    /// over the target image. Returns (src, dst, is_inlier, truth).
    pub(crate) fn synthetic(outlier_fraction: f64, seed: u64) -> Synthetic {
        let truth = Homography::from_matrix(Matrix3::new(
            0.9, -0.25, 120.0, 0.08, 1.3, -40.0, 1e-4, 9e-4, 1.0,
        ))
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 500;
        let n_out = (n as f64 * outlier_fraction).round() as usize;
        let mut src = Vec::new();
        let mut dst = Vec::new();
        let mut inlier = Vec::new();
        for i in 0..n {
            let p = Point2::new(rng.random_range(0.0..1280.0), rng.random_range(0.0..720.0));
            let q = truth.apply(p).unwrap();
            src.push(p);
            if i < n_out {
                dst.push(Point2::new(
                    rng.random_range(0.0..1500.0),
                    rng.random_range(0.0..1500.0),
                ));
                inlier.push(false);
            } else {
                let (a, b) = (normal(&mut rng), normal(&mut rng));
                dst.push(Point2::new(q.x + a, q.y + b));
                inlier.push(true);
            }
        }
        (src, dst, inlier, truth)
    }

    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn check(outlier_fraction: f64) {
        let (src, dst, truth_mask, truth) = synthetic(outlier_fraction, 11);
        let r = ransac_homography(&src, &dst, &RansacConfig::new().seed(5)).unwrap();
        // Transfer error against the true map at the true inliers' source points.
        let (mut sum, mut count, mut recovered) = (0.0, 0, 0);
        for i in 0..src.len() {
            if truth_mask[i] {
                let est = r.model.apply(src[i]).unwrap();
                let exact = truth.apply(src[i]).unwrap();
                sum += (est - exact).norm();
                count += 1;
                recovered += usize::from(r.inliers[i]);
            }
        }
        let mean = sum / count as f64;
        let recall = recovered as f64 / count as f64;
        let false_inliers = (0..src.len())
            .filter(|&i| r.inliers[i] && !truth_mask[i])
            .count();
        assert!(
            mean <= 0.3,
            "mean transfer error {mean} px at {outlier_fraction} outliers"
        );
        assert!(recall >= 0.95, "recovered {recall} of the true inliers");
        assert!(false_inliers <= 3, "{false_inliers} outliers accepted");
        assert_eq!(r.inlier_count, r.inliers.iter().filter(|b| **b).count());
        assert!(
            r.rms_error > 0.5 && r.rms_error < 2.0,
            "rms {}",
            r.rms_error
        );
        assert!(r.median_error <= r.rms_error * 1.5);
    }

    #[test]
    fn recovers_the_homography_at_30_percent_outliers() {
        check(0.3);
    }

    #[test]
    fn recovers_the_homography_at_70_percent_outliers() {
        check(0.7);
    }

    #[test]
    fn same_seed_same_result_and_iterations_adapt() {
        let (src, dst, _, _) = synthetic(0.7, 3);
        let cfg = RansacConfig::new().seed(9);
        let a = ransac_homography(&src, &dst, &cfg).unwrap();
        let b = ransac_homography(&src, &dst, &cfg).unwrap();
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.model.matrix(), b.model.matrix());
        assert_eq!(a.iterations, b.iterations);
        // ζ for ε = 0.3, γ = 4, ρ = 0.999 is ≈ 850 (a bit more with the SPRT's α): far below the
        // cap, so the adaptive count stopped the search.
        assert!(a.iterations < 3000, "{} iterations", a.iterations);
        let (src, dst, _, _) = synthetic(0.0, 3);
        let clean = ransac_homography(&src, &dst, &cfg).unwrap();
        assert!(
            clean.iterations < 20,
            "{} iterations at 0 % outliers",
            clean.iterations
        );
    }

    #[test]
    fn iteration_count_follows_eq_iter_count() {
        // log(0.01) / log(1 − 0.5⁴) = 71.4 → 72.
        assert_eq!(required_iterations(0.99, 0.5, 4, 0.0), 72.0);
        assert_eq!(required_iterations(0.99, 1.0, 4, 0.0), 1.0);
        assert!(required_iterations(0.99, 0.0, 4, 0.0).is_infinite());
    }

    #[test]
    fn bad_inputs_are_errors() {
        let p = [Point2::new(0.0, 0.0); 3];
        assert!(matches!(
            ransac_homography(&p, &p, &RansacConfig::new()),
            Err(CalibError::TooFewPoints {
                needed: 4,
                got: 3,
                ..
            })
        ));
        let (src, dst, _, _) = synthetic(0.3, 1);
        assert!(ransac_homography(&src, &dst, &RansacConfig::new().threshold(-1.0)).is_err());
        assert!(ransac_homography(&src, &dst, &RansacConfig::new().confidence(1.0)).is_err());
        // All points on one line: every sample is degenerate.
        let line: Vec<_> = (0..20)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64))
            .collect();
        assert!(matches!(
            ransac_homography(&line, &line, &RansacConfig::new().max_iterations(200)),
            Err(CalibError::EstimationFailed(_))
        ));
    }
}
