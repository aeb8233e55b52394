//! Where phase and slopes sit: the Fried, Hudgin and Southwell grids, masks, the sparse
//! operators A and D of the paper's eq. 4 (`grid`), and the modes no slope sees, as disjoint
//! groups of points (`null_space`).

mod grid;
pub(crate) mod null_space;

pub use grid::*;
