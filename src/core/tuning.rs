//! Limits, defaults and the cut-offs that decide when work is split over threads, in one
//! place (as faer keeps its tuning constants). Each says why in a line; the measurements are
//! in docs/benchmarks.md. The machines are 2-core, so "threads" means both cores when each gets enough work.

/// Largest N accepted (phase points per side): 16384² points already take gigabytes in
/// the geometry alone, and every reconstructor checks its own memory before allocating.
pub const MAX_N: usize = 16384;

/// Default ceiling on what a reconstructor may allocate (its matrix, factor or FFT
/// buffers): 2 GiB. Raised with `memory_limit=`.
pub const DEFAULT_MEMORY_LIMIT: u64 = 2 << 30;

/// Gerchberg iterations when none are given, and the most accepted (each costs two FFT
/// passes; the bound keeps a typo from running for days).
pub const DEFAULT_ITERATIONS: usize = 10;
pub const MAX_ITERATIONS: usize = 10_000;

/// Right-hand sides solved together while building a dense R (faer's blocked solve).
pub const BUILD_BATCH: usize = 128;

/// Dense per-frame product R @ s: two threads once n_phase * n_slopes * frames exceeds
/// this (memory-bound; below it the second thread's wake-up costs more than it saves).
pub const DENSE_PARALLEL_MIN: usize = 1 << 20;
/// The same for the float32 R (half the bytes per entry).
pub const DENSE32_PARALLEL_MIN: usize = 1 << 18;

/// Sparse per-frame solve: one frame's substitution is split over two threads from this
/// many phase points (N ≈ 91): below it the hand-off costs more than it saves
/// (measured: docs/benchmarks.md, "Thread cut-offs").
pub const SPLIT_SOLVE_MIN_PHASE: usize = 1 << 13;
/// The elimination-tree split is used only if it promises at most this fraction of the
/// one-thread time (in factor entries read).
pub const SPLIT_MAX_TIME_FRACTION: f64 = 0.8;
/// Subtrees opened while searching for a balanced split (a few dozen suffice on grids).
pub const SPLIT_SEARCH_STEPS: usize = 256;

/// Stacks of frames are split over the threads once frames * n_phase (sparse) or
/// frames * P² (Fourier) reaches this: a solve or transform at N = 32 is ~10-40 µs.
pub const STACK_PARALLEL_MIN: usize = 1 << 13;

/// Torus points (P²) from which one Fourier frame's transforms, transposes and filter run on
/// two threads (each half of the rows): at P = 256 the split made float32 frames slower
/// (0.62-0.76 ms against 0.43-0.50) and float64 no faster; from P = 512 it pays
/// (docs/benchmarks.md, "Fourier on two cores").
pub const FOURIER_SPLIT_MIN: usize = 1 << 18;

/// The dense method multiplies a stack in chunks of this many frames: one matrix product
/// each (plenty for the product's blocking), bounded scratch, a Ctrl-C check between.
pub const DENSE_CHUNK_FRAMES: usize = 64;

/// Centroiding splits the lenslet rows of a stack over the threads from this many pixels
/// (a 256 x 256 frame; a pass over it is ~20 µs, a worker's wake-up a few µs).
pub const CENTROID_PARALLEL_MIN: usize = 1 << 16;
/// Weighted CoG: at most this many re-centrings of the weight, stopping once the
/// estimate moves less than `WCOG_TOLERANCE` pixels.
pub const WCOG_ITERATIONS: usize = 50;
pub const WCOG_TOLERANCE: f64 = 1e-7;
/// Diffractive spots: two threads from this many transform points (frames x lenslets x
/// K²): 64 lenslets of K = 32, ~0.1 ms of transforms.
pub const SPOTS_PARALLEL_MIN: usize = 1 << 16;
/// Largest spot transform K = oversample x sampling x bins accepted: each lit lenslet costs
/// q + p b transforms of K points (about 7 ms per lenslet at K = 2^15), so beyond this a
/// frame takes minutes and its buffers gigabytes (sampling = 1e6 asked K = 1.6e7: more
/// than 120 s and 6.5 GB before this limit).
pub const MAX_SPOT_TRANSFORM: usize = 1 << 15;
/// DFT bins per detector pixel per axis: each pixel sums b x b samples of the spot's
/// intensity (the detector integrates over its pixels instead of sampling at a point).
pub const SPOT_BINS_PER_PIXEL: usize = 2;
/// CuReD without a mask: one frame's domain rows are shared by the threads from this many
/// phase points (N ≈ 182), where the second thread starts to pay (docs/benchmarks.md,
/// "Thread cut-offs").
pub const CURED_SPLIT_MIN_PHASE: usize = 1 << 15;
/// CuReD's domain: lenslets per side (see cured.rs for the trade-off; measured there).
pub const DEFAULT_CURED_DOMAIN: usize = 8;
/// The mirror's surface kernel (control/surface.rs) shares its output rows between two threads
/// from this many lattice samples (a 256 x 256 lattice; below it a pass is ~100 µs or less).
pub const SURFACE_PARALLEL_MIN: usize = 1 << 16;
