//! The runtime around the engine: loading inputs, running, writing outputs.
pub mod drive;
pub mod replay;
pub mod session;
pub mod view;
