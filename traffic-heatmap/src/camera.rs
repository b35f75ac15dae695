//! Back-projection of BEV heat maps into the camera view, `Ĥ = Λ(Ȟ, G⁻¹)` with the lens
//! distortion [§Environment Modelling and Traffic Analysis].

use image::{Rgb, RgbImage};
use traffic_calib::{Calibration, Homography, Point2, RadialDistortion};

use crate::heatmap::{GridGeometry, sample_bilinear};
use crate::render::{Palette, RenderOptions};
use crate::{HeatMap, HeatMapError, Layer};

/// A precomputed per-pixel lookup from a camera image into a heat-map grid.
///
/// For each observed camera pixel `p`: undistort it, map it with `G` (undistorted camera →
/// satellite pixels), convert to cell coordinates and sample the heat map bilinearly. Pixels
/// that do not see the ground plane (on or above the horizon of `G`) get no heat. Building
/// the table once makes each later projection a cheap gather, so one view serves every layer
/// and every frame.
#[derive(Debug, Clone)]
pub struct CameraView {
    camera_size: [u32; 2],
    geometry: GridGeometry,
    /// Cell coordinates `(u, v)` per camera pixel, row-major; NaN where the pixel sees no ground.
    lookup: Vec<[f32; 2]>,
}

impl CameraView {
    /// Builds the lookup for a camera of `camera_size` (width, height) pixels whose undistorted
    /// pixels map to satellite pixels by `camera_to_satellite`, onto the grid `geometry`
    /// (from [`HeatMap::geometry`]).
    ///
    /// The ground side of the horizon is the side of the bottom-centre pixel (a traffic camera
    /// always sees the road at the bottom of its image).
    pub fn new(
        camera_to_satellite: &Homography,
        distortion: &RadialDistortion,
        camera_size: [u32; 2],
        geometry: &GridGeometry,
    ) -> Result<Self, HeatMapError> {
        let [w, h] = camera_size;
        if w == 0 || h == 0 {
            return Err(HeatMapError::ImageSize(format!(
                "camera size must be positive, got {w}×{h}"
            )));
        }
        distortion.validate()?;
        let bottom = distortion.undistort(Point2::new(f64::from(w) / 2.0, f64::from(h) - 1.0));
        let ground_sign = camera_to_satellite.depth_sign(bottom);
        let mut lookup = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            for x in 0..w {
                let q = distortion.undistort(Point2::new(f64::from(x), f64::from(y)));
                let cell = if camera_to_satellite.depth_sign(q) != ground_sign {
                    None
                } else {
                    camera_to_satellite.apply(q).ok().map(|s| {
                        let [u, v] = geometry.pixel_to_cell(s.x, s.y);
                        [u as f32, v as f32]
                    })
                };
                lookup.push(cell.unwrap_or([f32::NAN, f32::NAN]));
            }
        }
        Ok(Self {
            camera_size,
            geometry: *geometry,
            lookup,
        })
    }

    /// The view of a [`Calibration`] (its G, distortion and camera size) onto `geometry`.
    pub fn from_calibration(
        calibration: &Calibration,
        geometry: &GridGeometry,
    ) -> Result<Self, HeatMapError> {
        if calibration.satellite_size != geometry.satellite_size {
            return Err(HeatMapError::GridMismatch(format!(
                "calibration is for a {}×{} satellite image, the heat map for {}×{}",
                calibration.satellite_size[0],
                calibration.satellite_size[1],
                geometry.satellite_size[0],
                geometry.satellite_size[1]
            )));
        }
        Self::new(
            &calibration.camera_to_satellite,
            &calibration.distortion,
            calibration.camera_size,
            geometry,
        )
    }

    /// Camera image size (width, height).
    pub fn camera_size(&self) -> [u32; 2] {
        self.camera_size
    }

    /// How many camera pixels see the ground plane.
    pub fn ground_pixels(&self) -> usize {
        self.lookup.iter().filter(|c| !c[0].is_nan()).count()
    }

    /// The satellite-pixel position a camera pixel sees, `None` above the horizon or off the
    /// image.
    pub fn satellite_position(&self, x: u32, y: u32) -> Option<[f64; 2]> {
        let [w, h] = self.camera_size;
        if x >= w || y >= h {
            return None;
        }
        let [u, v] = self.lookup[(y * w + x) as usize];
        (!u.is_nan()).then(|| self.geometry.cell_to_pixel(f64::from(u), f64::from(v)))
    }

    fn check(&self, heat: &HeatMap) -> Result<(), HeatMapError> {
        if heat.geometry() != &self.geometry {
            return Err(HeatMapError::GridMismatch(format!(
                "camera view was built for a {}×{} grid, the heat map is {}×{}",
                self.geometry.width_cells,
                self.geometry.height_cells,
                heat.geometry().width_cells,
                heat.geometry().height_cells
            )));
        }
        Ok(())
    }

    /// The layer as seen by the camera: one value per camera pixel, row-major (0 where the
    /// pixel sees no ground or falls off the grid).
    pub fn project(&self, heat: &HeatMap, layer: Layer) -> Result<Vec<f32>, HeatMapError> {
        self.check(heat)?;
        let g = &self.geometry;
        let grid = &heat.layers[layer.index()];
        let scale = heat.scale as f32;
        Ok(self
            .lookup
            .iter()
            .map(|&[u, v]| {
                if u.is_nan() {
                    0.0
                } else {
                    sample_bilinear(
                        grid,
                        g.width_cells,
                        g.height_cells,
                        f64::from(u),
                        f64::from(v),
                    ) * scale
                }
            })
            .collect())
    }

    /// The layer blended over a camera frame, coloured on the same scale as the BEV rendering
    /// (the layer's maximum unless `opts` fixes one).
    pub fn overlay(
        &self,
        heat: &HeatMap,
        layer: Layer,
        frame: &RgbImage,
        opts: &RenderOptions,
    ) -> Result<RgbImage, HeatMapError> {
        opts.validate()?;
        if frame.dimensions() != (self.camera_size[0], self.camera_size[1]) {
            return Err(HeatMapError::ImageSize(format!(
                "camera frame is {}×{} but the camera view was built for {}×{}",
                frame.width(),
                frame.height(),
                self.camera_size[0],
                self.camera_size[1]
            )));
        }
        let values = self.project(heat, layer)?;
        let palette = Palette::new(opts, opts.resolved_max(heat, layer));
        let mut out = frame.clone();
        for (px, v) in out.pixels_mut().zip(values) {
            *px = Rgb(palette.blend(px.0, v));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HeatSample;
    use nalgebra::Matrix3;

    /// Satellite → camera: a tilted view (perspective row), so G = its inverse.
    fn satellite_to_camera() -> Homography {
        Homography::from_matrix(Matrix3::new(
            1.2, 0.3, 20.0, 0.05, 0.9, 10.0, 0.0005, 0.001, 1.0,
        ))
        .unwrap()
    }

    #[test]
    fn back_projected_point_lands_where_g_inverse_and_distortion_put_it() {
        let g = satellite_to_camera().inverse();
        let distortion = RadialDistortion::centred(320, 240, -0.15, 0.02);
        let mut heat = HeatMap::builder(200, 200).build().unwrap();
        let view = CameraView::new(&g, &distortion, [320, 240], heat.geometry()).unwrap();
        for s in [[100.0, 80.0], [40.0, 150.0], [170.0, 30.0]] {
            heat.clear();
            heat.add_frame(&[HeatSample::at_pixel(Layer::Pedestrians, s[0], s[1])])
                .unwrap();
            let expected = distortion
                .distort(g.apply_inverse(Point2::new(s[0], s[1])).unwrap())
                .unwrap();
            let values = view.project(&heat, Layer::Pedestrians).unwrap();
            let (mut best, mut best_v) = (0usize, 0.0f32);
            let (mut sx, mut sy, mut sw) = (0.0f64, 0.0f64, 0.0f64);
            for (i, &v) in values.iter().enumerate() {
                if v > best_v {
                    (best, best_v) = (i, v);
                }
                let (x, y) = ((i % 320) as f64, (i / 320) as f64);
                sx += x * f64::from(v);
                sy += y * f64::from(v);
                sw += f64::from(v);
            }
            let (bx, by) = ((best % 320) as f64, (best / 320) as f64);
            assert!(
                (bx - expected.x).abs() <= 1.0 && (by - expected.y).abs() <= 1.0,
                "peak ({bx}, {by}) vs expected {expected:?}"
            );
            let (cx, cy) = (sx / sw, sy / sw);
            assert!(
                (cx - expected.x).hypot(cy - expected.y) < 0.5,
                "centroid ({cx:.2}, {cy:.2}) vs expected {expected:?}"
            );
            // The peak sees (almost) the stamp's centre value.
            assert!(best_v > 0.5 * heat.kernel().weights()[4]);
        }
    }

    #[test]
    fn calibration_view_matches_metres_to_camera() {
        use traffic_calib::CalibrationMethod;
        let calib = Calibration::new(
            satellite_to_camera().inverse(),
            RadialDistortion::centred(320, 240, 0.1, 0.0),
            0.05,
            [320, 240],
            [200, 200],
            CalibrationMethod::Given,
        )
        .unwrap();
        let mut heat = HeatMap::builder_for_calibration(&calib).build().unwrap();
        assert_eq!(heat.geometry().metres_per_pixel, Some(0.05));
        // 5 m, 4 m = satellite pixel (100, 80).
        heat.add_frame(&[HeatSample::at_metres(Layer::Speeding, 5.0, 4.0)])
            .unwrap();
        let view = CameraView::from_calibration(&calib, heat.geometry()).unwrap();
        let expected = calib.metres_to_camera(Point2::new(5.0, 4.0)).unwrap();
        let values = view.project(&heat, Layer::Speeding).unwrap();
        let best = (0..values.len())
            .max_by(|&a, &b| values[a].total_cmp(&values[b]))
            .unwrap();
        let (bx, by) = ((best % 320) as f64, (best / 320) as f64);
        assert!(
            (bx - expected.x).abs() <= 1.0 && (by - expected.y).abs() <= 1.0,
            "peak ({bx}, {by}) vs {expected:?}"
        );
        let other = HeatMap::builder(100, 100).build().unwrap();
        assert!(CameraView::from_calibration(&calib, other.geometry()).is_err());
    }

    #[test]
    fn identity_camera_samples_the_grid_directly() {
        let mut heat = HeatMap::builder(40, 30).cell_size_px(2.0).build().unwrap();
        heat.add_frame(&[HeatSample::at_pixel(Layer::Congestion, 10.5, 8.5)])
            .unwrap();
        let view = CameraView::new(
            &Homography::identity(),
            &RadialDistortion::none(40, 30),
            [40, 30],
            heat.geometry(),
        )
        .unwrap();
        assert_eq!(view.ground_pixels(), 1200);
        let values = view.project(&heat, Layer::Congestion).unwrap();
        for (x, y) in [(10u32, 8u32), (11, 9), (3, 20)] {
            let [u, v] = heat.geometry().pixel_to_cell(f64::from(x), f64::from(y));
            let want = heat.sample(Layer::Congestion, u, v);
            assert_eq!(values[(y * 40 + x) as usize], want);
        }
        // Pixel (10.5, 8.5) is cell (5, 4)'s centre: camera pixel (10, 8) is a quarter cell off.
        assert_eq!(view.satellite_position(10, 8), Some([10.0, 8.0]));
    }

    #[test]
    fn pixels_above_the_horizon_get_no_heat() {
        // w = 1 − 0.0101·y: camera rows y ≤ 99 are beyond the horizon (w > 0 there, while the
        // bottom row has w < 0); on the ground x' = x/(0.0101·y − 1), y' = y/(0.0101·y − 1).
        let g = Homography::from_matrix(Matrix3::new(
            -1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, -0.0101, 1.0,
        ))
        .unwrap();
        let mut heat = HeatMap::builder(2000, 2000)
            .cell_size_px(4.0)
            .build()
            .unwrap();
        heat.add_frame(&[HeatSample::at_pixel(Layer::Pedestrians, 50.0, 200.0)])
            .unwrap();
        let view = CameraView::new(
            &g,
            &RadialDistortion::none(160, 240),
            [160, 240],
            heat.geometry(),
        )
        .unwrap();
        assert_eq!(view.ground_pixels(), 160 * 140);
        assert_eq!(view.satellite_position(5, 99), None);
        let p = view.satellite_position(5, 100).unwrap();
        // Cell coordinates are f32: ~1e-3 px at 10 000 px.
        assert!(
            (p[0] - 500.0).abs() < 1e-2 && (p[1] - 10_000.0).abs() < 1e-2,
            "{p:?}"
        );
        let values = view.project(&heat, Layer::Pedestrians).unwrap();
        assert!(values.iter().all(|v| v.is_finite()));
        assert!(values[..160 * 100].iter().all(|&v| v == 0.0));
        // (50, 200) on the satellite is seen at y = 200/1.0202 ≈ 196.04, x = 50·0.98 ≈ 49.0.
        assert!(values[196 * 160 + 49] > 0.0);
    }

    #[test]
    fn overlay_checks_sizes_and_grids() {
        let heat = HeatMap::builder(50, 50).build().unwrap();
        let view = CameraView::new(
            &Homography::identity(),
            &RadialDistortion::none(20, 10),
            [20, 10],
            heat.geometry(),
        )
        .unwrap();
        let opts = RenderOptions::default();
        let frame = RgbImage::from_pixel(20, 10, Rgb([7, 8, 9]));
        let out = view.overlay(&heat, Layer::Speeding, &frame, &opts).unwrap();
        assert_eq!(out, frame, "an empty layer leaves the frame untouched");
        assert!(
            view.overlay(&heat, Layer::Speeding, &RgbImage::new(21, 10), &opts)
                .is_err()
        );
        let other = HeatMap::builder(60, 50).build().unwrap();
        assert!(matches!(
            view.project(&other, Layer::Speeding),
            Err(HeatMapError::GridMismatch(_))
        ));
    }
}
