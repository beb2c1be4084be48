//! Where a training step's time goes inside drive's operations, for
//! `drive bench --train --layers`. Off unless a bench turns it on, and then
//! one `Instant` per image and part: the kernels are not slowed measurably.
//!
//! A batched operation runs its images on several threads, so its parts
//! (the kernel, the layout conversions, the activation's derivative) are
//! timed per thread and the operation's wall time is shared among them in
//! proportion: the shares add up to the wall clock the step really spent,
//! idle threads included.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use serde::Serialize;

static ON: AtomicBool = AtomicBool::new(false);
static LOG: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
static CALLS: AtomicU64 = AtomicU64::new(0);

/// What a slice of an operation's time did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Part {
    /// A convolution's forward kernel (bias and activation fused).
    Forward,
    /// A convolution's input gradient kernel.
    InputGrad,
    /// A convolution's weight and bias gradient, its reduction over the batch included.
    WeightGrad,
    /// The fused activation's derivative, before the gradient kernels.
    ActGrad,
    /// NCHW <-> the kernels' blocked layout, both ways, forward and backward.
    Layout,
    Norm,
    NormGrad,
    Pool,
    PoolGrad,
    Dropout,
    DropoutGrad,
    Lstm,
    LstmGrad,
}

pub const PARTS: usize = 13;

impl Part {
    /// Work done by drive's multiply-add kernels, as opposed to the
    /// passes over memory between them.
    pub fn is_kernel(self) -> bool {
        matches!(self, Part::Forward | Part::InputGrad | Part::WeightGrad | Part::Lstm | Part::LstmGrad)
    }

    fn index(self) -> usize {
        self as usize
    }

    fn all() -> [Part; PARTS] {
        use Part::*;
        [Forward, InputGrad, WeightGrad, ActGrad, Layout, Norm, NormGrad, Pool, PoolGrad, Dropout, DropoutGrad, Lstm, LstmGrad]
    }

    /// Whether the part runs in the backward pass.
    pub fn backward(self) -> bool {
        matches!(self, Part::InputGrad | Part::WeightGrad | Part::ActGrad | Part::NormGrad | Part::PoolGrad | Part::DropoutGrad | Part::LstmGrad)
    }
}

/// One timed part of one operation call.
#[derive(Clone, Debug)]
pub struct Entry {
    /// The layer, by its geometry (`conv 36->16 3x3/2 at 94x168`).
    pub layer: String,
    pub part: Part,
    pub secs: f64,
    /// Multiply-adds the part did (convolution kernels only; else 0).
    pub macs: u64,
    /// Bytes the part moves to or from memory by its passes over whole
    /// tensors (per-image scratch, which stays in cache, not counted;
    /// 0 where not counted: the convolution and LSTM kernels).
    pub bytes: u64,
    /// Whether it ran during the backward pass (a layout conversion can be either).
    pub backward: bool,
    /// The operation call it was part of (its parts share it).
    pub call: u64,
}

pub fn on() -> bool {
    ON.load(Ordering::Relaxed)
}

/// Clears the log and starts recording.
pub fn start() {
    LOG.lock().unwrap_or_else(|e| e.into_inner()).clear();
    ON.store(true, Ordering::SeqCst);
}

/// Stops recording and hands over what was recorded.
pub fn stop() -> Vec<Entry> {
    ON.store(false, Ordering::SeqCst);
    std::mem::take(&mut *LOG.lock().unwrap_or_else(|e| e.into_inner()))
}

/// An operation call being timed: its wall clock and its parts' thread time.
pub struct Op {
    t0: Instant,
    backward: bool,
    nanos: [AtomicU64; PARTS],
}

impl Op {
    /// `None` while the profiler is off, so call sites pay one atomic load.
    pub fn begin(backward: bool) -> Option<Op> {
        on().then(|| Op { t0: Instant::now(), backward, nanos: std::array::from_fn(|_| AtomicU64::new(0)) })
    }

    /// Runs `f`, adding its thread time to `part`.
    #[inline]
    pub fn time<R>(op: Option<&Op>, part: Part, f: impl FnOnce() -> R) -> R {
        let Some(op) = op else { return f() };
        let t = Instant::now();
        let r = f();
        op.nanos[part.index()].fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        r
    }

    /// Logs the call: its wall time shared among the parts by their thread
    /// time, or all of it to `whole` when no part was timed inside, with
    /// each part's `(multiply-adds, bytes)` from `work`.
    pub fn end(self, layer: String, whole: Part, work: impl Fn(Part) -> (u64, u64)) {
        let wall = self.t0.elapsed().as_secs_f64();
        let nanos: Vec<u64> = self.nanos.iter().map(|n| n.load(Ordering::Relaxed)).collect();
        let total: u64 = nanos.iter().sum();
        let call = CALLS.fetch_add(1, Ordering::Relaxed);
        let mut log = LOG.lock().unwrap_or_else(|e| e.into_inner());
        if total == 0 {
            let (macs, bytes) = work(whole);
            log.push(Entry { layer, part: whole, secs: wall, macs, bytes, backward: self.backward, call });
            return;
        }
        for part in Part::all() {
            let n = nanos[part.index()];
            if n > 0 {
                let secs = wall * n as f64 / total as f64;
                let (macs, bytes) = work(part);
                log.push(Entry { layer: layer.clone(), part, secs, macs, bytes, backward: self.backward, call });
            }
        }
    }
}

/// Tells apart layers of the same geometry within one step's log: the
/// k-th forward call of a label gets "#k" (from 2), and the backward calls,
/// which run in reverse, take their forward call's number.
pub fn number_repeats(step: &mut [Entry]) {
    use std::collections::HashMap;
    let calls = |backward: bool| {
        let mut seen: HashMap<String, Vec<u64>> = HashMap::new();
        for e in step.iter().filter(|e| e.backward == backward) {
            let v = seen.entry(e.layer.clone()).or_default();
            if v.last() != Some(&e.call) {
                v.push(e.call);
            }
        }
        seen
    };
    let (fwd, bwd) = (calls(false), calls(true));
    for e in step.iter_mut() {
        let (list, n_fwd) = if e.backward { (&bwd, fwd.get(&e.layer).map_or(0, Vec::len)) } else { (&fwd, 0) };
        let Some(v) = list.get(&e.layer) else { continue };
        let k = v.iter().position(|&c| c == e.call).unwrap_or(0);
        let index = if e.backward && n_fwd == v.len() { n_fwd - 1 - k } else { k };
        let total = if e.backward { n_fwd.max(v.len()) } else { v.len() };
        if total > 1 && index > 0 {
            e.layer = format!("{} #{}", e.layer, index + 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_operations_wall_time_is_shared_among_its_parts_by_their_thread_time() {
        start();
        let op = Op::begin(true).expect("on");
        Op::time(Some(&op), Part::WeightGrad, || std::thread::sleep(std::time::Duration::from_millis(30)));
        Op::time(Some(&op), Part::Layout, || std::thread::sleep(std::time::Duration::from_millis(10)));
        op.end("test conv".into(), Part::Forward, |p| if p == Part::WeightGrad { (7, 0) } else { (0, 64) });
        let whole = Op::begin(false).expect("on");
        whole.end("test pool".into(), Part::Pool, |_| (0, 128));
        // Other tests may run operations meanwhile: only this test's layers.
        let log: Vec<Entry> = stop().into_iter().filter(|e| e.layer.starts_with("test ")).collect();
                assert_eq!(log.len(), 3);
        let (wg, lay) = (&log[0], &log[1]);
        assert_eq!((wg.part, wg.macs, wg.bytes, wg.backward), (Part::WeightGrad, 7, 0, true));
        assert_eq!((lay.part, lay.bytes), (Part::Layout, 64));
        let ratio = wg.secs / lay.secs;
        assert!((2.0..4.5).contains(&ratio), "30 ms against 10 ms of thread time: {ratio}");
        assert!(wg.secs + lay.secs >= 0.039, "the shares add up to the wall time");
        assert_eq!((log[2].part, log[2].layer.as_str(), log[2].bytes), (Part::Pool, "test pool", 128));
    }

    #[test]
    fn repeated_layers_are_numbered_and_backward_calls_take_their_forward_number() {
        let e = |layer: &str, backward: bool, call: u64| Entry { layer: layer.into(), part: Part::Forward, secs: 0.0, macs: 0, bytes: 0, backward, call };
        let mut step = vec![e("a", false, 1), e("a", false, 1), e("b", false, 2), e("a", false, 3), e("a", true, 4), e("b", true, 5), e("a", true, 6)];
        number_repeats(&mut step);
        let names: Vec<&str> = step.iter().map(|e| e.layer.as_str()).collect();
        assert_eq!(names, ["a", "a", "b", "a #2", "a #2", "b", "a"]);
    }
}
