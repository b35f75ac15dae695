//! The counts as FIWARE Smart Data Models `TrafficFlowObserved` entities, NGSI-LD normalised
//! form, so a city platform (Orion-LD, Scorpio, Stellio) can take them as they are.

use super::{Clock, CountSpace, CountingPlan, wgs84};
use serde_json::{Value, json};
use traffic_bev::counting::CountRow;
use traffic_detect::RoadUserClass;

const CONTEXT: [&str; 2] = [
    "https://raw.githubusercontent.com/smart-data-models/dataModel.Transportation/master/context.jsonld",
    "https://uri.etsi.org/ngsi-ld/v1/ngsi-ld-core-context.jsonld",
];

/// Mean speed below which an interval with traffic counts as congested, km/h.
pub(crate) const CONGESTED_BELOW_KMH: f64 = 15.0;

/// The data model's `vehicleType` for a class; pedestrians are no traffic flow.
fn vehicle_type(class: Option<RoadUserClass>) -> Option<&'static str> {
    use RoadUserClass as C;
    Some(match class {
        None => "anyVehicle",
        Some(C::Pedestrian) => return None,
        Some(C::Bicycle) => "bicycle",
        Some(C::Bus) => "bus",
        Some(C::Car) => "car",
        Some(C::Motorcycle) => "motorcycle",
        Some(C::MotorisedVehicle) => "anyVehicle",
        Some(C::NonMotorisedVehicle) => "other",
        Some(C::PickupTruck) => "carOrLightVehicle",
        Some(C::ArticulatedTruck) => "articulatedVehicle",
        Some(C::SingleUnitTruck) => "lorry",
        Some(C::WorkVan) => "van",
    })
}

fn property(value: impl Into<Value>) -> Value {
    json!({"type": "Property", "value": value.into()})
}

fn date(value: String) -> Value {
    json!({"type": "Property", "value": {"@type": "DateTime", "@value": value}})
}

/// An id fragment: letters, digits, `-`, `.` and `_` kept, the rest `-`.
fn urn_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-._".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// One entity per row (interval, line, lane, direction, class), pedestrians left out.
pub(crate) fn traffic_flow(
    rows: &[CountRow],
    plan: &CountingPlan,
    clock: &Clock,
    metric: bool,
) -> Value {
    let mut entities = Vec::new();
    for r in rows {
        let Some(vehicle) = vehicle_type(r.class) else {
            continue;
        };
        let Some(line) = plan.lines.iter().find(|l| l.name() == r.line) else {
            continue;
        };
        let forward = r.direction == line.direction_names()[0];
        let lane_index = r
            .lane
            .as_deref()
            .and_then(|id| line.lane_ids().position(|l| l == id))
            .map(|i| i + 1);
        let from = clock.at(r.interval_start_s);
        let mut e = serde_json::Map::new();
        e.insert(
            "id".into(),
            format!(
                "urn:ngsi-ld:TrafficFlowObserved:{}:{}:{}:{}:{}",
                urn_part(&r.line),
                lane_index.map_or("all".into(), |i| i.to_string()),
                if forward { "forward" } else { "backward" },
                vehicle,
                urn_part(&from)
            )
            .into(),
        );
        e.insert("type".into(), "TrafficFlowObserved".into());
        e.insert(
            "name".into(),
            property(format!("{} {}", r.line, r.direction)),
        );
        e.insert("dateObservedFrom".into(), date(from));
        e.insert("dateObservedTo".into(), date(clock.at(r.interval_end_s)));
        e.insert("intensity".into(), property(r.count));
        e.insert(
            "laneDirection".into(),
            property(if forward { "forward" } else { "backward" }),
        );
        if let Some(i) = lane_index {
            e.insert("laneId".into(), property(i));
        }
        if r.class.is_some() {
            e.insert("vehicleType".into(), property(vehicle));
        }
        if let Some(h) = r.mean_headway_s {
            e.insert("averageHeadwayTime".into(), property(round2(h)));
        }
        if metric {
            e.insert(
                "occupancy".into(),
                property(round2(r.occupancy_pct / 100.0)),
            );
            if let Some(v) = r.mean_speed_kmh {
                e.insert("averageVehicleSpeed".into(), property(round2(v)));
                e.insert(
                    "congested".into(),
                    property(r.count > 0 && v < CONGESTED_BELOW_KMH),
                );
            }
            if let Some(g) = r.mean_gap_m {
                e.insert("averageGapDistance".into(), property(round2(g)));
            }
            if let Some(l) = r.mean_length_m {
                e.insert("averageVehicleLength".into(), property(round2(l)));
            }
        }
        if let (Some(g), CountSpace::Metres) = (&plan.georeference, plan.space) {
            let p = line.points();
            let mid = [
                (p[0][0] + p[p.len() - 1][0]) / 2.0,
                (p[0][1] + p[p.len() - 1][1]) / 2.0,
            ];
            let ll = wgs84(g, mid, plan.metres_per_pixel);
            e.insert(
                "location".into(),
                json!({"type": "GeoProperty", "value": {"type": "Point", "coordinates": ll}}),
            );
        }
        e.insert("@context".into(), json!(CONTEXT));
        entities.push(Value::Object(e));
    }
    Value::Array(entities)
}

fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}
