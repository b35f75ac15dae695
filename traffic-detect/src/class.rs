//! The 11-class MIO-TCD road-user taxonomy.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use crate::DetectError;

/// A road-user class of the MIO-TCD taxonomy used throughout Traffic-Net.
///
/// Serialises in snake case (`"pickup_truck"`); [`RoadUserClass::index`] is the position in
/// [`RoadUserClass::ALL`], which is also the position in every per-class score vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadUserClass {
    /// A person on foot.
    Pedestrian,
    /// A bicycle (with or without rider).
    Bicycle,
    /// A bus.
    Bus,
    /// A passenger car.
    Car,
    /// A motorcycle or scooter.
    Motorcycle,
    /// A motorised vehicle too small or too far away to classify further.
    MotorisedVehicle,
    /// A non-motorised vehicle (cart, trailer, wheelchair …).
    NonMotorisedVehicle,
    /// A pickup truck.
    PickupTruck,
    /// An articulated truck (tractor with semi-trailer).
    ArticulatedTruck,
    /// A single-unit (rigid) truck.
    SingleUnitTruck,
    /// A work van.
    WorkVan,
}

impl RoadUserClass {
    /// Number of classes in the taxonomy.
    pub const COUNT: usize = 11;

    /// All classes, in index order.
    pub const ALL: [Self; Self::COUNT] = [
        Self::Pedestrian,
        Self::Bicycle,
        Self::Bus,
        Self::Car,
        Self::Motorcycle,
        Self::MotorisedVehicle,
        Self::NonMotorisedVehicle,
        Self::PickupTruck,
        Self::ArticulatedTruck,
        Self::SingleUnitTruck,
        Self::WorkVan,
    ];

    /// Position of the class in [`RoadUserClass::ALL`] and in per-class score vectors.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The class at position `index` of [`RoadUserClass::ALL`], `None` when out of range.
    pub fn from_index(index: usize) -> Option<Self> {
        Self::ALL.get(index).copied()
    }

    /// The snake-case name, as serialised (`"car"`, `"pickup_truck"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Pedestrian => "pedestrian",
            Self::Bicycle => "bicycle",
            Self::Bus => "bus",
            Self::Car => "car",
            Self::Motorcycle => "motorcycle",
            Self::MotorisedVehicle => "motorised_vehicle",
            Self::NonMotorisedVehicle => "non_motorised_vehicle",
            Self::PickupTruck => "pickup_truck",
            Self::ArticulatedTruck => "articulated_truck",
            Self::SingleUnitTruck => "single_unit_truck",
            Self::WorkVan => "work_van",
        }
    }

    /// True for everything that moves on the road as a vehicle: all classes but
    /// [`RoadUserClass::Pedestrian`] (bicycles count as vehicles).
    pub fn is_vehicle(self) -> bool {
        self != Self::Pedestrian
    }
}

impl fmt::Display for RoadUserClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RoadUserClass {
    type Err = DetectError;

    /// Parses the snake-case name; also accepts spaces or hyphens for underscores and any case
    /// (`"Pickup Truck"`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let norm: String = s
            .trim()
            .chars()
            .map(|c| match c {
                ' ' | '-' => '_',
                c => c.to_ascii_lowercase(),
            })
            .collect();
        Self::ALL
            .iter()
            .copied()
            .find(|c| c.name() == norm)
            .ok_or_else(|| DetectError::UnknownClass {
                name: s.to_string(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_names_and_serde_agree() {
        assert_eq!(RoadUserClass::ALL.len(), RoadUserClass::COUNT);
        for (i, c) in RoadUserClass::ALL.iter().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(RoadUserClass::from_index(i), Some(*c));
            assert_eq!(c.name().parse::<RoadUserClass>().unwrap(), *c);
            assert_eq!(
                serde_json::to_string(c).unwrap(),
                format!("\"{}\"", c.name())
            );
        }
        assert_eq!(RoadUserClass::from_index(11), None);
        assert_eq!(RoadUserClass::PickupTruck.name(), "pickup_truck");
        assert_eq!(RoadUserClass::WorkVan.index(), 10);
    }

    #[test]
    fn only_pedestrians_are_not_vehicles() {
        let vehicles = RoadUserClass::ALL.iter().filter(|c| c.is_vehicle()).count();
        assert_eq!(vehicles, 10);
        assert!(!RoadUserClass::Pedestrian.is_vehicle());
        assert!(RoadUserClass::Bicycle.is_vehicle());
    }

    #[test]
    fn parsing_is_lenient_about_case_and_separators() {
        assert_eq!(
            "Single Unit-Truck".parse::<RoadUserClass>().unwrap(),
            RoadUserClass::SingleUnitTruck
        );
        let err = "lorry".parse::<RoadUserClass>().unwrap_err();
        assert!(err.to_string().contains("lorry"), "{err}");
    }
}
