//! The counters see what they claim to: per thread, process-wide, reallocations and bytes.
use corridor_testkit::{count, global, is_counting, thread, AllocScope, CountingAlloc};

#[global_allocator]
static A: CountingAlloc = CountingAlloc::new();

#[test]
fn counts_allocations_reallocations_and_bytes_on_this_thread() {
    assert!(is_counting());
    let (v, n) = count(|| {
        let mut v: Vec<u8> = Vec::with_capacity(100);
        v.resize(1000, 7); // grows: a realloc (or a fresh alloc, depending on the allocator path)
        v
    });
    assert!(n.allocs >= 1 && n.events() >= 2, "{n:?}");
    assert!(n.bytes >= 1100, "{n:?}");
    let (_, freed) = count(|| drop(v));
    assert_eq!((freed.events(), freed.deallocs), (0, 1));
    let (_, none) = count(|| std::hint::black_box(3u64 + 4));
    assert_eq!(none, Default::default());
}

#[test]
fn scope_sees_other_threads_only_globally() {
    let s = AllocScope::start();
    let t0 = thread();
    std::thread::spawn(|| drop(std::hint::black_box(vec![0u8; 4096]))).join().expect("thread");
    // Spawning allocates on this thread too; the 4 KiB buffer was the other thread's.
    let here = s.thread();
    let all = s.global();
    assert!(all.events() > here.events(), "{all:?} vs {here:?}");
    assert!(all.bytes >= here.bytes + 4096, "{all:?} vs {here:?}");
    assert!(thread().allocs >= t0.allocs && global().allocs >= all.allocs);
}
