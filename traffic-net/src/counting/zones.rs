//! The zones file: counting lines and zones as a GeoJSON FeatureCollection, in the units the
//! traffic engineer drew them in, resolved into the counter's units.

use std::path::{Path, PathBuf};
use traffic_bev::counting::{CountingLine, LaneShape, Zone};
use traffic_calib::{Calibration, GeoReference, LatLon, Point2};

/// What is wrong with a zones file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ZonesError {
    /// The file could not be read.
    #[error("zones file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not what it must be.
    #[error("zones file {path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        message: String,
    },
}

/// The units of a zones file's coordinates (its `"units"` member).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZoneUnits {
    /// Pixels of the calibration's satellite image (x right, y down).
    SatellitePixels,
    /// Metres of the BEV frame (satellite pixels × metres per pixel).
    BevMetres,
    /// Pixels of the camera image; mapped to the ground when the run has a calibration.
    CameraPixels,
    /// WGS84 longitude, latitude (GeoJSON's default); needs the satellite image's
    /// `"satellite_bounds"` in the file.
    Wgs84,
}

impl ZoneUnits {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "satellite_px" => Self::SatellitePixels,
            "bev_m" => Self::BevMetres,
            "camera_px" => Self::CameraPixels,
            "wgs84" => Self::Wgs84,
            _ => return None,
        })
    }
}

/// The space the counter runs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CountSpace {
    /// BEV metres (a calibrated run): metric speeds, gaps, occupancy and queues.
    Metres,
    /// Camera pixels (no calibration): each box's bottom centre; counts and times only.
    CameraPixels,
}

/// Counting lines and zones ready for a run, in the counter's units.
#[derive(Debug, Clone)]
pub struct CountingPlan {
    /// The counter's space.
    pub space: CountSpace,
    /// The counting lines.
    pub lines: Vec<CountingLine>,
    /// The zones.
    pub zones: Vec<Zone>,
    /// The satellite image's georeference, when the file gives one (outputs then carry WGS84).
    pub georeference: Option<GeoReference>,
    /// Metres per satellite pixel (metres plans).
    pub metres_per_pixel: f64,
}

impl CountingPlan {
    /// A frame's road users as the counter takes them in this plan's space: BEV states in
    /// metres, or each track's box bottom centre in camera pixels.
    pub fn observations(
        &self,
        a: &crate::pipeline::FrameAnalysis,
    ) -> Vec<traffic_bev::counting::CountObservation> {
        use traffic_bev::counting::CountObservation;
        match self.space {
            CountSpace::Metres => a.states.iter().map(CountObservation::from).collect(),
            CountSpace::CameraPixels => a
                .tracks
                .iter()
                .map(|t| CountObservation {
                    id: t.id,
                    class: t.class,
                    position: t.ground_point(),
                    speed_mps: None,
                    length_m: None,
                    predicted: t.detection.is_none(),
                })
                .collect(),
        }
    }
}

/// A parsed zones file, before it is resolved against a calibration.
#[derive(Debug, Clone)]
pub struct ZonesFile {
    path: PathBuf,
    units: ZoneUnits,
    bounds: Option<[[f64; 2]; 2]>,
    features: Vec<Feature>,
}

#[derive(Debug, Clone)]
enum Shape {
    Line(Vec<[f64; 2]>),
    Polygon(Vec<[f64; 2]>),
}

#[derive(Debug, Clone)]
struct Feature {
    name: String,
    shape: Shape,
    lanes: Vec<(String, Shape)>,
    directions: Option<[String; 2]>,
    queue_from: Option<[f64; 2]>,
}

/// The format, for error messages.
pub const ZONES_FORMAT: &str = "expected a GeoJSON FeatureCollection {\"type\": \"FeatureCollection\", \"units\": \"satellite_px\" | \"bev_m\" | \"camera_px\" | \"wgs84\", \"features\": [{\"type\": \"Feature\", \"geometry\": {\"type\": \"LineString\" | \"Polygon\", \"coordinates\": ...}, \"properties\": {\"name\": \"...\", \"lanes\": [{\"id\": \"1\", \"geometry\": {...}}], \"directions\": [\"northbound\", \"southbound\"], \"queue_from\": [x, y]}}]}; wgs84 files also need \"satellite_bounds\": {\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}";

fn shape_of(geometry: &geojson::Geometry) -> Result<Shape, String> {
    let pt = |p: &Vec<f64>| -> Result<[f64; 2], String> {
        match p.as_slice() {
            [x, y, ..] if x.is_finite() && y.is_finite() => Ok([*x, *y]),
            _ => Err(format!("a position must be two finite numbers, got {p:?}")),
        }
    };
    match &geometry.value {
        geojson::Value::LineString(pts) => {
            Ok(Shape::Line(pts.iter().map(pt).collect::<Result<_, _>>()?))
        }
        geojson::Value::Polygon(rings) => {
            let outer = rings.first().ok_or("a Polygon needs its outer ring")?;
            if rings.len() > 1 {
                return Err("zones with holes are not supported: give the outer ring only".into());
            }
            Ok(Shape::Polygon(
                outer.iter().map(pt).collect::<Result<_, _>>()?,
            ))
        }
        other => Err(format!(
            "{} is not a counting line or zone: use LineString (a line) or Polygon (a zone)",
            other.type_name()
        )),
    }
}

impl ZonesFile {
    /// Reads and checks a zones file.
    pub fn load(path: &Path) -> Result<Self, ZonesError> {
        let text = std::fs::read_to_string(path).map_err(|source| ZonesError::Read {
            path: path.into(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Parses a zones file's text (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, ZonesError> {
        let invalid = |message: String| ZonesError::Invalid {
            path: path.into(),
            message,
        };
        let collection: geojson::FeatureCollection = text
            .parse::<geojson::GeoJson>()
            .map_err(|e| invalid(format!("{e}; {ZONES_FORMAT}")))
            .and_then(|g| {
                geojson::FeatureCollection::try_from(g)
                    .map_err(|e| invalid(format!("{e}; {ZONES_FORMAT}")))
            })?;
        let foreign = collection.foreign_members.clone().unwrap_or_default();
        let units = match foreign.get("units") {
            None => ZoneUnits::Wgs84,
            Some(serde_json::Value::String(s)) => ZoneUnits::parse(s).ok_or_else(|| {
                invalid(format!(
                    "units \"{s}\" is not one of satellite_px, bev_m, camera_px, wgs84"
                ))
            })?,
            Some(other) => return Err(invalid(format!("units must be a string, got {other}"))),
        };
        let bounds = match foreign.get("satellite_bounds") {
            None => None,
            Some(v) => {
                let corner = |k: &str| -> Option<[f64; 2]> {
                    let a = v.get(k)?.as_array()?;
                    Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?])
                };
                match (corner("top_left"), corner("bottom_right")) {
                    (Some(a), Some(b)) => Some([a, b]),
                    _ => {
                        return Err(invalid(
                            "satellite_bounds must be {\"top_left\": [lat, lon], \"bottom_right\": [lat, lon]}".into(),
                        ));
                    }
                }
            }
        };
        if units == ZoneUnits::Wgs84 && bounds.is_none() {
            return Err(invalid(format!(
                "the coordinates are WGS84 (no \"units\" member, or \"wgs84\") but the file has no \"satellite_bounds\" to place them on the satellite image; add them, or give \"units\": \"satellite_px\" | \"bev_m\" | \"camera_px\". {ZONES_FORMAT}"
            )));
        }
        let mut features = Vec::new();
        let mut names = std::collections::HashSet::new();
        for (i, f) in collection.features.iter().enumerate() {
            let at = |m: String| invalid(format!("feature {i}: {m}"));
            let props = f.properties.clone().unwrap_or_default();
            let name = match props.get("name") {
                Some(serde_json::Value::String(s)) if !s.trim().is_empty() => s.clone(),
                Some(_) => return Err(at("\"name\" must be a non-empty string".into())),
                None => format!(
                    "{} {}",
                    if matches!(
                        f.geometry.as_ref().map(|g| &g.value),
                        Some(geojson::Value::Polygon(_))
                    ) {
                        "zone"
                    } else {
                        "line"
                    },
                    i + 1
                ),
            };
            if !names.insert(name.clone()) {
                return Err(at(format!(
                    "the name \"{name}\" is used twice; names must be unique"
                )));
            }
            let geometry = f
                .geometry
                .as_ref()
                .ok_or_else(|| at("has no geometry".into()))?;
            let shape = shape_of(geometry).map_err(|m| at(format!("\"{name}\": {m}")))?;
            let mut lanes = Vec::new();
            if let Some(l) = props.get("lanes") {
                let list = l
                    .as_array()
                    .ok_or_else(|| at("\"lanes\" must be a list".into()))?;
                for (k, lane) in list.iter().enumerate() {
                    let id = match lane.get("id") {
                        Some(serde_json::Value::String(s)) => s.clone(),
                        Some(serde_json::Value::Number(n)) => n.to_string(),
                        _ => format!("{}", k + 1),
                    };
                    let g = lane
                        .get("geometry")
                        .cloned()
                        .ok_or_else(|| at(format!("lane {id} has no geometry")))
                        .and_then(|g| {
                            geojson::Geometry::from_json_value(g)
                                .map_err(|e| at(format!("lane {id}: {e}")))
                        })?;
                    lanes.push((
                        id.clone(),
                        shape_of(&g).map_err(|m| at(format!("lane {id}: {m}")))?,
                    ));
                }
            }
            let directions = match props.get("directions") {
                None => None,
                Some(v) => match v.as_array().map(|a| a.iter().filter_map(|s| s.as_str()).collect::<Vec<_>>()) {
                    Some(d) if d.len() == 2 => Some([d[0].to_owned(), d[1].to_owned()]),
                    _ => return Err(at("\"directions\" must be two names: [forward (right side → left side), reverse]".into())),
                },
            };
            let queue_from = match props.get("queue_from") {
                None => None,
                Some(v) => {
                    let a = v
                        .as_array()
                        .and_then(|a| Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?]));
                    Some(a.ok_or_else(|| at("\"queue_from\" must be a position [x, y]".into()))?)
                }
            };
            features.push(Feature {
                name,
                shape,
                lanes,
                directions,
                queue_from,
            });
        }
        if features.is_empty() {
            return Err(invalid(format!("it has no features. {ZONES_FORMAT}")));
        }
        Ok(Self {
            path: path.into(),
            units,
            bounds,
            features,
        })
    }

    /// The units the file is drawn in.
    pub fn units(&self) -> ZoneUnits {
        self.units
    }

    /// The lines and zones in the counter's units: BEV metres with a calibration, camera
    /// pixels without one (only `camera_px` files can be used then).
    pub fn resolve(&self, calibration: Option<&Calibration>) -> Result<CountingPlan, ZonesError> {
        let invalid = |message: String| ZonesError::Invalid {
            path: self.path.clone(),
            message,
        };
        let georeference = match self.bounds {
            Some([tl, br]) => {
                let cal = calibration.ok_or_else(|| {
                    invalid(
                        "WGS84 zones need the run's calibration (give --calibration) to place them"
                            .into(),
                    )
                })?;
                Some(
                    GeoReference::from_corners(
                        cal.satellite_size,
                        LatLon::new(tl[0], tl[1]),
                        LatLon::new(br[0], br[1]),
                    )
                    .map_err(|e| invalid(format!("satellite_bounds: {e}")))?,
                )
            }
            None => None,
        };
        let (space, mpp) = match calibration {
            Some(c) => (CountSpace::Metres, c.metres_per_pixel),
            None if self.units == ZoneUnits::CameraPixels => (CountSpace::CameraPixels, 1.0),
            None => {
                return Err(invalid(
                    "lines and zones on the map need the run's calibration (give --calibration), or draw them in camera pixels (\"units\": \"camera_px\")".into(),
                ));
            }
        };
        let convert = |p: [f64; 2]| -> Result<[f64; 2], String> {
            let q = match (self.units, calibration) {
                (ZoneUnits::BevMetres, _) => p,
                (ZoneUnits::SatellitePixels, _) => [p[0] * mpp, p[1] * mpp],
                (ZoneUnits::CameraPixels, None) => p,
                (ZoneUnits::CameraPixels, Some(c)) => {
                    let m = c.camera_to_metres(Point2::new(p[0], p[1])).map_err(|e| {
                        format!(
                            "camera point ({}, {}) is not on the ground: {e}",
                            p[0], p[1]
                        )
                    })?;
                    [m.x, m.y]
                }
                (ZoneUnits::Wgs84, _) => {
                    let g = georeference.as_ref().ok_or("no georeference")?;
                    // GeoJSON positions are [longitude, latitude].
                    let px = g
                        .lat_lon_to_pixel(LatLon::new(p[1], p[0]))
                        .map_err(|e| format!("position [{}, {}]: {e}", p[0], p[1]))?;
                    [px.x * mpp, px.y * mpp]
                }
            };
            if q[0].is_finite() && q[1].is_finite() {
                Ok(q)
            } else {
                Err(format!(
                    "position [{}, {}] maps to no ground point",
                    p[0], p[1]
                ))
            }
        };
        let convert_all = |pts: &[[f64; 2]], name: &str| -> Result<Vec<[f64; 2]>, ZonesError> {
            pts.iter()
                .map(|&p| convert(p).map_err(|m| invalid(format!("\"{name}\": {m}"))))
                .collect()
        };
        let bev = |e: traffic_bev::BevError| invalid(e.to_string());
        let mut lines = Vec::new();
        let mut zones = Vec::new();
        for f in &self.features {
            match &f.shape {
                Shape::Line(pts) => {
                    let mut line = CountingLine::new(f.name.clone(), convert_all(pts, &f.name)?)
                        .map_err(bev)?;
                    if let Some([a, b]) = &f.directions {
                        line = line.directions(a.clone(), b.clone());
                    }
                    for (id, shape) in &f.lanes {
                        let lane = match shape {
                            Shape::Line(p) => LaneShape::Line(convert_all(p, &f.name)?),
                            Shape::Polygon(p) => LaneShape::Polygon(convert_all(p, &f.name)?),
                        };
                        line = line.lane(id.clone(), lane).map_err(bev)?;
                    }
                    lines.push(line);
                }
                Shape::Polygon(ring) => {
                    if !f.lanes.is_empty() {
                        return Err(invalid(format!(
                            "\"{}\": lanes belong to counting lines (LineString), not zones",
                            f.name
                        )));
                    }
                    let mut zone =
                        Zone::new(f.name.clone(), convert_all(ring, &f.name)?).map_err(bev)?;
                    if let Some(q) = f.queue_from {
                        if space == CountSpace::CameraPixels {
                            return Err(invalid(format!(
                                "\"{}\": queues are measured in metres and need a calibration",
                                f.name
                            )));
                        }
                        zone = zone
                            .queue_from(
                                convert(q).map_err(|m| {
                                    invalid(format!("\"{}\" queue_from: {m}", f.name))
                                })?,
                            )
                            .map_err(bev)?;
                    }
                    zones.push(zone);
                }
            }
        }
        Ok(CountingPlan {
            space,
            lines,
            zones,
            georeference,
            metres_per_pixel: mpp,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use traffic_calib::{CalibrationMethod, Homography, RadialDistortion};

    fn calibration() -> Result<Calibration, traffic_calib::CalibError> {
        // Camera pixels = satellite pixels, 0.1 m per pixel.
        Calibration::new(
            Homography::identity(),
            RadialDistortion::none(1000, 800),
            0.1,
            [1000, 800],
            [1000, 800],
            CalibrationMethod::Manual,
        )
    }

    const LINE: &str = r#"{"type": "FeatureCollection", "units": "satellite_px", "features": [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[100, 0], [100, 80]]},
         "properties": {"name": "stop line", "directions": ["east", "west"],
            "lanes": [{"id": "1", "geometry": {"type": "LineString", "coordinates": [[100, 0], [100, 40]]}},
                      {"id": "2", "geometry": {"type": "LineString", "coordinates": [[100, 40], [100, 80]]}}]}},
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [50, 0], [50, 50], [0, 50], [0, 0]]]},
         "properties": {"name": "approach", "queue_from": [50, 25]}}]}"#;

    #[test]
    fn satellite_pixels_become_metres() -> Result<(), Box<dyn std::error::Error>> {
        let file = ZonesFile::parse(Path::new("z.geojson"), LINE)?;
        let plan = file.resolve(Some(&calibration()?))?;
        assert_eq!(plan.space, CountSpace::Metres);
        assert_eq!(plan.lines[0].points(), &[[10.0, 0.0], [10.0, 8.0]]);
        assert_eq!(plan.lines[0].direction_names(), ["east", "west"]);
        assert_eq!(plan.lines[0].lane_at([10.0, 6.0]), Some(1));
        assert_eq!(plan.zones[0].ring()[2], [5.0, 5.0]);
        assert_eq!(plan.zones[0].queue_start(), Some([5.0, 2.5]));
        Ok(())
    }

    #[test]
    fn map_units_without_a_calibration_are_refused() -> Result<(), Box<dyn std::error::Error>> {
        let file = ZonesFile::parse(Path::new("z.geojson"), LINE)?;
        let e = file
            .resolve(None)
            .map(|_| ())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("--calibration") && e.contains("camera_px"),
            "{e}"
        );
        Ok(())
    }

    #[test]
    fn wgs84_needs_the_satellite_bounds_and_round_trips() -> Result<(), Box<dyn std::error::Error>>
    {
        let no_bounds = r#"{"type": "FeatureCollection", "features": [{"type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[2.35, 48.85], [2.351, 48.85]]}, "properties": {}}]}"#;
        let e = ZonesFile::parse(Path::new("z.geojson"), no_bounds)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("satellite_bounds"), "{e}");
        let with = r#"{"type": "FeatureCollection", "units": "wgs84",
            "satellite_bounds": {"top_left": [48.851, 2.349], "bottom_right": [48.849, 2.353]},
            "features": [{"type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[2.35, 48.85], [2.351, 48.85]]}, "properties": {}}]}"#;
        let plan =
            ZonesFile::parse(Path::new("z.geojson"), with)?.resolve(Some(&calibration()?))?;
        let g = plan.georeference.ok_or("no georeference")?;
        let back = wgs84_of(&g, plan.lines[0].points()[0], 0.1);
        assert!(
            (back[0] - 2.35).abs() < 1e-9 && (back[1] - 48.85).abs() < 1e-9,
            "{back:?}"
        );
        Ok(())
    }

    fn wgs84_of(g: &GeoReference, p: [f64; 2], mpp: f64) -> [f64; 2] {
        crate::counting::wgs84(g, p, mpp)
    }

    #[test]
    fn bad_files_say_what_and_where() {
        let cases = [
            ("[1, 2]", "FeatureCollection"),
            (
                r#"{"type": "FeatureCollection", "units": "feet", "features": []}"#,
                "feet",
            ),
            (
                r#"{"type": "FeatureCollection", "units": "bev_m", "features": []}"#,
                "no features",
            ),
            (
                r#"{"type": "FeatureCollection", "units": "bev_m", "features": [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [1, 2]}, "properties": {}}]}"#,
                "feature 0",
            ),
            (
                r#"{"type": "FeatureCollection", "units": "bev_m", "features": [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[1, 2], [3, 4]]}, "properties": {"name": "a"}}, {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[1, 2], [3, 5]]}, "properties": {"name": "a"}}]}"#,
                "used twice",
            ),
        ];
        for (text, needle) in cases {
            let e = ZonesFile::parse(Path::new("z.geojson"), text)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(e.contains(needle) && e.contains("z.geojson"), "{text}: {e}");
        }
        let degenerate = r#"{"type": "FeatureCollection", "units": "camera_px", "features": [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[1, 2], [1, 2]]}, "properties": {"name": "dot"}}]}"#;
        let e = ZonesFile::parse(Path::new("z.geojson"), degenerate)
            .and_then(|f| f.resolve(None).map(|_| ()))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("dot"), "{e}");
    }
}
