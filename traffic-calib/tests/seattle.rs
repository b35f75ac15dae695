//! Manual GPS calibration on the hand-picked Seattle traffic-camera points
//! (shared/data/calib/seattle), against OpenCV's least-squares homography on the same metres.

use traffic_calib::{GpsTarget, LatLon, ManualCalibration, Point2};

const POINTS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/calib/seattle/points.json"
);

/// In-sample median residual (metres) of `cv2.findHomography(pixels, metres, 0)` per camera, from
/// benches/scripts/calib_seattle_opencv.py (OpenCV 4.11.0, same WGS84 local frame).
const OPENCV_MEDIAN_M: [(&str, f64); 3] = [
    ("1", 2.348888096419018),
    ("2", 1.8843592908694216),
    ("5", 1.8176202742232022),
];

fn camera(json: &serde_json::Value, id: &str) -> (Vec<Point2<f64>>, Vec<LatLon>) {
    let c = &json["cameras"][id];
    let px = c["pixels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| Point2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    let ll = c["latlon"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| LatLon::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    (px, ll)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[test]
fn median_residual_is_no_worse_than_opencv_least_squares() {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(POINTS).unwrap()).unwrap();
    for (id, opencv_median_m) in OPENCV_MEDIAN_M {
        let (px, ll) = camera(&json, id);
        let fit = ManualCalibration::new(image_size(id))
            .from_lat_lon(
                &px,
                &ll,
                GpsTarget::LocalGrid {
                    metres_per_pixel: 0.05,
                    margin_m: 10.0,
                },
            )
            .unwrap();
        let ours = median(fit.residuals_m());
        eprintln!("camera {id}: median {ours:.4} m (OpenCV {opencv_median_m:.4} m)");
        assert!(
            ours <= opencv_median_m * (1.0 + 1e-3),
            "camera {id}: our median {ours} m > OpenCV {opencv_median_m} m"
        );
        // Hand-clicked points: metres of error, not tens.
        assert!(ours > 0.3 && ours < 3.0, "camera {id}: {ours}");
        let q = fit.calibration.quality.unwrap();
        assert_eq!(q.correspondences, px.len());
    }
}

/// Frame sizes of the Seattle stills (seattle2.jpg is 512×512, the others 1280×720).
fn image_size(id: &str) -> [u32; 2] {
    if id == "2" { [512, 512] } else { [1280, 720] }
}
