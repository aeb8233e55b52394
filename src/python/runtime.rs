//! Running Rust work from Python: errors mapped to exceptions, the GIL released, Ctrl-C
//! noticed, panics caught (none crosses into Python).

use super::*;

pyo3::create_exception!(
    wfrecon,
    MemoryLimitError,
    PyValueError,
    "Work refused before allocating because it would exceed the memory limit (memory_limit=)."
);

/// How often long work on the calling thread looks for Ctrl-C (Python's signal handlers
/// run only when asked, and only on the main thread).
pub(super) const INTERRUPT_CHECK: Duration = Duration::from_millis(20);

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
pub(super) fn run_detached<T: Send>(py: Python<'_>, f: impl FnOnce(Stop) -> Result<T, WfError> + Send) -> PyResult<T> {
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
    // A Ctrl-C the check consumed (Python's handler has run) must reach Python even when the work
    // finished or failed otherwise before it looked again: the signal is gone, only `raised` holds it.
    let raised = raised.into_inner().unwrap_or_else(|e| e.into_inner());
    match result {
        Ok(Ok(v)) => match raised {
            Some(interrupt) => Err(interrupt),
            None => Ok(v),
        },
        Ok(Err(WfError::Interrupted)) => Err(raised.unwrap_or_else(|| WfError::Interrupted.into())),
        Ok(Err(e)) => Err(raised.unwrap_or_else(|| e.into())),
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
