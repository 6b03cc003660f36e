//! `corridor_vla._corridor`: the corridor core (crate `corridor`) on numpy batches.
//!
//! The training loss must be the exact code the executor runs (docs/method.md), so this module
//! only marshals: it validates shapes, dtypes and parameters with errors that name the Python
//! argument, borrows C-contiguous arrays without copying, releases the GIL and splits the batch
//! into contiguous sub-batches, claimed by the calling thread and by helper threads kept between
//! calls ([`Helpers`]), each calling the `corridor::batch` entry points.
//! Samples are independent, so the result does not depend on the thread count.
//!
//! Conventions are the core's: 0-based anchor step indices, PyTorch's SmoothL1 Huber (`beta`),
//! `L_buf` without the paper's constant 1/K Σ_k, `w_τ = 2τ/(T(T+1))` with τ = index + 1.
//!
//! It also exports the wire contract of `corridor::msg` (capacities, action columns, message
//! layout tables, executor states, fault classes, task ids, state fields) and the bundle's
//! `[corridor]` section, so the Python side never keeps copies of them (`corridor_vla.wire`).

use std::borrow::Cow;

use corridor::batch::{
    anchor_loss_batch, corridor_loss_batch, corridor_width_batch, select_anchors_batch, AnchorIndex, BatchError,
    CorridorLossOut, CorridorLossSumOut, Scalar,
};
use corridor::msg::{
    cameras_hash as rust_cameras_hash, layout, task, ActionChunk, ExecutorState, FrameError, FrameSpec, ImageFrame, MessageInfo, Observation, SceneState, StateField, Telemetry,
    CHUNK_ERROR_CLASSES, EXECUTOR_STATES, FAULT_COUNTERS, FAULT_NAMES, IMAGE_CHANNELS, IMAGE_PIXELS_MAX, MESSAGES,
    OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, VIEWS_MAX,
};
use corridor::{
    AnchorError, AnchorSelector, CorridorError, CorridorSpace, CorridorSpec, LossConfig, Penalty, SelectionMode, D_MAX,
    JOINTS_MAX, K_MAX, T_MAX,
};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyKeyError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyTuple};

/// With `threads=None`, the fewest samples worth a thread of their own, per operation (about
/// 0.2–0.4 ms of work each). Below that a split costs more than it saves: waking a helper
/// thread is microseconds on an idle machine, but in a training loop torch's OpenMP workers are
/// still spinning after the previous op, and on a small or shared machine the new thread
/// waits for a core (on the shared 2-core machine this was tuned on, a B = 256 loss through
/// the PyTorch adapter took ~3× longer split in two than on one thread). An explicit
/// `threads=n` is honoured as given (up to one sample per thread).
const MIN_PER_THREAD_SELECT: usize = 128;
const MIN_PER_THREAD_LOSS: usize = 256;
const MIN_PER_THREAD_WIDTH: usize = 512;
const MIN_PER_THREAD_ANCHOR_LOSS: usize = 4096;
/// Samples per piece of the adapter's loss when threads share it (a multiple of the core's
/// 8 lanes).
const CLAIM_CHUNK: usize = 32;

// ---------------------------------------------------------------------------------------------
// Argument validation
// ---------------------------------------------------------------------------------------------

/// A float element type the core accepts.
trait Float: Scalar + Element + Send + Sync + 'static {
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
trait Index: AnchorIndex + Element + Into<i128> + Send + Sync + 'static {}
impl<T: AnchorIndex + Element + Into<i128> + Send + Sync + 'static> Index for T {}

fn type_err(msg: String) -> PyErr {
    PyTypeError::new_err(msg)
}
fn value_err(msg: String) -> PyErr {
    PyValueError::new_err(msg)
}

/// `obj` as a numpy array, or a TypeError naming `name`.
fn ndarray<'a, 'py>(name: &str, obj: &'a Bound<'py, PyAny>) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "?".into());
        type_err(format!("{name} must be a numpy.ndarray, got {ty}"))
    })
}

fn dtype_str(a: &Bound<'_, PyUntypedArray>) -> String {
    a.dtype().to_string()
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum FloatKind {
    F32,
    F64,
}

/// The float dtype of the batch's leading array (`dp`, `pred`), which every other float
/// argument must share.
fn float_kind(name: &str, a: &Bound<'_, PyUntypedArray>) -> PyResult<FloatKind> {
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
fn floats<'py, S: Float>(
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
fn row_major<'a, T: Element + Copy>(a: &'a PyReadonlyArrayDyn<'_, T>) -> Cow<'a, [T]> {
    if a.is_c_contiguous() {
        if let Ok(s) = a.as_slice() {
            return Cow::Borrowed(s);
        }
    }
    Cow::Owned(a.as_array().iter().copied().collect())
}

/// Check `shape` against a pattern where `None` is free; `what` describes it for the message.
fn expect_shape(name: &str, shape: &[usize], want: &[Option<usize>], what: &str) -> PyResult<()> {
    let ok = shape.len() == want.len() && shape.iter().zip(want).all(|(s, w)| w.is_none_or(|w| *s == w));
    if ok {
        Ok(())
    } else {
        Err(value_err(format!("{name} must have shape {what}, got {shape:?}")))
    }
}

fn check_t(name: &str, t: usize) -> PyResult<()> {
    if t == 0 || t > T_MAX {
        return Err(value_err(format!("{name}: chunk length T = {t} is not in 1..={T_MAX}")));
    }
    Ok(())
}

fn check_k(name: &str, k: usize) -> PyResult<()> {
    if k == 0 || k > K_MAX {
        return Err(value_err(format!("{name}: anchor count K = {k} is not in 1..={K_MAX}")));
    }
    Ok(())
}

/// `'a' or 'b'`: the choices of a string argument, for messages.
fn choices(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("'{n}'")).collect();
    quoted.join(" or ")
}

fn parse_space(space: &str) -> PyResult<CorridorSpace> {
    CorridorSpace::from_name(space).ok_or_else(|| {
        value_err(format!("space must be {}, got {space:?}", choices(&CorridorSpace::NAMES)))
    })
}

fn check_sigma(sigma: f64) -> PyResult<()> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(value_err(format!("sigma must be finite and >= 0, got {sigma}")));
    }
    Ok(())
}

/// Threads to use for `b` samples: `threads=n` as given (at most one per sample); by default
/// the cores this process may use, capped so that every thread gets `min_per_thread` samples.
fn thread_count(b: usize, min_per_thread: usize, requested: Option<i64>) -> PyResult<usize> {
    let n = match requested {
        Some(n) if n < 1 => {
            return Err(value_err(format!(
                "threads must be >= 1 (or None for automatic), got {n}"
            )))
        }
        Some(n) => usize::try_from(n).unwrap_or(usize::MAX),
        None => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            cores.min(b.div_ceil(min_per_thread))
        }
    };
    Ok(n.min(b).max(1))
}

/// Validate `threads` up front, so a bad value fails even for an empty batch.
fn check_threads(requested: Option<i64>) -> PyResult<()> {
    thread_count(1, 1, requested).map(|_| ())
}

// ---------------------------------------------------------------------------------------------
// Helper threads kept between calls
// ---------------------------------------------------------------------------------------------

/// A type-erased `&(dyn Fn() + Sync)` handed to the helpers; see [`Helpers::run`] for why the
/// erased lifetime is never outlived.
#[derive(Clone, Copy)]
struct Job(*const (dyn Fn() + Sync + 'static));
// SAFETY: the pointee is `Sync` (shared calls from several threads are sound), and `Helpers::run`
// keeps it alive while any helper can reach it.
unsafe impl Send for Job {}

struct HelperState {
    job: Option<Job>,
    /// Bumped per job, so a helper takes each job at most once.
    seq: u64,
    /// Helpers wanted for the current job, and how many took it.
    wanted: usize,
    taken: usize,
    /// Helpers inside the current job.
    active: usize,
    spawned: usize,
    panicked: bool,
}

/// Threads that stay alive between calls and join a call's work when they get a core. Spawning
/// threads per call cost 10–30 µs, and on a loaded machine the caller then waited for a thread
/// that had not been scheduled yet; here the caller claims work itself, helpers claim what is
/// left when they wake, and the caller waits only for chunks a helper has already started.
struct Helpers {
    state: std::sync::Mutex<HelperState>,
    wake: std::sync::Condvar,
    idle: std::sync::Condvar,
    /// One call at a time uses the helpers; a concurrent call runs on its own thread.
    caller: std::sync::Mutex<()>,
}

static HELPERS: std::sync::OnceLock<Helpers> = std::sync::OnceLock::new();

impl Helpers {
    fn get() -> &'static Helpers {
        HELPERS.get_or_init(|| Helpers {
            state: std::sync::Mutex::new(HelperState { job: None, seq: 0, wanted: 0, taken: 0, active: 0, spawned: 0, panicked: false }),
            wake: std::sync::Condvar::new(),
            idle: std::sync::Condvar::new(),
            caller: std::sync::Mutex::new(()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HelperState> {
        self.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn helper(&'static self) {
        let mut seen = 0;
        loop {
            let job = {
                let mut st = self.lock();
                loop {
                    if let Some(j) = st.job {
                        if st.seq != seen && st.taken < st.wanted {
                            seen = st.seq;
                            st.taken += 1;
                            st.active += 1;
                            break j;
                        }
                    }
                    st = self.wake.wait(st).unwrap_or_else(std::sync::PoisonError::into_inner);
                }
            };
            // SAFETY: taken under the lock while `job` was set, and counted in `active`, so the
            // caller of `run` is still inside it (see there) and the closure is alive.
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { (*job.0)() }));
            let mut st = self.lock();
            st.active -= 1;
            st.panicked |= r.is_err();
            if st.active == 0 {
                self.idle.notify_all();
            }
        }
    }

    /// Run `work` on this thread and on up to `extra` helpers at once; `work` claims its own
    /// pieces (every call of it returns when nothing is left to claim).
    fn run(extra: usize, work: &(dyn Fn() + Sync)) {
        let h = Self::get();
        let Ok(_one) = h.caller.try_lock() else {
            work();
            return;
        };
        {
            let mut st = h.lock();
            while st.spawned < extra {
                if std::thread::Builder::new().name("corridor-helper".into()).spawn(move || h.helper()).is_err() {
                    break;
                }
                st.spawned += 1;
            }
            let borrowed: *const (dyn Fn() + Sync + '_) = work;
            // SAFETY: only the lifetime changes. Helpers reach the pointer only under this lock
            // while `job` is set, registering in `active` in the same critical section; below,
            // `job` is cleared under the lock and this call waits for `active == 0` before
            // returning, so no helper uses `work` after its borrow ends.
            let erased = unsafe { std::mem::transmute::<*const (dyn Fn() + Sync + '_), *const (dyn Fn() + Sync + 'static)>(borrowed) };
            st.job = Some(Job(erased));
            st.seq += 1;
            (st.wanted, st.taken, st.panicked) = (extra, 0, false);
            h.wake.notify_all();
        }
        let mine = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
        let mut st = h.lock();
        st.job = None;
        while st.active > 0 {
            st = h.idle.wait(st).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        let helper_panicked = st.panicked;
        drop(st);
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
        // The core does not panic on any input; if a helper did, fail loudly here, where pyo3
        // turns it into a PanicException.
        assert!(!helper_panicked, "corridor helper thread panicked");
    }
}

/// Run `jobs` (sub-batches in batch order) on `threads` threads through [`Helpers`]: each thread
/// claims the next job until none is left. Returns the error of the lowest failing sample.
fn run_claimed<J: Send, E: Send>(
    threads: usize,
    jobs: Vec<J>,
    work: impl Fn(J) -> Result<(), BatchError<E>> + Sync,
) -> Result<(), BatchError<E>> {
    if threads <= 1 || jobs.len() <= 1 {
        return jobs.into_iter().try_for_each(work);
    }
    let n = jobs.len();
    let slots: Vec<std::sync::Mutex<Option<J>>> = jobs.into_iter().map(|j| std::sync::Mutex::new(Some(j))).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let first_err: std::sync::Mutex<Option<BatchError<E>>> = std::sync::Mutex::new(None);
    let claim = || loop {
        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if i >= n {
            return;
        }
        let job = slots[i].lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        if let Some(Err(e)) = job.map(&work) {
            let mut f = first_err.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            if f.as_ref().is_none_or(|x| e.sample < x.sample) {
                *f = Some(e);
            }
        }
    };
    Helpers::run(threads - 1, &claim);
    match first_err.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Offset a sub-batch's error to the sample index in the whole batch.
fn offset<E>(start: usize) -> impl Fn(BatchError<E>) -> BatchError<E> {
    move |e| BatchError {
        sample: if e.sample == usize::MAX {
            e.sample
        } else {
            e.sample + start
        },
        error: e.error,
    }
}

fn internal(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(format!("corridor internal error: {e}"))
}

/// The first non-finite value of sample `i` of `v` (viewed as (B, `n`, 3)), as a message.
fn non_finite_in<S: Float>(name: &str, v: &[S], i: usize, n: usize) -> Option<String> {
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
fn explain_anchor<I: Index>(anchors: &[I], i: usize, k: usize, t: usize, j: usize) -> String {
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
fn corridor_err<S: Float, I: Index>(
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

fn out1<S: Float>(py: Python<'_>, v: Vec<S>) -> Bound<'_, PyAny> {
    Array1::from_vec(v).into_pyarray(py).into_any()
}

fn out3<S: Float>(py: Python<'_>, v: Vec<S>, dims: (usize, usize, usize)) -> PyResult<Bound<'_, PyAny>> {
    // `from_shape_vec` + `into_pyarray` hands the Vec's buffer to numpy without a copy.
    Ok(Array3::from_shape_vec(dims, v)
        .map_err(internal)?
        .into_pyarray(py)
        .into_any())
}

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
fn select_anchors<'py>(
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
// Shared validation of (pred, gt, anchors)
// ---------------------------------------------------------------------------------------------

/// Validated shapes of a (chunk, ground truth, anchors) triple.
struct Triple<'a, 'py> {
    first: &'a Bound<'py, PyUntypedArray>,
    gt: &'a Bound<'py, PyUntypedArray>,
    anchors: &'a Bound<'py, PyUntypedArray>,
    kind: FloatKind,
    b: usize,
    t: usize,
    k: usize,
}

fn triple<'a, 'py>(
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

fn indices<'py, I: Index>(a: &Bound<'py, PyUntypedArray>) -> PyResult<PyReadonlyArrayDyn<'py, I>> {
    let typed = a
        .cast::<PyArrayDyn<I>>()
        .map_err(|_| type_err(format!("anchors has an unexpected dtype {}", dtype_str(a))))?;
    typed.try_readonly().map_err(|e| value_err(format!("anchors: {e}")))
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
fn corridor_width<'py>(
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
fn corridor_loss<'py>(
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

/// Borrow `a` as a writable, C-contiguous `S` array (an output buffer the caller allocated).
fn out_floats<'py, S: Float>(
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
fn contiguous<'a, T: Element + Copy>(name: &str, a: &'a PyReadonlyArrayDyn<'_, T>) -> PyResult<&'a [T]> {
    if a.is_c_contiguous() {
        if let Ok(s) = a.as_slice() {
            return Ok(s);
        }
    }
    Err(value_err(format!("{name} must be C-contiguous")))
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
fn corridor_loss_sum_into(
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
fn anchor_loss<'py>(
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

// ---------------------------------------------------------------------------------------------
// The wire contract (corridor::msg) and the bundle's [corridor] section
// ---------------------------------------------------------------------------------------------

/// A layout table as a dict: name, type_name, size, align, layout_hash and fields, a list of
/// dicts with name, offset, kind ("u8" | "u32" | "u64" | "f32" | "f64") and shape (a tuple).
fn message_dict<'py>(py: Python<'py>, info: &MessageInfo) -> PyResult<Bound<'py, PyDict>> {
    let fields = PyList::empty(py);
    for f in info.fields {
        let d = PyDict::new(py);
        d.set_item("name", f.name)?;
        d.set_item("offset", f.offset)?;
        d.set_item("kind", f.kind.name())?;
        d.set_item("shape", PyTuple::new(py, f.shape())?)?;
        fields.append(d)?;
    }
    let d = PyDict::new(py);
    d.set_item("name", info.name)?;
    d.set_item("type_name", info.type_name)?;
    d.set_item("size", info.size)?;
    d.set_item("align", info.align)?;
    d.set_item("layout_hash", info.layout_hash())?;
    d.set_item("fields", fields)?;
    Ok(d)
}

/// A field value for the examples; every example number is an integer below 2^24, which the
/// u32, u64, f32 and f64 element types hold exactly; a u8 holds it modulo 251 (a prime, so the
/// bytes of a long array do not repeat with the 256-periodic pattern of a plain truncation and
/// still depend on the field's position).
trait ExampleValue {
    fn from_example(v: u32) -> Self;
}
impl ExampleValue for u8 {
    fn from_example(v: u32) -> Self {
        (v % 251) as u8
    }
}
impl ExampleValue for u32 {
    fn from_example(v: u32) -> Self {
        v
    }
}
impl ExampleValue for u64 {
    fn from_example(v: u32) -> Self {
        u64::from(v)
    }
}
impl ExampleValue for f32 {
    fn from_example(v: u32) -> Self {
        v as f32
    }
}
impl ExampleValue for f64 {
    fn from_example(v: u32) -> Self {
        f64::from(v)
    }
}

/// Element `j` (row-major) of the field at position `i` of its table holds `(i + 1) · 4096 + j`.
/// (Every field is in its table, a compile-time property of the tables; a name that were not
/// would get 0, which the mirror tests would report.)
fn example_value(info: &MessageInfo, field: &str, j: usize) -> u32 {
    info.fields.iter().position(|f| f.name == field).map_or(0, |i| ((i + 1) * 4096 + j) as u32)
}

/// Fill the named fields of `$m` (a `$ty`) through the Rust field access, not through the
/// table's offsets, which are what the Python mirror is tested against: scalars, 1-D arrays,
/// 2-D arrays. A field left out stays 0 and fails those tests.
macro_rules! fill_example {
    ($m:ident: $ty:ident, [$($s:ident),*], [$($a:ident),*], [$($a2:ident),*]) => {{
        let info = &$ty::INFO;
        $( $m.$s = ExampleValue::from_example(example_value(info, stringify!($s), 0)); )*
        $( for (j, x) in $m.$a.iter_mut().enumerate() { *x = ExampleValue::from_example(example_value(info, stringify!($a), j)); } )*
        $( for (j, x) in $m.$a2.as_flattened_mut().iter_mut().enumerate() { *x = ExampleValue::from_example(example_value(info, stringify!($a2), j)); } )*
    }};
}

/// The bytes of an example message (any of `MESSAGES`: `"ActionChunk"`, `"Observation"`,
/// `"Telemetry"`, `"SceneState"`, `"ImageFrame"`) in which element j of the i-th field (table
/// order) is `(i + 1) * 4096 + j` (for a u8 field, that modulo 251), for testing mirrors.
#[pyfunction]
fn example_bytes<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyBytes>> {
    let bytes = match name {
        "ActionChunk" => {
            let mut c = ActionChunk::zeroed();
            fill_example!(c: ActionChunk, [seq, session, obs_seq, obs_time_ns, obs_digest, send_time_ns, step_period_ns, t, d, k, flags], [], [actions, anchors]);
            c.as_bytes().to_vec()
        }
        "Observation" => {
            let mut o = Observation::zeroed();
            fill_example!(
                o: Observation,
                [seq, time_ns, episode, task_id, n_joints, flags, gripper, gripper_width],
                [q, qd, ee_pos, ee_quat, ee_cmd_pos, ee_cmd_quat, goal, object],
                []
            );
            o.as_bytes().to_vec()
        }
        "Telemetry" => {
            let mut t = Telemetry::zeroed();
            fill_example!(
                t: Telemetry,
                [seq, time_ns, ticks, overruns, chunk_seq, chunk_age_ns, chunks_accepted, state, consecutive_outside, delta_chunk, tolerance, increment_distance, drift, reserved],
                [lateness_ns, compute_ns, faults, transitions_into, q_cmd, qd_cmd, qd_use, qdd_use, qddd_use],
                []
            );
            t.as_bytes().to_vec()
        }
        "SceneState" => {
            let mut s = SceneState::zeroed();
            fill_example!(s: SceneState, [seq, time_ns, episode, task_id, nq, nmocap], [qpos], [mocap_pos, mocap_quat]);
            s.as_bytes().to_vec()
        }
        "ImageFrame" => {
            // Boxed: the frame is 55 kB.
            let mut f = Box::new(ImageFrame::zeroed());
            fill_example!(f: ImageFrame, [seq, obs_seq, time_ns, send_time_ns, cameras_hash, episode, views, width, height], [pixels], []);
            f.as_bytes().to_vec()
        }
        other => {
            let names: Vec<&str> = MESSAGES.iter().map(|m| m.name).collect();
            return Err(PyKeyError::new_err(format!("no message {other:?}; the messages are {names:?}")));
        }
    };
    Ok(PyBytes::new(py, &bytes))
}

/// `corridor::msg::cameras_hash` of camera names in view order: the `cameras_hash` of an
/// `ImageFrame` with these views.
#[pyfunction]
fn cameras_hash(names: Vec<String>) -> u64 {
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    rust_cameras_hash(&refs)
}

/// `corridor::msg::observation_digest` of an observation's bytes (`size_of::<Observation>()` of
/// them): for holding the SDK's Python digest (`corridor_vla.wire.observation_digest`) to the
/// Rust one.
#[pyfunction]
fn observation_digest(data: &[u8]) -> PyResult<u64> {
    if data.len() != core::mem::size_of::<Observation>() {
        return Err(value_err(format!("an Observation has {} bytes, got {}", core::mem::size_of::<Observation>(), data.len())));
    }
    Ok(corridor::msg::observation_digest(data))
}

/// `ImageFrame::check_for`: whether the frame (its bytes) may answer the observation (its bytes)
/// under the spec; `None`, or the error's kind (`"bad_shape"`, `"wrong_cameras"`, `"stale"`,
/// `"from_the_future"`, `"other_episode"`). For holding the SDK's Python check to the Rust one.
#[pyfunction]
#[pyo3(signature = (frame, obs, cameras_hash, views, width, height, max_age_ns))]
fn frame_check(
    frame: &[u8],
    obs: &[u8],
    cameras_hash: u64,
    views: u32,
    width: u32,
    height: u32,
    max_age_ns: u64,
) -> PyResult<Option<&'static str>> {
    let mut f = Box::new(ImageFrame::zeroed());
    let mut o = Observation::zeroed();
    for (what, dst, src) in [("frame", f.as_bytes_mut(), frame), ("obs", o.as_bytes_mut(), obs)] {
        if dst.len() != src.len() {
            return Err(value_err(format!("{what}: {} bytes, the message has {}", src.len(), dst.len())));
        }
        dst.copy_from_slice(src);
    }
    let spec = FrameSpec { cameras_hash, views, width, height, max_age_ns };
    Ok(match f.check_for(&o, &spec) {
        Ok(()) => None,
        Err(FrameError::BadShape { .. }) => Some("bad_shape"),
        Err(FrameError::WrongCameras { .. }) => Some("wrong_cameras"),
        Err(FrameError::Stale { .. }) => Some("stale"),
        Err(FrameError::FromTheFuture) => Some("from_the_future"),
        Err(FrameError::OtherEpisode) => Some("other_episode"),
        // Only the runner reports this one (no frame at all); check_for never does.
        Err(FrameError::NoFrame) => Some("no_frame"),
    })
}

/// Widths of the state fields for `n_joints` joints, by name.
#[pyfunction]
fn state_field_widths(py: Python<'_>, n_joints: usize) -> PyResult<Bound<'_, PyDict>> {
    if n_joints == 0 || n_joints > JOINTS_MAX {
        return Err(value_err(format!("n_joints = {n_joints} is not in 1..={JOINTS_MAX}")));
    }
    let d = PyDict::new(py);
    for f in StateField::ALL {
        d.set_item(f.name(), f.width(n_joints))?;
    }
    Ok(d)
}

/// The body of a bundle manifest's `[corridor]` table, checked and written by the Rust type the
/// policy process and the executor read it into.
#[pyfunction]
#[pyo3(signature = (selection, rdp_epsilon, space, sigma, k))]
fn corridor_section(selection: &str, rdp_epsilon: Option<f64>, space: &str, sigma: f64, k: usize) -> PyResult<String> {
    let spec = CorridorSpec::from_keys(selection, rdp_epsilon, space, sigma, k)
        .map_err(|e| value_err(format!("[corridor] {e}")))?;
    let mut out = String::new();
    spec.write_toml(&mut out).map_err(internal)?;
    Ok(out)
}

fn add_contract(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("D_MAX", D_MAX)?;
    m.add("JOINTS_MAX", JOINTS_MAX)?;
    let cols = PyDict::new(py);
    cols.set_item("DPOS", (layout::DPOS.start, layout::DPOS.end))?;
    cols.set_item("DROT", (layout::DROT.start, layout::DROT.end))?;
    cols.set_item("GRIPPER", layout::GRIPPER)?;
    cols.set_item("GRIPPER_RANGE", (*layout::GRIPPER_RANGE.start(), *layout::GRIPPER_RANGE.end()))?;
    cols.set_item("DP", (layout::DP.start, layout::DP.end))?;
    cols.set_item("D_MIN", layout::D_MIN)?;
    m.add("LAYOUT", cols)?;
    m.add("OBS_FLAG_REQUEST_CHUNK", OBS_FLAG_REQUEST_CHUNK)?;
    m.add("OBS_FLAG_EPISODE_START", OBS_FLAG_EPISODE_START)?;
    m.add("EXECUTOR_STATE_NAMES", ExecutorState::NAMES.to_vec())?;
    m.add("EXECUTOR_STATES", EXECUTOR_STATES)?;
    m.add("FAULT_NAMES", FAULT_NAMES.to_vec())?;
    m.add("CHUNK_ERROR_CLASSES", CHUNK_ERROR_CLASSES)?;
    m.add("FAULT_COUNTERS", FAULT_COUNTERS)?;
    m.add("TASK_NAMES", task::NAMES.to_vec())?;
    m.add("STATE_FIELD_NAMES", StateField::NAMES.to_vec())?;
    m.add("SELECTION_NAMES", SelectionMode::NAMES.to_vec())?;
    m.add("DEFAULT_RDP_EPSILON", corridor::DEFAULT_RDP_EPSILON)?;
    m.add("SPACE_NAMES", CorridorSpace::NAMES.to_vec())?;
    m.add("CORRIDOR_KEYS", CorridorSpec::KEYS.to_vec())?;
    let msgs = PyDict::new(py);
    for info in MESSAGES {
        msgs.set_item(info.name, message_dict(py, info)?)?;
    }
    m.add("MESSAGES", msgs)?;
    m.add_function(wrap_pyfunction!(example_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(state_field_widths, m)?)?;
    m.add_function(wrap_pyfunction!(corridor_section, m)?)?;
    m.add("VIEWS_MAX", VIEWS_MAX)?;
    m.add("IMAGE_PIXELS_MAX", IMAGE_PIXELS_MAX)?;
    m.add("IMAGE_CHANNELS", IMAGE_CHANNELS)?;
    m.add_function(wrap_pyfunction!(cameras_hash, m)?)?;
    m.add_function(wrap_pyfunction!(frame_check, m)?)?;
    m.add_function(wrap_pyfunction!(observation_digest, m)?)?;
    Ok(())
}

/// The extension module `corridor_vla._corridor`.
#[pymodule]
fn _corridor(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(select_anchors, m)?)?;
    m.add_function(wrap_pyfunction!(corridor_width, m)?)?;
    m.add_function(wrap_pyfunction!(corridor_loss, m)?)?;
    m.add_function(wrap_pyfunction!(corridor_loss_sum_into, m)?)?;
    m.add_function(wrap_pyfunction!(anchor_loss, m)?)?;
    m.add("T_MAX", T_MAX)?;
    m.add("K_MAX", K_MAX)?;
    add_contract(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
