//! Parallel loops in which the calling thread takes part, and the way long work learns
//! that it should stop.
//!
//! Why not rayon's parallel iterators: called from outside the pool (Python's thread),
//! they park the caller and wake every worker; here the caller does a share of the work
//! (one wake-up fewer) and can look for Ctrl-C between items, which only the thread that
//! called from Python can do.

use crate::core::error::{Result, WfError};
use ndarray::{ArrayViewMut3, Axis};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

/// Stacks of frames are split over the threads once frames * n_phase (sparse) or
/// frames * P² (Fourier) reaches this: a solve or transform at N = 32 is ~10-40 µs.
pub const STACK_PARALLEL_MIN: usize = 1 << 13;

/// Asked between items of long work (frames, Gerchberg iterations, build batches): true
/// means "stop now", and the work returns `WfError::Interrupted`. Must be cheap: it is
/// called once per frame.
pub type Stop<'a> = &'a (dyn Fn() -> bool + Sync);

/// Never stops (Rust callers, benchmarks, tests).
pub const NEVER: Stop<'static> = &|| false;

/// `Err(Interrupted)` if `stop` says so.
pub fn check(stop: Stop) -> Result<()> {
    if stop() { Err(WfError::Interrupted) } else { Ok(()) }
}

/// Runs `work` on a thread of its own while this one asks `stop` every `DETACHED_POLL`:
/// for calls that cannot be stopped half-way (faer's ordering and factorization, the
/// assembly before them). On Ctrl-C this returns `Interrupted` at once and the abandoned
/// work finishes in the background, its memory freed when it does. A panic in `work` is
/// raised here (the binding turns it into a RuntimeError).
pub fn detached<T: Send + 'static>(stop: Stop, work: impl FnOnce() -> Result<T> + Send + 'static) -> Result<T> {
    if stop() {
        return Err(WfError::Interrupted);
    }
    let (send, receive) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new().name("wfrecon-build".into()).spawn(move || {
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
        let _ = send.send(result); // the caller may have gone (interrupted): nothing to tell
    });
    if spawned.is_err() {
        return Err(WfError::OutOfMemory { what: "a thread for the build".into(), bytes: 0 });
    }
    loop {
        match receive.recv_timeout(DETACHED_POLL) {
            Ok(Ok(result)) => return result,
            Ok(Err(panic)) => std::panic::resume_unwind(panic),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if stop() {
                    return Err(WfError::Interrupted);
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(WfError::Numerical("the build thread ended without a result".into()));
            }
        }
    }
}

/// How often `detached` asks `stop` while the work runs.
const DETACHED_POLL: std::time::Duration = std::time::Duration::from_millis(20);

/// Runs `first` on this thread and `second` on a rayon worker, and returns when both are
/// done. Unlike rayon::join called from outside the pool (Python's thread), this wakes one
/// worker, not two, and keeps the caller busy.
pub fn both(first: impl FnOnce() + Send, second: impl FnOnce() + Send) {
    rayon::in_place_scope(|scope| {
        scope.spawn(|_| second());
        first();
    });
}

/// Runs `work` on every item with `threads` workers, the calling thread one of them; each
/// worker pulls the next item in order. Stops at the first error (or when `stop` says so)
/// and returns the error of the lowest-numbered failing item: every item before it was
/// pulled earlier and has finished, so the answer does not depend on timing.
pub fn for_each<T: Send>(
    items: impl Iterator<Item = T> + Send,
    threads: usize,
    stop: Stop,
    work: impl Fn(T) -> Result<()> + Sync,
) -> Result<()> {
    if threads <= 1 {
        for item in items {
            check(stop)?;
            work(item)?;
        }
        return Ok(());
    }
    let queue = Mutex::new(items.enumerate());
    let failure: Mutex<Option<(usize, WfError)>> = Mutex::new(None);
    let failed = AtomicBool::new(false);
    let worker = || {
        while !failed.load(Ordering::Relaxed) {
            let Some((i, item)) = queue.lock().unwrap_or_else(|e| e.into_inner()).next() else { break };
            if let Err(e) = check(stop).and_then(|()| work(item)) {
                let mut first = failure.lock().unwrap_or_else(|e| e.into_inner());
                if first.as_ref().is_none_or(|(j, _)| i < *j) {
                    *first = Some((i, e));
                }
                failed.store(true, Ordering::Relaxed);
            }
        }
    };
    rayon::in_place_scope(|scope| {
        for _ in 1..threads {
            scope.spawn(|_| worker());
        }
        worker();
    });
    match failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}

/// A stack of output frames split into one run of consecutive frames per thread (when the
/// stack's `work` reaches `min`, see `threads_for`), each run given to `work_run` with the
/// index of its first frame, the calling thread taking one.
pub fn for_each_run(
    mut out: ArrayViewMut3<f64>,
    work: usize,
    min: usize,
    stop: Stop,
    work_run: impl Fn(usize, ArrayViewMut3<f64>) -> Result<()> + Sync,
) -> Result<()> {
    let frames = out.shape()[0];
    let threads = threads_for(work, min, frames);
    let per = frames.div_ceil(threads).max(1);
    for_each(out.axis_chunks_iter_mut(Axis(0), per).enumerate(), threads, stop, |(run, part)| work_run(run * per, part))
}

/// Threads for `work` units of work when `min` is the least worth a second thread.
pub fn threads_for(work: usize, min: usize, items: usize) -> usize {
    if work >= min { rayon::current_num_threads().min(items).max(1) } else { 1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[test]
    fn every_item_once_and_the_lowest_error() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(|| {
            let seen: Vec<AtomicUsize> = (0..100).map(|_| AtomicUsize::new(0)).collect();
            for_each(0..100usize, 2, NEVER, |i| {
                seen[i].fetch_add(1, Ordering::Relaxed);
                Ok(())
            })
            .unwrap();
            assert!(seen.iter().all(|s| s.load(Ordering::Relaxed) == 1));
            let err = for_each(0..100usize, 2, NEVER, |i| {
                if i % 7 == 3 { Err(WfError::invalid("item", "not 3 mod 7", i.to_string())) } else { Ok(()) }
            });
            assert_eq!(err, Err(WfError::invalid("item", "not 3 mod 7", "3")));
            let calls = AtomicUsize::new(0);
            let stop = || calls.fetch_add(1, Ordering::Relaxed) >= 5;
            assert_eq!(for_each(0..100usize, 2, &stop, |_| Ok(())), Err(WfError::Interrupted));
            assert_eq!(for_each(0..100usize, 1, &stop, |_| Ok(())), Err(WfError::Interrupted));
        });
    }
}
