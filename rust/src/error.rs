//! One error type for the whole crate; the bindings map each variant to a Python exception.

use std::fmt;

/// Everything that can go wrong on user data. No variant is ever produced by a panic.
#[derive(Debug, Clone, PartialEq)]
pub enum HdmpcError {
    /// An argument has the wrong shape.
    Dimension {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// An argument contains NaN or ±inf where a finite value is needed.
    NonFinite { arg: &'static str },
    /// An argument has a value outside what the algorithm accepts.
    InvalidValue { arg: &'static str, expected: String },
    /// A Riccati equation or pole placement has no stabilising solution.
    NotStabilizable { what: String },
    /// The convex solver could not be built (bad data) or failed in a way no fallback covers.
    Solver(String),
}

impl HdmpcError {
    pub fn dimension(
        arg: &'static str,
        expected: impl Into<String>,
        got: impl Into<String>,
    ) -> Self {
        Self::Dimension {
            arg,
            expected: expected.into(),
            got: got.into(),
        }
    }

    pub fn invalid(arg: &'static str, expected: impl Into<String>) -> Self {
        Self::InvalidValue {
            arg,
            expected: expected.into(),
        }
    }
}

impl fmt::Display for HdmpcError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dimension { arg, expected, got } => {
                write!(f, "{arg}: expected shape {expected}, got {got}")
            }
            Self::NonFinite { arg } => write!(f, "{arg}: expected finite values, got NaN or inf"),
            Self::InvalidValue { arg, expected } => write!(f, "{arg}: expected {expected}"),
            Self::NotStabilizable { what } => write!(f, "{what}"),
            Self::Solver(msg) => write!(f, "solver: {msg}"),
        }
    }
}

impl std::error::Error for HdmpcError {}

pub type Result<T> = std::result::Result<T, HdmpcError>;

/// Checks a vector argument's length and finiteness; the name goes into the error.
pub fn ensure_vector(arg: &'static str, values: &[f64], len: usize) -> Result<()> {
    if values.len() != len {
        return Err(HdmpcError::dimension(
            arg,
            format!("({len},)"),
            format!("({},)", values.len()),
        ));
    }
    ensure_finite(arg, values.iter())
}

/// Checks that every entry is finite; the name goes into the error.
pub fn ensure_finite<'a>(
    arg: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<()> {
    if values.into_iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(HdmpcError::NonFinite { arg })
    }
}
