//! Allocation-free: a counting global allocator, per thread. After warm-up the control thread
//! allocates nothing over 10⁵ steps of a simulated run that packs, unpacks and repacks.

#[path = "cell_support/mod.rs"]
mod cell_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the thread-local cells
// use const initialisers, so touching them never allocates or recurses into the allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `System.alloc` with layout `l`.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        // SAFETY: `p` came from this allocator with layout `l`.
        unsafe { System.realloc(p, l, n) }
    }
}

fn note() {
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let n = COUNT.try_with(|n| {
                n.set(n.get() + 1);
                n.get()
            });
            // Where the first few come from (counting is off meanwhile: the capture allocates).
            if n.is_ok_and(|n| n <= 3) {
                c.set(false);
                eprintln!(
                    "allocation on the control thread:\n{}",
                    std::backtrace::Backtrace::force_capture()
                );
                c.set(true);
            }
        }
    });
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_control_thread_allocates_nothing_after_warm_up() {
    use sim_hw::cell::session::SimSession;
    let spec = cell_support::spec(3, 2, 2, 60);
    // With the log on (to nowhere) and a tap on the logger thread, as `--status` runs it: the
    // records cross to the logger without an allocation on this thread.
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let tap = {
        let seen = seen.clone();
        Box::new(move |_: &controller::record::LogRecord| {
            seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
    };
    let mut s = SimSession::start_tapped(spec, None, Some(tap)).unwrap();
    let warm_up = 3_000;
    let steps = 100_000;
    for _ in 0..warm_up {
        s.cycle();
    }
    COUNTING.with(|c| c.set(true));
    let mut unpack_ticks = 0u32;
    let mut repack_ticks = 0u32;
    for _ in 0..steps {
        s.cycle();
        let c = s.controller();
        if let Some(t) = c.task {
            match t.kind {
                controller::step::TaskKind::Unpack => unpack_ticks += 1,
                // Picked from a buffer slot (the buffer lies at y < −0.2 in the simulated cell).
                controller::step::TaskKind::Pack if t.from[1] < -0.2 => repack_ticks += 1,
                _ => {}
            }
        }
    }
    COUNTING.with(|c| c.set(false));
    let n = COUNT.with(|n| n.get());
    println!("{steps} steps: {n} allocations, {unpack_ticks} unpacking ticks, {repack_ticks} repacking ticks");
    assert!(unpack_ticks > 0, "the window unpacks");
    assert!(repack_ticks > 0, "the window repacks from the buffer");
    assert_eq!(n, 0, "allocations on the control thread");
    s.finish_log().unwrap();
    assert!(
        seen.load(std::sync::atomic::Ordering::Relaxed) > steps,
        "the tap saw the records"
    );
}
