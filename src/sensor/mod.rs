//! Camera frames: lenslet-box centroiders (`centroid`), diffractive Shack-Hartmann spots
//! (`spots`) and the modulated pyramid's pupil images (`pyramid`).

pub mod centroid;
pub mod pyramid;
pub mod spots;
