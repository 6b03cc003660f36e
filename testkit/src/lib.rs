//! # corridor-testkit — shared test utilities (dev-only)
//!
//! [`deps`]: the workspace's dependency graph from `cargo tree` (the layering tests).
//!
//! [`plan`]: how far a commanded path is from a declared one (the plan-agreement tests).
//!
//! [`flags`]: the property test every binary runs over its numeric command-line flags (each
//! refuses exactly what lies outside the range its help states).
//!
//! [`CountingAlloc`], the counting global allocator behind every "this path allocates nothing"
//! test. A test binary installs it itself (a `#[global_allocator]` must be declared in the
//! binary):
//!
//! ```
//! #[global_allocator]
//! static A: corridor_testkit::CountingAlloc = corridor_testkit::CountingAlloc::new();
//!
//! fn main() {
//!     assert!(corridor_testkit::is_counting());
//!     let mut buf = Vec::<u64>::with_capacity(64); // prepared up front
//!     let ((), n) = corridor_testkit::count(|| buf.extend_from_slice(&[1, 2, 3]));
//!     assert_eq!(n.events(), 0, "the measured code allocated");
//! }
//! ```
//!
//! The counters are read through [`count`], [`AllocScope`], [`thread`] or [`global`].
//! It counts allocation *events* — `alloc`, `alloc_zeroed` and `realloc` — and bytes, per
//! thread and for the whole process; frees are counted but never make a path "allocating".
#![warn(missing_docs)]

pub mod deps;
pub mod flags;
pub mod plan;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Allocation counters: a running total since the process (or thread) started, or the
/// difference of two such totals.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AllocCounts {
    /// `alloc` and `alloc_zeroed` calls.
    pub allocs: u64,
    /// `realloc` calls (each may move the block: an allocation as far as a hot path goes).
    pub reallocs: u64,
    /// `dealloc` calls.
    pub deallocs: u64,
    /// Bytes requested by `alloc`, `alloc_zeroed` and `realloc` (the new size).
    pub bytes: u64,
}

impl AllocCounts {
    /// Calls that obtained memory: `allocs + reallocs`. Zero means "allocated nothing".
    pub fn events(&self) -> u64 {
        self.allocs + self.reallocs
    }
}

impl core::ops::Sub for AllocCounts {
    type Output = AllocCounts;
    fn sub(self, before: AllocCounts) -> AllocCounts {
        AllocCounts {
            allocs: self.allocs.wrapping_sub(before.allocs),
            reallocs: self.reallocs.wrapping_sub(before.reallocs),
            deallocs: self.deallocs.wrapping_sub(before.deallocs),
            bytes: self.bytes.wrapping_sub(before.bytes),
        }
    }
}

struct ThreadCounters {
    allocs: Cell<u64>,
    reallocs: Cell<u64>,
    deallocs: Cell<u64>,
    bytes: Cell<u64>,
}

// `const` initialisers and no destructor: reading these never allocates and works at any point
// of a thread's life, which a global allocator requires.
thread_local! {
    static THREAD: ThreadCounters = const {
        ThreadCounters { allocs: Cell::new(0), reallocs: Cell::new(0), deallocs: Cell::new(0), bytes: Cell::new(0) }
    };
}

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static REALLOCS: AtomicU64 = AtomicU64::new(0);
static DEALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

fn bump(cell: impl Fn(&ThreadCounters) -> &Cell<u64>, global: &AtomicU64, by: u64) {
    global.fetch_add(by, Ordering::Relaxed);
    // `try_with`: never panic inside the allocator, even while thread-locals are torn down.
    let _ = THREAD.try_with(|t| {
        let c = cell(t);
        c.set(c.get().wrapping_add(by));
    });
}

fn note_alloc(size: usize) {
    bump(|t| &t.allocs, &ALLOCS, 1);
    bump(|t| &t.bytes, &BYTES, size as u64);
}

/// A global allocator that forwards every call unchanged to [`System`] and counts it, per
/// thread and process-wide. Zero-sized; the counters are statics, so there can be only one.
#[derive(Debug, Default)]
pub struct CountingAlloc;

impl CountingAlloc {
    /// The allocator, for `#[global_allocator] static A: CountingAlloc = CountingAlloc::new();`.
    pub const fn new() -> Self {
        CountingAlloc
    }
}

// SAFETY: every method forwards to the system allocator with the caller's arguments and
// returns its result unchanged; the counting beside it neither allocates nor touches the
// memory, so the GlobalAlloc contract is the system allocator's.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump(|t| &t.reallocs, &REALLOCS, 1);
        bump(|t| &t.bytes, &BYTES, new_size as u64);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        bump(|t| &t.deallocs, &DEALLOCS, 1);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// This thread's totals since it started.
pub fn thread() -> AllocCounts {
    THREAD
        .try_with(|t| AllocCounts { allocs: t.allocs.get(), reallocs: t.reallocs.get(), deallocs: t.deallocs.get(), bytes: t.bytes.get() })
        .unwrap_or_default()
}

/// The process's totals (all threads) since it started.
pub fn global() -> AllocCounts {
    AllocCounts {
        allocs: ALLOCS.load(Ordering::Relaxed),
        reallocs: REALLOCS.load(Ordering::Relaxed),
        deallocs: DEALLOCS.load(Ordering::Relaxed),
        bytes: BYTES.load(Ordering::Relaxed),
    }
}

/// Run `f` and return its result with what this thread allocated meanwhile.
pub fn count<R>(f: impl FnOnce() -> R) -> (R, AllocCounts) {
    let s = AllocScope::start();
    let r = f();
    (r, s.thread())
}

/// A measuring window: [`start`](Self::start) it, run the code, read what was allocated since
/// on this thread ([`thread`](Self::thread)) or by any thread ([`global`](Self::global)). It can
/// be read any number of times; nothing happens on drop.
#[derive(Clone, Copy, Debug)]
pub struct AllocScope {
    thread: AllocCounts,
    global: AllocCounts,
}

impl AllocScope {
    /// Start counting from now.
    pub fn start() -> Self {
        Self { thread: thread(), global: global() }
    }
    /// What this thread allocated since [`start`](Self::start). Call it on the starting thread.
    pub fn thread(&self) -> AllocCounts {
        thread() - self.thread
    }
    /// What every thread allocated since [`start`](Self::start).
    pub fn global(&self) -> AllocCounts {
        global() - self.global
    }
}

/// Whether [`CountingAlloc`] is the installed global allocator (a heap allocation made now is
/// seen). A no-allocation test asserts this, so that a zero count means something.
pub fn is_counting() -> bool {
    let (b, n) = count(|| std::hint::black_box(Box::new(0u64)));
    drop(b);
    n.allocs > 0
}
