//! Geographic coordinates: a local east–north metre frame and georeferenced satellite images.

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};

use crate::{CalibError, Point2};

/// WGS84 semi-major axis, metres.
const WGS84_A: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_141_316e-3;
/// Web Mercator (EPSG:3857) sphere radius, metres.
const WEB_MERCATOR_R: f64 = 6_378_137.0;

/// A WGS84 position in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatLon {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
}

impl LatLon {
    /// A position from latitude and longitude in degrees.
    pub fn new(lat_deg: f64, lon_deg: f64) -> Self {
        Self { lat_deg, lon_deg }
    }

    fn validate(&self, index: usize) -> Result<(), CalibError> {
        if !(self.lat_deg.is_finite() && self.lon_deg.is_finite()) {
            return Err(CalibError::NonFinitePoint {
                what: "(lat, lon) position",
                index,
                x: self.lat_deg,
                y: self.lon_deg,
            });
        }
        let problem = if self.lat_deg.abs() > 90.0 {
            format!(
                "latitude {} is outside −90…90 degrees (is it [lat, lon] in that order?)",
                self.lat_deg
            )
        } else if self.lat_deg.abs() >= 89.0 {
            format!(
                "latitude {} is within a degree of a pole, where a north-up map has no usable scale",
                self.lat_deg
            )
        } else if self.lon_deg.abs() > 180.0 {
            format!(
                "longitude {} is outside −180…180 degrees (is it [lat, lon] in that order?)",
                self.lon_deg
            )
        } else {
            return Ok(());
        };
        Err(CalibError::InvalidInput {
            what: "(lat, lon) position",
            message: format!("#{index} [{}, {}]: {problem}", self.lat_deg, self.lon_deg),
        })
    }
}

/// A local tangent-plane frame: metres east and north of an origin.
///
/// Earth model: the WGS84 ellipsoid's radii of curvature at the origin's latitude φ₀ —
/// meridional M = a(1−e²)/(1−e² sin²φ₀)^{3/2} and prime-vertical N = a/(1−e² sin²φ₀)^{1/2} —
/// so east = Δλ·N·cos φ₀, north = Δφ·M (radians). Within 1 km of the origin this is within
/// about 0.1 m of the exact local ENU frame, far below hand-clicked point noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalFrame {
    origin: LatLon,
    metres_per_deg_lat: f64,
    metres_per_deg_lon: f64,
}

impl LocalFrame {
    /// The frame about `origin`.
    pub fn new(origin: LatLon) -> Result<Self, CalibError> {
        origin.validate(0)?;
        let phi = origin.lat_deg.to_radians();
        let w = 1.0 - WGS84_E2 * phi.sin().powi(2);
        let m = WGS84_A * (1.0 - WGS84_E2) / w.powf(1.5);
        let n = WGS84_A / w.sqrt();
        let rad = std::f64::consts::PI / 180.0;
        Ok(Self {
            origin,
            metres_per_deg_lat: m * rad,
            metres_per_deg_lon: n * phi.cos() * rad,
        })
    }

    /// The frame about the centroid (mean latitude and longitude) of `points`.
    pub fn about_centroid(points: &[LatLon]) -> Result<Self, CalibError> {
        if points.is_empty() {
            return Err(CalibError::TooFewPoints {
                what: "(lat, lon) positions for a local frame",
                needed: 1,
                got: 0,
            });
        }
        for (i, p) in points.iter().enumerate() {
            p.validate(i)?;
        }
        let n = points.len() as f64;
        Self::new(LatLon::new(
            points.iter().map(|p| p.lat_deg).sum::<f64>() / n,
            points.iter().map(|p| p.lon_deg).sum::<f64>() / n,
        ))
    }

    /// The origin.
    pub fn origin(&self) -> LatLon {
        self.origin
    }

    /// `[east, north]` metres of a position.
    pub fn to_east_north(&self, p: LatLon) -> [f64; 2] {
        [
            (p.lon_deg - self.origin.lon_deg) * self.metres_per_deg_lon,
            (p.lat_deg - self.origin.lat_deg) * self.metres_per_deg_lat,
        ]
    }

    /// The position `[east, north]` metres from the origin.
    pub fn to_lat_lon(&self, east_north: [f64; 2]) -> LatLon {
        LatLon::new(
            self.origin.lat_deg + east_north[1] / self.metres_per_deg_lat,
            self.origin.lon_deg + east_north[0] / self.metres_per_deg_lon,
        )
    }
}

/// Units of a world file's world coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldUnits {
    /// Longitude (x) and latitude (y) in degrees (EPSG:4326).
    Degrees,
    /// A projected system with true metres (e.g. UTM).
    Metres,
    /// Web Mercator metres (EPSG:3857; ground scale = map scale × cos φ).
    WebMercator,
}

/// A georeferenced satellite image: an affine map from pixel (column, row; pixel centres) to
/// world coordinates, as in a world file (`.pgw`, `.jgw`, `.tfw`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoReference {
    /// `[A, D, B, E, C, F]`: x = A·col + B·row + C, y = D·col + E·row + F (world-file order).
    pub affine: [f64; 6],
    /// Units of x, y.
    pub units: WorldUnits,
    /// Image `[width, height]`, pixels.
    pub size: [u32; 2],
}

/// Ground pixels may be this much longer one way than the other before a georeference is refused
/// for metric use (the BEV assumes square pixels).
const MAX_ANISOTROPY: f64 = 1.05;

impl GeoReference {
    /// Parses a world file: six numbers A, D, B, E, C, F, one per line.
    pub fn from_world_file(
        text: &str,
        units: WorldUnits,
        size: [u32; 2],
    ) -> Result<Self, CalibError> {
        let values: Vec<f64> = text
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>().map_err(|_| CalibError::InvalidInput {
                    what: "world file",
                    message: format!(
                        "`{t}` is not a number; a world file has six numbers A, D, B, E, C, F"
                    ),
                })
            })
            .collect::<Result<_, _>>()?;
        let affine: [f64; 6] =
            values
                .as_slice()
                .try_into()
                .map_err(|_| CalibError::InvalidInput {
                    what: "world file",
                    message: format!(
                        "expected 6 numbers (A, D, B, E, C, F), found {}",
                        values.len()
                    ),
                })?;
        let g = Self {
            affine,
            units,
            size,
        };
        g.validate()?;
        Ok(g)
    }

    /// A north-up image whose outer corners are at `top_left` and `bottom_right`
    /// (the bounds a map tool shows), in degrees.
    pub fn from_corners(
        size: [u32; 2],
        top_left: LatLon,
        bottom_right: LatLon,
    ) -> Result<Self, CalibError> {
        top_left.validate(0)?;
        bottom_right.validate(1)?;
        // Swapped corners are a valid affine map too, of a mirrored image: refuse them.
        if !(top_left.lat_deg > bottom_right.lat_deg && top_left.lon_deg < bottom_right.lon_deg) {
            return Err(CalibError::InvalidInput {
                what: "satellite bounds",
                message: format!(
                    "top_left [{}, {}] must lie north-west of bottom_right [{}, {}] (a greater latitude, a smaller longitude) for a north-up image; are the corners or lat/lon swapped?",
                    top_left.lat_deg, top_left.lon_deg, bottom_right.lat_deg, bottom_right.lon_deg
                ),
            });
        }
        let (w, h) = (f64::from(size[0]), f64::from(size[1]));
        let a = (bottom_right.lon_deg - top_left.lon_deg) / w;
        let e = (bottom_right.lat_deg - top_left.lat_deg) / h;
        // The world file refers to the centre of the top-left pixel.
        let g = Self {
            affine: [
                a,
                0.0,
                0.0,
                e,
                top_left.lon_deg + 0.5 * a,
                top_left.lat_deg + 0.5 * e,
            ],
            units: WorldUnits::Degrees,
            size,
        };
        g.validate()?;
        Ok(g)
    }

    fn validate(&self) -> Result<(), CalibError> {
        if self.size[0] == 0 || self.size[1] == 0 {
            return Err(CalibError::InvalidInput {
                what: "georeference",
                message: format!("image size must be positive, got {:?}", self.size),
            });
        }
        let [a, d, b, e, _, _] = self.affine;
        if self.affine.iter().any(|v| !v.is_finite()) || (a * e - b * d).abs() < 1e-300 {
            return Err(CalibError::InvalidInput {
                what: "georeference",
                message: format!(
                    "affine {:?} is not an invertible pixel→world map",
                    self.affine
                ),
            });
        }
        Ok(())
    }

    /// World coordinates of a pixel.
    pub fn pixel_to_world(&self, p: Point2<f64>) -> [f64; 2] {
        let [a, d, b, e, c, f] = self.affine;
        [a * p.x + b * p.y + c, d * p.x + e * p.y + f]
    }

    /// The pixel of world coordinates.
    pub fn world_to_pixel(&self, xy: [f64; 2]) -> Point2<f64> {
        let [a, d, b, e, c, f] = self.affine;
        let det = a * e - b * d;
        let (x, y) = (xy[0] - c, xy[1] - f);
        Point2::new((e * x - b * y) / det, (a * y - d * x) / det)
    }

    fn lat_lon_to_world(&self, p: LatLon) -> [f64; 2] {
        match self.units {
            WorldUnits::Degrees => [p.lon_deg, p.lat_deg],
            WorldUnits::WebMercator => [
                WEB_MERCATOR_R * p.lon_deg.to_radians(),
                WEB_MERCATOR_R
                    * (std::f64::consts::FRAC_PI_4 + p.lat_deg.to_radians() / 2.0)
                        .tan()
                        .ln(),
            ],
            // No datum information for a generic projected system.
            WorldUnits::Metres => [f64::NAN, f64::NAN],
        }
    }

    /// The pixel of a WGS84 position; fails for [`WorldUnits::Metres`] (unknown projection).
    pub fn lat_lon_to_pixel(&self, p: LatLon) -> Result<Point2<f64>, CalibError> {
        if self.units == WorldUnits::Metres {
            return Err(CalibError::InvalidInput {
                what: "georeference",
                message: "a world file in projected metres has no known projection; give lat/lon of an EPSG:4326 or EPSG:3857 image, or pixel pairs".into(),
            });
        }
        p.validate(0)?;
        Ok(self.world_to_pixel(self.lat_lon_to_world(p)))
    }

    /// The WGS84 position of a pixel; `None` for [`WorldUnits::Metres`] (unknown projection).
    pub fn pixel_to_lat_lon(&self, p: Point2<f64>) -> Option<LatLon> {
        let [x, y] = self.pixel_to_world(p);
        match self.units {
            WorldUnits::Degrees => Some(LatLon::new(y, x)),
            WorldUnits::WebMercator => Some(LatLon::new(
                (2.0 * (y / WEB_MERCATOR_R).exp().atan() - std::f64::consts::FRAC_PI_2)
                    .to_degrees(),
                (x / WEB_MERCATOR_R).to_degrees(),
            )),
            WorldUnits::Metres => None,
        }
    }

    /// Ground metres per pixel at the image centre, `[along columns, along rows]`, as the 2×2
    /// Jacobian of (east, north) with respect to (column, row).
    fn ground_jacobian(&self) -> Matrix2<f64> {
        let [a, d, b, e, _, _] = self.affine;
        let affine = Matrix2::new(a, b, d, e);
        let centre = Point2::new(f64::from(self.size[0]) / 2.0, f64::from(self.size[1]) / 2.0);
        let [_, y] = self.pixel_to_world(centre);
        match self.units {
            WorldUnits::Metres => affine,
            WorldUnits::WebMercator => {
                let lat = (2.0 * (y / WEB_MERCATOR_R).exp().atan()) - std::f64::consts::FRAC_PI_2;
                affine * lat.cos()
            }
            WorldUnits::Degrees => {
                let [x, y] = self.pixel_to_world(centre);
                let frame = LocalFrame::new(LatLon::new(y, x)).unwrap_or(LocalFrame {
                    origin: LatLon::new(y, x),
                    metres_per_deg_lat: f64::NAN,
                    metres_per_deg_lon: f64::NAN,
                });
                Matrix2::new(frame.metres_per_deg_lon, 0.0, 0.0, frame.metres_per_deg_lat) * affine
            }
        }
    }

    /// ι: ground metres per pixel at the image centre. Fails when ground pixels are not square
    /// within 5 % (e.g. an unprojected EPSG:4326 image away from the equator): reproject it first.
    pub fn metres_per_pixel(&self) -> Result<f64, CalibError> {
        let j = self.ground_jacobian();
        let sv = j.singular_values();
        let (lo, hi) = (sv.min(), sv.max());
        if !(lo.is_finite() && lo > 0.0) {
            return Err(CalibError::InvalidInput {
                what: "georeference",
                message: format!("degenerate ground scale {sv:?}"),
            });
        }
        if hi / lo > MAX_ANISOTROPY {
            return Err(CalibError::InvalidInput {
                what: "georeference",
                message: format!(
                    "ground pixels are {:.3} × {:.3} m (not square); reproject the image to a conformal projection (e.g. Web Mercator or UTM)",
                    hi, lo
                ),
            });
        }
        Ok((lo * hi).sqrt())
    }
}

/// How the scale ι (metres per satellite pixel) is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// Given directly.
    MetresPerPixel(f64),
    /// Two satellite-image points a known ground distance apart (e.g. a 7 m two-lane road).
    KnownDistance {
        /// First point, satellite pixels.
        a: Point2<f64>,
        /// Second point, satellite pixels.
        b: Point2<f64>,
        /// Ground distance between them, metres.
        metres: f64,
    },
    /// From a georeferenced satellite image.
    Georeferenced(GeoReference),
}

impl Scale {
    /// ι in metres per satellite pixel.
    pub fn metres_per_pixel(&self) -> Result<f64, CalibError> {
        let iota = match self {
            Scale::MetresPerPixel(m) => *m,
            Scale::KnownDistance { a, b, metres } => {
                let px = (b - a).norm();
                if !(px.is_finite() && px > 0.0) {
                    return Err(CalibError::InvalidInput {
                        what: "known-distance scale",
                        message: format!(
                            "the two satellite points {a:?} and {b:?} must be distinct"
                        ),
                    });
                }
                metres / px
            }
            Scale::Georeferenced(g) => g.metres_per_pixel()?,
        };
        if !(iota.is_finite() && iota > 0.0) {
            return Err(CalibError::InvalidInput {
                what: "scale",
                message: format!("metres per pixel must be positive, got {iota}"),
            });
        }
        Ok(iota)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn local_frame_matches_known_distances() {
        // One arc-minute of latitude at 45° is 1852.3 m on WGS84 (meridional radius 6 367 381 m);
        // one arc-minute of longitude at 45° is 1313.8 m (N = 6 388 838 m · cos 45°).
        let f = LocalFrame::new(LatLon::new(45.0, 7.0)).unwrap();
        let [_, n] = f.to_east_north(LatLon::new(45.0 + 1.0 / 60.0, 7.0));
        assert_relative_eq!(
            n,
            6_367_381.8 * (1.0f64 / 60.0).to_radians(),
            max_relative = 1e-6
        );
        let [e, _] = f.to_east_north(LatLon::new(45.0, 7.0 + 1.0 / 60.0));
        assert_relative_eq!(
            e,
            6_388_838.3 * 45f64.to_radians().cos() * (1.0f64 / 60.0).to_radians(),
            max_relative = 1e-6
        );
        let p = LatLon::new(45.001, 7.002);
        let back = f.to_lat_lon(f.to_east_north(p));
        assert_relative_eq!(back.lat_deg, p.lat_deg, epsilon = 1e-12);
        assert_relative_eq!(back.lon_deg, p.lon_deg, epsilon = 1e-12);
    }

    #[test]
    fn swapped_corners_and_out_of_range_degrees_say_what_is_wrong() {
        let nw = LatLon::new(47.605, -122.335);
        let se = LatLon::new(47.600, -122.327);
        assert!(GeoReference::from_corners([800, 600], nw, se).is_ok());
        // Swapped corners made a mirrored homography with exit 0.
        let swapped = GeoReference::from_corners([800, 600], se, nw).unwrap_err();
        assert!(
            swapped.to_string().contains("north-west of bottom_right"),
            "{swapped}"
        );
        let east_west = LatLon::new(47.605, -122.327);
        let west_east = LatLon::new(47.600, -122.335);
        assert!(GeoReference::from_corners([800, 600], east_west, west_east).is_err());
        // Longitude 201.5 was accepted (and failed later as "singular"); latitude 95 was
        // reported as "not finite".
        let lon = LocalFrame::new(LatLon::new(45.0, 201.5))
            .unwrap_err()
            .to_string();
        assert!(lon.contains("longitude 201.5 is outside"), "{lon}");
        let lat = LocalFrame::new(LatLon::new(95.0, 7.0))
            .unwrap_err()
            .to_string();
        assert!(lat.contains("latitude 95 is outside"), "{lat}");
        let pole = LocalFrame::new(LatLon::new(89.5, 7.0))
            .unwrap_err()
            .to_string();
        assert!(pole.contains("pole"), "{pole}");
        let nan = LocalFrame::new(LatLon::new(f64::NAN, 7.0))
            .unwrap_err()
            .to_string();
        assert!(
            nan.contains("not finite") || nan.contains("finite"),
            "{nan}"
        );
    }

    #[test]
    fn scales() {
        let k = Scale::KnownDistance {
            a: Point2::new(10.0, 10.0),
            b: Point2::new(10.0, 80.0),
            metres: 7.0,
        };
        assert_relative_eq!(k.metres_per_pixel().unwrap(), 0.1);
        // UTM world file, 0.3 m pixels.
        let w = GeoReference::from_world_file(
            "0.3\n0\n0\n-0.3\n500000.15\n5200000.0\n",
            WorldUnits::Metres,
            [100, 100],
        )
        .unwrap();
        assert_relative_eq!(
            Scale::Georeferenced(w).metres_per_pixel().unwrap(),
            0.3,
            epsilon = 1e-12
        );
        // Web Mercator at the equator: map metres are ground metres.
        let m =
            GeoReference::from_world_file("0.5 0 0 -0.5 0 50", WorldUnits::WebMercator, [200, 200])
                .unwrap();
        assert_relative_eq!(m.metres_per_pixel().unwrap(), 0.5, max_relative = 1e-6);
        // Square ground pixels from corners near 47.6° N: 1e-5° lon per px ↔ cos φ · 1e-5° lat.
        let c = 47.6f64.to_radians().cos() * 1.0027; // N/M ratio at that latitude
        let g = GeoReference::from_corners(
            [800, 600],
            LatLon::new(47.605, -122.335),
            LatLon::new(47.605 - 600.0 * c * 1e-5, -122.335 + 800.0 * 1e-5),
        )
        .unwrap();
        let iota = g.metres_per_pixel().unwrap();
        // Geometric mean of 0.75200 m (east) and 0.75173 m (north), computed independently.
        assert!((iota - 0.75187).abs() < 1e-4, "{iota}");
        // Unprojected degrees with equal lat/lon steps at 47.6° N are not square.
        let bad = GeoReference::from_world_file(
            "1e-5 0 0 -1e-5 -122.3 47.6",
            WorldUnits::Degrees,
            [10, 10],
        )
        .unwrap();
        assert!(bad.metres_per_pixel().is_err());
        let px = g.lat_lon_to_pixel(LatLon::new(47.605, -122.335)).unwrap();
        assert_relative_eq!(px.x, -0.5, epsilon = 1e-6);
        assert_relative_eq!(px.y, -0.5, epsilon = 1e-6);
        assert!(GeoReference::from_world_file("1 2 3", WorldUnits::Metres, [1, 1]).is_err());
    }
}
