//! Source estimation: clustering particles into candidates, the joint refit, confidence
//! `c_k`, and labeling (Alg. 1).
pub mod confidence;
pub mod labeling;
pub mod mean_shift;
pub mod refit;
pub mod sites;
pub mod detectability;
pub mod outliers;
