//! The adaptive-optics loop's kernels that need Rust speed (the loop itself is Python,
//! `wfrecon.loop`): a deformable mirror's separable surface over banded influence profiles,
//! subtracted from the turbulence with the piston-removed rms of both in the same pass
//! (`surface`), and the projection of a lattice screen onto the actuators for the mirror's fit;
//! and the real-time pipeline, a camera frame to the commands in one call (`realtime`).

pub mod realtime;
pub mod surface;
