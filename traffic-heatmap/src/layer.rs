use serde::{Deserialize, Serialize};

/// One of the five long-term maps of the paper [§Environment Modelling and Traffic Analysis].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layer {
    /// Every detected pedestrian, `Ȟ(p)` [eq. pmov].
    Pedestrians,
    /// Vehicles that are not parked, `Ȟ(v)` [eq. vmov].
    MovingVehicles,
    /// Vehicles above the speed limit, `Ȟ(ϑ)` [eq. speeding].
    Speeding,
    /// Vehicles in a congested group, `Ȟ(C)` [eq. congested].
    Congestion,
    /// Pedestrians too close to a non-parked vehicle, `Ȟ(W)` [eq. too-close].
    CollisionRisk,
}

impl Layer {
    /// Number of layers.
    pub const COUNT: usize = 5;
    /// All layers in storage order.
    pub const ALL: [Layer; Layer::COUNT] = [
        Layer::Pedestrians,
        Layer::MovingVehicles,
        Layer::Speeding,
        Layer::Congestion,
        Layer::CollisionRisk,
    ];

    /// Position in [`Layer::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The snake-case name used in files (`"moving_vehicles"`).
    pub fn name(self) -> &'static str {
        match self {
            Layer::Pedestrians => "pedestrians",
            Layer::MovingVehicles => "moving_vehicles",
            Layer::Speeding => "speeding",
            Layer::Congestion => "congestion",
            Layer::CollisionRisk => "collision_risk",
        }
    }

    /// A title for charts and legends (`"Moving vehicles"`).
    pub fn title(self) -> &'static str {
        match self {
            Layer::Pedestrians => "Pedestrians",
            Layer::MovingVehicles => "Moving vehicles",
            Layer::Speeding => "Speeding",
            Layer::Congestion => "Congestion",
            Layer::CollisionRisk => "Collision risk",
        }
    }

    /// The layer with this [`Layer::name`].
    pub fn from_name(name: &str) -> Option<Layer> {
        Layer::ALL.into_iter().find(|l| l.name() == name)
    }
}

impl std::fmt::Display for Layer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_indices_are_dense() {
        for (i, l) in Layer::ALL.into_iter().enumerate() {
            assert_eq!(l.index(), i);
            assert_eq!(Layer::from_name(l.name()), Some(l));
        }
        assert_eq!(Layer::from_name("cars"), None);
        assert_eq!(
            serde_json::to_string(&Layer::CollisionRisk).unwrap(),
            "\"collision_risk\""
        );
    }
}
