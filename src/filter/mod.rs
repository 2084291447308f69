//! The particle filter: store, initialization, spatial index, fusion-range update.
pub mod awake;
pub mod chunks;
pub mod corridor;
pub mod index;
pub mod init;
pub mod normals;
pub mod store;
pub mod update;

pub use index::GridIndex;
pub use init::{ParamBounds, PositionPrior};
pub use store::ParticleStore;
