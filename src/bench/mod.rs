//! Reproducing the paper's Table I: scenes, trials, the comparison table.
pub mod clustering;
pub mod init;
pub mod scene;
pub mod table1;
