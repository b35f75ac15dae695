//! The calibration overlay: the camera background warped into the satellite frame and blended
//! with it, inlier matches drawn, so a person can judge `G` at a glance.

use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_hollow_circle_mut, draw_line_segment_mut};
use rayon::prelude::*;

use super::calibrate::PointMatch;
use crate::{Calibration, Point2};

fn bilinear(img: &RgbImage, x: f64, y: f64) -> Option<[f64; 3]> {
    let (w, h) = (f64::from(img.width()), f64::from(img.height()));
    if !(x >= 0.0 && y >= 0.0 && x <= w - 1.0 && y <= h - 1.0)
        || img.width() < 2
        || img.height() < 2
    {
        return None;
    }
    let x0 = (x.floor() as u32).min(img.width() - 2);
    let y0 = (y.floor() as u32).min(img.height() - 2);
    let (fx, fy) = (x - f64::from(x0), y - f64::from(y0));
    let p = |i: u32, j: u32| img.get_pixel(i, j).0;
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let a = f64::from(p(x0, y0)[c]) * (1.0 - fx) + f64::from(p(x0 + 1, y0)[c]) * fx;
        let b = f64::from(p(x0, y0 + 1)[c]) * (1.0 - fx) + f64::from(p(x0 + 1, y0 + 1)[c]) * fx;
        *o = a * (1.0 - fy) + b * fy;
    }
    Some(out)
}

/// Draws the calibration over the satellite image: where the camera sees the ground its
/// background (distortion included) is blended 50/50 over the satellite image, elsewhere the
/// satellite image is dimmed; each inlier is a green circle at its satellite point with a
/// yellow line to where `G` maps its camera point, each outlier a small red circle.
///
/// `matches` may be empty (e.g. for a manual calibration). The output has the satellite's size.
pub fn calibration_overlay(
    background: &RgbImage,
    satellite: &RgbImage,
    calibration: &Calibration,
    matches: &[PointMatch],
) -> RgbImage {
    let g = &calibration.camera_to_satellite;
    let d = &calibration.distortion;
    // The side of the horizon the camera sees the ground on: that of the image's bottom centre.
    let bottom = Point2::new(
        f64::from(background.width()) / 2.0,
        f64::from(background.height()) - 1.0,
    );
    let ground_side = g.depth_sign(d.undistort(bottom));
    let inv = g.inverse();
    let (sw, sh) = satellite.dimensions();
    let mut out = satellite.clone();
    out.par_chunks_mut(sw as usize * 3)
        .enumerate()
        .for_each(|(y, row)| {
            for x in 0..sw as usize {
                let s = Point2::new(x as f64 + 0.5, y as f64 + 0.5);
                let seen = inv.apply(s).ok().and_then(|q| {
                    if g.depth_sign(q) != ground_side {
                        return None;
                    }
                    let p = if d.is_identity() {
                        Some(q)
                    } else {
                        d.distort(q).ok()
                    };
                    // Continuous coordinates → the sampler's centres at integers.
                    p.and_then(|p| bilinear(background, p.x - 0.5, p.y - 0.5))
                });
                let px = &mut row[3 * x..3 * x + 3];
                match seen {
                    Some(c) => {
                        for k in 0..3 {
                            px[k] = (0.5 * f64::from(px[k]) + 0.5 * c[k]).round() as u8;
                        }
                    }
                    None => {
                        for v in px.iter_mut() {
                            *v = (f64::from(*v) * 0.55) as u8;
                        }
                    }
                }
            }
        });
    let _ = sh;
    for m in matches {
        let (sx, sy) = (m.satellite.x as f32 - 0.5, m.satellite.y as f32 - 0.5);
        if m.inlier {
            if let Ok(p) = g.apply(m.camera_undistorted) {
                draw_line_segment_mut(
                    &mut out,
                    (sx, sy),
                    (p.x as f32 - 0.5, p.y as f32 - 0.5),
                    Rgb([255, 230, 0]),
                );
            }
            draw_hollow_circle_mut(
                &mut out,
                (sx.round() as i32, sy.round() as i32),
                3,
                Rgb([0, 255, 0]),
            );
        } else {
            draw_hollow_circle_mut(
                &mut out,
                (sx.round() as i32, sy.round() as i32),
                1,
                Rgb([255, 40, 40]),
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CalibrationMethod, Homography, RadialDistortion};
    use nalgebra::Matrix3;

    #[test]
    fn blends_where_the_camera_sees_and_dims_elsewhere() {
        let background = RgbImage::from_pixel(64, 48, Rgb([200, 0, 0]));
        let satellite = RgbImage::from_pixel(100, 100, Rgb([100, 100, 100]));
        // Camera pixel (x, y) lies at satellite (x + 10, y + 20).
        let g =
            Homography::from_matrix(Matrix3::new(1.0, 0.0, 10.0, 0.0, 1.0, 20.0, 0.0, 0.0, 1.0))
                .unwrap();
        let cal = Calibration::new(
            g,
            RadialDistortion::none(64, 48),
            0.1,
            [64, 48],
            [100, 100],
            CalibrationMethod::SgIpm,
        )
        .unwrap();
        let m = PointMatch {
            camera: Point2::new(40.0, 30.0),
            camera_undistorted: Point2::new(40.0, 30.0),
            satellite: Point2::new(50.0, 50.0),
            descriptor_distance: 0.0,
            error_px: 0.0,
            inlier: true,
        };
        let out = calibration_overlay(&background, &satellite, &cal, &[m]);
        assert_eq!(out.dimensions(), (100, 100));
        assert_eq!(out.get_pixel(30, 40).0, [150, 50, 50]);
        assert_eq!(out.get_pixel(5, 5).0, [55, 55, 55]);
        assert_eq!(out.get_pixel(53, 50).0, [0, 255, 0]);
    }
}
