//! Splitting a batch over threads: how many, the helper threads kept between calls, and the
//! claim loop that runs the sub-batches on them.
use corridor::batch::BatchError;
use pyo3::prelude::*;

use crate::errors::value_err;

/// With `threads=None`, the fewest samples worth a thread of their own, per operation (about
/// 0.2–0.4 ms of work each). Below that a split costs more than it saves: waking a helper
/// thread is microseconds on an idle machine, but in a training loop torch's OpenMP workers are
/// still spinning after the previous op, and on a small or shared machine the new thread
/// waits for a core (on the shared 2-core machine this was tuned on, a B = 256 loss through
/// the PyTorch adapter took ~3× longer split in two than on one thread). An explicit
/// `threads=n` is honoured as given (up to one sample per thread).
pub(crate) const MIN_PER_THREAD_SELECT: usize = 128;
pub(crate) const MIN_PER_THREAD_LOSS: usize = 256;
pub(crate) const MIN_PER_THREAD_WIDTH: usize = 512;
pub(crate) const MIN_PER_THREAD_ANCHOR_LOSS: usize = 4096;
/// Samples per piece of the adapter's loss when threads share it (a multiple of the core's
/// 8 lanes).
pub(crate) const CLAIM_CHUNK: usize = 32;
/// Threads to use for `b` samples: `threads=n` as given (at most one per sample); by default
/// the cores this process may use, capped so that every thread gets `min_per_thread` samples.
pub(crate) fn thread_count(b: usize, min_per_thread: usize, requested: Option<i64>) -> PyResult<usize> {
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
pub(crate) fn check_threads(requested: Option<i64>) -> PyResult<()> {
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
pub(crate) fn run_claimed<J: Send, E: Send>(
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
pub(crate) fn offset<E>(start: usize) -> impl Fn(BatchError<E>) -> BatchError<E> {
    move |e| BatchError {
        sample: if e.sample == usize::MAX {
            e.sample
        } else {
            e.sample + start
        },
        error: e.error,
    }
}
