//! The measurement model: physics of eq. 1-2 and the Poisson likelihood of eq. 9-10.
pub mod fastmath;
pub mod physics;
pub mod poisson;
pub mod presets;

pub use physics::{Detector, Geometry, Source};
