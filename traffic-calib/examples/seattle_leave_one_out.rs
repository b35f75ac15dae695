//! Leave-one-out residuals of the manual GPS calibration of the Seattle cameras.
//!
//! For every hand-picked point the homography is fitted to the other points and the point's own
//! ground error (metres) is printed — what to expect at a point the calibration has not seen.
//!
//! Run: `cargo run -p traffic-calib --example seattle_leave_one_out [path/to/points.json]`

use traffic_calib::{GpsTarget, LatLon, ManualCalibration, Point2, leave_one_out_errors};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/data/calib/seattle/points.json"
        )
        .to_owned()
    });
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    let cameras = json["cameras"]
        .as_object()
        .ok_or("points.json has no `cameras` object")?;
    for (id, cam) in cameras {
        let num = |v: &serde_json::Value, k: usize| v[k].as_f64().ok_or("not a number");
        let mut px = Vec::new();
        for p in cam["pixels"].as_array().ok_or("no pixels")? {
            px.push(Point2::new(num(p, 0)?, num(p, 1)?));
        }
        let mut ll = Vec::new();
        for p in cam["latlon"].as_array().ok_or("no latlon")? {
            ll.push(LatLon::new(num(p, 0)?, num(p, 1)?));
        }
        let fit = ManualCalibration::new(image_size(id)).from_lat_lon(
            &px,
            &ll,
            GpsTarget::LocalGrid {
                metres_per_pixel: 0.05,
                margin_m: 10.0,
            },
        )?;
        let iota = fit.calibration.metres_per_pixel;
        let loo = leave_one_out_errors(&px, &fit.satellite_px)?;
        println!(
            "camera {id} ({}): {} points",
            cam["address"].as_str().unwrap_or("?"),
            px.len()
        );
        println!("  point  pixel            in-sample m  leave-one-out m");
        for (i, (p, e_in)) in px.iter().zip(fit.residuals_m()).enumerate() {
            let e_out = loo[i].map_or("degenerate".to_owned(), |e| format!("{:.2}", e * iota));
            println!(
                "  {i:>5}  ({:>5.0}, {:>4.0})   {e_in:>10.2}  {e_out:>15}",
                p.x, p.y
            );
        }
    }
    Ok(())
}

/// Frame sizes of the Seattle stills (seattle2.jpg is 512×512, the others 1280×720).
fn image_size(id: &str) -> [u32; 2] {
    if id == "2" { [512, 512] } else { [1280, 720] }
}
