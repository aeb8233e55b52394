//! The one error type of wfrecon. The binding layer maps `Type` to `TypeError`,
//! `MemoryLimit` to `wfrecon.MemoryLimitError` (a `ValueError`) and everything else to
//! `ValueError`. Every message says what was expected and what came.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum WfError {
    /// A name (geometry kind, method, boundary) that is not one of the known ones.
    UnknownName { what: &'static str, expected: &'static str, got: String },
    /// A value of the right type but outside its domain (N < 2, pitch <= 0, ...).
    InvalidValue { what: String, expected: String, got: String },
    /// An array of the wrong shape.
    Shape { what: String, expected: String, got: String },
    /// An array holding NaN or infinity where finite numbers are required.
    NonFinite { what: String, count: usize },
    /// A value of the wrong type or dtype.
    Type { what: String, expected: String, got: String },
    /// A dense build refused before allocating.
    MemoryLimit { what: String, needed: u64, limit: u64, alternative: String },
    /// A factorization that failed although the input was valid (should not happen).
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

fn human_bytes(b: u64) -> String {
    let gib = b as f64 / (1u64 << 30) as f64;
    if gib >= 1.0 { format!("{gib:.2} GiB") } else { format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64) }
}

impl fmt::Display for WfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WfError::UnknownName { what, expected, got } => {
                write!(f, "unknown {what} '{got}': expected one of {expected}")
            }
            WfError::InvalidValue { what, expected, got } => {
                write!(f, "{what}: expected {expected}, got {got}")
            }
            WfError::Shape { what, expected, got } => {
                write!(f, "{what}: expected shape {expected}, got {got}")
            }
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
            WfError::Numerical(msg) => write!(f, "numerical failure: {msg}"),
        }
    }
}

impl std::error::Error for WfError {}
