//! Traffic counts on the ground plane: road users crossing counting lines (per lane and
//! direction), their turning movements between zones, time spent in zones, zone occupancy and
//! queue lengths, and the interval tables traffic engineers use (counts, speeds, occupancy,
//! headways and gaps per 15 minutes).
//!
//! Lines and zones are in the counter's units: BEV metres when the run has a calibration (a line
//! is then a real cross-section, and speeds, gaps and queues are metric), or camera pixels
//! without one (counting on each box's ground point; perspective makes the hysteresis uneven
//! and there are no metric figures). See [`Counter`] for the rules.

mod counter;
mod geometry;
mod table;

pub use counter::{
    CountObservation, Counter, CountingConfig, Crossing, Journey, ZoneFrame, ZoneInterval,
    ZoneVisit,
};
pub use geometry::{CountingLine, LaneShape, Zone};
pub use table::{CountRow, Intervals, OdRow, ZoneRow, count_rows, od_rows, zone_rows};
