//! `reconstruct` shared by every reconstructor, and the classes: Reconstructor,
//! LeastSquares, Linear, Fourier, CuReD.

use super::*;

/// Every reconstructor's `reconstruct`: slopes in (2-D frames or 3-D stacks, any real
/// dtype and layout), `out` checked or made, the work run without the GIL.
pub(super) fn reconstruct_py<'py>(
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

/// `out` checked (float64, the output shape) or made, then `run` fills it without the GIL.
pub(super) fn write_phases<'py>(
    py: Python<'py>,
    rec: &(dyn Reconstructor + Send + Sync),
    frames: usize,
    single: bool,
    out: Option<&Bound<'py, PyAny>>,
    run: impl FnOnce(crate::core::reconstructor::FramesMut, Stop) -> Result<(), WfError> + Send,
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
///
/// Parameters
/// ----------
/// engine : Reconstructor
///     The reconstructor whose engine is shared.
#[pyclass(name = "Reconstructor", module = "wfrecon", subclass, frozen)]
pub struct PyReconstructor {
    pub(super) rec: Arc<dyn Reconstructor + Send + Sync>,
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
    ///
    /// Parameters
    /// ----------
    /// sx, sy : array-like
    ///     Slopes of the geometry's shapes (or stacks (F, ...)), any real dtype, rad per pitch
    ///     unit; values outside the valid slopes are ignored.
    /// out : numpy.ndarray, optional
    ///     float64, the output shape: filled and returned.
    ///
    /// Returns
    /// -------
    /// numpy.ndarray
    ///     Phase (N, N) or (F, N, N), radians.
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     Slopes of the wrong shape, non-finite valid slopes, or an ``out`` of the wrong shape or
    ///     dtype.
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
///
/// Parameters
/// ----------
/// geometry : Geometry
///     The geometry.
/// method : {"auto", "dense", "sparse"}
///     A dense R (small N), a sparse Cholesky solve per frame (any N), or the dense one while
///     it fits in ``memory_limit``.
/// memory_limit : int
///     Bytes the build may take.
/// dtype : {"float64", "float32"}
///     The precision each frame reads.
/// noise : float or tuple of array-like, optional
///     Slope-noise standard deviation per slope (the slopes' units): weighted least squares.
/// regularization : float, optional
///     A ridge α >= 0 (dimensionless).
/// biharmonic : float, optional
///     A Laplacian prior's precision, 1 / Var(Lφ), 1/rad².
///
/// Raises
/// ------
/// ValueError
///     Options out of range or that do not go together.
/// MemoryLimitError
///     A build over ``memory_limit``.
/// MemoryError
///     Memory the system refuses.
// Each constructor takes its options as `Option<&Bound<PyAny>>` so that the binding checks
// every one with its own message: the signatures share their shape (declared boilerplate).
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
            terms: lstsq::Terms::from_noise(&g, sigma.as_deref(), prior)?,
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
/// (no mode is removed). dtype="float32" keeps it in single precision. With
/// output="commands" the rows are a deformable mirror's actuators (its valid phase points)
/// and the result is a command map, as `Linear.from_interaction_matrix` makes: `wfrecon.Loop`
/// applies it as it is instead of fitting the mirror to a phase.
///
/// Parameters
/// ----------
/// geometry : Geometry
///     The geometry.
/// matrix : array-like
///     R (n_phase, n_slopes), rad per slope unit times the pitch's.
/// dtype : {"float64", "float32"}
///     The precision R is kept in.
/// output : {"phase", "commands"}
///     What R @ s is: a phase, or mirror commands (both radians at the sensing wavelength).
///
/// Raises
/// ------
/// ValueError
///     A matrix of the wrong shape or not finite.
#[pyclass(name = "Linear", module = "wfrecon", extends = PyReconstructor, frozen)]
pub struct PyLinear {
    inner: Arc<Linear>,
    output: &'static str,
}

/// What a Linear reconstructor's R @ s is.
const LINEAR_OUTPUTS: [&str; 2] = ["phase", "commands"];

#[pymethods]
impl PyLinear {
    #[new]
    #[pyo3(signature = (geometry, matrix, dtype=None, *, output=None),
           text_signature = "(geometry, matrix, dtype='float64', *, output='phase')")]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        matrix: &Bound<'_, PyAny>,
        dtype: Option<&Bound<'_, PyAny>>,
        output: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let g = geometry.get().inner.clone();
        let single = extract_single(dtype)?;
        let output = extract_output(output)?;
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
        Ok(PyClassInitializer::from(base).add_subclass(PyLinear { inner, output }))
    }

    /// A command matrix from a measured or modelled interaction matrix: R = pinv(im),
    /// regularised, whose output is the command map (N, N) of the mirror the matrix was
    /// measured with (its actuators are the geometry's valid phase points). The algebra is
    /// `wfrecon.mirror.command_matrix` (numpy's SVD / solve).
    ///
    /// Parameters
    /// ----------
    /// im : scipy.sparse array or array-like
    ///     The interaction matrix (n_slopes, n_actuators): stacked valid slopes (rad/m) per
    ///     unit command (rad), as `wfrecon.interaction_matrix` makes.
    /// geometry : Geometry
    ///     The sensor's geometry (its valid phase points are the mirror's valid actuators).
    /// method : {"tsvd", "tikhonov"}
    ///     Truncated SVD, or Tikhonov regularisation.
    /// cutoff : float, optional
    ///     tsvd: singular values below cutoff x the largest are dropped (default 1e-2).
    /// alpha : float, optional
    ///     tikhonov: R = (imᵀ im + alpha s_max² I)⁻¹ imᵀ (default 1e-2).
    /// dtype : {"float64", "float32"}
    ///     The precision R is kept in.
    /// memory_limit : int, optional
    ///     Bytes the SVD may take (`command_matrix`'s estimate; default 2 GiB).
    ///
    /// Returns
    /// -------
    /// Linear
    ///     With output="commands".
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     A matrix that does not match the geometry, or a cut-off out of range.
    /// MemoryLimitError
    ///     An SVD over `memory_limit`.
    #[classmethod]
    #[pyo3(signature = (im, geometry, *, method=None, cutoff=None, alpha=None, dtype=None, memory_limit=None),
           text_signature = "(im, geometry, *, method='tsvd', cutoff=None, alpha=None, dtype='float64', memory_limit=None)")]
    #[allow(clippy::too_many_arguments)]
    fn from_interaction_matrix<'py>(
        cls: &Bound<'py, pyo3::types::PyType>,
        im: &Bound<'py, PyAny>,
        geometry: &Bound<'py, PyAny>,
        method: Option<&Bound<'py, PyAny>>,
        cutoff: Option<&Bound<'py, PyAny>>,
        alpha: Option<&Bound<'py, PyAny>>,
        dtype: Option<&Bound<'py, PyAny>>,
        memory_limit: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let py = cls.py();
        let geometry = extract_geometry(geometry)?;
        let kwargs = pyo3::types::PyDict::new(py);
        if let Some(method) = method {
            kwargs.set_item("method", method)?;
        }
        kwargs.set_item("cutoff", cutoff)?;
        kwargs.set_item("alpha", alpha)?;
        kwargs.set_item("memory_limit", memory_limit)?;
        let matrix = py.import("wfrecon.mirror")?.getattr("command_matrix")?.call((im, &geometry), Some(&kwargs))?;
        let kwargs = pyo3::types::PyDict::new(py);
        kwargs.set_item("dtype", dtype)?;
        kwargs.set_item("output", "commands")?;
        cls.call((geometry, matrix), Some(&kwargs))
    }

    /// "phase" or "commands": what R @ s is.
    #[getter]
    fn output(&self) -> &'static str {
        self.output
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
        if matches!(self.inner.dense().matrix(), crate::lstsq::dense::DenseMatrix::F32(_)) {
            "float32"
        } else {
            "float64"
        }
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        let output = if self.output == "phase" { String::new() } else { format!(", output={:?}", self.output) };
        format!("Linear({:?} N={}, {} x {}{output})", g.kind().name(), g.n(), g.n_phase(), g.n_slopes())
    }
}

/// "phase" (the default) or "commands", checked.
fn extract_output(obj: Option<&Bound<'_, PyAny>>) -> PyResult<&'static str> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(LINEAR_OUTPUTS[0]) };
    let expected = "'phase' or 'commands'";
    let text: String =
        obj.extract().map_err(|_| PyErr::from(WfError::wrong_type("output", expected, type_name(obj))))?;
    LINEAR_OUTPUTS
        .into_iter()
        .find(|o| *o == text)
        .ok_or_else(|| WfError::invalid("output", expected, format!("{text:?}")).into())
}

/// Fourier reconstructor: O(N² log N) per frame, FFT plans and filters made once.
/// boundary: "periodic" | "extension" (default) | "mirror" | "gerchberg" (with
/// `iterations`, default 10). Masks need "extension" or "gerchberg". filter (Fried only):
/// "least-squares" (default) or "modified-hudgin". With r0 (metres) the Wiener filter for
/// von Kármán turbulence (outer scale L0, metres) and white slope noise (`noise`, standard
/// deviation in rad per metre); aliasing=True models the lenslets' averaging and the
/// frequencies they fold into the band (formulas in src/fourier/wiener.rs).
///
/// Parameters
/// ----------
/// geometry : Geometry
///     The geometry.
/// boundary : {"periodic", "extension", "mirror", "gerchberg"}
///     How the unknown slopes are filled.
/// iterations : int, optional
///     Gerchberg iterations, 0 to 10000 (default 10).
/// filter : {"least-squares", "modified-hudgin"}
///     The Fried filter.
/// memory_limit : int
///     Bytes the plans and filters may take.
/// r0 : float, optional
///     Fried parameter, metres: the Wiener filter.
/// L0 : float
///     Outer scale, metres (inf: Kolmogorov).
/// noise : float
///     Slope-noise standard deviation, rad per metre.
/// aliasing : bool
///     Model the lenslets' averaging and aliasing.
/// dtype : {"float64", "float32"}
///     The transforms' precision.
///
/// Raises
/// ------
/// ValueError
///     Options out of range or that do not go together (a mask with a boundary that cannot
///     take one, Wiener parameters without ``r0``).
/// MemoryLimitError
///     Plans over ``memory_limit``.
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
        // Types here; the values' domains are checked once, by the core (fourier's check_wiener).
        let r0 = extract_float(r0, "r0", "a finite number > 0 (metres)")?;
        let l0 = extract_float(L0, "L0", "a number > 0 (metres) or inf")?.unwrap_or(f64::INFINITY);
        let noise = extract_float(noise, "noise", "a finite standard deviation >= 0 (rad per metre)")?;
        let aliasing = match aliasing.filter(|o| !o.is_none()) {
            None => false,
            Some(o) if o.is_instance_of::<PyBool>() => o.extract::<bool>()?,
            Some(o) => return Err(WfError::wrong_type("aliasing", "True or False", type_name(o)).into()),
        };
        let wiener = match r0 {
            Some(r0) => Some(crate::fourier::wiener::Wiener { r0, l0, noise: noise.unwrap_or(0.0), aliasing }),
            None if noise.is_some() || aliasing || l0 != f64::INFINITY => {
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
/// little faster (see cured/chains.rs).
///
/// Parameters
/// ----------
/// geometry : Geometry
///     A Fried geometry.
/// domain : int, optional
///     Lenslets per domain side, 1 to N - 1.
///
/// Raises
/// ------
/// ValueError
///     Another geometry, or a domain out of range.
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

/// The engine of the sparse lenslet-aware MAP (``wfrecon.MAP(..., aliasing=True,
/// method="sparse")``, which assembles its system: ``wfrecon.lattice``). Factorizes the
/// fine-lattice normal matrix once and solves it per frame.
///
/// Parameters
/// ----------
/// geometry : Geometry
///     The sensor's geometry.
/// normal : tuple of numpy.ndarray
///     (rows, cols, values) of the normal matrix's lower triangle, unit pitch.
/// rhs : tuple of numpy.ndarray
///     (unknowns, slopes, values): Bᵀ Λ⁻¹ by entries, slopes in stacked order.
/// read : numpy.ndarray
///     int64 (n_phase,): the unknown under each valid phase point, -1 for a grounded one.
/// pieces : numpy.ndarray
///     int64 (n_phase,): each valid phase point's connected piece.
/// memory_limit : int
///     Bytes the factor may take.
/// dtype : {"float64", "float32"}
///     The precision of the factor the per-frame solves read.
///
/// Raises
/// ------
/// ValueError
///     A system that does not match the geometry.
/// MemoryLimitError
///     A factor over ``memory_limit``.
#[pyclass(name = "LatticeMap", module = "wfrecon._core", extends = PyReconstructor, frozen)]
pub struct PyLatticeMap {
    inner: Arc<lstsq::lattice_map::LatticeMap>,
}

/// An int64 array, as usizes (a negative entry is None).
fn index_array(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<Option<usize>>> {
    let arr = obj
        .cast::<numpy::PyArray1<i64>>()
        .map_err(|_| PyErr::from(WfError::wrong_type(what, "a 1-D int64 numpy array", type_name(obj))))?;
    let arr = arr.readonly();
    Ok(arr.as_array().iter().map(|&v| usize::try_from(v).ok()).collect())
}

/// An int64 array of indices >= 0, as usizes (a negative one is an error).
fn nonnegative_indices(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<usize>> {
    index_array(obj, what)?
        .into_iter()
        .map(|k| k.ok_or_else(|| PyErr::from(WfError::invalid(what, "indices >= 0", "a negative one"))))
        .collect()
}

/// (indices, indices, values) of a sparse matrix by entries.
fn entries(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<usize>, Vec<usize>, Vec<f64>)> {
    let (i, j, v): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) = obj
        .extract()
        .map_err(|_| PyErr::from(WfError::wrong_type(what, "(rows, cols, values) arrays", type_name(obj))))?;
    let (i, j) = (nonnegative_indices(&i, what)?, nonnegative_indices(&j, what)?);
    let v = as_f64_array(&v, what)?.as_array().iter().copied().collect::<Vec<f64>>();
    if i.len() != v.len() || j.len() != v.len() {
        return Err(WfError::invalid(what, "three arrays of one length", "arrays of different lengths").into());
    }
    Ok((i, j, v))
}

#[pymethods]
impl PyLatticeMap {
    #[new]
    #[pyo3(signature = (geometry, normal, rhs, read, pieces, memory_limit=None, dtype=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        geometry: &Bound<'_, PyAny>,
        normal: &Bound<'_, PyAny>,
        rhs: &Bound<'_, PyAny>,
        read: &Bound<'_, PyAny>,
        pieces: &Bound<'_, PyAny>,
        memory_limit: Option<&Bound<'_, PyAny>>,
        dtype: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let geometry = extract_geometry(geometry)?;
        let g = geometry.get().inner.clone();
        let memory_limit = extract_bytes(memory_limit)?;
        let single = extract_single(dtype)?;
        let (ni, nj, nv) = entries(normal, "normal")?;
        let (ri, rj, rv) = entries(rhs, "rhs")?;
        let read = index_array(read, "read")?;
        let pieces = nonnegative_indices(pieces, "pieces")?;
        let n = ni.iter().chain(&nj).chain(&ri).max().map_or(0, |&k| k + 1);
        let inner = Arc::new(run_detached(py, move |stop| {
            let mut rows = vec![Vec::new(); n];
            for ((k, j), v) in ri.into_iter().zip(rj).zip(rv) {
                rows[k].push((j, v));
            }
            let normal = ni.into_iter().zip(nj).zip(nv).map(|((i, j), v)| (i, j, v)).collect();
            let system = lstsq::lattice_map::LatticeSystem { n, normal, rhs: rows, read, pieces };
            lstsq::lattice_map::LatticeMap::new(&g, system, memory_limit, single, stop)
        })?);
        let base = PyReconstructor { rec: inner.clone(), geometry: geometry.unbind() };
        Ok(PyClassInitializer::from(base).add_subclass(PyLatticeMap { inner }))
    }

    /// Entries of the sparse Cholesky factor.
    #[getter]
    fn factor_nnz(&self) -> usize {
        self.inner.factor_nnz()
    }

    /// "float32" when the per-frame solves read a float32 copy of the factor, else "float64".
    #[getter]
    fn dtype(&self) -> &'static str {
        if self.inner.single_precision() { "float32" } else { "float64" }
    }

    fn __repr__(&self) -> String {
        let g = self.inner.geometry();
        format!("LatticeMap({:?} N={}, factor {} entries)", g.kind().name(), g.n(), self.inner.factor_nnz())
    }
}
