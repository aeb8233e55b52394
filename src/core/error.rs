//! The one error type of wfrecon. The binding layer maps `Type` to `TypeError`,
//! `MemoryLimit` to `wfrecon.MemoryLimitError` (a `ValueError`), `OutOfMemory` to
//! `MemoryError`, `Interrupted` to the exception the signal handler raised
//! (KeyboardInterrupt), `Overflow` to `OverflowError`, `Numerical` to `RuntimeError` (a failure on valid input: a bug to
//! report) and every other variant to `ValueError`. Every message says what was expected
//! and what came.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum WfError {
    /// A name (geometry kind, method, boundary, filter) that is not one of the known ones.
    UnknownName { what: &'static str, expected: &'static [&'static str], got: String },
    /// A value of the right type but outside its domain (N < 2, pitch <= 0, ...).
    InvalidValue { what: String, expected: String, got: String },
    /// An array of the wrong shape.
    Shape { what: String, expected: String, got: String },
    /// An array holding NaN or infinity where finite numbers are required.
    NonFinite { what: String, count: usize },
    /// A value of the wrong type or dtype.
    Type { what: String, expected: String, got: String },
    /// Work refused before allocating because it would exceed the caller's memory limit.
    MemoryLimit { what: String, needed: u64, limit: u64, alternative: String },
    /// An allocation the system refused (within the limit, but the machine has less).
    OutOfMemory { what: String, bytes: u64 },
    /// Long work stopped because the caller asked (Ctrl-C in Python).
    Interrupted,
    /// A result that does not fit float64 although the input was finite (slopes near
    /// 1e308, or a matrix whose products overflow): what would have overflowed.
    Overflow(String),
    /// A computation that failed although the input was valid (should not happen).
    Numerical(String),
}

pub type Result<T> = std::result::Result<T, WfError>;

impl WfError {
    pub fn invalid(what: impl Into<String>, expected: impl Into<String>, got: impl Into<String>) -> Self {
        WfError::InvalidValue { what: what.into(), expected: expected.into(), got: got.into() }
    }

    pub fn shape(what: impl Into<String>, expected: impl Into<String>, got: impl Into<String>) -> Self {
        WfError::Shape { what: what.into(), expected: expected.into(), got: got.into() }
    }

    pub fn wrong_type(what: impl Into<String>, expected: impl Into<String>, got: impl Into<String>) -> Self {
        WfError::Type { what: what.into(), expected: expected.into(), got: got.into() }
    }
}

/// Reserves room for `additional` more items, or `OutOfMemory` naming `what` if the system
/// refuses (a plain `Vec` growth would abort the process instead).
pub fn try_reserve<T>(v: &mut Vec<T>, additional: usize, what: &str) -> Result<()> {
    let bytes = (additional as u64).saturating_mul(std::mem::size_of::<T>() as u64);
    v.try_reserve_exact(additional).map_err(|_| WfError::OutOfMemory { what: what.to_string(), bytes })
}

/// A vector of `len` copies of `value`, fallibly allocated (see `try_reserve`).
pub fn try_filled<T: Clone>(len: usize, value: T, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    try_reserve(&mut v, len, what)?;
    v.resize(len, value);
    Ok(v)
}

/// An exact-size iterator collected into a fallibly allocated vector.
pub fn try_collect<T>(items: impl ExactSizeIterator<Item = T>, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    try_reserve(&mut v, items.len(), what)?;
    v.extend(items);
    Ok(v)
}

/// Asks the system for `bytes` of address space at once and gives them back: a build whose
/// pieces are not all allocated fallibly (a library's own vectors) checks first that its
/// peak is there, so that a refusal is `OutOfMemory` and not an abort half-way. Pages are
/// never touched, so with overcommit this costs nothing.
pub fn probe(bytes: u64, what: &str) -> Result<()> {
    let mut v: Vec<u8> = Vec::new();
    let len = usize::try_from(bytes).map_err(|_| WfError::OutOfMemory { what: what.to_string(), bytes })?;
    try_reserve(&mut v, len, what)
}

/// A faer error as ours: its allocation failures are `OutOfMemory` (the system refused,
/// not a bug), anything else a numerical failure of `what`.
pub fn faer_error(what: &str, e: &dyn fmt::Debug) -> WfError {
    let text = format!("{e:?}");
    if text.contains("OutOfMemory") {
        WfError::OutOfMemory { what: what.to_string(), bytes: 0 }
    } else {
        WfError::Numerical(format!("{what}: {text}"))
    }
}

pub(crate) fn human_bytes(b: u64) -> String {
    let gib = b as f64 / (1u64 << 30) as f64;
    if gib >= 1.0 { format!("{gib:.2} GiB") } else { format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64) }
}

impl fmt::Display for WfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WfError::UnknownName { what, expected, got } => {
                let names: Vec<String> = expected.iter().map(|n| format!("'{n}'")).collect();
                write!(f, "unknown {what} '{got}': expected one of {}", names.join(", "))
            }
            WfError::InvalidValue { what, expected, got } => write!(f, "{what}: expected {expected}, got {got}"),
            WfError::Shape { what, expected, got } => write!(f, "{what}: expected shape {expected}, got {got}"),
            WfError::NonFinite { what, count } => {
                write!(f, "{what}: expected finite values, got {count} NaN or infinite value(s)")
            }
            WfError::Type { what, expected, got } => write!(f, "{what}: expected {expected}, got {got}"),
            WfError::MemoryLimit { what, needed, limit, alternative } => write!(
                f,
                "{what} would need {needed} bytes ({}), above the memory limit of {limit} bytes ({}); \
                 raise memory_limit= or use {alternative}",
                human_bytes(*needed),
                human_bytes(*limit)
            ),
            WfError::OutOfMemory { what, bytes: 0 } => write!(f, "{what}: the system refused the memory"),
            WfError::OutOfMemory { what, bytes } => {
                write!(f, "{what}: the system refused {bytes} bytes ({})", human_bytes(*bytes))
            }
            WfError::Overflow(what) => write!(
                f,
                "{what}: the result overflows float64 (magnitudes above 1.8e308) although the input is finite"
            ),
            WfError::Interrupted => write!(f, "interrupted"),
            WfError::Numerical(msg) => write!(f, "numerical failure (please report): {msg}"),
        }
    }
}

impl std::error::Error for WfError {}
