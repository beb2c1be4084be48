//! The plan's own worker threads. A batch-1 forward pass is 20-50 layers
//! of well under a millisecond each, so handing out a layer must cost
//! about a microsecond, not the tens a general pool's wake-up costs:
//! workers spin on an epoch counter between layers and park only after
//! `SPIN` idle time, so a car's 10 Hz loop does not keep a core busy.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Idle time a worker spins before it parks.
const SPIN: Duration = Duration::from_micros(200);

type Job<'a> = &'a (dyn Fn(usize) + Sync);

struct Shared {
    epoch: AtomicU64,
    /// Points at the caller's `Job` while a run is in flight.
    job: AtomicPtr<Job<'static>>,
    pending: AtomicUsize,
    stop: AtomicBool,
}

pub struct Workers {
    shared: Arc<Shared>,
    handles: Vec<JoinHandle<()>>,
}

impl Workers {
    /// `threads` participants in every run: the caller and `threads - 1` workers.
    pub fn new(threads: usize) -> Self {
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            job: AtomicPtr::new(std::ptr::null_mut()),
            pending: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
        });
        let handles = (1..threads.max(1))
            .map(|i| {
                let s = shared.clone();
                std::thread::Builder::new().name(format!("drive-plan-{i}")).spawn(move || work(&s, i)).expect("starting a plan worker")
            })
            .collect();
        Self { shared, handles }
    }

    pub fn threads(&self) -> usize {
        self.handles.len() + 1
    }

    /// Runs `f(t)` for every participant `t` in `0..threads()` (the caller
    /// is 0) and returns when all are done.
    pub fn run(&self, f: &(dyn Fn(usize) + Sync)) {
        if self.handles.is_empty() {
            return f(0);
        }
        let job: Job = f;
        // SAFETY (lifetime): workers only dereference the pointer between
        // the epoch bump below and their `pending` decrement, and this
        // function does not return before `pending` is back to zero.
        let ptr = &job as *const Job as *mut Job<'static>;
        self.shared.job.store(ptr, Ordering::Release);
        self.shared.pending.store(self.handles.len(), Ordering::Release);
        self.shared.epoch.fetch_add(1, Ordering::AcqRel);
        for h in &self.handles {
            h.thread().unpark();
        }
        f(0);
        while self.shared.pending.load(Ordering::Acquire) != 0 {
            std::hint::spin_loop();
        }
    }
}

fn work(s: &Shared, me: usize) {
    let mut seen = 0u64;
    loop {
        let idle = Instant::now();
        let mut spins = 0u32;
        while s.epoch.load(Ordering::Acquire) == seen {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(64) && idle.elapsed() > SPIN {
                std::thread::park_timeout(Duration::from_millis(50));
            } else {
                std::hint::spin_loop();
            }
        }
        if s.stop.load(Ordering::Acquire) {
            return;
        }
        seen = s.epoch.load(Ordering::Acquire);
        // SAFETY: see `Workers::run`; the job outlives this call.
        let job: &Job = unsafe { &*s.job.load(Ordering::Acquire) };
        job(me);
        s.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.epoch.fetch_add(1, Ordering::AcqRel);
        for h in self.handles.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

/// The share of `n` items participant `t` of `threads` takes.
pub fn share(n: usize, t: usize, threads: usize) -> std::ops::Range<usize> {
    (n * t / threads)..(n * (t + 1) / threads)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_participant_runs_every_time_and_shares_cover_the_items() {
        let w = Workers::new(3);
        let hits = AtomicUsize::new(0);
        for round in 0..1000 {
            w.run(&|t| {
                hits.fetch_add(1 << (8 * t), Ordering::Relaxed);
            });
            assert_eq!(hits.load(Ordering::Relaxed), (round + 1) * (1 + (1 << 8) + (1 << 16)));
            if round == 500 {
                std::thread::sleep(Duration::from_millis(5)); // workers park, then wake
            }
        }
        let covered: Vec<usize> = (0..3).flat_map(|t| share(10, t, 3)).collect();
        assert_eq!(covered, (0..10).collect::<Vec<_>>());
    }
}
