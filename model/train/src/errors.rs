//! Python exceptions: TypeError and ValueError naming the argument, and the core's errors
//! explained per sample.
use corridor::batch::BatchError;
use corridor::CorridorError;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::args::{Float, Index};

pub(crate) fn type_err(msg: String) -> PyErr {
    PyTypeError::new_err(msg)
}
pub(crate) fn value_err(msg: String) -> PyErr {
    PyValueError::new_err(msg)
}
pub(crate) fn internal(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(format!("corridor internal error: {e}"))
}

/// The first non-finite value of sample `i` of `v` (viewed as (B, `n`, 3)), as a message.
pub(crate) fn non_finite_in<S: Float>(name: &str, v: &[S], i: usize, n: usize) -> Option<String> {
    let s = v.get(i * n * 3..(i + 1) * n * 3)?;
    let at = s.iter().position(|x| !x.is_finite())?;
    Some(format!(
        "{name}[{i}, {}, {}] is not finite ({})",
        at / 3,
        at % 3,
        s[at].to_f64()
    ))
}

/// Explain a `BadAnchorIndex` for sample `i`: negative, out of range or not increasing.
pub(crate) fn explain_anchor<I: Index>(anchors: &[I], i: usize, k: usize, t: usize, j: usize) -> String {
    let row: Vec<i128> = anchors
        .get(i * k..(i + 1) * k)
        .map(|r| r.iter().map(|&x| x.into()).collect())
        .unwrap_or_default();
    let Some(&v) = row.get(j) else {
        return format!("anchors[{i}]: bad anchor index {j}");
    };
    let why = if v < 0 {
        "is negative".to_string()
    } else if v >= t as i128 {
        format!("is out of range for T = {t}")
    } else {
        format!(
            "is not greater than the previous anchor ({})",
            j.checked_sub(1).and_then(|p| row.get(p)).copied().unwrap_or(-1)
        )
    };
    format!("anchors[{i}, {j}] = {v} {why} (anchors are 0-based step indices, strictly increasing, < T)")
}

/// Turn a core error of the width/loss functions into a Python exception naming the argument.
#[allow(clippy::too_many_arguments)]
pub(crate) fn corridor_err<S: Float, I: Index>(
    e: BatchError<CorridorError>,
    first: (&str, &[S]),
    second: (&str, &[S]),
    anchors: &[I],
    t: usize,
    k: usize,
) -> PyErr {
    let i = e.sample;
    match e.error {
        CorridorError::BadAnchorIndex { anchor } => value_err(explain_anchor(anchors, i, k, t, anchor)),
        CorridorError::NonFinite => {
            let msg = non_finite_in(first.0, first.1, i, t)
                .or_else(|| non_finite_in(second.0, second.1, i, t))
                .unwrap_or_else(|| format!("sample {i}: non-finite input"));
            value_err(msg)
        }
        CorridorError::BadParameter => value_err(format!("sample {i}: {}", e.error)),
        _ => internal(e),
    }
}
