//! A helper thread that runs one job beside the caller, for the starts of an MPC step.
//!
//! The starts of a step are independent, so on two cores the step can take as long as its
//! slowest start. On the reference network a start takes 0.1 to 1 ms, and on this project's
//! virtual machines a thread costs 100 to 300 µs to spawn and a sleeping thread 75 to 170 µs to
//! wake (a futex round trip): more than the starts save. So the helper is started once, per
//! controller, and does not sleep at once: after a job it busy-waits for the next one for
//! [`POLL_FOR`] (calling `yield_now` between looks, so another runnable thread on its core
//! goes first), before it parks; the caller waits for the result the same way. A job posted
//! while the helper polls starts within microseconds. The price is up to a millisecond of one
//! core after every step, on each side.
//!
//! Two busy threads can also end up on one core: the scheduler may wake the caller on the
//! helper's core, and neither then leaves it (each stays cache-hot, and polling keeps both
//! runnable), so the helper's job only begins when the caller's has ended. Traced on the
//! reference network's idib loop this happened in 0 to 72 of 72 steps from one run to the
//! next. So on Linux the caller moves the helper off its own core when it posts a job
//! (`cpus::keep_apart`); elsewhere the scheduler decides alone.
//!
//! [`HelperThread::run_beside`] borrows like [`std::thread::scope`]: the job may hold
//! references to the caller's data, because `run_beside` does not return (nor unwind) before
//! the job has ended. A panic in the job is caught on the helper and resumed on the caller.

use std::any::Any;
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering::SeqCst};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

/// How long the helper polls for a job after the last one, and the caller for a result,
/// before either sleeps. Consecutive steps of a closed loop are this close; polling yields
/// the core to any other runnable thread.
pub const POLL_FOR: Duration = Duration::from_millis(1);

/// A job with its lifetime erased (see the safety argument in [`HelperThread::run_beside`]).
type Job = Box<dyn FnOnce() + Send + 'static>;

/// What the caller and the helper share.
struct Shared {
    job: Mutex<Option<Job>>,
    /// A job was posted and the helper has not picked it up yet.
    posted: AtomicBool,
    /// The last job posted has ended and been dropped.
    finished: AtomicBool,
    helper_asleep: AtomicBool,
    caller_asleep: AtomicBool,
    /// The caller of the current job, to unpark if it parked waiting for `finished`.
    caller: Mutex<Option<Thread>>,
    stop: AtomicBool,
    /// The helper's kernel thread id, once it has started (0 before).
    helper_tid: AtomicI32,
}

/// One helper thread, started by [`HelperThread::start`] and stopped (joined) on drop.
pub struct HelperThread {
    shared: Arc<Shared>,
    handle: Option<JoinHandle<()>>,
}

impl HelperThread {
    /// Starts the helper; `None` when the system refuses a thread (the caller then runs
    /// everything itself).
    pub fn start() -> Option<HelperThread> {
        let shared = Arc::new(Shared {
            job: Mutex::new(None),
            posted: AtomicBool::new(false),
            finished: AtomicBool::new(true),
            helper_asleep: AtomicBool::new(false),
            caller_asleep: AtomicBool::new(false),
            caller: Mutex::new(None),
            stop: AtomicBool::new(false),
            helper_tid: AtomicI32::new(0),
        });
        let for_helper = Arc::clone(&shared);
        let handle = thread::Builder::new()
            .name("wdsmpc-helper".into())
            .spawn(move || {
                for_helper.helper_tid.store(cpus::thread_id(), SeqCst);
                serve(&for_helper)
            })
            .ok()?;
        Some(HelperThread {
            shared,
            handle: Some(handle),
        })
    }

    /// Runs `job` on the helper and `here` on the calling thread, at the same time; returns
    /// both results once both have ended. A panic of either is resumed here, after both ended.
    pub fn run_beside<A: Send, B>(
        &mut self,
        job: impl FnOnce() -> A + Send,
        here: impl FnOnce() -> B,
    ) -> (A, B) {
        let slot: Mutex<Option<thread::Result<A>>> = Mutex::new(None);
        let slot_ref = &slot;
        let boxed: Box<dyn FnOnce() + Send + '_> = Box::new(move || {
            let result = panic::catch_unwind(AssertUnwindSafe(job));
            *lock(slot_ref) = Some(result);
        });
        // SAFETY: the job borrows from this frame (`slot` and whatever `job` captured) for
        // `'_`. It is only erased to `'static` to pass through `Shared`: the helper calls it
        // (consuming and dropping it) before it sets `finished`, and this function waits for
        // `finished` before it returns, also when `here` panics (`WaitOnDrop` below waits while
        // unwinding). `&mut self` keeps a second job from being posted in between. So the job
        // never outlives the borrows it holds.
        let erased: Job =
            unsafe { std::mem::transmute::<Box<dyn FnOnce() + Send + '_>, Job>(boxed) };
        let shared = &*self.shared;
        // Before the job is posted, so that it runs where the helper is moved to.
        cpus::keep_apart(shared.helper_tid.load(SeqCst));
        *lock(&shared.caller) = Some(thread::current());
        *lock(&shared.job) = Some(erased);
        shared.finished.store(false, SeqCst);
        shared.posted.store(true, SeqCst);
        // From here on the job may run: this frame waits for it, also when unwinding.
        let waiting = WaitOnDrop(shared);
        if shared.helper_asleep.load(SeqCst) {
            if let Some(handle) = &self.handle {
                handle.thread().unpark();
            }
        }
        let here_result = here();
        drop(waiting);
        let job_result = lock(&slot)
            .take()
            .expect("the helper set `finished` without a result");
        match job_result {
            Ok(a) => (a, here_result),
            Err(payload) => resume(payload),
        }
    }
}

impl Drop for HelperThread {
    fn drop(&mut self) {
        self.shared.stop.store(true, SeqCst);
        if let Some(handle) = self.handle.take() {
            handle.thread().unpark();
            // The helper catches its jobs' panics, so it ends normally.
            let _ = handle.join();
        }
    }
}

/// Waits for the posted job to end, when dropped.
struct WaitOnDrop<'a>(&'a Shared);

impl Drop for WaitOnDrop<'_> {
    fn drop(&mut self) {
        let shared = self.0;
        poll_then_park(&shared.finished, &shared.caller_asleep);
    }
}

/// The helper's loop: wait for a job, run it, say it finished, until stopped.
fn serve(shared: &Shared) {
    loop {
        poll_then_park_or_stop(shared);
        if shared.stop.load(SeqCst) && !shared.posted.load(SeqCst) {
            return;
        }
        shared.posted.store(false, SeqCst);
        let job = lock(&shared.job).take();
        if let Some(job) = job {
            job();
        }
        shared.finished.store(true, SeqCst);
        if shared.caller_asleep.load(SeqCst) {
            if let Some(caller) = lock(&shared.caller).as_ref() {
                caller.unpark();
            }
        }
    }
}

/// Waits until a job is posted or the helper is stopped: polls for [`POLL_FOR`], then parks.
fn poll_then_park_or_stop(shared: &Shared) {
    let since = Instant::now();
    while !shared.posted.load(SeqCst) && !shared.stop.load(SeqCst) {
        if since.elapsed() < POLL_FOR {
            thread::yield_now();
            continue;
        }
        // Set `asleep` before the last look: a poster sets `posted` before it looks at
        // `asleep`, so one of the two sees the other (sequentially consistent order).
        shared.helper_asleep.store(true, SeqCst);
        if !shared.posted.load(SeqCst) && !shared.stop.load(SeqCst) {
            thread::park();
        }
        shared.helper_asleep.store(false, SeqCst);
    }
}

/// Waits until `flag` is set: polls for [`POLL_FOR`], then parks with `asleep` set (the
/// setter unparks a thread whose `asleep` it sees).
fn poll_then_park(flag: &AtomicBool, asleep: &AtomicBool) {
    let since = Instant::now();
    while !flag.load(SeqCst) {
        if since.elapsed() < POLL_FOR {
            thread::yield_now();
            continue;
        }
        asleep.store(true, SeqCst);
        if !flag.load(SeqCst) {
            thread::park();
        }
        asleep.store(false, SeqCst);
    }
}

/// Where the helper runs, on Linux: off the caller's core.
#[cfg(target_os = "linux")]
mod cpus {
    use std::mem::{size_of, zeroed};

    /// A set of cores (`cpu_set_t`).
    #[derive(Clone, Copy)]
    pub struct Cores(libc::cpu_set_t);

    // SAFETY (for the `CPU_*` calls below): they read or write bits of the set they are given,
    // for a core below `CPU_SETSIZE`, which each caller checks (`CPU_COUNT` reads them all);
    // nothing else.
    impl Cores {
        pub fn contains(&self, core: usize) -> bool {
            core < libc::CPU_SETSIZE as usize && unsafe { libc::CPU_ISSET(core, &self.0) }
        }
        pub fn remove(&mut self, core: usize) {
            if core < libc::CPU_SETSIZE as usize {
                unsafe { libc::CPU_CLR(core, &mut self.0) }
            }
        }
        pub fn len(&self) -> usize {
            unsafe { libc::CPU_COUNT(&self.0) as usize }
        }
    }

    /// The calling thread's kernel id.
    pub fn thread_id() -> i32 {
        // SAFETY: gettid has no preconditions and cannot fail.
        unsafe { libc::gettid() }
    }

    /// The core the calling thread runs on, if the system says.
    pub fn current() -> Option<usize> {
        // SAFETY: sched_getcpu has no preconditions.
        usize::try_from(unsafe { libc::sched_getcpu() }).ok()
    }

    /// The cores thread `tid` may run on (0: the calling thread); `None` if the call fails.
    pub fn affinity(tid: i32) -> Option<Cores> {
        // SAFETY: `cpu_set_t` is a plain bit array, valid when zeroed; the call fills at most
        // the size passed.
        unsafe {
            let mut set: libc::cpu_set_t = zeroed();
            (libc::sched_getaffinity(tid, size_of::<libc::cpu_set_t>(), &mut set) == 0)
                .then_some(Cores(set))
        }
    }

    /// Lets thread `tid` run on any core the calling thread may run on except the one it runs
    /// on now; the kernel moves `tid` at once if it is there. Nothing happens when `tid` is 0
    /// (not started), when there is no other core, or when a call fails (the scheduler then
    /// places the threads alone, which is only slower).
    pub fn keep_apart(tid: i32) {
        let (Some(here), Some(mut allowed)) = (current(), affinity(0)) else {
            return;
        };
        if tid == 0 || !allowed.contains(here) {
            return;
        }
        allowed.remove(here);
        if allowed.len() > 0 {
            // SAFETY: the set is valid and of the size passed; the call only reads it.
            unsafe { libc::sched_setaffinity(tid, size_of::<libc::cpu_set_t>(), &allowed.0) };
        }
    }
}

/// Elsewhere the scheduler places the helper alone.
#[cfg(not(target_os = "linux"))]
mod cpus {
    pub fn thread_id() -> i32 {
        0
    }
    pub fn keep_apart(_tid: i32) {}
}

/// A lock that a panic elsewhere does not poison: every critical section here only moves a
/// value in or out.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn resume(payload: Box<dyn Any + Send>) -> ! {
    panic::resume_unwind(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_results_come_back_and_the_job_may_borrow() {
        let mut helper = HelperThread::start().expect("a thread");
        let data: Vec<u64> = (1..=1000).collect();
        let mut written = [0u64; 3];
        let (tail, written_ref) = (&mut written[1..], &data);
        for round in 0..200u64 {
            let (a, b) = helper.run_beside(
                || {
                    tail[0] = round;
                    written_ref.iter().sum::<u64>() + round
                },
                || data.iter().map(|v| v * 2).sum::<u64>(),
            );
            assert_eq!(a, 500_500 + round);
            assert_eq!(b, 1_001_000);
            assert_eq!(tail[0], round);
        }
    }

    #[test]
    fn a_helper_that_fell_asleep_wakes_for_the_next_job() {
        let mut helper = HelperThread::start().expect("a thread");
        for k in 0..3 {
            thread::sleep(POLL_FOR * 5);
            let (a, b) = helper.run_beside(move || k + 1, || k + 2);
            assert_eq!((a, b), (k + 1, k + 2));
            // The caller sleeps too when the job outlasts its polling.
            let (a, ()) = helper.run_beside(
                move || {
                    thread::sleep(POLL_FOR * 5);
                    k
                },
                || (),
            );
            assert_eq!(a, k);
        }
    }

    /// The helper may run anywhere the caller may except the core the caller posted from, and
    /// its jobs run there; with a single core allowed, nothing changes.
    #[cfg(target_os = "linux")]
    #[test]
    fn the_helper_is_moved_off_the_callers_core() {
        let allowed = cpus::affinity(0).expect("the caller's affinity");
        let mut helper = HelperThread::start().expect("a thread");
        // The helper records its id as it starts; the first job may come before that.
        helper.run_beside(|| (), || ());
        let tid = helper.shared.helper_tid.load(SeqCst);
        assert_ne!(tid, 0);
        for _ in 0..50 {
            let (job_core, ()) = helper.run_beside(cpus::current, || ());
            let job_core = job_core.expect("the job's core");
            let mask = cpus::affinity(tid).expect("the helper's affinity");
            assert!(mask.contains(job_core), "the job ran on core {job_core}");
            let left_out: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| allowed.contains(c) && !mask.contains(c))
                .collect();
            if allowed.len() < 2 {
                assert!(left_out.is_empty() && mask.len() == allowed.len());
            } else {
                assert_eq!(left_out.len(), 1, "exactly the caller's core is left out");
                assert_eq!(mask.len(), allowed.len() - 1);
            }
        }
    }

    #[test]
    fn a_panic_in_the_job_reaches_the_caller_and_the_helper_goes_on() {
        let mut helper = HelperThread::start().expect("a thread");
        let caught = panic::catch_unwind(AssertUnwindSafe(|| {
            helper.run_beside(|| -> u32 { panic!("the job failed") }, || 1)
        }));
        let message = caught.expect_err("the panic is resumed");
        assert_eq!(message.downcast_ref::<&str>(), Some(&"the job failed"));
        assert_eq!(helper.run_beside(|| 3, || 4), (3, 4));
    }

    #[test]
    fn a_panic_here_waits_for_the_job_first() {
        let mut helper = HelperThread::start().expect("a thread");
        let finished = AtomicBool::new(false);
        let caught = panic::catch_unwind(AssertUnwindSafe(|| {
            helper.run_beside(
                || {
                    thread::sleep(POLL_FOR * 3);
                    finished.store(true, SeqCst);
                },
                || panic!("here failed"),
            )
        }));
        assert!(caught.is_err());
        assert!(
            finished.load(SeqCst),
            "the job ended before the caller unwound"
        );
    }
}
