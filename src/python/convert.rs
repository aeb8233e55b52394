//! Python values in and out: arrays, numbers, names, masks, checked conversions with
//! messages saying what was expected, and fallible output allocation.

use super::*;

pub(super) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}

/// Any real numeric array-like (float64 without a copy; float32, integers and lists are
/// converted) as a float64 array. Complex, bool, strings, objects and None are TypeErrors.
pub(super) fn as_f64_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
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
pub(super) fn as_stack<'a, S>(view: ArrayViewD<'a, S>, what: &str, expected: String) -> PyResult<ArrayView3<'a, S>> {
    match view.ndim() {
        2 => Ok(view.insert_axis(Axis(0)).into_dimensionality::<Ix3>().expect("3-D")),
        3 => Ok(view.into_dimensionality::<Ix3>().expect("3-D")),
        _ => Err(WfError::shape(what, expected, fmt_shape(view.shape())).into()),
    }
}

pub(super) fn extract_mask(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<bool>> {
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

pub(super) fn csr_to_scipy<'py>(py: Python<'py>, m: &Csr) -> PyResult<Bound<'py, PyAny>> {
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
pub(super) fn extract_int(obj: &Bound<'_, PyAny>, what: &str, expected: &str, min: i64) -> PyResult<usize> {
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
pub(super) fn extract_bytes(obj: Option<&Bound<'_, PyAny>>) -> PyResult<u64> {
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
pub(super) fn extract_number(
    obj: Option<&Bound<'_, PyAny>>,
    what: &str,
    expected: &str,
    positive: bool,
) -> PyResult<Option<f64>> {
    let Some(v) = extract_float(obj, what, expected)? else { return Ok(None) };
    if !(v.is_finite() && (v > 0.0 || (!positive && v == 0.0))) {
        return Err(WfError::invalid(what, expected, v.to_string()).into());
    }
    Ok(Some(v))
}

/// A float, or None when not given: the type checked here (bools and non-numbers are a
/// TypeError), the value's domain left to the core, which checks it once.
pub(super) fn extract_float(obj: Option<&Bound<'_, PyAny>>, what: &str, expected: &str) -> PyResult<Option<f64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    if obj.is_instance_of::<PyBool>() {
        return Err(WfError::wrong_type(what, expected, "bool").into());
    }
    let v: f64 = obj.extract().map_err(|_| PyErr::from(WfError::wrong_type(what, expected, type_name(obj))))?;
    Ok(Some(v))
}

/// Slope noise (standard deviation, rad per length unit): a number for every slope, or a
/// pair of arrays shaped like sx and sy; the valid slopes' values, stacked.
pub(super) fn extract_noise(obj: Option<&Bound<'_, PyAny>>, g: &Geometry) -> PyResult<Option<Vec<f64>>> {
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

pub(super) fn extract_geometry<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyGeometry>> {
    obj.cast::<PyGeometry>()
        .cloned()
        .map_err(|_| WfError::wrong_type("geometry", "a wfrecon.Geometry", type_name(obj)).into())
}

/// One of the names of `T` (case-insensitive), or `default` when not given.
pub(super) fn extract_name<T: std::str::FromStr<Err = WfError>>(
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
pub(super) fn extract_single(obj: Option<&Bound<'_, PyAny>>) -> PyResult<bool> {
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

/// A zero-filled float64 array of `dims` made by numpy, or the MemoryError numpy raises when
/// it cannot be had (the numpy crate's constructors panic on that instead).
pub(super) fn zeros_f64<'py>(py: Python<'py>, dims: &[usize]) -> PyResult<Bound<'py, PyAny>> {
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
pub(super) fn try_array<D: ndarray::Dimension>(shape: D, value: f64, what: &str) -> PyResult<ndarray::Array<f64, D>> {
    let data = crate::core::error::try_filled(shape.size(), value, what)?;
    Ok(ndarray::Array::from_shape_vec(shape, data).expect("the shape's size"))
}
