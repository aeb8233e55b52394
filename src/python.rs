//! The PyO3 layer: numpy in and out, the GIL released around work, `WfError` mapped to
//! Python exceptions, and panics caught so that none crosses into Python.

use crate::error::WfError;
use crate::fourier::{Boundary, Fourier};
use crate::geometry::{Csr, Geometry, Kind};
use crate::lstsq::{DEFAULT_MEMORY_LIMIT, LeastSquares, Method};
use ndarray::{Array2, ArrayView3, ArrayViewD, ArrayViewMut3, Axis, Ix3};
use numpy::{
    PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;

pyo3::create_exception!(
    wfrecon,
    MemoryLimitError,
    PyValueError,
    "A dense build refused before allocating because it would exceed the memory limit."
);

impl From<WfError> for PyErr {
    fn from(e: WfError) -> PyErr {
        let msg = e.to_string();
        match e {
            WfError::Type { .. } => PyTypeError::new_err(msg),
            WfError::MemoryLimit { .. } => MemoryLimitError::new_err(msg),
            WfError::Numerical(_) => PyRuntimeError::new_err(msg),
            _ => PyValueError::new_err(msg),
        }
    }
}

/// Runs `f` without the GIL and turns a panic into a RuntimeError.
fn run_detached<T: Send>(py: Python<'_>, f: impl FnOnce() -> Result<T, WfError> + Send) -> PyResult<T> {
    let result = py.detach(|| catch_unwind(AssertUnwindSafe(f)));
    match result {
        Ok(r) => r.map_err(PyErr::from),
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
fn as_stack<'a>(view: ArrayViewD<'a, f64>, what: &str, expected: String) -> PyResult<ArrayView3<'a, f64>> {
    match view.ndim() {
        2 => Ok(view.insert_axis(Axis(0)).into_dimensionality::<Ix3>().expect("3-D")),
        3 => Ok(view.into_dimensionality::<Ix3>().expect("3-D")),
        _ => Err(WfError::shape(what, expected, crate::geometry::fmt_shape(view.shape())).into()),
    }
}

/// An integer >= `min` (bool is not an integer here).
fn extract_int(obj: &Bound<'_, PyAny>, what: &str, expected: &str, min: i64) -> PyResult<usize> {
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(WfError::wrong_type(what, expected, "bool").into());
    }
    match obj.extract::<i64>() {
        Ok(v) if v >= min => Ok(v as usize),
        Ok(v) => Err(WfError::invalid(what, expected, v.to_string()).into()),
        Err(_) => Err(WfError::wrong_type(what, expected, format!("{} {}", type_name(obj), obj.repr()?)).into()),
    }
}

fn extract_geometry<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyGeometry>> {
    obj.cast::<PyGeometry>()
        .cloned()
        .map_err(|_| WfError::wrong_type("geometry", "a wfrecon.Geometry", type_name(obj)).into())
}

fn extract_str<'py>(obj: &Bound<'py, PyAny>, what: &str, expected: &str) -> PyResult<String> {
    obj.extract::<String>().map_err(|_| WfError::wrong_type(what, expected, type_name(obj)).into())
}

fn extract_mask(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<bool>> {
    let expected = "a boolean (N, N) array of valid phase points (or 0/1 numbers)";
    let np = obj.py().import("numpy")?;
    let array = np
        .call_method1("asarray", (obj,))
        .map_err(|_| PyErr::from(WfError::wrong_type("mask", expected, type_name(obj))))?;
    let untyped = array.cast::<PyUntypedArray>()?;
    if untyped.shape() != [n, n] {
        return Err(WfError::shape("mask", format!("({n}, {n})"), crate::geometry::fmt_shape(untyped.shape())).into());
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

/// Sampling geometry on an N x N phase grid: kind "fried", "hudgin" or "southwell", an
/// optional boolean (N, N) mask of valid phase points and the pitch h.
#[pyclass(name = "Geometry", module = "wfrecon", frozen)]
pub struct PyGeometry {
    inner: Arc<Geometry>,
}

#[pymethods]
impl PyGeometry {
    #[new]
    #[pyo3(signature = (kind, n, mask=None, pitch=None), text_signature = "(kind, n, mask=None, pitch=1.0)")]
    fn new(
        kind: &Bound<'_, PyAny>,
        n: &Bound<'_, PyAny>,
        mask: Option<&Bound<'_, PyAny>>,
        pitch: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let kind: Kind = extract_str(kind, "kind", "a geometry name: 'fried', 'hudgin' or 'southwell'")?.parse()?;
        let n = extract_int(n, "n", "an integer from 2 to 16384 (phase points per side)", 2)?;
        let pitch: f64 = match pitch {
            None => 1.0,
            Some(p) => p
                .extract()
                .map_err(|_| PyErr::from(WfError::wrong_type("pitch", "a finite number > 0", type_name(p))))?,
        };
        let mask = match mask {
            Some(m) if !m.is_none() => Some(extract_mask(m, n)?),
            _ => None,
        };
        Ok(PyGeometry { inner: Arc::new(Geometry::new(kind, n, mask.as_deref(), pitch)?) })
    }

    /// "fried", "hudgin" or "southwell".
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind.name()
    }
    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn pitch(&self) -> f64 {
        self.inner.pitch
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
    /// Boolean (N, N) array of valid phase points.
    #[getter]
    fn mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<bool>> {
        let n = self.inner.n;
        let a = Array2::from_shape_vec((n, n), self.inner.mask().to_vec()).expect("n*n");
        PyArray2::from_owned_array(py, a)
    }
    /// Boolean masks of the valid sx and sy (shapes `slope_shapes`).
    fn slope_masks<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray2<bool>>, Bound<'py, PyArray2<bool>>) {
        let ((xr, xc), (yr, yc)) = self.inner.slope_shapes();
        let mut mx = Array2::from_elem((xr, xc), false);
        let mut my = Array2::from_elem((yr, yc), false);
        for &k in self.inner.sx_points() {
            mx[[k / xc, k % xc]] = true;
        }
        for &k in self.inner.sy_points() {
            my[[k / yc, k % yc]] = true;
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
    /// (A, D) of the paper's eq. 4 as scipy.sparse.csr_array: A @ phase = D @ slopes, with
    /// phase the valid phase points in C order and slopes the valid sx then valid sy.
    fn operators<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let (a, d) = self.inner.operators();
        PyTuple::new(py, [csr_to_scipy(py, &a)?, csr_to_scipy(py, &d)?])
    }
    /// Orthonormal basis (n_phase, k) of the null space of A: the modes no slope sees.
    fn null_space<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let groups = self.inner.null_space_groups();
        let mut z = Array2::<f64>::zeros((self.inner.n_phase(), groups.len()));
        for (j, group) in groups.iter().enumerate() {
            let w = 1.0 / (group.len() as f64).sqrt();
            for &i in group {
                z[[i, j]] = w;
            }
        }
        PyArray2::from_owned_array(py, z)
    }
    fn __repr__(&self) -> String {
        let g = &self.inner;
        let mask =
            if g.is_masked() { format!(", mask=<{} of {} points>", g.n_phase(), g.n * g.n) } else { String::new() };
        format!("Geometry({:?}, {}{mask}, pitch={})", g.kind.name(), g.n, g.pitch)
    }
}

/// The slope/out handling shared by every reconstructor's `reconstruct`.
fn reconstruct_with<'py>(
    py: Python<'py>,
    g: &Geometry,
    sx: &Bound<'py, PyAny>,
    sy: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
    work: impl FnOnce(ArrayView3<f64>, ArrayView3<f64>, ArrayViewMut3<f64>) -> Result<(), WfError> + Send,
) -> PyResult<Bound<'py, PyAny>> {
    let ((xr, xc), (yr, yc)) = g.slope_shapes();
    let sx_arr = as_f64_array(sx, "sx")?;
    let sy_arr = as_f64_array(sy, "sy")?;
    let sx_view = as_stack(sx_arr.as_array(), "sx", format!("({xr}, {xc}) or (frames, {xr}, {xc})"))?;
    let sy_view = as_stack(sy_arr.as_array(), "sy", format!("({yr}, {yc}) or (frames, {yr}, {yc})"))?;
    let single = sx_arr.ndim() == 2;
    if sy_arr.ndim() != sx_arr.ndim() {
        return Err(WfError::shape(
            "sy",
            format!("{} dimensions like sx", sx_arr.ndim()),
            crate::geometry::fmt_shape(sy_arr.shape()),
        )
        .into());
    }
    let frames = sx_view.shape()[0];
    let n = g.n;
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
                return Err(WfError::shape(
                    "out",
                    crate::geometry::fmt_shape(&expected),
                    crate::geometry::fmt_shape(arr.shape()),
                )
                .into());
            }
            o.clone()
        }
        _ => {
            if single {
                PyArray2::<f64>::zeros(py, [n, n], false).into_any()
            } else {
                numpy::PyArray3::<f64>::zeros(py, [frames, n, n], false).into_any()
            }
        }
    };
    {
        let out_arr = out_obj.cast::<PyArrayDyn<f64>>()?;
        let mut rw = out_arr.try_readwrite().map_err(|e| {
            PyErr::from(WfError::invalid("out", "a writeable array not shared with the inputs", e.to_string()))
        })?;
        let out_view = rw.as_array_mut();
        let out_view = if single { out_view.insert_axis(Axis(0)) } else { out_view };
        let out_view = out_view.into_dimensionality::<Ix3>().expect("3-D");
        run_detached(py, move || work(sx_view, sy_view, out_view))?;
    }
    Ok(out_obj)
}

/// Least-squares reconstructor: the minimum-norm solution pinv(A) @ D @ s.
#[pyclass(name = "LeastSquares", module = "wfrecon", frozen)]
pub struct PyLeastSquares {
    inner: LeastSquares,
    geometry: Py<PyGeometry>,
}

#[pymethods]
impl PyLeastSquares {
    #[new]
    #[pyo3(signature = (geometry, method=None, memory_limit=None, dtype=None),
           text_signature = "(geometry, method='auto', memory_limit=2**31, dtype='float64')")]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        method: Option<&Bound<'_, PyAny>>,
        memory_limit: Option<&Bound<'_, PyAny>>,
        dtype: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let memory_limit = match memory_limit {
            None => DEFAULT_MEMORY_LIMIT,
            Some(l) => extract_int(l, "memory_limit", "a number of bytes >= 0", 0)? as u64,
        };
        let geometry = extract_geometry(geometry)?;
        let method: Method = match method {
            None => Method::Auto,
            Some(m) => extract_str(m, "method", "'dense', 'sparse' or 'auto'")?.parse()?,
        };
        let single = match dtype {
            None => false,
            Some(d) => {
                let name = d.str()?.to_string();
                match name.as_str() {
                    "float64" | "<class 'numpy.float64'>" | "<class 'float'>" => false,
                    "float32" | "<class 'numpy.float32'>" => true,
                    _ => {
                        return Err(WfError::invalid(
                            "dtype",
                            "'float64' or 'float32' (the dense R's precision)",
                            name,
                        )
                        .into());
                    }
                }
            }
        };
        let g = geometry.get().inner.clone();
        let inner = run_detached(py, move || LeastSquares::with_precision(&g, method, memory_limit, single))?;
        Ok(PyLeastSquares { inner, geometry: geometry.unbind() })
    }

    #[getter]
    fn geometry(&self, py: Python<'_>) -> Py<PyGeometry> {
        self.geometry.clone_ref(py)
    }
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method().name()
    }

    /// Phase (N, N) from sx, sy, or a stack (F, N, N) from stacks (F, ...). NaN outside the
    /// mask; the unseen modes (piston, Fried waffle, ...) are zero. `out=` (float64, the
    /// output shape) is filled and returned without allocating.
    #[pyo3(signature = (sx, sy, out=None))]
    fn reconstruct<'py>(
        &self,
        py: Python<'py>,
        sx: &Bound<'py, PyAny>,
        sy: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let inner = &self.inner;
        reconstruct_with(py, inner.geometry(), sx, sy, out, move |sx, sy, out| inner.reconstruct(sx, sy, out))
    }

    /// The reconstructor matrix R = pinv(A) @ D, shape (n_phase, n_slopes).
    /// The sparse method computes it on request (n_slopes solves).
    fn matrix<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let inner = &self.inner;
        let data = run_detached(py, move || inner.matrix())?;
        let g = inner.geometry();
        let a = Array2::from_shape_vec((g.n_phase(), g.n_slopes()), data).expect("shape");
        Ok(PyArray2::from_owned_array(py, a))
    }

    /// trace(R Rᵀ) / n_phase: mean phase variance per point for unit white slope noise.
    /// The sparse method computes it from solves, without R (n_phase solves).
    fn noise_propagation(&self, py: Python<'_>) -> PyResult<f64> {
        let inner = &self.inner;
        run_detached(py, move || inner.noise_propagation())
    }

    /// "float32" for the single-precision dense path, else "float64".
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
        format!("LeastSquares({:?} N={}, method={:?})", g.kind.name(), g.n, self.method())
    }
}

/// Fourier reconstructor: O(N² log N) per frame, FFT plans and filters made once.
/// boundary: "periodic" | "extension" (default) | "mirror" | "gerchberg" (with
/// `iterations`). Masks need "extension" or "gerchberg".
#[pyclass(name = "Fourier", module = "wfrecon", frozen)]
pub struct PyFourier {
    inner: Fourier,
    geometry: Py<PyGeometry>,
}

#[pymethods]
impl PyFourier {
    #[new]
    #[pyo3(signature = (geometry, boundary=None, iterations=None),
           text_signature = "(geometry, boundary='extension', iterations=10)")]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        boundary: Option<&Bound<'_, PyAny>>,
        iterations: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let geometry = extract_geometry(geometry)?;
        let boundary: Boundary = match boundary {
            None => Boundary::Extension,
            Some(b) => extract_str(b, "boundary", "'periodic', 'extension', 'mirror' or 'gerchberg'")?.parse()?,
        };
        let iterations = match iterations {
            None => 10,
            Some(it) => extract_int(it, "iterations", "an integer >= 0 (Gerchberg iterations)", 0)?,
        };
        let g = geometry.get().inner.clone();
        let inner = run_detached(py, move || Fourier::new(&g, boundary, iterations))?;
        Ok(PyFourier { inner, geometry: geometry.unbind() })
    }

    #[getter]
    fn geometry(&self, py: Python<'_>) -> Py<PyGeometry> {
        self.geometry.clone_ref(py)
    }
    #[getter]
    fn boundary(&self) -> &'static str {
        self.inner.boundary().name()
    }
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations()
    }
    /// Side of the periodic grid the FFTs run on (N, or 2N for "mirror").
    #[getter]
    fn grid(&self) -> usize {
        self.inner.grid()
    }

    /// Phase (N, N) from sx, sy, or a stack (F, N, N) from stacks (F, ...), as
    /// LeastSquares.reconstruct. With boundary="periodic", Fried and Hudgin slopes may also
    /// be given on the full periodic (N, N) grid, wrap-around differences included.
    #[pyo3(signature = (sx, sy, out=None))]
    fn reconstruct<'py>(
        &self,
        py: Python<'py>,
        sx: &Bound<'py, PyAny>,
        sy: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let inner = &self.inner;
        reconstruct_with(py, inner.geometry(), sx, sy, out, move |sx, sy, out| inner.reconstruct(sx, sy, out))
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        format!("Fourier({:?} N={}, boundary={:?})", g.kind.name(), g.n, self.boundary())
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyGeometry>()?;
    m.add_class::<PyLeastSquares>()?;
    m.add_class::<PyFourier>()?;
    m.add("MemoryLimitError", m.py().get_type::<MemoryLimitError>())?;
    m.add("DEFAULT_MEMORY_LIMIT", DEFAULT_MEMORY_LIMIT)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
