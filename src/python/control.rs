//! The loop's mirror kernels (crate::control::surface): `mirror_residual` and
//! `mirror_project`, used by wfrecon.loop and DeformableMirror's fit; the public faces are
//! those Python classes.

use super::*;
use crate::control::realtime::{Controller, Lenslets, MirrorFit, RealTime};
use crate::control::surface::{Band, project, residual};

fn contiguous<'a>(a: &'a numpy::PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| PyErr::from(WfError::invalid(what, "a C-contiguous float64 array", "a strided one")))
}

/// rho = screen - F C Fᵀ into `out` (S x S), F the (S, N) profile, C the (N, N) commands
/// (zeros outside the mask); returns the piston-removed rms of rho and of the screen over the
/// pupil weights (S, S).
#[pyfunction]
#[pyo3(signature = (profile, commands, screen, pupil, out))]
pub(super) fn mirror_residual<'py>(
    py: Python<'py>,
    profile: numpy::PyReadonlyArray2<'py, f64>,
    commands: numpy::PyReadonlyArray2<'py, f64>,
    screen: numpy::PyReadonlyArray2<'py, f64>,
    pupil: numpy::PyReadonlyArray2<'py, f64>,
    mut out: numpy::PyReadwriteArray2<'py, f64>,
) -> PyResult<(f64, f64)> {
    let (s, n) = (profile.shape()[0], profile.shape()[1]);
    let band = Band::from_dense(contiguous(&profile, "profile")?, s, n)?;
    let (c, x, p) = (contiguous(&commands, "commands")?, contiguous(&screen, "screen")?, contiguous(&pupil, "pupil")?);
    let o = out.as_slice_mut().map_err(|_| PyErr::from(WfError::invalid("out", "C-contiguous", "strided")))?;
    let sums = run_detached(py, |_| residual(&band, c, x, p, o))?;
    Ok(sums.rms())
}

/// Fᵀ X F (N x N) into `out`, X an (S, S) lattice screen, F the (S, N) profile.
#[pyfunction]
#[pyo3(signature = (profile, screen, out))]
pub(super) fn mirror_project<'py>(
    py: Python<'py>,
    profile: numpy::PyReadonlyArray2<'py, f64>,
    screen: numpy::PyReadonlyArray2<'py, f64>,
    mut out: numpy::PyReadwriteArray2<'py, f64>,
) -> PyResult<()> {
    let (s, n) = (profile.shape()[0], profile.shape()[1]);
    let band = Band::from_dense(contiguous(&profile, "profile")?, s, n)?;
    let x = contiguous(&screen, "screen")?;
    let o = out.as_slice_mut().map_err(|_| PyErr::from(WfError::invalid("out", "C-contiguous", "strided")))?;
    run_detached(py, |_| project(&band, x, o))
}

/// The real-time pipeline (crate::control::realtime): built once, then `step(frame, out)` per
/// camera frame without the GIL. wfrecon.control.RealTime is the public face (it validates what it
/// passes here and names the arguments).
#[pyclass(name = "RealTime", module = "wfrecon._core", frozen)]
pub struct PyRealTime {
    inner: Mutex<RealTime>,
    height: usize,
    width: usize,
}

#[pymethods]
impl PyRealTime {
    #[new]
    #[pyo3(signature = (height, width, p, threshold, reconstructor, commands_out, boxes, slopes, reference, scale, influence, gain, leak, clip, record))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        height: usize,
        width: usize,
        p: usize,
        threshold: Option<f64>,
        reconstructor: &Bound<'_, PyAny>,
        commands_out: bool,
        boxes: Vec<u32>,
        slopes: Vec<u32>,
        reference: numpy::PyReadonlyArray2<'_, f64>,
        scale: f64,
        influence: Option<(Vec<usize>, Vec<usize>, Vec<f64>)>,
        gain: f64,
        leak: f64,
        clip: f64,
        record: usize,
    ) -> PyResult<Self> {
        let rec = reconstructor
            .cast::<PyReconstructor>()
            .map_err(|_| {
                PyErr::from(WfError::wrong_type("reconstructor", "a wfrecon reconstructor", type_name(reconstructor)))
            })?
            .get()
            .rec
            .clone();
        if reference.shape()[1] != 2 {
            return Err(WfError::shape("reference", "(lenslets, 2)", fmt_shape(reference.shape())).into());
        }
        let reference: Vec<[f64; 2]> = reference.as_array().outer_iter().map(|r| [r[0], r[1]]).collect();
        let centroider = match threshold {
            None => Centroider::Cog,
            Some(threshold) => Centroider::Tcog { threshold },
        };
        let lenslets = Lenslets { boxes, slopes, reference, scale };
        let controller = Controller { gain, leak, clip };
        let n_act = rec.geometry().n_phase();
        let inner = run_detached(py, move |_| {
            let fit = match influence {
                Some((r, c, v)) => {
                    let triplets: Vec<(usize, usize, f64)> =
                        r.into_iter().zip(c).zip(v).map(|((r, c), v)| (r, c, v)).collect();
                    Some(MirrorFit::new(n_act, &triplets)?)
                }
                None => None,
            };
            RealTime::new(height, width, p, centroider, rec, commands_out, lenslets, fit, controller, record)
        })?;
        Ok(PyRealTime { inner: Mutex::new(inner), height, width })
    }

    /// One camera frame (height, width) of float64, float32, uint16 or uint8, C-contiguous, to
    /// the commands written into `out` (N, N) float64 (NaN off the actuators).
    #[pyo3(signature = (frame, out))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        mut out: numpy::PyReadwriteArray2<'py, f64>,
    ) -> PyResult<()> {
        let untyped = frame
            .cast::<PyUntypedArray>()
            .map_err(|_| PyErr::from(WfError::wrong_type("frame", "a numpy array of pixels", type_name(frame))))?;
        if untyped.shape() != [self.height, self.width] {
            return Err(WfError::shape(
                "frame",
                format!("({}, {})", self.height, self.width),
                fmt_shape(untyped.shape()),
            )
            .into());
        }
        let n = self.inner.lock().unwrap_or_else(|e| e.into_inner()).n();
        if out.shape() != [n, n] {
            return Err(WfError::shape("out", format!("({n}, {n}) float64"), fmt_shape(out.shape())).into());
        }
        if !out.is_c_contiguous() {
            return Err(WfError::invalid("out", "a C-contiguous (N, N) float64 array", "a strided one").into());
        }
        let o = out.as_slice_mut().map_err(|_| PyErr::from(WfError::invalid("out", "C-contiguous", "strided")))?;
        let inner = &self.inner;
        macro_rules! run {
            ($t:ty) => {{
                let a = frame.cast::<PyArray2<$t>>()?.readonly();
                // as_slice takes Fortran order too (it would be read transposed): C order only.
                let data = a.as_slice().ok().filter(|_| a.is_c_contiguous()).ok_or_else(|| {
                    PyErr::from(WfError::invalid("frame", "a C-contiguous array", "a strided or Fortran-ordered one"))
                })?;
                run_detached(py, |_| inner.lock().unwrap_or_else(|e| e.into_inner()).step(data, o))
            }};
        }
        match untyped.dtype().str()?.to_string().as_str() {
            "float64" => run!(f64),
            "float32" => run!(f32),
            "uint16" => run!(u16),
            "uint8" => run!(u8),
            other => {
                Err(WfError::wrong_type("frame", "float64, float32, uint16 or uint8 pixels", format!("dtype {other}"))
                    .into())
            }
        }
    }

    /// The commands at the actuators (valid phase points, C order), radians.
    fn commands<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.lock().unwrap_or_else(|e| e.into_inner()).commands())
    }

    /// Seconds per step, oldest first.
    fn latency<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.inner.lock().unwrap_or_else(|e| e.into_inner()).latency())
    }

    /// A flat mirror and an empty latency record.
    fn reset(&self) {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).reset();
    }
}
