//! The loop's mirror kernels (crate::control::surface): `mirror_residual` and
//! `mirror_project`, used by wfrecon.loop and DeformableMirror's fit; the public faces are
//! those Python classes.

use super::*;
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
