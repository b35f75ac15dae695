//! Drawing primitives for the annotated and BEV videos: lines, boxes, polygons and text labels on
//! RGB images, clipped to the image, allocation-free per primitive.

pub mod font;

use image::{Rgb, RgbImage};

/// Colour of a road user that is moving normally.
pub const COLOUR_MOVING: Rgb<u8> = Rgb([40, 200, 80]);
/// Colour of a parked road user.
pub const COLOUR_PARKED: Rgb<u8> = Rgb([120, 120, 255]);
/// Colour of a speeding road user.
pub const COLOUR_SPEEDING: Rgb<u8> = Rgb([255, 40, 40]);
/// Colour of a pedestrian at collision risk.
pub const COLOUR_RISK: Rgb<u8> = Rgb([255, 150, 0]);
/// Colour of a road user in congestion.
pub const COLOUR_CONGESTED: Rgb<u8> = Rgb([230, 220, 0]);
/// Colour of a road user without a state (no calibration).
pub const COLOUR_PLAIN: Rgb<u8> = Rgb([0, 200, 255]);

/// Blends `colour` into pixel (x, y) with opacity `alpha` (0..1); outside pixels are ignored.
#[inline]
pub fn blend(img: &mut RgbImage, x: i64, y: i64, colour: Rgb<u8>, alpha: f32) {
    if x < 0 || y < 0 || x >= i64::from(img.width()) || y >= i64::from(img.height()) {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    if alpha >= 1.0 {
        *p = colour;
        return;
    }
    for c in 0..3 {
        p[c] = (f32::from(p[c]) * (1.0 - alpha) + f32::from(colour[c]) * alpha).round() as u8;
    }
}

/// A line segment `thickness` pixels wide.
pub fn draw_line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], colour: Rgb<u8>, thickness: u32) {
    if !(a[0].is_finite() && a[1].is_finite() && b[0].is_finite() && b[1].is_finite()) {
        return;
    }
    // Clip absurd coordinates (points behind the camera map far away) to keep the loop bounded.
    let limit = 4.0 * f64::from(img.width().max(img.height()));
    if a.iter().chain(b.iter()).any(|v| v.abs() > limit) {
        return;
    }
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let steps = dx.abs().max(dy.abs()).ceil().max(1.0) as i64;
    let r = i64::from(thickness.max(1)) / 2;
    let lo = -r;
    let hi = i64::from(thickness.max(1)) - 1 - r;
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let x = (a[0] + dx * t).round() as i64;
        let y = (a[1] + dy * t).round() as i64;
        for oy in lo..=hi {
            for ox in lo..=hi {
                blend(img, x + ox, y + oy, colour, 1.0);
            }
        }
    }
}

/// An axis-aligned box outline, corners (x1, y1) and (x2, y2).
pub fn draw_box(img: &mut RgbImage, box_xyxy: [f64; 4], colour: Rgb<u8>, thickness: u32) {
    let [x1, y1, x2, y2] = box_xyxy;
    draw_polygon(
        img,
        &[[x1, y1], [x2, y1], [x2, y2], [x1, y2]],
        colour,
        thickness,
    );
}

/// A closed polygon outline.
pub fn draw_polygon(img: &mut RgbImage, points: &[[f64; 2]], colour: Rgb<u8>, thickness: u32) {
    for i in 0..points.len() {
        draw_line(
            img,
            points[i],
            points[(i + 1) % points.len()],
            colour,
            thickness,
        );
    }
}

/// A filled polygon (even-odd scanline fill) blended with opacity `alpha`.
pub fn fill_polygon(img: &mut RgbImage, points: &[[f64; 2]], colour: Rgb<u8>, alpha: f32) {
    if points.len() < 3
        || points
            .iter()
            .any(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return;
    }
    let h = f64::from(img.height());
    let y_min = points
        .iter()
        .map(|p| p[1])
        .fold(f64::INFINITY, f64::min)
        .max(0.0);
    let y_max = points
        .iter()
        .map(|p| p[1])
        .fold(f64::NEG_INFINITY, f64::max)
        .min(h - 1.0);
    if y_min > y_max {
        return;
    }
    let mut xs: Vec<f64> = Vec::with_capacity(points.len());
    for y in y_min.floor() as i64..=y_max.ceil() as i64 {
        let yc = y as f64 + 0.5;
        xs.clear();
        for i in 0..points.len() {
            let (p, q) = (points[i], points[(i + 1) % points.len()]);
            if (p[1] <= yc && q[1] > yc) || (q[1] <= yc && p[1] > yc) {
                xs.push(p[0] + (yc - p[1]) / (q[1] - p[1]) * (q[0] - p[0]));
            }
        }
        xs.sort_by(f64::total_cmp);
        for pair in xs.chunks(2) {
            if let [x0, x1] = pair {
                let from = x0.round().max(0.0) as i64;
                let to = x1.round().min(f64::from(img.width())) as i64;
                for x in from..to {
                    blend(img, x, y, colour, alpha);
                }
            }
        }
    }
}

/// A text label with a dark background; its top-left corner at (x, y), moved inside the image.
pub fn draw_label(img: &mut RgbImage, x: f64, y: f64, text: &str, colour: Rgb<u8>, scale: u32) {
    let w = font::char_width(scale) * text.chars().count() as u32 + scale;
    let h = font::line_height(scale);
    let max_x = i64::from(img.width()) - i64::from(w);
    let max_y = i64::from(img.height()) - i64::from(h);
    if max_x < 0 || max_y < 0 || !(x.is_finite() && y.is_finite()) {
        return;
    }
    let x0 = (x.round() as i64).clamp(0, max_x);
    let y0 = (y.round() as i64).clamp(0, max_y);
    for yy in y0..y0 + i64::from(h) {
        for xx in x0..x0 + i64::from(w) {
            blend(img, xx, yy, Rgb([0, 0, 0]), 0.6);
        }
    }
    let s = i64::from(scale);
    font::rasterise(text, x0 + s, y0 + s, scale, |px, py| {
        blend(img, px, py, colour, 1.0)
    });
}

/// The satellite image with the road region tinted blue and its border drawn yellow.
pub fn road_overlay(satellite: &RgbImage, road: &traffic_bev::RoadMask) -> RgbImage {
    let mut img = satellite.clone();
    let (w, h) = road.dimensions();
    for y in 0..h.min(img.height()) {
        for x in 0..w.min(img.width()) {
            if road.is_road_px(x, y) {
                blend(
                    &mut img,
                    i64::from(x),
                    i64::from(y),
                    Rgb([40, 90, 255]),
                    0.45,
                );
            }
        }
    }
    for &[x, y] in road.boundary() {
        if x < img.width() && y < img.height() {
            img.put_pixel(x, y, Rgb([255, 230, 0]));
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_outline_lights_its_edges_only() {
        let mut img = RgbImage::new(20, 20);
        draw_box(&mut img, [2.0, 3.0, 12.0, 15.0], Rgb([255, 0, 0]), 1);
        assert_eq!(img.get_pixel(2, 3)[0], 255);
        assert_eq!(img.get_pixel(12, 9)[0], 255);
        assert_eq!(img.get_pixel(7, 15)[0], 255);
        assert_eq!(img.get_pixel(7, 9)[0], 0);
        assert_eq!(img.get_pixel(0, 0)[0], 0);
    }

    #[test]
    fn filled_square_covers_its_area() {
        let mut img = RgbImage::new(20, 20);
        fill_polygon(
            &mut img,
            &[[5.0, 5.0], [15.0, 5.0], [15.0, 15.0], [5.0, 15.0]],
            Rgb([0, 255, 0]),
            1.0,
        );
        let lit = img.pixels().filter(|p| p[1] == 255).count();
        assert_eq!(lit, 100);
    }

    #[test]
    fn half_alpha_blends_halfway() {
        let mut img = RgbImage::from_pixel(1, 1, Rgb([100, 100, 100]));
        blend(&mut img, 0, 0, Rgb([200, 0, 100]), 0.5);
        assert_eq!(img.get_pixel(0, 0).0, [150, 50, 100]);
    }

    #[test]
    fn drawing_outside_does_not_panic() {
        let mut img = RgbImage::new(10, 10);
        draw_line(&mut img, [-50.0, -50.0], [60.0, 60.0], Rgb([1, 2, 3]), 3);
        draw_line(&mut img, [f64::NAN, 0.0], [1.0, 1.0], Rgb([1, 2, 3]), 1);
        draw_label(
            &mut img,
            500.0,
            500.0,
            "toolongforthisimage",
            Rgb([255, 255, 255]),
            1,
        );
        fill_polygon(
            &mut img,
            &[[-5.0, -5.0], [50.0, 0.0], [0.0, 50.0]],
            Rgb([9, 9, 9]),
            1.0,
        );
        assert_eq!(img.get_pixel(0, 0).0, [9, 9, 9]);
    }
}
