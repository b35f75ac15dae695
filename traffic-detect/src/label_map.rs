//! Mapping from a model's class ids to the road-user taxonomy.

use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

use crate::{DetectError, Detection, ModelDetection, RoadUserClass};

/// The 80 COCO class names in the order COCO-trained YOLO models emit them.
pub const COCO_NAMES: [&str; 80] = [
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
];

/// Maps model class ids to their label names and (optionally) a [`RoadUserClass`].
///
/// The default is COCO: person → pedestrian, bicycle, car, motorcycle, bus, truck →
/// single-unit truck; the other 74 COCO classes are kept as model labels but are no road users.
/// Custom models load a label file with [`LabelMap::load`].
#[derive(Debug, Clone, PartialEq)]
pub struct LabelMap {
    names: Vec<String>,
    classes: Vec<Option<RoadUserClass>>,
}

impl Default for LabelMap {
    fn default() -> Self {
        Self::coco()
    }
}

/// The road-user class a model label means when the label file does not say: a taxonomy name
/// itself, or one of the common COCO / MIO-TCD spellings.
fn implied_class(label: &str) -> Option<RoadUserClass> {
    if let Ok(class) = label.parse::<RoadUserClass>() {
        return Some(class);
    }
    let norm = label.trim().to_ascii_lowercase();
    Some(match norm.as_str() {
        "person" | "people" | "pedestrians" => RoadUserClass::Pedestrian,
        "truck" => RoadUserClass::SingleUnitTruck,
        "motorbike" => RoadUserClass::Motorcycle,
        "bike" | "cyclist" => RoadUserClass::Bicycle,
        "van" => RoadUserClass::WorkVan,
        "pickup" => RoadUserClass::PickupTruck,
        _ => return None,
    })
}

/// One entry of a JSON label file: a bare label, or a label with an explicit class (`null` = no road user).
#[derive(Deserialize)]
#[serde(untagged)]
enum JsonEntry {
    Name(String),
    Mapped {
        name: String,
        #[serde(default, deserialize_with = "deserialize_class")]
        class: Option<Option<String>>,
    },
}

// Distinguishes `"class": null` (explicitly no road user) from a missing key (implied by the name).
fn deserialize_class<'de, D>(d: D) -> Result<Option<Option<String>>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    Option::<String>::deserialize(d).map(Some)
}

#[derive(Deserialize)]
#[serde(untagged)]
enum JsonLabels {
    List(Vec<JsonEntry>),
    /// Ultralytics-style `{"0": "person", "1": "bicycle", ...}`.
    ById(BTreeMap<String, JsonEntry>),
}

impl LabelMap {
    /// The COCO-80 map (the default).
    pub fn coco() -> Self {
        let names: Vec<String> = COCO_NAMES.iter().map(|s| s.to_string()).collect();
        let classes = COCO_NAMES
            .iter()
            .map(|n| match *n {
                "person" => Some(RoadUserClass::Pedestrian),
                "bicycle" => Some(RoadUserClass::Bicycle),
                "car" => Some(RoadUserClass::Car),
                "motorcycle" => Some(RoadUserClass::Motorcycle),
                "bus" => Some(RoadUserClass::Bus),
                "truck" => Some(RoadUserClass::SingleUnitTruck),
                _ => None,
            })
            .collect();
        Self { names, classes }
    }

    /// A map from `(label, class)` pairs in model class-id order.
    pub fn from_entries<S: Into<String>>(
        entries: impl IntoIterator<Item = (S, Option<RoadUserClass>)>,
    ) -> Self {
        let (names, classes) = entries.into_iter().map(|(n, c)| (n.into(), c)).unzip();
        Self { names, classes }
    }

    /// Parses the text format: one model class per line, in class-id order, `label` or
    /// `label: road_user_class` (`label: -` for "no road user"). A bare label that is a taxonomy
    /// name or a common alias (person, truck, van …) maps to that class. Empty lines and lines
    /// starting with `#` are skipped.
    ///
    /// ```
    /// use traffic_detect::{LabelMap, RoadUserClass};
    /// let map = LabelMap::from_text("# my model\ncar\nlorry: articulated_truck\ntree: -\n")?;
    /// assert_eq!(map.len(), 3);
    /// assert_eq!(map.class(1), Some(RoadUserClass::ArticulatedTruck));
    /// assert_eq!(map.class(2), None);
    /// # Ok::<(), traffic_detect::DetectError>(())
    /// ```
    pub fn from_text(text: &str) -> Result<Self, DetectError> {
        let mut names = Vec::new();
        let mut classes = Vec::new();
        for (line_no, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (name, class) = match line.split_once(':') {
                Some((name, class)) => {
                    let class = class.trim();
                    let class = if class == "-" || class.eq_ignore_ascii_case("none") {
                        None
                    } else {
                        Some(class.parse::<RoadUserClass>().map_err(|_| {
                            DetectError::LabelMap {
                                reason: format!(
                                    "line {}: '{class}' is not a road-user class (expected one of {} or '-')",
                                    line_no + 1,
                                    class_list()
                                ),
                            }
                        })?)
                    };
                    (name.trim(), class)
                }
                None => (line, implied_class(line)),
            };
            if name.is_empty() {
                return Err(DetectError::LabelMap {
                    reason: format!("line {}: empty label name", line_no + 1),
                });
            }
            names.push(name.to_string());
            classes.push(class);
        }
        if names.is_empty() {
            return Err(DetectError::LabelMap {
                reason: "no labels found (expected one label per line)".into(),
            });
        }
        Ok(Self { names, classes })
    }

    /// Parses the JSON format: an array in class-id order, or an object keyed by class id
    /// (`{"0": "person"}`, as Ultralytics metadata writes it). Each entry is a label string
    /// (class implied as in [`LabelMap::from_text`]) or `{"name": "lorry", "class": "articulated_truck"}`
    /// (`"class": null` = no road user).
    pub fn from_json_str(json: &str) -> Result<Self, DetectError> {
        let parsed: JsonLabels = serde_json::from_str(json).map_err(|e| DetectError::LabelMap {
            reason: format!("not a label list: {e}"),
        })?;
        let entries: Vec<JsonEntry> = match parsed {
            JsonLabels::List(list) => list,
            JsonLabels::ById(map) => {
                let mut by_id = BTreeMap::new();
                for (key, entry) in map {
                    let id: usize = key.trim().parse().map_err(|_| DetectError::LabelMap {
                        reason: format!("key '{key}' is not a class id (expected 0, 1, 2, ...)"),
                    })?;
                    by_id.insert(id, entry);
                }
                if let Some((pos, id)) = by_id.keys().enumerate().find(|(pos, id)| *pos != **id) {
                    return Err(DetectError::LabelMap {
                        reason: format!(
                            "class ids must run 0, 1, 2, ... without gaps; id {pos} is missing (next is {id})"
                        ),
                    });
                }
                by_id.into_values().collect()
            }
        };
        if entries.is_empty() {
            return Err(DetectError::LabelMap {
                reason: "the label list is empty".into(),
            });
        }
        let mut names = Vec::with_capacity(entries.len());
        let mut classes = Vec::with_capacity(entries.len());
        for (id, entry) in entries.into_iter().enumerate() {
            let (name, class) = match entry {
                JsonEntry::Name(name) => {
                    let class = implied_class(&name);
                    (name, class)
                }
                JsonEntry::Mapped { name, class: None } => {
                    let class = implied_class(&name);
                    (name, class)
                }
                JsonEntry::Mapped {
                    name,
                    class: Some(None),
                } => (name, None),
                JsonEntry::Mapped {
                    name,
                    class: Some(Some(class)),
                } => {
                    let class = class.parse::<RoadUserClass>().map_err(|_| DetectError::LabelMap {
                        reason: format!(
                            "class id {id} ('{name}'): '{class}' is not a road-user class (expected one of {} or null)",
                            class_list()
                        ),
                    })?;
                    (name, Some(class))
                }
            };
            names.push(name);
            classes.push(class);
        }
        Ok(Self { names, classes })
    }

    /// Loads a label file: JSON when the file name ends in `.json` or the content starts with
    /// `[` or `{`, otherwise the text format of [`LabelMap::from_text`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self, DetectError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| DetectError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
            || text.trim_start().starts_with(['[', '{']);
        let parsed = if is_json {
            Self::from_json_str(&text)
        } else {
            Self::from_text(&text)
        };
        parsed.map_err(|e| match e {
            DetectError::LabelMap { reason } => DetectError::LabelMap {
                reason: format!("{}: {reason}", path.display()),
            },
            other => other,
        })
    }

    /// Number of model classes.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True when the map has no classes (never for a parsed or COCO map).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// The model's label for `class_id`, `None` when out of range.
    pub fn name(&self, class_id: usize) -> Option<&str> {
        self.names.get(class_id).map(String::as_str)
    }

    /// The road-user class of `class_id`, `None` when it is no road user or out of range.
    pub fn class(&self, class_id: usize) -> Option<RoadUserClass> {
        self.classes.get(class_id).copied().flatten()
    }

    /// The model class ids mapped to any road-user class, with their class.
    pub fn road_user_ids(&self) -> impl Iterator<Item = (usize, RoadUserClass)> + '_ {
        self.classes
            .iter()
            .enumerate()
            .filter_map(|(id, c)| c.map(|c| (id, c)))
    }

    /// Checks that the map has exactly `model_classes` entries (the model's class count).
    pub fn check_class_count(&self, model_classes: usize) -> Result<(), DetectError> {
        if self.len() == model_classes {
            Ok(())
        } else {
            Err(DetectError::LabelMapClassCount {
                label_map_classes: self.len(),
                model_classes,
            })
        }
    }

    /// The taxonomy detection for a model detection, `None` when its class is no road user.
    pub fn to_detection(&self, d: &ModelDetection) -> Option<Detection> {
        let class = self.class(d.class_id)?;
        Some(Detection {
            bbox: d.bbox,
            score: d.score,
            class,
            class_scores: d.class_scores,
        })
    }

    /// Folds a row of per-model-class scores into the taxonomy: per road-user class, the highest
    /// score among the model classes mapped to it.
    pub fn fold_scores(
        &self,
        model_scores: impl IntoIterator<Item = f32>,
    ) -> [f32; RoadUserClass::COUNT] {
        let mut out = [0.0f32; RoadUserClass::COUNT];
        for (score, class) in model_scores.into_iter().zip(&self.classes) {
            if let Some(class) = class {
                let slot = &mut out[class.index()];
                *slot = slot.max(score);
            }
        }
        out
    }
}

fn class_list() -> String {
    RoadUserClass::ALL
        .iter()
        .map(|c| c.name())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BBox;

    #[test]
    fn coco_default_maps_the_six_road_user_classes() {
        let map = LabelMap::default();
        assert_eq!(map.len(), 80);
        let mapped: Vec<_> = map.road_user_ids().collect();
        assert_eq!(
            mapped,
            vec![
                (0, RoadUserClass::Pedestrian),
                (1, RoadUserClass::Bicycle),
                (2, RoadUserClass::Car),
                (3, RoadUserClass::Motorcycle),
                (5, RoadUserClass::Bus),
                (7, RoadUserClass::SingleUnitTruck),
            ]
        );
        assert_eq!(map.name(16), Some("dog"));
        assert_eq!(map.name(27), Some("tie"));
        assert_eq!(map.class(16), None);
        assert_eq!(map.name(80), None);
        assert_eq!(map.class(80), None);
    }

    #[test]
    fn text_format_with_aliases_explicit_and_unmapped() {
        let map = LabelMap::from_text(
            "# comment\n\nperson\ntruck\nlorry: Articulated Truck\nbin: -\nwork_van\n",
        )
        .unwrap();
        assert_eq!(map.len(), 5);
        assert_eq!(map.class(0), Some(RoadUserClass::Pedestrian));
        assert_eq!(map.class(1), Some(RoadUserClass::SingleUnitTruck));
        assert_eq!(map.class(2), Some(RoadUserClass::ArticulatedTruck));
        assert_eq!(map.class(3), None);
        assert_eq!(map.class(4), Some(RoadUserClass::WorkVan));
        assert_eq!(map.name(2), Some("lorry"));
        let err = LabelMap::from_text("car\nx: spaceship\n").unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
        assert!(LabelMap::from_text("# nothing\n").is_err());
    }

    #[test]
    fn json_formats() {
        let list = LabelMap::from_json_str(
            r#"["car", {"name": "lorry", "class": "articulated_truck"}, {"name": "van", "class": null}, {"name": "bus"}]"#,
        )
        .unwrap();
        assert_eq!(list.len(), 4);
        assert_eq!(list.class(0), Some(RoadUserClass::Car));
        assert_eq!(list.class(1), Some(RoadUserClass::ArticulatedTruck));
        assert_eq!(list.class(2), None);
        assert_eq!(list.class(3), Some(RoadUserClass::Bus));
        let by_id =
            LabelMap::from_json_str(r#"{"1": "bicycle", "0": "person", "2": "kite"}"#).unwrap();
        assert_eq!(by_id.name(0), Some("person"));
        assert_eq!(by_id.class(1), Some(RoadUserClass::Bicycle));
        assert_eq!(by_id.class(2), None);
        assert!(LabelMap::from_json_str(r#"{"0": "a", "2": "b"}"#).is_err());
        assert!(LabelMap::from_json_str("[]").is_err());
        assert!(LabelMap::from_json_str(r#"[{"name": "x", "class": "plane"}]"#).is_err());
    }

    #[test]
    fn load_picks_the_format_and_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let txt = dir.path().join("labels.txt");
        std::fs::write(&txt, "car\nbus\n").unwrap();
        assert_eq!(LabelMap::load(&txt).unwrap().len(), 2);
        let json = dir.path().join("labels.json");
        std::fs::write(&json, r#"["car"]"#).unwrap();
        assert_eq!(LabelMap::load(&json).unwrap().len(), 1);
        let bad = dir.path().join("bad.json");
        std::fs::write(&bad, "{").unwrap();
        let err = LabelMap::load(&bad).unwrap_err();
        assert!(err.to_string().contains("bad.json"), "{err}");
        let missing = LabelMap::load(dir.path().join("nope.txt")).unwrap_err();
        assert!(matches!(missing, DetectError::Io { .. }));
    }

    #[test]
    fn class_count_check_and_score_folding() {
        let map = LabelMap::from_text("car\ntruck\nlorry: single_unit_truck\ntree\n").unwrap();
        assert!(map.check_class_count(4).is_ok());
        let err = map.check_class_count(80).unwrap_err();
        assert!(matches!(
            err,
            DetectError::LabelMapClassCount {
                label_map_classes: 4,
                model_classes: 80
            }
        ));
        let folded = map.fold_scores([0.2, 0.1, 0.6, 0.9]);
        let mut expected = [0.0f32; 11];
        expected[RoadUserClass::Car.index()] = 0.2;
        expected[RoadUserClass::SingleUnitTruck.index()] = 0.6;
        assert_eq!(folded, expected);
        let md = ModelDetection {
            bbox: BBox::new(0.0, 0.0, 1.0, 1.0),
            score: 0.6,
            class_id: 2,
            class_scores: folded,
        };
        let d = map.to_detection(&md).unwrap();
        assert_eq!(d.class, RoadUserClass::SingleUnitTruck);
        assert_eq!(d.score, 0.6);
        assert!(
            map.to_detection(&ModelDetection { class_id: 3, ..md })
                .is_none()
        );
    }
}
