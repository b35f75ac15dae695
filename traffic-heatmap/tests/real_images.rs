//! Heat maps on a real satellite image and a real street photo of the same square
//! (shared/data/calib/ben8t_square, 7 hand-picked correspondences).

use image::RgbImage;
use traffic_calib::{Homography, Point2, RadialDistortion};

use traffic_heatmap::render::{self, ColourMap, Corner, RenderOptions};
use traffic_heatmap::{CameraView, HeatMap, HeatSample, Layer};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/ben8t_square"
);

fn load(name: &str) -> RgbImage {
    image::open(format!("{DIR}/{name}"))
        .unwrap_or_else(|e| panic!("{DIR}/{name}: {e}"))
        .to_rgb8()
}

fn pairs() -> (Vec<Point2<f64>>, Vec<Point2<f64>>) {
    let text = std::fs::read_to_string(format!("{DIR}/points.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let pts = |key: &str| -> Vec<Point2<f64>> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| Point2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
            .collect()
    };
    (pts("street_view_points"), pts("satellite_points"))
}

#[test]
fn heat_on_the_satellite_back_projects_onto_the_street_photo() {
    let satellite = load("satellite.png");
    let street = load("street_view.png");
    assert_eq!(satellite.dimensions(), (850, 688));
    assert_eq!(street.dimensions(), (2818, 1074));
    let (street_px, satellite_px) = pairs();
    let g = Homography::fit(&street_px, &satellite_px).unwrap();

    // One pedestrian standing for 10 frames at each satellite point, a 7×7 stamp so the heat is
    // sampled even where the photo compresses the ground.
    let mut heat = HeatMap::builder(850, 688).kernel_size(7).build().unwrap();
    let samples: Vec<HeatSample> = satellite_px
        .iter()
        .map(|s| HeatSample::at_pixel(Layer::Pedestrians, s.x, s.y))
        .collect();
    for _ in 0..10 {
        assert_eq!(heat.add_frame(&samples).unwrap().stamped, 7);
    }
    assert!((heat.total(Layer::Pedestrians) - 70.0).abs() < 1e-3);
    let peak = heat.max_value(Layer::Pedestrians);
    for s in &satellite_px {
        assert_eq!(
            heat.value(Layer::Pedestrians, s.x as usize, s.y as usize),
            Some(peak)
        );
    }

    let [w, h] = [street.width(), street.height()];
    let view = CameraView::new(&g, &RadialDistortion::none(w, h), [w, h], heat.geometry()).unwrap();
    let values = view.project(&heat, Layer::Pedestrians).unwrap();
    let mut checked = 0;
    for (s, clicked) in satellite_px.iter().zip(&street_px) {
        let expected = g.apply_inverse(*s).unwrap();
        // (The hand-clicked point itself is up to ~130 camera px from G⁻¹(s): the 7 pairs are
        // hand-clicked on a panorama, so the fit, not the click, is the ground truth here.)
        let _ = clicked;
        if !(2.0..f64::from(w) - 2.0).contains(&expected.x)
            || !(2.0..f64::from(h) - 2.0).contains(&expected.y)
        {
            continue; // G⁻¹(s) falls off the photo (the left-most point does).
        }
        checked += 1;
        let (cx, cy) = (expected.x.round() as i64, expected.y.round() as i64);
        let mut best = (0i64, 0i64, f32::MIN);
        for y in (cy - 30).max(0)..(cy + 30).min(i64::from(h)) {
            for x in (cx - 30).max(0)..(cx + 30).min(i64::from(w)) {
                let v = values[(y * i64::from(w) + x) as usize];
                if v > best.2 {
                    best = (x, y, v);
                }
            }
        }
        // Satellite pixels per camera pixel around G⁻¹(s): where the photo compresses the
        // ground (> 1), pixel centres straddle the stamp and the peak can only be as close as
        // the sampling allows; where it magnifies (≤ 1) the peak is within 1 camera pixel.
        let at = |dx: f64, dy: f64| g.apply(expected + nalgebra::Vector2::new(dx, dy)).unwrap();
        let footprint = (at(1.0, 0.0) - at(0.0, 0.0))
            .norm()
            .max((at(0.0, 1.0) - at(0.0, 0.0)).norm());
        let seen = view
            .satellite_position(best.0 as u32, best.1 as u32)
            .unwrap();
        let miss_sat = (Point2::new(seen[0], seen[1]) - s).norm();
        eprintln!(
            "s = {s:?}: G⁻¹(s) = ({:.1}, {:.1}), peak ({}, {}), footprint {footprint:.2} sat px/cam px, \
             peak sees {miss_sat:.2} sat px from s, value {:.3} of {peak:.3}",
            expected.x, expected.y, best.0, best.1, best.2
        );
        if footprint <= 1.0 {
            assert!(
                (best.0 as f64 - expected.x).abs() <= 1.0
                    && (best.1 as f64 - expected.y).abs() <= 1.0,
                "peak {best:?} vs G⁻¹(s) = {expected:?}"
            );
        }
        assert!(
            miss_sat <= footprint.max(1.0),
            "peak sees {seen:?}, stamped at {s:?}"
        );
    }
    assert_eq!(checked, 5, "the pink and orange points fall off the photo");

    // Overlays: heat colours the stamped places, the rest of the picture is unchanged.
    let opts = RenderOptions::default().colour_map(ColourMap::Turbo);
    let camera = view
        .overlay(&heat, Layer::Pedestrians, &street, &opts)
        .unwrap();
    let expected = g.apply_inverse(satellite_px[2]).unwrap();
    let (ex, ey) = (expected.x.round() as u32, expected.y.round() as u32);
    assert_ne!(camera.get_pixel(ex, ey), street.get_pixel(ex, ey));
    assert_eq!(camera.get_pixel(5, 5), street.get_pixel(5, 5));

    let mut bev =
        render::overlay_on_satellite(&heat, Layer::Pedestrians, &satellite, &opts).unwrap();
    let (sx, sy) = (satellite_px[0].x as u32, satellite_px[0].y as u32);
    // Full intensity at the peak: 80 % turbo(1) over 20 % satellite.
    let top = ColourMap::Turbo.colour(1.0);
    let base = satellite.get_pixel(sx, sy).0;
    let a = (0.8f32 * 255.0).round() / 255.0;
    for c in 0..3 {
        let want = f32::from(base[c]) * (1.0 - a) + f32::from(top[c]) * a;
        assert!((f32::from(bev.get_pixel(sx, sy).0[c]) - want).abs() <= 1.0);
    }
    render::draw_legend(&mut bev, &opts, peak, Corner::BottomRight).unwrap();
    assert_eq!(bev.dimensions(), (850, 688));
}
