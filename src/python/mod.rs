//! The PyO3 layer: numpy in and out, the GIL released around work, `WfError` mapped to
//! Python exceptions, Ctrl-C noticed by long work, and panics caught so that none crosses
//! into Python. One file per concern: `runtime` (errors, the GIL, Ctrl-C, panics),
//! `convert` (arguments and outputs), and one per class family: `geometry`,
//! `reconstructors`, `sensor`, `control` (the loop's mirror kernels).

mod control;
mod convert;
mod geometry;
mod reconstructors;
mod runtime;
mod sensor;

use control::*;
use convert::*;
use geometry::*;
use reconstructors::*;
use runtime::*;
use sensor::*;

// The imports every file of the binding shares (each takes them with `use super::*`).
use crate::core::error::WfError;
use crate::core::names::{Boundary, CentroidMethod, Filter, Kind, Method};
use crate::core::par::Stop;
use crate::core::reconstructor::{DEFAULT_MEMORY_LIMIT, Reconstructor, scaled};
use crate::cured::{CuReD, DEFAULT_CURED_DOMAIN};
use crate::fourier::{self, DEFAULT_ITERATIONS, FOURIER_SPLIT_MIN, Fourier, MAX_ITERATIONS};
use crate::geometry::{Csr, Geometry, MAX_N, fmt_shape};
use crate::lstsq::linear::Linear;
use crate::lstsq::{self, LeastSquares};
use crate::sensor::centroid::{BoxLayout, Centroider, centroids};
use crate::sensor::pyramid::{Layout, Pyramid};
use crate::sensor::spots::{LensletArray, MAX_SPOT_TRANSFORM, SPOT_BINS_PER_PIXEL, SpotModel};
use ndarray::{Array2, Array3, ArrayView3, ArrayViewD, Axis, Ix3};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::PyClassInitializer;
use pyo3::exceptions::{PyKeyboardInterrupt, PyMemoryError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt, PyTuple};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGeometry>()?;
    m.add_class::<PyReconstructor>()?;
    m.add_class::<PyLeastSquares>()?;
    m.add_class::<PyFourier>()?;
    m.add_class::<PyLinear>()?;
    m.add_class::<PyCuReD>()?;
    m.add_class::<PyLatticeMap>()?;
    m.add_class::<PyPyramidOptics>()?;
    m.add_class::<PyRealTime>()?;
    m.add_function(wrap_pyfunction!(centroid_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(spot_images, m)?)?;
    m.add_function(wrap_pyfunction!(mirror_residual, m)?)?;
    m.add_function(wrap_pyfunction!(mirror_project, m)?)?;
    m.add("MemoryLimitError", m.py().get_type::<MemoryLimitError>())?;
    m.add("DEFAULT_MEMORY_LIMIT", DEFAULT_MEMORY_LIMIT)?;
    m.add("MAX_N", MAX_N)?;
    m.add("DEFAULT_ITERATIONS", DEFAULT_ITERATIONS)?;
    m.add("MAX_ITERATIONS", MAX_ITERATIONS)?;
    // The names each argument accepts, for the package, the CLI and the tests to read.
    m.add("GEOMETRIES", PyTuple::new(m.py(), Kind::NAMES)?)?;
    m.add("METHODS", PyTuple::new(m.py(), Method::NAMES)?)?;
    m.add("BOUNDARIES", PyTuple::new(m.py(), Boundary::NAMES)?)?;
    m.add("FILTERS", PyTuple::new(m.py(), Filter::NAMES)?)?;
    m.add("CENTROID_METHODS", PyTuple::new(m.py(), CentroidMethod::NAMES)?)?;
    m.add("SPOT_BINS_PER_PIXEL", SPOT_BINS_PER_PIXEL)?;
    m.add("MAX_SPOT_TRANSFORM", MAX_SPOT_TRANSFORM)?;
    m.add("DEFAULT_CURED_DOMAIN", DEFAULT_CURED_DOMAIN)?;
    m.add("FOURIER_SPLIT_MIN", FOURIER_SPLIT_MIN)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
