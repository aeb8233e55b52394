//! `wfrecon.Geometry`.

use super::*;

/// Sampling geometry on an N x N phase grid: kind "fried", "hudgin" or "southwell", an
/// optional boolean (N, N) mask of valid phase points and the pitch h (metres, or any
/// length unit: slopes are then phase per that unit). Immutable.
///
/// Parameters
/// ----------
/// kind : {"fried", "hudgin", "southwell"}
///     The sampling geometry.
/// n : int
///     Phase points per side, N, 2 to MAX_N.
/// mask : numpy.ndarray, optional
///     Boolean (N, N), the valid phase points (default all).
/// pitch : float
///     The pitch h, > 0 (metres for slopes in rad/m).
///
/// Raises
/// ------
/// ValueError
///     An unknown kind, N out of range, a mask of the wrong shape, or a mask with no slope.
/// TypeError
///     A kind or size of the wrong type.
#[pyclass(name = "Geometry", module = "wfrecon", frozen)]
pub struct PyGeometry {
    pub(super) inner: Arc<Geometry>,
}

impl PyGeometry {
    /// (F, rows, cols) views of slope arrays given as 2-D frames or 3-D stacks, and
    /// whether they were single frames (the shapes are the reconstructor's to check:
    /// periodic Fourier also takes full (N, N) slopes).
    pub(super) fn slope_stacks<'py, S: numpy::Element>(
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
    ///
    /// Parameters
    /// ----------
    /// sx, sy : array-like
    ///     Slopes of the shapes ``slope_shapes`` (with a leading frame axis for stacks).
    ///
    /// Returns
    /// -------
    /// numpy.ndarray
    ///     (n_slopes,) or (F, n_slopes) float64.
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
    ///
    /// Parameters
    /// ----------
    /// slopes : array-like
    ///     (n_slopes,) or (F, n_slopes).
    ///
    /// Returns
    /// -------
    /// sx, sy : numpy.ndarray
    ///     The shapes ``slope_shapes`` (with the frame axis), float64.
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
