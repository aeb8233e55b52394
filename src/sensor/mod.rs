//! Camera frames: lenslet-box centroiders (`centroid`) and diffractive Shack-Hartmann spots
//! (`spots`).

pub mod centroid;
pub mod spots;
