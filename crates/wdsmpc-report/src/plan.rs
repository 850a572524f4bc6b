//! The open-loop plan a closed-loop run made at one step, for the plan figure.
//!
//! The closed loop keeps only what it applied, so the plan is recovered by replaying the
//! controller on the recorded states: a fresh controller of the same strategy is stepped from
//! step 0 with the measured levels and applied inputs of the record, which reproduces the warm
//! starts of the run. The replayed first input is compared with the applied one
//! ([`PlanAt::applied_mismatch_m3h`]), so a plan that is not the one the loop used is reported,
//! not shown as if it were.

use wdsmpc::mpc::{Mpc, MpcStep};
use wdsmpc::sim::ClosedLoopResult;
use wdsmpc::{Problem, Strategy};

use crate::ReportError;

/// The plan of one strategy at one step.
#[derive(Clone, Debug)]
pub struct PlanAt {
    pub strategy: Strategy,
    pub step: usize,
    pub hour: f64,
    /// Levels measured at the start of the step [m] (the plan's starting point).
    pub levels0: Vec<f64>,
    pub mpc_step: MpcStep,
    /// 0-based starts of the blocks within the horizon (every step for `none`).
    pub block_starts: Vec<usize>,
    /// `‖replayed first input − applied input‖∞` [m³/h]; 0 up to rounding when the replay is
    /// faithful.
    pub applied_mismatch_m3h: f64,
}

/// Replays `run`'s controller up to `step` and returns the plan it made there.
pub fn replay(
    problem: &Problem,
    run: &ClosedLoopResult,
    step: usize,
) -> Result<PlanAt, ReportError> {
    let sc = &problem.scenario;
    // The replays already run side by side on the cores; each keeps its starts on its own
    // thread (the plans are the same either way).
    let mut c = problem.controller.clone();
    c.solver.parallel_starts = false;
    let err = |source| ReportError::Replay { step, source };
    if run.records.is_empty() {
        return Err(ReportError::NoRuns);
    }
    let step = step.min(run.records.len() - 1);
    let mut mpc = Mpc::new(&problem.network, sc.sample_time_h, &c, run.strategy).map_err(err)?;
    let mut last = None;
    for k in 0..=step {
        let record = &run.records[k];
        let u_prev = if k == 0 {
            sc.input_prev_m3h.clone()
        } else {
            run.records[k - 1].inputs.clone()
        };
        let data = mpc.data_at(sc, k, &record.levels, &u_prev).map_err(err)?;
        last = Some(mpc.step(data));
    }
    let mpc_step = last.expect("the loop runs at least once");
    let applied = &run.records[step].inputs;
    let applied_mismatch_m3h = mpc_step
        .input
        .iter()
        .zip(applied)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    Ok(PlanAt {
        strategy: run.strategy,
        step,
        hour: sc.hour_of(step),
        levels0: run.records[step].levels.clone(),
        mpc_step,
        block_starts: mpc.map().starts(),
        applied_mismatch_m3h,
    })
}
