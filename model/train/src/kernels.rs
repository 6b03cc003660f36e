//! The batch kernels: anchor selection, corridor width, the corridor losses (with gradients)
//! and the anchor loss, each a `#[pyfunction]` that validates, releases the GIL and runs the
//! `corridor::batch` entry point over sub-batches.
use corridor::batch::{
    anchor_loss_batch, corridor_loss_batch, corridor_width_batch, select_anchors_batch, CorridorLossOut,
    CorridorLossSumOut,
};
use corridor::{AnchorError, AnchorSelector, CorridorError, CorridorSpace, LossConfig, Penalty, SelectionMode};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArrayDescrMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::args::{
    check_k, check_sigma, check_t, choices, contiguous, expect_shape, float_kind, floats, indices, ndarray, out1,
    out3, out_floats, parse_space, row_major, triple, with_index, Float, FloatKind, Index, Triple,
};
use crate::errors::{corridor_err, internal, non_finite_in, type_err, value_err};
use crate::pool::{
    check_threads, offset, run_claimed, thread_count, CLAIM_CHUNK, MIN_PER_THREAD_ANCHOR_LOSS, MIN_PER_THREAD_LOSS,
    MIN_PER_THREAD_SELECT, MIN_PER_THREAD_WIDTH,
};

// ---------------------------------------------------------------------------------------------
// select_anchors
// ---------------------------------------------------------------------------------------------

fn select_impl<'py, S: Float>(
    py: Python<'py>,
    dp: &Bound<'py, PyUntypedArray>,
    k: usize,
    mode: SelectionMode,
    threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let ro = floats::<S>("dp", "dp", dp)?;
    let (b, t) = (dp.shape()[0], dp.shape()[1]);
    let data = row_major(&ro);
    let mut idx = vec![0i64; b * k];
    let mut err = vec![S::from_f64(0.0); b];
    if b > 0 {
        let chunk = b.div_ceil(thread_count(b, MIN_PER_THREAD_SELECT, threads)?);
        let jobs: Vec<_> = data
            .chunks(chunk * t * 3)
            .zip(idx.chunks_mut(chunk * k))
            .zip(err.chunks_mut(chunk))
            .enumerate()
            .map(|(c, ((d, i), e))| (c * chunk, d, i, e))
            .collect();
        let res = py.detach(|| {
            run_claimed(jobs.len(), jobs, |(start, d, i, e)| {
                // One ~40 KB workspace per thread, on the heap to spare the thread's stack.
                let mut sel = Box::new(AnchorSelector::new());
                let nb = e.len();
                select_anchors_batch(d, nb, t, k, mode, &mut sel, i, Some(e)).map_err(offset(start))
            })
        });
        res.map_err(|e| match e.error {
            AnchorError::NonFinite { step } => {
                let s = &data[e.sample * t * 3 + step * 3..e.sample * t * 3 + step * 3 + 3];
                let c = s.iter().position(|x| !x.is_finite()).unwrap_or(0);
                value_err(format!(
                    "dp[{}, {step}, {c}] is not finite ({})",
                    e.sample,
                    s[c].to_f64()
                ))
            }
            AnchorError::BadEpsilon => value_err("epsilon must be finite and >= 0".into()),
            _ => internal(e),
        })?;
    }
    let idx = Array2::from_shape_vec((b, k), idx)
        .map_err(internal)?
        .into_pyarray(py)
        .into_any();
    Ok((idx, out1(py, err)))
}

/// Select K anchors per chunk: returns (indices int64 (B, K), max_error (B,)).
#[pyfunction]
#[pyo3(signature = (dp, k, mode = "rdp", epsilon = corridor::DEFAULT_RDP_EPSILON, threads = None))]
pub(crate) fn select_anchors<'py>(
    py: Python<'py>,
    dp: &Bound<'py, PyAny>,
    k: i64,
    mode: &str,
    epsilon: f64,
    threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    check_threads(threads)?;
    let a = ndarray("dp", dp)?;
    let kind = float_kind("dp", a)?;
    expect_shape("dp", a.shape(), &[None, None, Some(3)], "(B, T, 3)")?;
    let t = a.shape()[1];
    check_t("dp", t)?;
    let k = usize::try_from(k).map_err(|_| value_err(format!("k must be >= 1, got {k}")))?;
    check_k("k", k)?;
    if k > t {
        return Err(value_err(format!(
            "k = {k} anchors exceed the chunk length T = {t} of dp"
        )));
    }
    let mode = match SelectionMode::from_name(mode, epsilon) {
        Some(SelectionMode::Rdp { epsilon }) if !(epsilon.is_finite() && epsilon >= 0.0) => {
            return Err(value_err(format!("epsilon must be finite and >= 0, got {epsilon}")));
        }
        Some(m) => m,
        None => {
            return Err(value_err(format!(
                "mode must be {}, got {mode:?}",
                choices(&SelectionMode::NAMES)
            )))
        }
    };
    match kind {
        FloatKind::F32 => select_impl::<f32>(py, a, k, mode, threads),
        FloatKind::F64 => select_impl::<f64>(py, a, k, mode, threads),
    }
}
// ---------------------------------------------------------------------------------------------
// corridor_width
// ---------------------------------------------------------------------------------------------

fn width_impl<'py, S: Float, I: Index>(
    py: Python<'py>,
    tr: &Triple<'_, 'py>,
    space: CorridorSpace,
    sigma: f64,
    threads: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    let (b, t, k) = (tr.b, tr.t, tr.k);
    let dp_ro = floats::<S>("dp", "dp", tr.first)?;
    let gt_ro = floats::<S>("gt", "dp", tr.gt)?;
    let an_ro = indices::<I>(tr.anchors)?;
    let (dp, gt, an) = (row_major(&dp_ro), row_major(&gt_ro), row_major(&an_ro));
    let mut out = vec![S::from_f64(0.0); b];
    if b > 0 {
        let chunk = b.div_ceil(thread_count(b, MIN_PER_THREAD_WIDTH, threads)?);
        let jobs: Vec<_> = dp
            .chunks(chunk * t * 3)
            .zip(gt.chunks(chunk * t * 3))
            .zip(an.chunks(chunk * k))
            .zip(out.chunks_mut(chunk))
            .enumerate()
            .map(|(c, (((d, g), a), o))| (c * chunk, d, g, a, o))
            .collect();
        let res = py.detach(|| {
            run_claimed(jobs.len(), jobs, |(start, d, g, a, o)| {
                let nb = o.len();
                corridor_width_batch(d, g, a, nb, t, k, space, sigma, o).map_err(offset(start))
            })
        });
        res.map_err(|e| corridor_err(e, ("dp", &dp), ("gt", &gt), &an, t, k))?;
    }
    Ok(out1(py, out))
}

/// δ per chunk of `dp` against the anchor polyline of `gt` at `anchors` (B,).
#[pyfunction]
#[pyo3(signature = (dp, gt, anchors, space = "increment", sigma = 1.0, threads = None))]
pub(crate) fn corridor_width<'py>(
    py: Python<'py>,
    dp: &Bound<'py, PyAny>,
    gt: &Bound<'py, PyAny>,
    anchors: &Bound<'py, PyAny>,
    space: &str,
    sigma: f64,
    threads: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    check_threads(threads)?;
    let tr = triple("dp", dp, gt, anchors)?;
    let space = parse_space(space)?;
    check_sigma(sigma)?;
    with_index!(
        tr.anchors,
        I,
        match tr.kind {
            FloatKind::F32 => width_impl::<f32, I>(py, &tr, space, sigma, threads),
            FloatKind::F64 => width_impl::<f64, I>(py, &tr, space, sigma, threads),
        }
    )
}

// ---------------------------------------------------------------------------------------------
// corridor_loss
// ---------------------------------------------------------------------------------------------

type LossOutputs<'py> = (
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

fn loss_impl<'py, S: Float, I: Index>(
    py: Python<'py>,
    tr: &Triple<'_, 'py>,
    weights: Option<&Bound<'py, PyUntypedArray>>,
    cfg: LossConfig,
    threads: Option<i64>,
) -> PyResult<LossOutputs<'py>> {
    let (b, t, k) = (tr.b, tr.t, tr.k);
    let pred_ro = floats::<S>("pred", "pred", tr.first)?;
    let gt_ro = floats::<S>("gt", "pred", tr.gt)?;
    let an_ro = indices::<I>(tr.anchors)?;
    let w_ro = weights.map(|w| floats::<S>("weights", "pred", w)).transpose()?;
    let (pred, gt, an) = (row_major(&pred_ro), row_major(&gt_ro), row_major(&an_ro));
    let w = w_ro.as_ref().map(row_major);
    if let Some(w) = &w {
        if let Some(i) = w.iter().position(|x| !x.is_finite()) {
            return Err(value_err(format!("weights[{i}] is not finite ({})", w[i].to_f64())));
        }
    }
    let n3 = b * t * 3;
    let zero = S::from_f64(0.0);
    let (mut l_buf, mut l_cons) = (vec![zero; b], vec![zero; b]);
    let (mut g_buf, mut g_cons) = (vec![zero; n3], vec![zero; n3]);
    if b > 0 {
        let chunk = b.div_ceil(thread_count(b, MIN_PER_THREAD_LOSS, threads)?);
        let nchunks = b.div_ceil(chunk);
        let w_chunks: Vec<Option<&[S]>> = match &w {
            Some(w) => w.chunks(chunk).map(Some).collect(),
            None => vec![None; nchunks],
        };
        let jobs: Vec<_> = pred
            .chunks(chunk * t * 3)
            .zip(gt.chunks(chunk * t * 3))
            .zip(an.chunks(chunk * k))
            .zip(w_chunks)
            .zip(l_buf.chunks_mut(chunk).zip(l_cons.chunks_mut(chunk)))
            .zip(g_buf.chunks_mut(chunk * t * 3).zip(g_cons.chunks_mut(chunk * t * 3)))
            .enumerate()
            .map(|(c, (((((p, g), a), w), (lb, lc)), (gb, gc)))| {
                (
                    c * chunk,
                    p,
                    g,
                    a,
                    w,
                    CorridorLossOut {
                        l_buf: lb,
                        l_cons: lc,
                        grad_buf: Some(gb),
                        grad_cons: Some(gc),
                    },
                )
            })
            .collect();
        let res = py.detach(|| {
            run_claimed(jobs.len(), jobs, |(start, p, g, a, w, out)| {
                let nb = out.l_buf.len();
                corridor_loss_batch(p, g, a, w, nb, t, k, &cfg, out).map_err(offset(start))
            })
        });
        res.map_err(|e| corridor_err(e, ("pred", &pred), ("gt", &gt), &an, t, k))?;
    }
    Ok((
        out1(py, l_buf),
        out1(py, l_cons),
        out3(py, g_buf, (b, t, 3))?,
        out3(py, g_cons, (b, t, 3))?,
    ))
}

/// Per-sample L_buf and L_cons with their gradients with respect to `pred`.
#[pyfunction]
#[pyo3(signature = (
    pred, gt, anchors, weights = None, space = "increment", sigma = 1.0, buffer = true,
    consistency = true, threads = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn corridor_loss<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    gt: &Bound<'py, PyAny>,
    anchors: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
    space: &str,
    sigma: f64,
    buffer: bool,
    consistency: bool,
    threads: Option<i64>,
) -> PyResult<LossOutputs<'py>> {
    check_threads(threads)?;
    let tr = triple("pred", pred, gt, anchors)?;
    let w = weights.map(|w| ndarray("weights", w)).transpose()?;
    if let Some(w) = w {
        expect_shape("weights", w.shape(), &[Some(tr.b)], &format!("(B,) with B = {}", tr.b))?;
    }
    let cfg = LossConfig {
        space: parse_space(space)?,
        sigma,
        buffer,
        consistency,
    };
    check_sigma(sigma)?;
    with_index!(
        tr.anchors,
        I,
        match tr.kind {
            FloatKind::F32 => loss_impl::<f32, I>(py, &tr, w, cfg, threads),
            FloatKind::F64 => loss_impl::<f64, I>(py, &tr, w, cfg, threads),
        }
    )
}

#[allow(clippy::too_many_arguments)]
fn loss_sum_impl<S: Float, I: Index>(
    py: Python<'_>,
    tr: &Triple<'_, '_>,
    weights: Option<&Bound<'_, PyUntypedArray>>,
    outs: (&Bound<'_, PyAny>, &Bound<'_, PyAny>, &Bound<'_, PyAny>),
    cfg: LossConfig,
    threads: Option<i64>,
) -> PyResult<()> {
    let (b, t, k) = (tr.b, tr.t, tr.k);
    let pred_ro = floats::<S>("pred", "pred", tr.first)?;
    let gt_ro = floats::<S>("gt", "pred", tr.gt)?;
    let an_ro = indices::<I>(tr.anchors)?;
    let w_ro = weights.map(|w| floats::<S>("weights", "pred", w)).transpose()?;
    let (pred, gt, an) = (contiguous("pred", &pred_ro)?, contiguous("gt", &gt_ro)?, contiguous("anchors", &an_ro)?);
    let w = w_ro.as_ref().map(|w| contiguous("weights", w)).transpose()?;
    if let Some(w) = w {
        if let Some(i) = w.iter().position(|x| !x.is_finite()) {
            return Err(value_err(format!("weights[{i}] is not finite ({})", w[i].to_f64())));
        }
    }
    let mut lb_rw = out_floats::<S>("l_buf", outs.0, &[b])?;
    let mut lc_rw = out_floats::<S>("l_cons", outs.1, &[b])?;
    let mut g_rw = out_floats::<S>("grad", outs.2, &[b, t, 3])?;
    let (l_buf, l_cons, grad) = (
        lb_rw.as_slice_mut().map_err(internal)?,
        lc_rw.as_slice_mut().map_err(internal)?,
        g_rw.as_slice_mut().map_err(internal)?,
    );
    if b == 0 {
        return Ok(());
    }
    let nthreads = thread_count(b, MIN_PER_THREAD_LOSS, threads)?;
    // Pieces of 32 samples (four lane groups, ~10 µs) claimed by whichever thread is free.
    let chunk = if nthreads > 1 { CLAIM_CHUNK } else { b };
    let n = chunk * t * 3;
    let jobs: Vec<_> = pred
        .chunks(n)
        .zip(gt.chunks(n))
        .zip(an.chunks(chunk * k))
        .zip(l_buf.chunks_mut(chunk).zip(l_cons.chunks_mut(chunk)))
        .zip(grad.chunks_mut(n))
        .enumerate()
        .map(|(c, ((((p, g), a), (lb, lc)), gr))| {
            let w = w.map(|w| &w[c * chunk..(c * chunk + lb.len())]);
            (c * chunk, p, g, a, w, CorridorLossSumOut { l_buf: lb, l_cons: lc, grad: gr })
        })
        .collect();
    let res = py.detach(|| {
        run_claimed(nthreads, jobs, |(start, p, g, a, w, out)| {
            let nb = out.l_buf.len();
            corridor_loss_batch(p, g, a, w, nb, t, k, &cfg, out).map_err(offset(start))
        })
    });
    res.map_err(|e| corridor_err(e, ("pred", pred), ("gt", gt), an, t, k))
}

/// The torch adapter's entry point: per-sample `L_buf`, `L_cons` and the summed gradient
/// `weights · (∂L_buf + ∂L_cons)/∂pred`, written into the caller's preallocated, C-contiguous
/// buffers `l_buf` (B,), `l_cons` (B,), `grad` (B, T, 3) of pred's dtype. Inputs must be
/// C-contiguous (checked, never copied). One call per batch, the GIL released, the batch split
/// over `threads` as `corridor_loss` does. Private (no stub): `corridor_vla.torch_ops` calls it.
#[pyfunction]
#[pyo3(name = "_corridor_loss_sum_into")]
#[pyo3(signature = (pred, gt, anchors, weights, l_buf, l_cons, grad, space, sigma, buffer, consistency, threads))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn corridor_loss_sum_into(
    py: Python<'_>,
    pred: &Bound<'_, PyAny>,
    gt: &Bound<'_, PyAny>,
    anchors: &Bound<'_, PyAny>,
    weights: Option<&Bound<'_, PyAny>>,
    l_buf: &Bound<'_, PyAny>,
    l_cons: &Bound<'_, PyAny>,
    grad: &Bound<'_, PyAny>,
    space: &str,
    sigma: f64,
    buffer: bool,
    consistency: bool,
    threads: Option<i64>,
) -> PyResult<()> {
    check_threads(threads)?;
    let tr = triple("pred", pred, gt, anchors)?;
    let w = weights.map(|w| ndarray("weights", w)).transpose()?;
    if let Some(w) = w {
        expect_shape("weights", w.shape(), &[Some(tr.b)], &format!("(B,) with B = {}", tr.b))?;
    }
    let cfg = LossConfig { space: parse_space(space)?, sigma, buffer, consistency };
    check_sigma(sigma)?;
    let outs = (l_buf, l_cons, grad);
    with_index!(
        tr.anchors,
        I,
        match tr.kind {
            FloatKind::F32 => loss_sum_impl::<f32, I>(py, &tr, w, outs, cfg, threads),
            FloatKind::F64 => loss_sum_impl::<f64, I>(py, &tr, w, outs, cfg, threads),
        }
    )
}

// ---------------------------------------------------------------------------------------------
// anchor_loss
// ---------------------------------------------------------------------------------------------

fn anchor_loss_impl<'py, S: Float>(
    py: Python<'py>,
    pred: &Bound<'py, PyUntypedArray>,
    target: &Bound<'py, PyUntypedArray>,
    penalty: Penalty,
    threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (b, k) = (pred.shape()[0], pred.shape()[1]);
    let p_ro = floats::<S>("pred", "pred", pred)?;
    let q_ro = floats::<S>("target", "pred", target)?;
    let (p, q) = (row_major(&p_ro), row_major(&q_ro));
    let zero = S::from_f64(0.0);
    let (mut loss, mut grad) = (vec![zero; b], vec![zero; b * k * 3]);
    if b > 0 {
        let chunk = b.div_ceil(thread_count(b, MIN_PER_THREAD_ANCHOR_LOSS, threads)?);
        let jobs: Vec<_> = p
            .chunks(chunk * k * 3)
            .zip(q.chunks(chunk * k * 3))
            .zip(loss.chunks_mut(chunk).zip(grad.chunks_mut(chunk * k * 3)))
            .enumerate()
            .map(|(c, ((p, q), (l, g)))| (c * chunk, p, q, l, g))
            .collect();
        let res = py.detach(|| {
            run_claimed(jobs.len(), jobs, |(start, p, q, l, g)| {
                let nb = l.len();
                anchor_loss_batch(p, q, nb, k, penalty, l, Some(g)).map_err(offset(start))
            })
        });
        res.map_err(|e| match e.error {
            CorridorError::NonFinite => {
                let i = e.sample;
                value_err(
                    non_finite_in("pred", &p, i, k)
                        .or_else(|| non_finite_in("target", &q, i, k))
                        .unwrap_or_else(|| format!("sample {i}: non-finite input")),
                )
            }
            _ => internal(e),
        })?;
    }
    Ok((out1(py, loss), out3(py, grad, (b, k, 3))?))
}

/// Per-sample L_Δp of predicted anchor increments against their targets, with the gradient.
#[pyfunction]
#[pyo3(signature = (pred, target, penalty = "huber", beta = 0.01, threads = None))]
pub(crate) fn anchor_loss<'py>(
    py: Python<'py>,
    pred: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    penalty: &str,
    beta: f64,
    threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    check_threads(threads)?;
    let p = ndarray("pred", pred)?;
    let q = ndarray("target", target)?;
    let kind = float_kind("pred", p)?;
    expect_shape("pred", p.shape(), &[None, None, Some(3)], "(B, K, 3)")?;
    check_k("pred", p.shape()[1])?;
    if q.shape() != p.shape() {
        return Err(value_err(format!(
            "target must have the shape of pred {:?}, got {:?}",
            p.shape(),
            q.shape()
        )));
    }
    let penalty = match penalty {
        "huber" => {
            if !(beta.is_finite() && beta > 0.0) {
                return Err(value_err(format!("beta must be finite and > 0, got {beta}")));
            }
            Penalty::Huber { beta }
        }
        "l1" => Penalty::L1,
        other => return Err(value_err(format!("penalty must be 'huber' or 'l1', got {other:?}"))),
    };
    match kind {
        FloatKind::F32 => anchor_loss_impl::<f32>(py, p, q, penalty, threads),
        FloatKind::F64 => anchor_loss_impl::<f64>(py, p, q, penalty, threads),
    }
}
