//! Source estimation: clustering particles into candidates, the joint refit, confidence
//! `c_k`, and labeling (Alg. 1).
pub mod bulk;
pub mod clustering;
pub mod confidence;
pub mod contamination;
pub mod detectability;
pub mod identity;
pub mod labeling;
pub mod mean_shift;
pub mod neighbours;
pub mod outliers;
pub mod position_error;
pub mod refit;
pub mod scores;
pub mod sites;
