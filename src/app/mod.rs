//! The runtime around the engine: loading inputs, running, writing outputs.
pub mod replay;
