//! CuReD, the cumulative reconstructor (Rosensteiner, JOSA A 28, 2132 (2011)), with domain
//! decomposition (Rosensteiner, JOSA A 29, 2328 (2012); Zhariy et al. 2013), for Fried
//! slopes: O(N²) work per frame for N² phase points, no matrix.
//!
//! 1. Point differences. Fried's lenslet (j, i) measures the mean of the x-differences on
//!    its top and bottom edges (eq. 1): sx h = ½ [Δx(j, i) + Δx(j+1, i)]. A horizontal edge
//!    between points (k, i) and (k, i+1) borders lenslets (k-1, i) and (k, i): CuReD takes
//!    its difference as the mean of the valid ones' h sx (one at the pupil's edge), and the
//!    vertical edges likewise from sy. An edge with no valid lenslet beside it is unknown.
//! 2. Chains, in each domain (D x D lenslets, (D+1)² points; neighbouring domains share their
//!    boundary points). Horizontal chains: along each row, the runs of points joined by known
//!    edges, integrated by cumulative sums, each up to a constant. The constants: chain after
//!    chain (rows in order, then upwards for any left, as long as one can be attached), each
//!    set to the mean over its points with an already placed neighbour in the next row of
//!    (neighbour's phase ± the vertical difference) - chain. Vertical chains the same with
//!    rows and columns swapped. Chains with no placed neighbour start a new piece: the
//!    connected components of the domain's points. The two results are averaged, piece by
//!    piece, after aligning their means.
//! 3. Domains combined: each (domain, piece) is a node with an unknown piston x; a point that
//!    two nodes share gives the equation x_B - x_A = φ_A - φ_B. These are solved in least
//!    squares (the nodes' graph Laplacian, grounded per connected component, factorized once
//!    with faer's sparse Cholesky: a few thousand unknowns at most), and a shared point takes
//!    the mean of its nodes' values.
//! 4. The unseen modes (piston per piece, Fried's waffle) are removed as least squares does
//!    (the minimum-norm representative), and NaN written outside the mask.
//!
//! Without a mask (every domain full, one piece each) square.rs does the same in closed
//! form: the chains' offsets telescope into row and column sums, the domains write into
//! the output directly, domain rows are shared by the threads, and four domains of a row
//! are solved side by side in SIMD lanes (see its notes); tested against this path.
//!
//! The domain size trades noise (and a little accuracy) for speed: a chain's constant is fixed
//! from one neighbouring chain, so noise accumulates along chains (a random walk over D
//! points); small domains keep the walks short and leave the rest to the (optimal) coarse
//! least squares, whose size grows as (N/D)². D = N - 1 is the plain CuReD of 2011.
//! `DEFAULT_CURED_DOMAIN` (reconstructor.rs) is 8: residual and noise within 10 % of the best
//! domain size, though not the fastest (docs/benchmarks.md, "CuReD's domain").
//!
//! By stage: the chains integrated in one domain (`chains`), the domains' pistons by least
//! squares (`coarse`), the unmasked square's closed form (`square`), and the reconstructor
//! that builds them once and runs frames (`reconstructor`).

mod chains;
mod coarse;
mod reconstructor;
mod square;

pub use reconstructor::{CURED_SPLIT_MIN_PHASE, CuReD, DEFAULT_CURED_DOMAIN};
