//! radloc: localization of an unknown number of radioactive sources from count-rate readings
//! with the multi-layer sequential Monte Carlo method of Shah & Scherer (see `DESIGN.md`).
pub mod app;
pub mod bench;
pub mod engine;
pub mod error;
pub mod estimate;
pub mod filter;
pub mod log;
pub mod mission;
pub mod model;
pub mod pointcloud;
pub mod readings;
pub mod report;
pub mod score;
pub mod sim;
pub mod tui;
