//! The PyO3 layer: numpy in and out, the GIL released around work, `WfError` mapped to
//! Python exceptions, Ctrl-C noticed by long work, and panics caught so that none crosses
//! into Python.

use crate::centroid::{BoxLayout, Centroider, centroids};
use crate::cured::CuReD;
use crate::error::WfError;
use crate::fourier::{self, Fourier};
use crate::geometry::{Csr, Geometry, fmt_shape};
use crate::linear::Linear;
use crate::lstsq::{self, LeastSquares};
use crate::names::{Boundary, CentroidMethod, Filter, Kind, Method};
use crate::par::Stop;
use crate::reconstructor::{Reconstructor, scaled};
use crate::spots::{LensletArray, SpotModel};
use crate::tuning::{
    DEFAULT_CURED_DOMAIN, DEFAULT_ITERATIONS, DEFAULT_MEMORY_LIMIT, MAX_ITERATIONS, MAX_N, MAX_SPOT_TRANSFORM,
    SPOT_BINS_PER_PIXEL,
};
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

pyo3::create_exception!(
    wfrecon,
    MemoryLimitError,
    PyValueError,
    "Work refused before allocating because it would exceed the memory limit (memory_limit=)."
);

/// How often long work on the calling thread looks for Ctrl-C (Python's signal handlers
/// run only when asked, and only on the main thread).
const INTERRUPT_CHECK: Duration = Duration::from_millis(20);

impl From<WfError> for PyErr {
    fn from(e: WfError) -> PyErr {
        let msg = e.to_string();
        match e {
            WfError::Type { .. } => PyTypeError::new_err(msg),
            WfError::MemoryLimit { .. } => MemoryLimitError::new_err(msg),
            WfError::OutOfMemory { .. } => PyMemoryError::new_err(msg),
            WfError::Interrupted => PyKeyboardInterrupt::new_err(msg),
            WfError::Numerical(_) => PyRuntimeError::new_err(msg),
            _ => PyValueError::new_err(msg),
        }
    }
}

/// Runs `f` without the GIL, handing it a `Stop` that turns Ctrl-C into an early return
/// (the exception the signal handler raised is what Python sees), and turns a panic into
/// a RuntimeError. The check runs on the calling thread (the one Python's handlers run
/// on), at most every `INTERRUPT_CHECK`; other threads see the flag it sets.
fn run_detached<T: Send>(py: Python<'_>, f: impl FnOnce(Stop) -> Result<T, WfError> + Send) -> PyResult<T> {
    let caller = std::thread::current().id();
    let raised: Mutex<Option<PyErr>> = Mutex::new(None);
    let stopped = AtomicBool::new(false);
    let last_check = Mutex::new(Instant::now());
    let stop = || {
        if stopped.load(Ordering::Relaxed) {
            return true;
        }
        if std::thread::current().id() != caller {
            return false;
        }
        let mut last = last_check.lock().unwrap_or_else(|e| e.into_inner());
        if last.elapsed() < INTERRUPT_CHECK {
            return false;
        }
        *last = Instant::now();
        match Python::attach(|py| py.check_signals()) {
            Ok(()) => false,
            Err(e) => {
                *raised.lock().unwrap_or_else(|e| e.into_inner()) = Some(e);
                stopped.store(true, Ordering::Relaxed);
                true
            }
        }
    };
    let result = py.detach(|| catch_unwind(AssertUnwindSafe(|| f(&stop))));
    match result {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(WfError::Interrupted)) => {
            Err(raised.into_inner().unwrap_or_else(|e| e.into_inner()).unwrap_or_else(|| WfError::Interrupted.into()))
        }
        Ok(Err(e)) => Err(e.into()),
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(PyRuntimeError::new_err(format!("internal error in wfrecon (please report): {msg}")))
        }
    }
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}

/// Any real numeric array-like (float64 without a copy; float32, integers and lists are
/// converted) as a float64 array. Complex, bool, strings, objects and None are TypeErrors.
fn as_f64_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        return Ok(a.readonly());
    }
    let expected = "a real float array (float64 or float32)";
    if obj.is_none() {
        return Err(WfError::wrong_type(what, expected, "None").into());
    }
    let array = if obj.is_instance_of::<PyUntypedArray>() {
        obj.clone()
    } else {
        let np = obj.py().import("numpy")?;
        match np.call_method1("asarray", (obj,)) {
            Ok(a) => a,
            Err(_) => return Err(WfError::wrong_type(what, expected, type_name(obj)).into()),
        }
    };
    let untyped = array.cast::<PyUntypedArray>()?;
    let dtype = untyped.dtype();
    match dtype.kind() {
        b'f' | b'i' | b'u' => {
            let converted = array.call_method1("astype", ("float64",))?;
            Ok(converted.cast_into::<PyArrayDyn<f64>>()?.readonly())
        }
        _ => {
            let got = if obj.is_instance_of::<PyUntypedArray>() {
                format!("an array of dtype {}", dtype.str()?)
            } else {
                format!("{} (converts to dtype {})", type_name(obj), dtype.str()?)
            };
            Err(WfError::wrong_type(what, expected, got).into())
        }
    }
}

/// A view of one frame (2-D) or a stack of frames (3-D) as (F, rows, cols).
fn as_stack<'a, S>(view: ArrayViewD<'a, S>, what: &str, expected: String) -> PyResult<ArrayView3<'a, S>> {
    match view.ndim() {
        2 => Ok(view.insert_axis(Axis(0)).into_dimensionality::<Ix3>().expect("3-D")),
        3 => Ok(view.into_dimensionality::<Ix3>().expect("3-D")),
        _ => Err(WfError::shape(what, expected, fmt_shape(view.shape())).into()),
    }
}

fn extract_mask(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<bool>> {
    let expected = "a boolean (N, N) array of valid phase points (or 0/1 numbers)";
    let np = obj.py().import("numpy")?;
    let array = np
        .call_method1("asarray", (obj,))
        .map_err(|_| PyErr::from(WfError::wrong_type("mask", expected, type_name(obj))))?;
    let untyped = array.cast::<PyUntypedArray>()?;
    if untyped.shape() != [n, n] {
        return Err(WfError::shape("mask", format!("({n}, {n})"), fmt_shape(untyped.shape())).into());
    }
    let kind = untyped.dtype().kind();
    if !matches!(kind, b'b' | b'i' | b'u' | b'f') {
        return Err(WfError::wrong_type("mask", expected, format!("dtype {}", untyped.dtype().str()?)).into());
    }
    let values = array.call_method1("astype", ("float64",))?.cast_into::<PyArrayDyn<f64>>()?;
    let values = values.readonly();
    let mut mask = Vec::with_capacity(n * n);
    for &v in values.as_array().iter() {
        if v == 1.0 {
            mask.push(true);
        } else if v == 0.0 {
            mask.push(false);
        } else {
            return Err(WfError::invalid("mask", expected, format!("a value {v}")).into());
        }
    }
    Ok(mask)
}

fn csr_to_scipy<'py>(py: Python<'py>, m: &Csr) -> PyResult<Bound<'py, PyAny>> {
    let sparse = py.import("scipy.sparse")?;
    let data = numpy::PyArray1::from_slice(py, &m.data);
    let indices: Vec<i64> = m.indices.iter().map(|&i| i as i64).collect();
    let indptr: Vec<i64> = m.indptr.iter().map(|&i| i as i64).collect();
    let args = ((data, numpy::PyArray1::from_vec(py, indices), numpy::PyArray1::from_vec(py, indptr)),);
    let kwargs = pyo3::types::PyDict::new(py);
    kwargs.set_item("shape", (m.nrows, m.ncols))?;
    sparse.getattr("csr_array")?.call(args, Some(&kwargs))
}

/// An integer >= `min` (bool is not an integer here).
fn extract_int(obj: &Bound<'_, PyAny>, what: &str, expected: &str, min: i64) -> PyResult<usize> {
    if obj.is_instance_of::<PyBool>() {
        return Err(WfError::wrong_type(what, expected, "bool").into());
    }
    match obj.extract::<i64>() {
        Ok(v) if v >= min => Ok(v as usize),
        Ok(v) => Err(WfError::invalid(what, expected, v.to_string()).into()),
        Err(_) if obj.is_instance_of::<PyInt>() => {
            Err(WfError::invalid(what, expected, obj.repr()?.to_string()).into())
        }
        Err(_) => Err(WfError::wrong_type(what, expected, format!("{} {}", type_name(obj), obj.repr()?)).into()),
    }
}

/// A number of bytes: an integer >= 0 of any size (beyond 2⁶⁴ it means "no limit"), or a
/// whole float such as 1e9.
fn extract_bytes(obj: Option<&Bound<'_, PyAny>>) -> PyResult<u64> {
    let Some(obj) = obj else { return Ok(DEFAULT_MEMORY_LIMIT) };
    let (what, expected) = ("memory_limit", "a whole number of bytes >= 0 (e.g. 2**31 or 4e9)");
    if obj.is_instance_of::<PyBool>() {
        return Err(WfError::wrong_type(what, expected, "bool").into());
    }
    if obj.is_instance_of::<PyFloat>() {
        let v: f64 = obj.extract()?;
        if !(v.is_finite() && v >= 0.0 && v.fract() == 0.0) {
            return Err(WfError::invalid(what, expected, obj.repr()?.to_string()).into());
        }
        return Ok(if v >= u64::MAX as f64 { u64::MAX } else { v as u64 });
    }
    match obj.extract::<u64>() {
        Ok(v) => Ok(v),
        Err(_) if obj.is_instance_of::<PyInt>() || obj.hasattr("__index__")? => {
            if obj.lt(0)? {
                Err(WfError::invalid(what, expected, obj.repr()?.to_string()).into())
            } else {
                Ok(u64::MAX)
            }
        }
        Err(_) => Err(WfError::wrong_type(what, expected, type_name(obj)).into()),
    }
}

/// An optional number: finite, >= 0 (> 0 with `positive`).
fn extract_number(obj: Option<&Bound<'_, PyAny>>, what: &str, expected: &str, positive: bool) -> PyResult<Option<f64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    if obj.is_instance_of::<PyBool>() {
        return Err(WfError::wrong_type(what, expected, "bool").into());
    }
    let v: f64 = obj.extract().map_err(|_| PyErr::from(WfError::wrong_type(what, expected, type_name(obj))))?;
    if !(v.is_finite() && (v > 0.0 || (!positive && v == 0.0))) {
        return Err(WfError::invalid(what, expected, v.to_string()).into());
    }
    Ok(Some(v))
}

/// Slope noise (standard deviation, rad per length unit): a number for every slope, or a
/// pair of arrays shaped like sx and sy; the valid slopes' values, stacked.
fn extract_noise(obj: Option<&Bound<'_, PyAny>>, g: &Geometry) -> PyResult<Option<Vec<f64>>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    let expected = "a standard deviation > 0, or a pair of arrays shaped like sx and sy";
    let is_pair = obj.is_instance_of::<pyo3::types::PyTuple>() || obj.is_instance_of::<pyo3::types::PyList>();
    if !is_pair {
        let sigma = extract_number(Some(obj), "noise", expected, true)?.expect("given");
        return Ok(Some(vec![sigma; g.n_slopes()]));
    }
    let pair: (Bound<'_, PyAny>, Bound<'_, PyAny>) =
        obj.extract().map_err(|_| PyErr::from(WfError::wrong_type("noise", expected, type_name(obj))))?;
    let (nx, ny) = (as_f64_array(&pair.0, "noise[0] (like sx)")?, as_f64_array(&pair.1, "noise[1] (like sy)")?);
    let ((xr, xc), (yr, yc)) = g.slope_shapes();
    for (arr, what, shape) in [(&nx, "noise[0] (like sx)", [xr, xc]), (&ny, "noise[1] (like sy)", [yr, yc])] {
        if arr.shape() != shape {
            return Err(WfError::shape(what, fmt_shape(&shape), fmt_shape(arr.shape())).into());
        }
    }
    let (vx, vy) = (nx.as_array().insert_axis(Axis(0)), ny.as_array().insert_axis(Axis(0)));
    let (vx, vy) = (vx.into_dimensionality::<Ix3>().expect("3-D"), vy.into_dimensionality::<Ix3>().expect("3-D"));
    let mut sigma = vec![0.0; g.n_slopes()];
    g.stack_frame(&vx, &vy, 0, &mut sigma);
    Ok(Some(sigma))
}

fn extract_geometry<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyGeometry>> {
    obj.cast::<PyGeometry>()
        .cloned()
        .map_err(|_| WfError::wrong_type("geometry", "a wfrecon.Geometry", type_name(obj)).into())
}

/// One of the names of `T` (case-insensitive), or `default` when not given.
fn extract_name<T: std::str::FromStr<Err = WfError>>(
    obj: Option<&Bound<'_, PyAny>>,
    what: &str,
    names: &[&str],
    default: T,
) -> PyResult<T> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(default) };
    let expected = format!("one of {}", names.iter().map(|n| format!("'{n}'")).collect::<Vec<_>>().join(", "));
    let text: String = obj.extract().map_err(|_| PyErr::from(WfError::wrong_type(what, expected, type_name(obj))))?;
    Ok(text.parse()?)
}

/// float64 or float32, given any way numpy.dtype understands ("float32", np.float32,
/// np.dtype("f4"), float).
fn extract_single(obj: Option<&Bound<'_, PyAny>>) -> PyResult<bool> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(false) };
    let expected = "'float64' or 'float32' (the precision of the dense R or of the Fourier transforms)";
    let np = obj.py().import("numpy")?;
    let dtype = np.call_method1("dtype", (obj,)).map_err(|_| {
        PyErr::from(WfError::invalid("dtype", expected, obj.repr().map(|r| r.to_string()).unwrap_or_default()))
    })?;
    match dtype.getattr("name")?.extract::<String>()?.as_str() {
        "float64" => Ok(false),
        "float32" => Ok(true),
        other => Err(WfError::invalid("dtype", expected, format!("'{other}'")).into()),
    }
}

/// Sampling geometry on an N x N phase grid: kind "fried", "hudgin" or "southwell", an
/// optional boolean (N, N) mask of valid phase points and the pitch h (metres, or any
/// length unit: slopes are then phase per that unit). Immutable.
#[pyclass(name = "Geometry", module = "wfrecon", frozen)]
pub struct PyGeometry {
    inner: Arc<Geometry>,
}

impl PyGeometry {
    /// (F, rows, cols) views of slope arrays given as 2-D frames or 3-D stacks, and
    /// whether they were single frames (the shapes are the reconstructor's to check:
    /// periodic Fourier also takes full (N, N) slopes).
    fn slope_stacks<'py, S: numpy::Element>(
        &self,
        sx: &'py PyReadonlyArrayDyn<'py, S>,
        sy: &'py PyReadonlyArrayDyn<'py, S>,
    ) -> PyResult<(ArrayView3<'py, S>, ArrayView3<'py, S>, bool)> {
        let ((xr, xc), (yr, yc)) = self.inner.slope_shapes();
        let sx_view = as_stack(sx.as_array(), "sx", format!("({xr}, {xc}) or (frames, {xr}, {xc})"))?;
        let sy_view = as_stack(sy.as_array(), "sy", format!("({yr}, {yc}) or (frames, {yr}, {yc})"))?;
        if sy.ndim() != sx.ndim() {
            return Err(WfError::shape("sy", format!("{} dimensions like sx", sx.ndim()), fmt_shape(sy.shape())).into());
        }
        Ok((sx_view, sy_view, sx.ndim() == 2))
    }
}

#[pymethods]
impl PyGeometry {
    #[new]
    #[pyo3(signature = (kind, n, mask=None, pitch=None), text_signature = "(kind, n, mask=None, pitch=1.0)")]
    fn new(
        py: Python<'_>,
        kind: &Bound<'_, PyAny>,
        n: &Bound<'_, PyAny>,
        mask: Option<&Bound<'_, PyAny>>,
        pitch: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        if kind.is_none() {
            let expected =
                format!("one of {}", Kind::NAMES.iter().map(|k| format!("'{k}'")).collect::<Vec<_>>().join(", "));
            return Err(WfError::wrong_type("kind", expected, "None").into());
        }
        let kind: Kind = extract_name(Some(kind), "kind", Kind::NAMES, Kind::Fried)?;
        let n = extract_int(n, "n", &format!("an integer from 2 to {MAX_N} (phase points per side)"), 2)?;
        let pitch: f64 = match pitch {
            None => 1.0,
            Some(p) if p.is_instance_of::<PyBool>() => {
                return Err(WfError::wrong_type("pitch", "a finite number > 0", "bool").into());
            }
            Some(p) => p
                .extract()
                .map_err(|_| PyErr::from(WfError::wrong_type("pitch", "a finite number > 0", type_name(p))))?,
        };
        let mask = match mask {
            Some(m) if !m.is_none() => Some(extract_mask(m, n.min(MAX_N))?),
            _ => None,
        };
        let inner = run_detached(py, move |_| Geometry::new(kind, n, mask.as_deref(), pitch))?;
        Ok(PyGeometry { inner: Arc::new(inner) })
    }

    // One getter per property, each forwarding to the Rust object: pyo3's way, and the
    // same shape in every class here (a deliberate repetition `duplicates` reports).

    /// "fried", "hudgin" or "southwell".
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind().name()
    }
    /// Phase points per side.
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }
    /// The pitch h: a slope times h is a phase difference.
    #[getter]
    fn pitch(&self) -> f64 {
        self.inner.pitch()
    }
    /// (N, N)
    #[getter]
    fn phase_shape(&self) -> (usize, usize) {
        self.inner.phase_shape()
    }
    /// ((rows, cols) of sx, (rows, cols) of sy)
    #[getter]
    fn slope_shapes(&self) -> ((usize, usize), (usize, usize)) {
        self.inner.slope_shapes()
    }
    /// Boolean (N, N) array of valid phase points (a copy).
    #[getter]
    fn mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<bool>> {
        let n = self.inner.n();
        let a = Array2::from_shape_vec((n, n), self.inner.mask().to_vec()).expect("n*n");
        PyArray2::from_owned_array(py, a)
    }
    /// Boolean masks of the valid sx and sy (shapes `slope_shapes`).
    fn slope_masks<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray2<bool>>, Bound<'py, PyArray2<bool>>) {
        let ((xr, xc), (yr, yc)) = self.inner.slope_shapes();
        let mut mx = Array2::from_elem((xr, xc), false);
        let mut my = Array2::from_elem((yr, yc), false);
        for &k in self.inner.sx_points() {
            mx[[k as usize / xc, k as usize % xc]] = true;
        }
        for &k in self.inner.sy_points() {
            my[[k as usize / yc, k as usize % yc]] = true;
        }
        (PyArray2::from_owned_array(py, mx), PyArray2::from_owned_array(py, my))
    }
    /// Number of valid phase points (columns of A).
    #[getter]
    fn n_phase(&self) -> usize {
        self.inner.n_phase()
    }
    /// Number of valid slopes (columns of D): valid sx then valid sy.
    #[getter]
    fn n_slopes(&self) -> usize {
        self.inner.n_slopes()
    }
    /// The stacked valid-slope vector: concatenate([sx[valid], sy[valid]]), each in C
    /// order, shape (n_slopes,); for stacks (F, ...) of frames, (F, n_slopes). The layout
    /// of A, D and LeastSquares.matrix().
    fn stack_slopes<'py>(
        &self,
        py: Python<'py>,
        sx: &Bound<'py, PyAny>,
        sy: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (sx_arr, sy_arr) = (as_f64_array(sx, "sx")?, as_f64_array(sy, "sy")?);
        let (sx_view, sy_view, single) = self.slope_stacks(&sx_arr, &sy_arr)?;
        self.inner.check_slope_shapes(&sx_view, &sy_view)?;
        let (frames, m) = (sx_view.shape()[0], self.inner.n_slopes());
        let mut out = try_array(ndarray::Ix2(frames, m), 0.0, "the stacked slopes")?;
        for (f, mut row) in out.outer_iter_mut().enumerate() {
            self.inner.stack_frame(&sx_view, &sy_view, f, row.as_slice_mut().expect("C order"));
        }
        Ok(if single {
            PyArray1::from_owned_array(py, out.index_axis_move(Axis(0), 0)).into_any()
        } else {
            PyArray2::from_owned_array(py, out).into_any()
        })
    }
    /// The inverse of stack_slopes: (sx, sy) from a stacked valid-slope vector (n_slopes,)
    /// or a stack of them (F, n_slopes), NaN where a slope is not valid.
    fn split_slopes<'py>(&self, py: Python<'py>, slopes: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        let arr = as_f64_array(slopes, "slopes")?;
        let view = arr.as_array();
        let m = self.inner.n_slopes();
        let stack = match view.ndim() {
            1 | 2 if view.shape().last() == Some(&m) => {
                view.to_shape((view.len() / m.max(1), m)).expect("contiguous reshape").into_owned()
            }
            _ => {
                let expected = format!("({m},) or (frames, {m}) (the geometry's n_slopes)");
                return Err(WfError::shape("slopes", expected, fmt_shape(view.shape())).into());
            }
        };
        let ((xr, xc), (yr, yc)) = self.inner.slope_shapes();
        let frames = stack.nrows();
        let mut sx = try_array(ndarray::Ix3(frames, xr, xc), 0.0, "sx")?;
        let mut sy = try_array(ndarray::Ix3(frames, yr, yc), 0.0, "sy")?;
        for f in 0..frames {
            let row = stack.row(f);
            let values = row.as_slice().expect("owned C order");
            self.inner.split_frame(values, sx.index_axis_mut(Axis(0), f), sy.index_axis_mut(Axis(0), f));
        }
        let wrap = |a: Array3<f64>| -> Bound<'py, PyAny> {
            if view.ndim() == 1 {
                PyArray2::from_owned_array(py, a.index_axis_move(Axis(0), 0)).into_any()
            } else {
                PyArray3::from_owned_array(py, a).into_any()
            }
        };
        PyTuple::new(py, [wrap(sx), wrap(sy)])
    }
    /// (A, D) of the paper's eq. 4 as scipy.sparse.csr_array: A @ phase = D @ slopes, with
    /// phase the valid phase points in C order and slopes the stacked valid-slope vector.
    fn operators<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let inner = &self.inner;
        let (a, d) = run_detached(py, move |_| inner.operators())?;
        PyTuple::new(py, [csr_to_scipy(py, &a)?, csr_to_scipy(py, &d)?])
    }
    /// Orthonormal basis (n_phase, k) of the null space of A: the modes no slope sees
    /// (piston per piece of the mask; for Fried also waffle per piece).
    fn null_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let groups = self.inner.null_space_groups()?;
        let mut z = Array2::<f64>::zeros((self.inner.n_phase(), groups.len()));
        for (j, group) in groups.iter().enumerate() {
            let w = 1.0 / (group.len() as f64).sqrt();
            for &i in group {
                z[[i, j]] = w;
            }
        }
        Ok(PyArray2::from_owned_array(py, z))
    }
    fn __repr__(&self) -> String {
        let g = &self.inner;
        let mask =
            if g.is_masked() { format!(", mask=<{} of {} points>", g.n_phase(), g.n() * g.n()) } else { String::new() };
        let h = g.pitch();
        // Plain decimals as they are (pitch=0.15), exponents for extreme pitches (1e-200).
        let pitch = if (1e-4..1e16).contains(&h.abs()) { format!("{h}") } else { format!("{h:e}") };
        format!("Geometry({:?}, {}{mask}, pitch={pitch})", g.kind().name(), g.n())
    }
}

/// Every reconstructor's `reconstruct`: slopes in (2-D frames or 3-D stacks, any real
/// dtype and layout), `out` checked or made, the work run without the GIL.
fn reconstruct_py<'py>(
    py: Python<'py>,
    geometry: &Py<PyGeometry>,
    rec: &(dyn Reconstructor + Send + Sync),
    sx: &Bound<'py, PyAny>,
    sy: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    if let (Ok(x), Ok(y)) = (sx.cast::<PyArrayDyn<f32>>(), sy.cast::<PyArrayDyn<f32>>()) {
        // float32 slopes go to the reconstructor as they are (Fourier reads them directly,
        // the others make their float64 copy without the GIL).
        let (x, y) = (x.readonly(), y.readonly());
        let (sx_view, sy_view, single) = geometry.get().slope_stacks(&x, &y)?;
        let frames = sx_view.shape()[0];
        return write_phases(py, rec, frames, single, out, |o, stop| {
            scaled(rec, sx_view, sy_view, o, stop, |x, y, o, stop| rec.reconstruct_f32_until(x, y, o, stop))
        });
    }
    let (sx_arr, sy_arr) = (as_f64_array(sx, "sx")?, as_f64_array(sy, "sy")?);
    let (sx_view, sy_view, single) = geometry.get().slope_stacks(&sx_arr, &sy_arr)?;
    let frames = sx_view.shape()[0];
    write_phases(py, rec, frames, single, out, |o, stop| {
        scaled(rec, sx_view, sy_view, o, stop, |x, y, o, stop| rec.reconstruct_until(x, y, o, stop))
    })
}

/// A zero-filled float64 array of `dims` made by numpy, or the MemoryError numpy raises when
/// it cannot be had (the numpy crate's constructors panic on that instead).
fn zeros_f64<'py>(py: Python<'py>, dims: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    use numpy::Element;
    use numpy::npyffi::{PY_ARRAY_API, npy_intp};
    let mut d: Vec<npy_intp> = dims.iter().map(|&v| v as npy_intp).collect();
    // SAFETY: PyArray_Zeros takes the dimensions by pointer (read only) and steals the
    // reference to the descriptor; a null return has set the Python error fetched here.
    unsafe {
        let ptr = PY_ARRAY_API.PyArray_Zeros(
            py,
            d.len() as std::os::raw::c_int,
            d.as_mut_ptr(),
            f64::get_dtype(py).into_dtype_ptr(),
            0,
        );
        Bound::from_owned_ptr_or_err(py, ptr)
    }
}

/// A float64 ndarray of `shape` filled with `value`, allocated fallibly (MemoryError, not an
/// abort, when the system refuses).
fn try_array<D: ndarray::Dimension>(shape: D, value: f64, what: &str) -> PyResult<ndarray::Array<f64, D>> {
    let data = crate::error::try_filled(shape.size(), value, what)?;
    Ok(ndarray::Array::from_shape_vec(shape, data).expect("the shape's size"))
}

/// `out` checked (float64, the output shape) or made, then `run` fills it without the GIL.
fn write_phases<'py>(
    py: Python<'py>,
    rec: &(dyn Reconstructor + Send + Sync),
    frames: usize,
    single: bool,
    out: Option<&Bound<'py, PyAny>>,
    run: impl FnOnce(crate::reconstructor::FramesMut, Stop) -> Result<(), WfError> + Send,
) -> PyResult<Bound<'py, PyAny>> {
    let n = rec.geometry().n();
    let out_obj: Bound<'py, PyAny> = match out {
        Some(o) if !o.is_none() => {
            let arr = o.cast::<PyArrayDyn<f64>>().map_err(|_| {
                let got = match o.cast::<PyUntypedArray>() {
                    Ok(u) => {
                        format!("an array of dtype {}", u.dtype().str().map(|s| s.to_string()).unwrap_or_default())
                    }
                    Err(_) => type_name(o),
                };
                PyErr::from(WfError::wrong_type("out", "a float64 numpy array", got))
            })?;
            let expected = if single { vec![n, n] } else { vec![frames, n, n] };
            if arr.shape() != expected.as_slice() {
                return Err(WfError::shape("out", fmt_shape(&expected), fmt_shape(arr.shape())).into());
            }
            o.clone()
        }
        _ if single => zeros_f64(py, &[n, n])?,
        _ => zeros_f64(py, &[frames, n, n])?,
    };
    {
        let out_arr = out_obj.cast::<PyArrayDyn<f64>>()?;
        let mut rw = out_arr.try_readwrite().map_err(|e| {
            PyErr::from(WfError::invalid("out", "a writeable array not shared with the inputs", e.to_string()))
        })?;
        let out_view = rw.as_array_mut();
        let out_view = if single { out_view.insert_axis(Axis(0)) } else { out_view };
        let out_view = out_view.into_dimensionality::<Ix3>().expect("3-D");
        run_detached(py, move |stop| run(out_view, stop))?;
    }
    Ok(out_obj)
}

/// What every reconstructor shares: its geometry and `reconstruct`. LeastSquares, Fourier
/// and Linear are its kinds; `Reconstructor(engine)` shares another reconstructor's engine,
/// for Python subclasses that choose one at construction (wfrecon.MAP).
#[pyclass(name = "Reconstructor", module = "wfrecon", subclass, frozen)]
pub struct PyReconstructor {
    rec: Arc<dyn Reconstructor + Send + Sync>,
    geometry: Py<PyGeometry>,
}

#[pymethods]
impl PyReconstructor {
    #[new]
    #[pyo3(signature = (engine, /))]
    fn new(py: Python<'_>, engine: &Bound<'_, PyAny>) -> PyResult<Self> {
        let engine = engine
            .cast::<PyReconstructor>()
            .map_err(|_| PyErr::from(WfError::wrong_type("engine", "a wfrecon reconstructor", type_name(engine))))?;
        let e = engine.get();
        Ok(PyReconstructor { rec: e.rec.clone(), geometry: e.geometry.clone_ref(py) })
    }

    #[getter]
    fn geometry(&self, py: Python<'_>) -> Py<PyGeometry> {
        self.geometry.clone_ref(py)
    }

    /// Phase (N, N) in radians from sx, sy (rad per pitch unit), or a stack (F, N, N) from
    /// stacks (F, ...). NaN outside the mask; the unseen modes (piston, Fried waffle, ...)
    /// are zero. `out=` (float64, the output shape) is filled and returned without
    /// allocating. Periodic Fourier also takes Fried and Hudgin slopes on the full (N, N)
    /// torus, wrap-around differences included.
    #[pyo3(signature = (sx, sy, out=None))]
    fn reconstruct<'py>(
        &self,
        py: Python<'py>,
        sx: &Bound<'py, PyAny>,
        sy: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        reconstruct_py(py, &self.geometry, &*self.rec, sx, sy, out)
    }
}

/// Least-squares reconstructor: the minimum-norm solution pinv(A) @ D @ s, in the units
/// of the slopes times the pitch (rad for slopes in rad per pitch unit). dtype="float32":
/// each frame reads single precision (the dense R, or a float32 copy of the sparse factor
/// beside the float64 one), results float64 and within ~1e-5 relative of float64.
#[pyclass(name = "LeastSquares", module = "wfrecon", extends = PyReconstructor, frozen)]
pub struct PyLeastSquares {
    inner: Arc<LeastSquares>,
}

#[pymethods]
impl PyLeastSquares {
    #[new]
    #[pyo3(signature = (geometry, method=None, memory_limit=None, dtype=None, *, noise=None, regularization=None, biharmonic=None),
           text_signature = "(geometry, method='auto', memory_limit=2147483648, dtype='float64', *, noise=None, regularization=None, biharmonic=None)")]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        method: Option<&Bound<'_, PyAny>>,
        memory_limit: Option<&Bound<'_, PyAny>>,
        dtype: Option<&Bound<'_, PyAny>>,
        noise: Option<&Bound<'_, PyAny>>,
        regularization: Option<&Bound<'_, PyAny>>,
        biharmonic: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let g = geometry.get().inner.clone();
        let sigma = extract_noise(noise, &g)?;
        let weights = sigma.map(|s| g.equation_weights(&s)).transpose()?;
        let regularization =
            extract_number(regularization, "regularization", "a finite number >= 0 (dimensionless)", false)?;
        let biharmonic =
            extract_number(biharmonic, "biharmonic", "a finite number > 0 (1/rad²: 1/Var of the Laplacian)", true)?;
        let prior = match (regularization, biharmonic) {
            (None, None) => lstsq::Prior::None,
            (Some(alpha), None) => lstsq::Prior::Ridge(alpha),
            (None, Some(p)) => lstsq::Prior::Laplacian(p),
            (Some(_), Some(_)) => {
                let expected = "one prior: regularization= (a ridge) or biharmonic= (a Laplacian prior)";
                return Err(WfError::invalid("regularization, biharmonic", expected, "both").into());
            }
        };
        let options = lstsq::Options {
            method: extract_name(method, "method", Method::NAMES, Method::Auto)?,
            memory_limit: extract_bytes(memory_limit)?,
            single: extract_single(dtype)?,
            terms: lstsq::Terms { weights, prior },
        };
        let inner = Arc::new(run_detached(py, move |stop| LeastSquares::build(&g, &options, stop))?);
        let base = PyReconstructor { rec: inner.clone(), geometry: geometry.unbind() };
        Ok(PyClassInitializer::from(base).add_subclass(PyLeastSquares { inner }))
    }

    /// "dense" or "sparse" ("auto" resolved).
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method().name()
    }

    /// The reconstructor matrix R = pinv(A) @ D, shape (n_phase, n_slopes), acting on the
    /// stacked valid-slope vector (Geometry.stack_slopes). The sparse method computes it
    /// on request (n_phase solves), within the memory limit.
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let inner = &self.inner;
        let data = run_detached(py, move |stop| inner.matrix(stop))?;
        let g = inner.geometry();
        let a = Array2::from_shape_vec((g.n_phase(), g.n_slopes()), data).expect("shape");
        Ok(PyArray2::from_owned_array(py, a))
    }

    /// trace(R Rᵀ) / n_phase: mean phase variance per point (rad²) for white slope noise of
    /// unit variance (1 (rad / pitch unit)²). The sparse method computes it from solves,
    /// without R (n_phase solves).
    fn noise_propagation(&self, py: Python<'_>) -> PyResult<f64> {
        let inner = &self.inner;
        run_detached(py, move |stop| inner.noise_propagation(stop))
    }

    /// "float32" when each frame reads single precision: the dense R, or the sparse
    /// method's float32 copy of its factor (outputs are float64 either way; matrix() and
    /// noise_propagation() stay float64), else "float64".
    #[getter]
    fn dtype(&self) -> &'static str {
        if self.inner.single_precision() { "float32" } else { "float64" }
    }

    /// Entries of the sparse Cholesky factor of the grounded normal matrix.
    #[getter]
    fn factor_nnz(&self) -> usize {
        self.inner.factor_nnz()
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        format!("LeastSquares({:?} N={}, method={:?})", g.kind().name(), g.n(), self.method())
    }
}

/// A reconstructor given by its matrix: phase = R @ s on the stacked valid slopes
/// (Geometry.stack_slopes), R of shape (n_phase, n_slopes), e.g. a calibrated reconstructor
/// or the minimum-variance one wfrecon.MAP builds. NaN outside the mask; R is kept as given
/// (no mode is removed). dtype="float32" keeps it in single precision.
#[pyclass(name = "Linear", module = "wfrecon", extends = PyReconstructor, frozen)]
pub struct PyLinear {
    inner: Arc<Linear>,
}

#[pymethods]
impl PyLinear {
    #[new]
    #[pyo3(signature = (geometry, matrix, dtype=None), text_signature = "(geometry, matrix, dtype='float64')")]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        matrix: &Bound<'_, PyAny>,
        dtype: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let g = geometry.get().inner.clone();
        let single = extract_single(dtype)?;
        let r = as_f64_array(matrix, "matrix")?;
        let (n, m) = (g.n_phase(), g.n_slopes());
        if r.shape() != [n, m] {
            let expected = format!("({n}, {m}) (the geometry's n_phase, n_slopes)");
            return Err(WfError::shape("matrix", expected, fmt_shape(r.shape())).into());
        }
        let rows = r.as_array().as_standard_layout().into_owned();
        let rows = rows.as_slice().expect("standard layout");
        let inner = Arc::new(run_detached(py, move |_| Linear::new(&g, rows, single))?);
        let base = PyReconstructor { rec: inner.clone(), geometry: geometry.unbind() };
        Ok(PyClassInitializer::from(base).add_subclass(PyLinear { inner }))
    }

    /// R (n_phase, n_slopes), a copy.
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let g = self.inner.geometry();
        let a =
            Array2::from_shape_vec((g.n_phase(), g.n_slopes()), self.inner.dense().matrix().to_f64()).expect("shape");
        PyArray2::from_owned_array(py, a)
    }

    /// "float32" or "float64": the precision R is kept in.
    #[getter]
    fn dtype(&self) -> &'static str {
        if matches!(self.inner.dense().matrix(), crate::dense::DenseMatrix::F32(_)) { "float32" } else { "float64" }
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        format!("Linear({:?} N={}, {} x {})", g.kind().name(), g.n(), g.n_phase(), g.n_slopes())
    }
}

/// Fourier reconstructor: O(N² log N) per frame, FFT plans and filters made once.
/// boundary: "periodic" | "extension" (default) | "mirror" | "gerchberg" (with
/// `iterations`, default 10). Masks need "extension" or "gerchberg". filter (Fried only):
/// "least-squares" (default) or "modified-hudgin". With r0 (metres) the Wiener filter for
/// von Kármán turbulence (outer scale L0, metres) and white slope noise (`noise`, standard
/// deviation in rad per metre); aliasing=True models the lenslets' averaging and the
/// frequencies they fold into the band (formulas in src/wiener.rs).
#[pyclass(name = "Fourier", module = "wfrecon", extends = PyReconstructor, frozen)]
pub struct PyFourier {
    inner: Arc<Fourier>,
}

#[pymethods]
impl PyFourier {
    #[new]
    #[pyo3(signature = (geometry, boundary=None, iterations=None, filter=None, memory_limit=None, *, r0=None, L0=None, noise=None, aliasing=None, dtype=None),
           text_signature = "(geometry, boundary='extension', iterations=None, filter='least-squares', memory_limit=2147483648, *, r0=None, L0=math.inf, noise=0.0, aliasing=False, dtype='float64')")]
    #[allow(clippy::too_many_arguments, non_snake_case)]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        boundary: Option<&Bound<'_, PyAny>>,
        iterations: Option<&Bound<'_, PyAny>>,
        filter: Option<&Bound<'_, PyAny>>,
        memory_limit: Option<&Bound<'_, PyAny>>,
        r0: Option<&Bound<'_, PyAny>>,
        L0: Option<&Bound<'_, PyAny>>,
        noise: Option<&Bound<'_, PyAny>>,
        aliasing: Option<&Bound<'_, PyAny>>,
        dtype: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let single = extract_single(dtype)?;
        let r0 = extract_number(r0, "r0", "a finite number > 0 (metres)", true)?;
        let l0 = match L0.filter(|o| !o.is_none()) {
            None => f64::INFINITY,
            Some(o) => {
                let v: f64 = o.extract().map_err(|_| {
                    PyErr::from(WfError::wrong_type("L0", "a number > 0 (metres) or inf", type_name(o)))
                })?;
                if v.is_nan() || v <= 0.0 {
                    return Err(WfError::invalid("L0", "a number > 0 (metres) or inf", v.to_string()).into());
                }
                v
            }
        };
        let noise = extract_number(noise, "noise", "a finite standard deviation >= 0 (rad per metre)", false)?;
        let aliasing = match aliasing.filter(|o| !o.is_none()) {
            None => false,
            Some(o) if o.is_instance_of::<PyBool>() => o.extract::<bool>()?,
            Some(o) => return Err(WfError::wrong_type("aliasing", "True or False", type_name(o)).into()),
        };
        let wiener = match r0 {
            Some(r0) => Some(crate::wiener::Wiener { r0, l0, noise: noise.unwrap_or(0.0), aliasing }),
            None if noise.is_some() || aliasing || l0.is_finite() => {
                let what = "r0";
                return Err(WfError::invalid(
                    what,
                    "a Fried parameter (metres) for the Wiener filter's noise, L0 and aliasing",
                    "none",
                )
                .into());
            }
            None => None,
        };
        let expected = format!("an integer from 0 to {MAX_ITERATIONS} (Gerchberg iterations)");
        let options = fourier::Options {
            boundary: extract_name(boundary, "boundary", Boundary::NAMES, Boundary::Extension)?,
            iterations: iterations
                .filter(|i| !i.is_none())
                .map(|i| extract_int(i, "iterations", &expected, 0))
                .transpose()?,
            filter: extract_name(filter, "filter", Filter::NAMES, Filter::LeastSquares)?,
            memory_limit: extract_bytes(memory_limit)?,
            wiener,
            single,
        };
        let g = geometry.get().inner.clone();
        let inner = Arc::new(run_detached(py, move |_| Fourier::build(&g, &options))?);
        let base = PyReconstructor { rec: inner.clone(), geometry: geometry.unbind() };
        Ok(PyClassInitializer::from(base).add_subclass(PyFourier { inner }))
    }

    #[getter]
    fn boundary(&self) -> &'static str {
        self.inner.boundary().name()
    }
    /// "float64", or "float32" (transforms and filters in single precision).
    #[getter]
    fn dtype(&self) -> &'static str {
        if self.inner.single_precision() { "float32" } else { "float64" }
    }
    /// "least-squares" or "modified-hudgin".
    #[getter]
    fn filter(&self) -> &'static str {
        self.inner.filter().name()
    }
    /// Gerchberg iterations (0 for the other boundaries).
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations()
    }
    /// Side of the periodic grid the FFTs run on (N, or 2N for "mirror").
    #[getter]
    fn grid(&self) -> usize {
        self.inner.grid()
    }
    /// Fried parameter (metres) of the Wiener filter, None for the least-squares filters.
    #[getter]
    fn r0(&self) -> Option<f64> {
        self.inner.wiener().map(|w| w.r0)
    }
    /// Outer scale (metres, inf for Kolmogorov) of the Wiener filter, None without one.
    #[getter]
    #[allow(non_snake_case)]
    fn L0(&self) -> Option<f64> {
        self.inner.wiener().map(|w| w.l0)
    }
    /// Slope-noise standard deviation (rad per metre) the Wiener filter assumes, None without one.
    #[getter]
    fn noise(&self) -> Option<f64> {
        self.inner.wiener().map(|w| w.noise)
    }
    /// Whether the Wiener filter models the lenslets' averaging and aliasing.
    #[getter]
    fn aliasing(&self) -> bool {
        self.inner.wiener().is_some_and(|w| w.aliasing)
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        format!(
            "Fourier({:?} N={}, boundary={:?}, filter={:?}, dtype={:?})",
            g.kind().name(),
            g.n(),
            self.boundary(),
            self.filter(),
            self.dtype()
        )
    }
}

/// CuReD, the cumulative reconstructor with domain decomposition (Fried geometry): O(N²)
/// per frame, no matrix. `domain`: lenslets per domain side, 1 to N - 1 (None: 8, or N - 1
/// when there are fewer lenslets); smaller domains propagate less noise, larger ones are a
/// little faster (see cured.rs).
#[pyclass(name = "CuReD", module = "wfrecon", extends = PyReconstructor, frozen)]
pub struct PyCuReD {
    inner: Arc<CuReD>,
}

#[pymethods]
impl PyCuReD {
    #[new]
    #[pyo3(signature = (geometry, domain=None), text_signature = "(geometry, domain=None)")]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        domain: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let g = geometry.get().inner.clone();
        let domain = match domain.filter(|d| !d.is_none()) {
            Some(d) => extract_int(d, "domain", "lenslets per domain side, an integer from 1 to N - 1", 0)?,
            None => DEFAULT_CURED_DOMAIN.min(g.n().saturating_sub(1).max(1)),
        };
        let inner = Arc::new(run_detached(py, move |_| CuReD::new(&g, domain))?);
        let base = PyReconstructor { rec: inner.clone(), geometry: geometry.unbind() };
        Ok(PyClassInitializer::from(base).add_subclass(PyCuReD { inner }))
    }

    /// Lenslets per domain side.
    #[getter]
    fn domain(&self) -> usize {
        self.inner.domain()
    }

    fn __repr__(&self) -> String {
        format!("CuReD('fried' N={}, domain={})", self.inner.geometry().n(), self.inner.domain())
    }
}

/// (cx, cy, lenslets without flux).
type Centroids<'py> = (Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>, usize);

/// Centroids of the p x p lenslet boxes of C-contiguous frames (F, H, W) of float64,
/// float32, uint16 or uint8: (cx, cy) of shape (F, H/p, W/p) in pixels from each box's
/// centre, and the number of boxes without flux (NaN). wfrecon.centroids is the public face.
#[pyfunction]
#[pyo3(signature = (frames, lenslet_pixels, method, threshold=None, fwhm=None, template=None, window=None))]
#[allow(clippy::too_many_arguments)]
fn centroid_boxes<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    lenslet_pixels: &Bound<'py, PyAny>,
    method: &Bound<'py, PyAny>,
    threshold: Option<&Bound<'py, PyAny>>,
    fwhm: Option<&Bound<'py, PyAny>>,
    template: Option<&Bound<'py, PyAny>>,
    window: Option<&Bound<'py, PyAny>>,
) -> PyResult<Centroids<'py>> {
    let p = extract_int(lenslet_pixels, "lenslet_pixels", "an integer >= 1 (pixels per lenslet side)", 1)?;
    let name = extract_name(Some(method), "method", CentroidMethod::NAMES, CentroidMethod::Cog)?;
    let needs = |what: &str, obj: Option<&Bound<'py, PyAny>>, expected: &str| -> PyResult<f64> {
        extract_number(obj, what, expected, false)?.ok_or_else(|| {
            WfError::invalid(what, format!("{expected} (method '{}' needs it)", name.name()), "None").into()
        })
    };
    let centroider = match name {
        CentroidMethod::Cog => Centroider::Cog,
        CentroidMethod::Tcog => Centroider::Tcog {
            threshold: needs("threshold", threshold, "a fraction of each lenslet's peak in [0, 1)")?,
        },
        CentroidMethod::Wcog => Centroider::Wcog { fwhm: needs("fwhm", fwhm, "the weight's FWHM in pixels, > 0")? },
        CentroidMethod::Brightest => {
            let w = window.filter(|o| !o.is_none()).ok_or_else(|| {
                PyErr::from(WfError::invalid("window", "pixels per side (method 'brightest' needs it)", "None"))
            })?;
            Centroider::Brightest { window: extract_int(w, "window", "an integer >= 1 (pixels per side)", 1)? }
        }
        CentroidMethod::Correlation => {
            let t = template.filter(|o| !o.is_none()).ok_or_else(|| {
                PyErr::from(WfError::invalid("template", "a (p, p) image (method 'correlation' needs it)", "None"))
            })?;
            let t = as_f64_array(t, "template")?;
            Centroider::Correlation { templates: t.as_array().iter().copied().collect() }
        }
    };
    let untyped = frames
        .cast::<PyUntypedArray>()
        .map_err(|_| PyErr::from(WfError::wrong_type("frames", "a numpy array of frames", type_name(frames))))?;
    let shape = untyped.shape().to_vec();
    if shape.len() != 3 {
        return Err(WfError::shape("frames", "(F, rows, cols)", fmt_shape(&shape)).into());
    }
    let layout = BoxLayout::new(shape[0], shape[1], shape[2], p)?;
    let (ny, nx) = layout.lenslets();
    let mut cx = crate::error::try_filled(shape[0] * ny * nx, 0.0, "the centroids")?;
    let mut cy = crate::error::try_filled(cx.len(), 0.0, "the centroids")?;
    macro_rules! run {
        ($t:ty) => {{
            let a = frames.cast::<PyArray3<$t>>()?.readonly();
            let data = a
                .as_slice()
                .map_err(|_| PyErr::from(WfError::invalid("frames", "a C-contiguous array", "a strided one")))?;
            run_detached(py, |stop| centroids(data, layout, &centroider, &mut cx, &mut cy, stop))?
        }};
    }
    let empty = match untyped.dtype().str()?.to_string().as_str() {
        "float64" => run!(f64),
        "float32" => run!(f32),
        "uint16" => run!(u16),
        "uint8" => run!(u8),
        other => {
            return Err(WfError::wrong_type(
                "frames",
                "float64, float32, uint16 or uint8 pixels",
                format!("dtype {other}"),
            )
            .into());
        }
    };
    let to_array =
        |v: Vec<f64>| Array3::from_shape_vec((shape[0], ny, nx), v).map(|a| PyArray3::from_owned_array(py, a));
    let cx = to_array(cx).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let cy = to_array(cy).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok((cx, cy, empty))
}

/// Diffractive spot images (F, rows p, cols p) float32 of screens (F, S, S) (radians):
/// the lenslets' first samples along y and x, the lit ones (rows, cols), `q` screen cells
/// per lenslet, `p` pixels, transform size `k` = q x sampling x bins, `flux` per lenslet.
/// ShackHartmann(optics="diffractive") is the public face.
#[pyfunction]
#[pyo3(signature = (screens, q, p, k, row_origins, col_origins, lit, flux))]
#[allow(clippy::too_many_arguments)]
fn spot_images<'py>(
    py: Python<'py>,
    screens: numpy::PyReadonlyArray3<'py, f64>,
    q: usize,
    p: usize,
    k: usize,
    row_origins: Vec<usize>,
    col_origins: Vec<usize>,
    lit: numpy::PyReadonlyArray2<'py, bool>,
    flux: f64,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let model = SpotModel::new(q, p, SPOT_BINS_PER_PIXEL, k)?;
    let shape = screens.shape().to_vec();
    let (ny, nx) = (row_origins.len(), col_origins.len());
    if shape[1] != shape[2] || lit.shape() != [ny, nx] {
        return Err(WfError::shape("screens / lit", "square screens, lit (rows, cols)", fmt_shape(&shape)).into());
    }
    if row_origins.iter().chain(&col_origins).any(|&o| o + q >= shape[1]) {
        return Err(WfError::invalid("lenslets", "inside the screen", "a lenslet past its edge").into());
    }
    let data = screens.as_slice().map_err(|_| PyErr::from(WfError::invalid("screens", "C-contiguous", "strided")))?;
    let lit: Vec<bool> = lit.as_array().iter().copied().collect();
    let mut out = crate::error::try_filled(shape[0] * ny * p * nx * p, 0.0f32, "the spot images")?;
    let array = LensletArray { samples: shape[1], row_origins: &row_origins, col_origins: &col_origins, lit: &lit };
    run_detached(py, |stop| model.images(data, &array, flux, &mut out, stop))?;
    let out =
        Array3::from_shape_vec((shape[0], ny * p, nx * p), out).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(PyArray3::from_owned_array(py, out))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGeometry>()?;
    m.add_class::<PyReconstructor>()?;
    m.add_class::<PyLeastSquares>()?;
    m.add_class::<PyFourier>()?;
    m.add_class::<PyLinear>()?;
    m.add_class::<PyCuReD>()?;
    m.add_function(wrap_pyfunction!(centroid_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(spot_images, m)?)?;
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
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
