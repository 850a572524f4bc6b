//! Closed loops of several strategies at once, one worker thread per core (`compare --jobs`).
//!
//! Each strategy's run is independent and deterministic (the controller, the plant and the QP
//! backend use no shared state, no clock in a decision and no randomness), so the trajectories are
//! the same whether the runs go one after the other or side by side; only the measured solve
//! times differ, as runs on the two cores share caches and memory bandwidth.
//!
//! A controller with two or more starts already uses two cores (every second start on its
//! helper thread, `wdsmpc::helper_thread`), so by default the runs go one after the other.
//! Runs side by side (`--jobs 2` and more) keep each controller's starts on its own thread:
//! with helpers as well, twice as many threads as cores would wait on one another, and the
//! measured step times would say more about the contention than about the strategies.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use wdsmpc::sim::{self, ClosedLoopResult};
use wdsmpc::{Problem, Strategy};

/// How many worker threads `compare` uses by default: one when the controller runs its starts
/// on two threads itself, else one per available core, at most one per strategy.
pub fn default_jobs(problem: &Problem, strategies: usize) -> usize {
    let solver = &problem.controller.solver;
    if solver.parallel_starts && solver.starts.len() > 1 {
        return 1;
    }
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(strategies)
        .max(1)
}

/// Runs the closed loop of every strategy on `jobs` threads (1: one after the other, on this
/// thread) and returns the runs in the order of `strategies`.
pub fn run_strategies(
    problem: &Problem,
    strategies: &[Strategy],
    jobs: usize,
) -> Result<Vec<ClosedLoopResult>> {
    let steps = problem.scenario.simulation_steps as u64;
    let bars = MultiProgress::with_draw_target(if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    });
    let style = ProgressStyle::with_template("{prefix:>5} [{bar:40}] {pos}/{len} steps {msg}")
        .expect("valid template")
        .progress_chars("=> ");
    let one = |s: Strategy, problem: &Problem| -> Result<ClosedLoopResult> {
        let bar = bars.add(ProgressBar::new(steps));
        bar.set_style(style.clone());
        bar.set_prefix(s.name());
        let run = sim::run_closed_loop(problem, s, |r| {
            bar.set_message(format!("{:.1} ms", 1e3 * r.solve_time_s));
            bar.inc(1);
        })
        .with_context(|| format!("closed loop with strategy {s}"))?;
        bar.finish_and_clear();
        Ok(run)
    };
    let jobs = jobs.clamp(1, strategies.len().max(1));
    if jobs == 1 {
        return strategies.iter().map(|&s| one(s, problem)).collect();
    }
    // Side by side, each controller keeps its starts on its own thread (module doc).
    let mut side_by_side = problem.clone();
    side_by_side.controller.solver.parallel_starts = false;
    let problem = &side_by_side;
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<Result<ClosedLoopResult>>>> =
        Mutex::new((0..strategies.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&s) = strategies.get(i) else { break };
                let result = one(s, problem);
                slots.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(result);
            });
        }
    });
    slots
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.expect("every strategy was run"))
        .collect()
}
