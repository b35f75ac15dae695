//! Fitting the radial distortion to vehicle trajectories (paper eq. Radial4): vehicles drive
//! straight, so after the right correction every trajectory lies on a line. A (1+λ)-evolution
//! strategy searches (k1, k2).

use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{CalibError, Point2, RadialDistortion};

/// Settings of [`fit_radial_distortion`]; the defaults follow the paper (λ = 8).
///
/// **Rejection rule.** A trajectory is used only if it has at least `min_points` points, its
/// extent (the spread along its principal axis, end to end) is at least `min_extent_fraction`
/// of the image diagonal, and it is straight enough as observed: the RMS distance of its points
/// to their own total-least-squares line is at most `max_bend_fraction` of its extent. Short
/// tracks carry no curvature information; turning vehicles violate the straight-line premise.
/// The default 5 % bend allows the curvature that strong lens distortion gives a straight road
/// (≈ 3 % of the extent for k1 = −0.25 at the image border) but rejects turns (≈ 15–20 %).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistortionFitConfig {
    /// Offspring per generation (λ).
    pub lambda: usize,
    /// Upper bound on generations.
    pub max_generations: usize,
    /// Initial mutation step σ for k1 (k2 uses the same σ).
    pub initial_step: f64,
    /// Stop when σ falls below this.
    pub min_step: f64,
    /// Seed of the mutations.
    pub seed: u64,
    /// Fewest points a trajectory needs.
    pub min_points: usize,
    /// Smallest extent, as a fraction of the image diagonal.
    pub min_extent_fraction: f64,
    /// Largest RMS distance to its own line, as a fraction of the trajectory's extent.
    pub max_bend_fraction: f64,
    /// Whether k2 is fitted (else held at 0).
    pub fit_k2: bool,
}

impl Default for DistortionFitConfig {
    fn default() -> Self {
        Self {
            lambda: 8,
            max_generations: 400,
            initial_step: 0.05,
            min_step: 1e-7,
            seed: 0,
            min_points: 5,
            min_extent_fraction: 0.1,
            max_bend_fraction: 0.05,
            fit_k2: true,
        }
    }
}

/// The result of [`fit_radial_distortion`].
#[derive(Debug, Clone, PartialEq)]
pub struct DistortionFit {
    /// The fitted model (centre = image centre, radius normalised by the diagonal).
    pub distortion: RadialDistortion,
    /// `used[i]` tells whether trajectory i passed the rejection rule.
    pub used: Vec<bool>,
    /// RMS distance (pixels) of the used trajectories' points to their own lines, uncorrected.
    pub initial_rms_px: f64,
    /// The same after correction with `distortion`.
    pub final_rms_px: f64,
    /// Generations run.
    pub generations: usize,
}

/// Principal-axis statistics of a point set: (smallest, largest) eigenvalue of the scatter sum.
fn scatter_eigen(points: impl Iterator<Item = Point2<f64>> + Clone) -> (f64, f64, usize) {
    let mut n = 0usize;
    let mut c = Vector2::zeros();
    for p in points.clone() {
        c += p.coords;
        n += 1;
    }
    if n == 0 {
        return (0.0, 0.0, 0);
    }
    c /= n as f64;
    let mut s = Matrix2::zeros();
    for p in points {
        let d = p.coords - c;
        s += d * d.transpose();
    }
    // Closed-form eigenvalues of a symmetric 2×2.
    let (a, b, d) = (s[(0, 0)], s[(0, 1)], s[(1, 1)]);
    let mean = 0.5 * (a + d);
    let disc = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    ((mean - disc).max(0.0), mean + disc, n)
}

/// Extent of a trajectory along its principal axis (pixels).
fn extent(points: &[Point2<f64>]) -> f64 {
    let (_, hi, n) = scatter_eigen(points.iter().copied());
    if n < 2 {
        return 0.0;
    }
    // Project on the major axis and take max − min.
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / n as f64;
    let mut s = Matrix2::zeros();
    for p in points {
        let d = p.coords - c;
        s += d * d.transpose();
    }
    let axis = if s[(0, 1)].abs() > 1e-300 {
        Vector2::new(hi - s[(1, 1)], s[(0, 1)]).normalize()
    } else if s[(0, 0)] >= s[(1, 1)] {
        Vector2::new(1.0, 0.0)
    } else {
        Vector2::new(0.0, 1.0)
    };
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let t = (p.coords - c).dot(&axis);
            (lo.min(t), hi.max(t))
        });
    hi - lo
}

/// Whether the factor 1 + k1 r² + k2 r⁴ keeps the correction positive and monotonic up to the
/// image corners (else the model folds the image and is rejected).
fn is_admissible(d: &RadialDistortion, max_r: f64) -> bool {
    (0..=20).all(|i| {
        let s = max_r * i as f64 / 20.0;
        let s2 = s * s;
        1.0 + d.k1 * s2 + d.k2 * s2 * s2 > 0.05
            && 1.0 + 3.0 * d.k1 * s2 + 5.0 * d.k2 * s2 * s2 > 0.05
    })
}

/// Paper eq. Radial4 made scale-free: Σ over trajectories of (smallest / largest principal
/// spread) of the corrected points, i.e. each trajectory's squared distances to its own TLS line
/// relative to its squared length, so shrinking the image cannot lower the cost.
fn cost(d: &RadialDistortion, trajectories: &[&[Point2<f64>]]) -> f64 {
    trajectories
        .iter()
        .map(|t| {
            let (lo, hi, _) = scatter_eigen(t.iter().map(|p| d.undistort(*p)));
            if hi > 0.0 { lo / hi } else { 0.0 }
        })
        .sum()
}

fn rms_to_lines(d: &RadialDistortion, trajectories: &[&[Point2<f64>]]) -> f64 {
    let (mut sse, mut n) = (0.0, 0usize);
    for t in trajectories {
        let (lo, _, m) = scatter_eigen(t.iter().map(|p| d.undistort(*p)));
        sse += lo;
        n += m;
    }
    if n == 0 { 0.0 } else { (sse / n as f64).sqrt() }
}

/// A standard normal draw (Box–Muller), so the crate needs no distribution library.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Fits the radial distortion of a `camera_size` image to vehicle trajectories (observed pixel
/// positions, e.g. box ground points of each track) with a (1+λ)-ES and step-size adaptation
/// (σ grows ×1.5 after a generation that improves on the parent, shrinks ×0.82 otherwise: the
/// 1/5 success rule for λ = 8). The centre is held at the image centre.
///
/// Fails when fewer than two trajectories pass the rejection rule of [`DistortionFitConfig`].
pub fn fit_radial_distortion(
    trajectories: &[Vec<Point2<f64>>],
    camera_size: [u32; 2],
    config: &DistortionFitConfig,
) -> Result<DistortionFit, CalibError> {
    if config.lambda == 0 {
        return Err(CalibError::InvalidInput {
            what: "ES lambda",
            message: "must be at least 1 offspring per generation".into(),
        });
    }
    let start = RadialDistortion::centred(camera_size[0], camera_size[1], 0.0, 0.0);
    start.validate()?;
    let diagonal = start.diagonal;
    let used: Vec<bool> = trajectories
        .iter()
        .map(|t| {
            if t.len() < config.min_points.max(3)
                || t.iter().any(|p| !(p.x.is_finite() && p.y.is_finite()))
            {
                return false;
            }
            let e = extent(t);
            if e < config.min_extent_fraction * diagonal {
                return false;
            }
            let (lo, _, n) = scatter_eigen(t.iter().copied());
            (lo / n as f64).sqrt() <= config.max_bend_fraction * e
        })
        .collect();
    let kept: Vec<&[Point2<f64>]> = trajectories
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(t, _)| t.as_slice())
        .collect();
    if kept.len() < 2 {
        return Err(CalibError::TooFewPoints {
            what: "usable trajectories for the distortion fit (long and straight enough; see DistortionFitConfig)",
            needed: 2,
            got: kept.len(),
        });
    }
    // Largest normalised radius a used point has: admissibility is checked up to there.
    let max_r = kept
        .iter()
        .flat_map(|t| t.iter())
        .map(|p| (p.x - start.centre[0]).hypot(p.y - start.centre[1]) / diagonal)
        .fold(0.0, f64::max)
        .max(0.5);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut parent = start;
    let mut parent_cost = cost(&parent, &kept);
    let mut sigma = config.initial_step;
    let mut generations = 0;
    while generations < config.max_generations && sigma > config.min_step {
        generations += 1;
        let mut best: Option<(RadialDistortion, f64)> = None;
        for _ in 0..config.lambda {
            let mut child = parent;
            child.k1 += sigma * gaussian(&mut rng);
            if config.fit_k2 {
                child.k2 += sigma * gaussian(&mut rng);
            }
            if !is_admissible(&child, max_r) {
                continue;
            }
            let c = cost(&child, &kept);
            if best.as_ref().is_none_or(|(_, b)| c < *b) {
                best = Some((child, c));
            }
        }
        match best {
            Some((child, c)) if c < parent_cost => {
                parent = child;
                parent_cost = c;
                sigma *= 1.5;
            }
            _ => sigma *= 0.82,
        }
    }
    Ok(DistortionFit {
        initial_rms_px: rms_to_lines(&start, &kept),
        final_rms_px: rms_to_lines(&parent, &kept),
        distortion: parent,
        used,
        generations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight roads across a 1280×720 image, observed through a lens with known k1, k2.
    fn distorted_trajectories(truth: &RadialDistortion) -> Vec<Vec<Point2<f64>>> {
        let mut out = Vec::new();
        for (a, b) in [
            ((40.0, 60.0), (1240.0, 120.0)),
            ((30.0, 650.0), (1250.0, 600.0)),
            ((80.0, 700.0), (700.0, 20.0)),
            ((1200.0, 700.0), (500.0, 30.0)),
            ((60.0, 360.0), (1220.0, 420.0)),
            ((100.0, 200.0), (1100.0, 690.0)),
        ] {
            let t: Vec<Point2<f64>> = (0..25)
                .map(|i| {
                    let s = i as f64 / 24.0;
                    let q = Point2::new(a.0 + s * (b.0 - a.0), a.1 + s * (b.1 - a.1));
                    truth.distort(q).unwrap()
                })
                .collect();
            out.push(t);
        }
        out
    }

    #[test]
    fn es_recovers_k1_and_straightens_trajectories() {
        let truth = RadialDistortion::centred(1280, 720, -0.25, 0.05);
        let mut trajectories = distorted_trajectories(&truth);
        // A turning vehicle and a short track: both must be rejected.
        trajectories.push(
            (0..20)
                .map(|i| {
                    let a = i as f64 / 19.0 * std::f64::consts::FRAC_PI_2;
                    Point2::new(300.0 + 250.0 * a.cos(), 300.0 + 250.0 * a.sin())
                })
                .collect(),
        );
        trajectories.push(vec![
            Point2::new(600.0, 300.0),
            Point2::new(610.0, 301.0),
            Point2::new(620.0, 302.0),
        ]);
        let fit =
            fit_radial_distortion(&trajectories, [1280, 720], &DistortionFitConfig::default())
                .unwrap();
        assert_eq!(fit.used, [true, true, true, true, true, true, false, false]);
        let k1 = fit.distortion.k1;
        assert!(
            (k1 - truth.k1).abs() <= 0.05 * truth.k1.abs(),
            "k1 {k1} vs {}",
            truth.k1
        );
        assert!(
            fit.final_rms_px * 10.0 <= fit.initial_rms_px,
            "rms {} -> {}",
            fit.initial_rms_px,
            fit.final_rms_px
        );
    }

    #[test]
    fn same_seed_same_fit_and_too_few_tracks_is_an_error() {
        let truth = RadialDistortion::centred(1280, 720, 0.15, 0.0);
        let t = distorted_trajectories(&truth);
        let cfg = DistortionFitConfig {
            seed: 7,
            ..Default::default()
        };
        let a = fit_radial_distortion(&t, [1280, 720], &cfg).unwrap();
        let b = fit_radial_distortion(&t, [1280, 720], &cfg).unwrap();
        assert_eq!(a, b);
        assert!(matches!(
            fit_radial_distortion(&t[..1], [1280, 720], &cfg),
            Err(CalibError::TooFewPoints {
                needed: 2,
                got: 1,
                ..
            })
        ));
    }
}
