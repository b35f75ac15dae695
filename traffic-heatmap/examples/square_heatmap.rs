//! Renders every kind of output of this crate on the real satellite image and street photo of
//! shared/data/calib/ben8t_square, with synthetic pedestrians and vehicles walking across it.
//!
//! `cargo run -p traffic-heatmap --example square_heatmap -- OUT_DIR`

use std::error::Error;

use traffic_calib::{Homography, Point2, RadialDistortion};
use traffic_heatmap::render::{self, ColourMap, Corner, Normalisation, RenderOptions};
use traffic_heatmap::{CameraView, FrameSummary, HeatMap, HeatSample, Interval, Layer, TimeSeries};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/ben8t_square"
);

fn main() -> Result<(), Box<dyn Error>> {
    let out = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "heatmap_demo".into()),
    );
    std::fs::create_dir_all(&out)?;
    let satellite = image::open(format!("{DIR}/satellite.png"))?.to_rgb8();
    let street = image::open(format!("{DIR}/street_view.png"))?.to_rgb8();
    let text = std::fs::read_to_string(format!("{DIR}/points.json"))?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let pts = |key: &str| -> Vec<Point2<f64>> {
        v[key]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|p| Some(Point2::new(p[0].as_f64()?, p[1].as_f64()?)))
            .collect()
    };
    let (street_px, satellite_px) = (pts("street_view_points"), pts("satellite_points"));
    let g = Homography::fit(&street_px, &satellite_px)?;

    // Vehicles drive the polyline through the tagged points; pedestrians cross it.
    let mut heat = HeatMap::builder(satellite.width(), satellite.height())
        .kernel_size(7)
        .build()?;
    let mut series = TimeSeries::with_columns(["car", "pedestrian"], ["speeding"]);
    let fps = 10.0;
    for f in 0..1200u64 {
        let t = f as f64 / fps;
        let mut summary = FrameSummary::new(f, t);
        let mut samples = Vec::new();
        for k in 0..4 {
            let u = ((t * 0.05 + k as f64 * 0.25) % 1.0) * (satellite_px.len() - 1) as f64;
            let (i, a) = (u.floor() as usize, u.fract());
            let p = satellite_px[i] + (satellite_px[i + 1] - satellite_px[i]) * a;
            let speed_mps = 8.0 + 4.0 * (t * 0.1 + k as f64).sin();
            samples.push(HeatSample::at_pixel(Layer::MovingVehicles, p.x, p.y));
            summary.add_road_user("car", true);
            summary.add_moving_vehicle(speed_mps);
            if speed_mps > 11.0 {
                samples.push(HeatSample::at_pixel(Layer::Speeding, p.x, p.y));
                summary.add_event("speeding");
            }
        }
        let walkers = 1 + (f / 300) as usize;
        for k in 0..walkers {
            let s = ((t * 0.02 + k as f64 * 0.37) % 1.0) * 400.0;
            let (x, y) = (250.0 + s * 0.6, 200.0 + s * 0.9);
            samples.push(HeatSample::at_pixel(Layer::Pedestrians, x, y));
            summary.add_road_user("pedestrian", false);
        }
        heat.add_frame(&samples)?;
        series.push(summary)?;
    }
    heat.save(out.join("heat.tnhm"))?;

    for (layer, opts) in [
        (Layer::MovingVehicles, RenderOptions::default()),
        (
            Layer::Pedestrians,
            RenderOptions::default()
                .colour_map(ColourMap::Viridis)
                .normalisation(Normalisation::log()),
        ),
        (Layer::Speeding, RenderOptions::default()),
    ] {
        let max = opts.resolved_max(&heat, layer);
        let mut bev = render::overlay_on_satellite(&heat, layer, &satellite, &opts)?;
        render::draw_legend(&mut bev, &opts, max, Corner::TopRight)?;
        bev.save(out.join(format!("bev_{}.png", layer.name())))?;
        let view = CameraView::new(
            &g,
            &RadialDistortion::none(street.width(), street.height()),
            [street.width(), street.height()],
            heat.geometry(),
        )?;
        let mut cam = view.overlay(&heat, layer, &street, &opts)?;
        render::draw_legend(&mut cam, &opts, max, Corner::TopRight)?;
        cam.save(out.join(format!("camera_{}.png", layer.name())))?;
        std::fs::write(
            out.join(format!("legend_{}.svg", layer.name())),
            render::legend_svg(&opts, max, layer.title(), "stamps per cell"),
        )?;
    }
    series.save_csv(Interval::Second, out.join("timeseries_second.csv"))?;
    series.save_csv(Interval::Minute, out.join("timeseries_minute.csv"))?;
    series
        .counts_chart(Interval::Second)
        .save(out.join("counts.svg"))?;
    series
        .speed_chart(Interval::Second)
        .save(out.join("speed.svg"))?;
    series
        .events_chart(Interval::Second)
        .save(out.join("events.svg"))?;
    println!("wrote {}", out.display());
    Ok(())
}
