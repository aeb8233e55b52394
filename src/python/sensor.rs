//! Camera frames: the centroiders and the diffractive spot images.

use super::*;

/// (cx, cy, lenslets without flux).
pub(super) type Centroids<'py> = (Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>, usize);

/// Centroids of the p x p lenslet boxes of C-contiguous frames (F, H, W) of float64,
/// float32, uint16 or uint8: (cx, cy) of shape (F, H/p, W/p) in pixels from each box's
/// centre, and the number of boxes without flux (NaN). wfrecon.centroids is the public face.
#[pyfunction]
#[pyo3(signature = (frames, lenslet_pixels, method, threshold=None, fwhm=None, template=None, window=None))]
#[allow(clippy::too_many_arguments)]
pub(super) fn centroid_boxes<'py>(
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
    let mut cx = crate::core::error::try_filled(shape[0] * ny * nx, 0.0, "the centroids")?;
    let mut cy = crate::core::error::try_filled(cx.len(), 0.0, "the centroids")?;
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
pub(super) fn spot_images<'py>(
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
    let mut out = crate::core::error::try_filled(shape[0] * ny * p * nx * p, 0.0f32, "the spot images")?;
    let array = LensletArray { samples: shape[1], row_origins: &row_origins, col_origins: &col_origins, lit: &lit };
    run_detached(py, |stop| model.images(data, &array, flux, &mut out, stop))?;
    let out =
        Array3::from_shape_vec((shape[0], ny * p, nx * p), out).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(PyArray3::from_owned_array(py, out))
}

/// The modulated pyramid's optics (crate::sensor::pyramid), built once: `frames(screens,
/// out)` fills (F, 2m, 2m) tiled pupil images from (F, S, S) lattice screens, the GIL
/// released. wfrecon.Pyramid is the public face (it validates what it passes here).
#[pyclass(name = "PyramidOptics", module = "wfrecon._core", frozen)]
pub struct PyPyramidOptics {
    inner: Arc<Pyramid>,
}

#[pymethods]
impl PyPyramidOptics {
    #[new]
    #[pyo3(signature = (cells, size, offset, pixel, samples, origin, amplitude, shifts, flux, single))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        cells: usize,
        size: usize,
        offset: usize,
        pixel: usize,
        samples: usize,
        origin: usize,
        amplitude: numpy::PyReadonlyArray2<'_, f64>,
        shifts: numpy::PyReadonlyArray2<'_, f64>,
        flux: f64,
        single: bool,
    ) -> PyResult<Self> {
        // The signature names the layout's fields one by one (declared boilerplate: Python passes numbers).
        let layout = Layout { cells, size, offset, pixel, samples, origin };
        let a: Vec<f64> = amplitude.as_array().iter().copied().collect();
        if shifts.shape()[1] != 2 {
            return Err(WfError::shape("shifts", "(K, 2) modulation points in bins", fmt_shape(shifts.shape())).into());
        }
        let s: Vec<[f64; 2]> = shifts.as_array().outer_iter().map(|p| [p[0], p[1]]).collect();
        let inner = run_detached(py, |_| Pyramid::new(layout, &a, &s, flux, single))?;
        Ok(PyPyramidOptics { inner: Arc::new(inner) })
    }

    /// Pixels per image side, m.
    #[getter]
    fn pixels(&self) -> usize {
        self.inner.pixels()
    }

    /// Modulation points.
    #[getter]
    fn points(&self) -> usize {
        self.inner.points()
    }

    /// Tiled pupil images (F, 2m, 2m) of C-contiguous screens (F, S, S) into `out`.
    #[pyo3(signature = (screens, out))]
    fn frames<'py>(
        &self,
        py: Python<'py>,
        screens: numpy::PyReadonlyArray3<'py, f64>,
        mut out: numpy::PyReadwriteArray3<'py, f64>,
    ) -> PyResult<()> {
        let m2 = 2 * self.inner.pixels();
        let (f, shape) = (screens.shape()[0], out.shape().to_vec());
        if shape != [f, m2, m2] {
            return Err(WfError::shape("out", format!("({f}, {m2}, {m2})"), fmt_shape(&shape)).into());
        }
        let s = screens.as_slice().map_err(|_| PyErr::from(WfError::invalid("screens", "C-contiguous", "strided")))?;
        let o = out.as_slice_mut().map_err(|_| PyErr::from(WfError::invalid("out", "C-contiguous", "strided")))?;
        let inner = &self.inner;
        if s.len() != f * inner.samples() * inner.samples() {
            return Err(WfError::shape(
                "screens",
                format!("(F, {0}, {0})", inner.samples()),
                fmt_shape(screens.shape()),
            )
            .into());
        }
        run_detached(py, |stop| inner.frames(s, o, stop))
    }
}
