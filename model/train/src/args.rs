//! Argument checks and conversions: numpy arrays borrowed as typed slices, shapes, dtypes and
//! parameters validated with errors that name the Python argument.
use std::borrow::Cow;

use corridor::batch::{AnchorIndex, Scalar};
use corridor::{CorridorSpace, K_MAX, T_MAX};
use numpy::ndarray::{Array1, Array3};
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors::{internal, type_err, value_err};

/// A float element type the core accepts.
pub(crate) trait Float: Scalar + Element + Send + Sync + 'static {
    const NAME: &'static str;
    fn is_finite(self) -> bool;
}
impl Float for f32 {
    const NAME: &'static str = "float32";
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}
impl Float for f64 {
    const NAME: &'static str = "float64";
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

/// An anchor-index element type the core accepts; `Into<i128>` lets error messages show the
/// offending value whatever its signedness.
pub(crate) trait Index: AnchorIndex + Element + Into<i128> + Send + Sync + 'static {}
impl<T: AnchorIndex + Element + Into<i128> + Send + Sync + 'static> Index for T {}

/// `obj` as a numpy array, or a TypeError naming `name`.
pub(crate) fn ndarray<'a, 'py>(name: &str, obj: &'a Bound<'py, PyAny>) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "?".into());
        type_err(format!("{name} must be a numpy.ndarray, got {ty}"))
    })
}

pub(crate) fn dtype_str(a: &Bound<'_, PyUntypedArray>) -> String {
    a.dtype().to_string()
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum FloatKind {
    F32,
    F64,
}

/// The float dtype of the batch's leading array (`dp`, `pred`), which every other float
/// argument must share.
pub(crate) fn float_kind(name: &str, a: &Bound<'_, PyUntypedArray>) -> PyResult<FloatKind> {
    let py = a.py();
    let dt = a.dtype();
    if dt.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Ok(FloatKind::F32)
    } else if dt.is_equiv_to(&numpy::dtype::<f64>(py)) {
        Ok(FloatKind::F64)
    } else {
        Err(type_err(format!("{name} must have dtype float32 or float64, got {dt}")))
    }
}

/// Borrow `a` as an `S` array; `lead` names the argument whose dtype it must match.
pub(crate) fn floats<'py, S: Float>(
    name: &str,
    lead: &str,
    a: &Bound<'py, PyUntypedArray>,
) -> PyResult<PyReadonlyArrayDyn<'py, S>> {
    let typed = a.cast::<PyArrayDyn<S>>().map_err(|_| {
        type_err(format!(
            "{name} must have dtype {} (the dtype of {lead}), got {}",
            S::NAME,
            dtype_str(a)
        ))
    })?;
    typed.try_readonly().map_err(|e| value_err(format!("{name}: {e}")))
}

/// The array's elements in row-major order: borrowed when C-contiguous (the common case, no
/// copy), copied otherwise. `as_slice` alone is not enough: it also accepts Fortran order.
pub(crate) fn row_major<'a, T: Element + Copy>(a: &'a PyReadonlyArrayDyn<'_, T>) -> Cow<'a, [T]> {
    if a.is_c_contiguous() {
        if let Ok(s) = a.as_slice() {
            return Cow::Borrowed(s);
        }
    }
    Cow::Owned(a.as_array().iter().copied().collect())
}

/// Check `shape` against a pattern where `None` is free; `what` describes it for the message.
pub(crate) fn expect_shape(name: &str, shape: &[usize], want: &[Option<usize>], what: &str) -> PyResult<()> {
    let ok = shape.len() == want.len() && shape.iter().zip(want).all(|(s, w)| w.is_none_or(|w| *s == w));
    if ok {
        Ok(())
    } else {
        Err(value_err(format!("{name} must have shape {what}, got {shape:?}")))
    }
}

pub(crate) fn check_t(name: &str, t: usize) -> PyResult<()> {
    if t == 0 || t > T_MAX {
        return Err(value_err(format!("{name}: chunk length T = {t} is not in 1..={T_MAX}")));
    }
    Ok(())
}

pub(crate) fn check_k(name: &str, k: usize) -> PyResult<()> {
    if k == 0 || k > K_MAX {
        return Err(value_err(format!("{name}: anchor count K = {k} is not in 1..={K_MAX}")));
    }
    Ok(())
}

/// `'a' or 'b'`: the choices of a string argument, for messages.
pub(crate) fn choices(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("'{n}'")).collect();
    quoted.join(" or ")
}

pub(crate) fn parse_space(space: &str) -> PyResult<CorridorSpace> {
    CorridorSpace::from_name(space).ok_or_else(|| {
        value_err(format!("space must be {}, got {space:?}", choices(&CorridorSpace::NAMES)))
    })
}

pub(crate) fn check_sigma(sigma: f64) -> PyResult<()> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(value_err(format!("sigma must be finite and >= 0, got {sigma}")));
    }
    Ok(())
}

pub(crate) fn out1<S: Float>(py: Python<'_>, v: Vec<S>) -> Bound<'_, PyAny> {
    Array1::from_vec(v).into_pyarray(py).into_any()
}

pub(crate) fn out3<S: Float>(py: Python<'_>, v: Vec<S>, dims: (usize, usize, usize)) -> PyResult<Bound<'_, PyAny>> {
    // `from_shape_vec` + `into_pyarray` hands the Vec's buffer to numpy without a copy.
    Ok(Array3::from_shape_vec(dims, v)
        .map_err(internal)?
        .into_pyarray(py)
        .into_any())
}

/// Validated shapes of a (chunk, ground truth, anchors) triple.
pub(crate) struct Triple<'a, 'py> {
    pub(crate) first: &'a Bound<'py, PyUntypedArray>,
    pub(crate) gt: &'a Bound<'py, PyUntypedArray>,
    pub(crate) anchors: &'a Bound<'py, PyUntypedArray>,
    pub(crate) kind: FloatKind,
    pub(crate) b: usize,
    pub(crate) t: usize,
    pub(crate) k: usize,
}

pub(crate) fn triple<'a, 'py>(
    first_name: &str,
    first: &'a Bound<'py, PyAny>,
    gt: &'a Bound<'py, PyAny>,
    anchors: &'a Bound<'py, PyAny>,
) -> PyResult<Triple<'a, 'py>> {
    let f = ndarray(first_name, first)?;
    let g = ndarray("gt", gt)?;
    let a = ndarray("anchors", anchors)?;
    let kind = float_kind(first_name, f)?;
    expect_shape(first_name, f.shape(), &[None, None, Some(3)], "(B, T, 3)")?;
    let (b, t) = (f.shape()[0], f.shape()[1]);
    check_t(first_name, t)?;
    if g.shape() != f.shape() {
        return Err(value_err(format!(
            "gt must have the shape of {first_name} {:?}, got {:?}",
            f.shape(),
            g.shape()
        )));
    }
    expect_shape("anchors", a.shape(), &[Some(b), None], &format!("(B, K) with B = {b}"))?;
    let k = a.shape()[1];
    check_k("anchors", k)?;
    if k > t {
        return Err(value_err(format!("anchors: K = {k} exceeds the chunk length T = {t}")));
    }
    Ok(Triple {
        first: f,
        gt: g,
        anchors: a,
        kind,
        b,
        t,
        k,
    })
}

/// Call `$body` with the anchors borrowed as their integer type `$I`.
macro_rules! with_index {
    ($arr:expr, $I:ident, $body:expr) => {{
        let py = $arr.py();
        let dt = $arr.dtype();
        if dt.is_equiv_to(&numpy::dtype::<i64>(py)) {
            type $I = i64;
            $body
        } else if dt.is_equiv_to(&numpy::dtype::<i32>(py)) {
            type $I = i32;
            $body
        } else if dt.is_equiv_to(&numpy::dtype::<u64>(py)) {
            type $I = u64;
            $body
        } else if dt.is_equiv_to(&numpy::dtype::<u32>(py)) {
            type $I = u32;
            $body
        } else if dt.is_equiv_to(&numpy::dtype::<u16>(py)) {
            type $I = u16;
            $body
        } else {
            Err(type_err(format!(
                "anchors must have an integer dtype (int64, int32, uint64, uint32, uint16), got {dt}"
            )))
        }
    }};
}

pub(crate) use with_index;

pub(crate) fn indices<'py, I: Index>(a: &Bound<'py, PyUntypedArray>) -> PyResult<PyReadonlyArrayDyn<'py, I>> {
    let typed = a
        .cast::<PyArrayDyn<I>>()
        .map_err(|_| type_err(format!("anchors has an unexpected dtype {}", dtype_str(a))))?;
    typed.try_readonly().map_err(|e| value_err(format!("anchors: {e}")))
}

/// Borrow `a` as a writable, C-contiguous `S` array (an output buffer the caller allocated).
pub(crate) fn out_floats<'py, S: Float>(
    name: &str,
    a: &Bound<'py, PyAny>,
    shape: &[usize],
) -> PyResult<numpy::PyReadwriteArrayDyn<'py, S>> {
    let u = ndarray(name, a)?;
    let typed = u.cast::<PyArrayDyn<S>>().map_err(|_| {
        type_err(format!("{name} must have dtype {} (the dtype of pred), got {}", S::NAME, dtype_str(u)))
    })?;
    if typed.shape() != shape {
        return Err(value_err(format!("{name} must have shape {shape:?}, got {:?}", typed.shape())));
    }
    if !typed.is_c_contiguous() {
        return Err(value_err(format!("{name} must be C-contiguous")));
    }
    typed.try_readwrite().map_err(|e| value_err(format!("{name}: {e}")))
}

/// The elements of an input that must already be C-contiguous (no copy is made).
pub(crate) fn contiguous<'a, T: Element + Copy>(name: &str, a: &'a PyReadonlyArrayDyn<'_, T>) -> PyResult<&'a [T]> {
    if a.is_c_contiguous() {
        if let Ok(s) = a.as_slice() {
            return Ok(s);
        }
    }
    Err(value_err(format!("{name} must be C-contiguous")))
}
