//! MCAP logs: every run's readings, estimates and operator actions, readable by Foxglove
//! and other MCAP tools, and by radloc itself (replay, inspect), even after a crash.
pub mod guard;
pub mod inspect;
pub mod messages;
pub mod reader;
pub mod recorder;
pub mod schemas;
pub mod sink;
pub mod writer;
