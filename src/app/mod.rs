//! The runtime around the engine: loading inputs, running, writing outputs.
pub mod command;
pub mod console;
pub mod drive;
pub mod feed;
pub mod geojson;
pub mod inputs;
pub mod live;
pub mod map_fit;
pub mod net;
pub mod predict;
pub mod replay;
pub mod session;
pub mod signals;
pub mod snapshot;
pub mod stream;
pub mod udp_drops;
pub mod view;
