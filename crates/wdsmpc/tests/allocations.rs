//! The active-set QP solver keeps its storage from one QP to the next: once it has met a QP's
//! sizes, solving allocates only the outcome it hands back. (The closed loop runs hundreds of
//! these QPs per second; with a start on a helper thread, glibc's allocator made each start a
//! third slower when every run allocated afresh.) The interior point's iterations allocate
//! nothing: its objective, gradient, Hessian and Newton solves keep their storage.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use wdsmpc::linalg::Mat;
use wdsmpc::solver::active_set::ActiveSetQp;
use wdsmpc::solver::interior_point;
use wdsmpc::solver::qp::QpSolver;
use wdsmpc::solver::{KktForm, QpBackend, QpFormulation, QpSettings, SqpSettings, StartPoint};
use wdsmpc::stagewise::StagewiseSqp;
use wdsmpc::{Problem, Strategy};

/// The system allocator, counting the allocations of the thread that asked for it.
struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count_one() {
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is passed to `System` unchanged; the counting touches only
// `const`-initialised thread-locals, which do not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_one();
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The allocations `f` makes on this thread, and its result.
fn allocations<T>(f: impl FnOnce() -> T) -> (usize, T) {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (ALLOCATIONS.with(Cell::get), out)
}

/// Solves `qp` twice and returns the second solve's allocations (the first sizes the storage).
fn allocations_of_a_second_solve(
    solver: &mut ActiveSetQp,
    qp: &(Mat, Vec<f64>, Vec<f64>, Vec<f64>),
) -> (usize, Vec<f64>) {
    let (h, h_diag, q, b) = qp;
    let first = solver.solve(h, h_diag, q, b);
    assert!(first.status.is_solved(), "{:?}", first.status);
    let (n, again) = allocations(|| solver.solve(h, h_diag, q, b));
    assert!(again.status.is_solved());
    // The same solution (from another working set: up to rounding).
    let gap = first
        .x
        .iter()
        .zip(&again.x)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(gap < 1e-9, "the solutions differ by {gap:e}");
    (n, first.x)
}

/// The outcome's `x` and `y`, and the working set kept for the next QP.
const OUTCOME_ALLOCATIONS: usize = 3;

#[test]
fn a_qp_solved_again_allocates_only_its_outcome() {
    let problem = Problem::reference();
    for strategy in Strategy::ALL {
        let mpc = common::controller(&problem, strategy, |qp| {
            qp.backend = QpBackend::ActiveSet;
            qp.formulation = QpFormulation::Condensed;
        });
        let u_prev = problem.scenario.input_prev_m3h.clone();
        let data = mpc
            .data_at(&problem.scenario, 10, &[2.2, 3.0], &u_prev)
            .unwrap();
        let s = mpc.condensed().expect("condensed formulation");
        let inst = s.instance(data.clone());
        let mut solver = ActiveSetQp::new(
            s.n_z,
            s.n_w - s.n_z,
            s.groups.clone(),
            s.constraints.clone(),
            QpSettings::default(),
        )
        .unwrap();
        // From the hold start, which violates level bounds: the dual method.
        let mut w = common::hold_start(s, &inst, &data);
        let (n, step) = allocations_of_a_second_solve(&mut solver, &common::step_qp(s, &inst, &w));
        assert_eq!(solver.stats().by_dual_method, 2, "{strategy:?}");
        assert!(
            n <= OUTCOME_ALLOCATIONS,
            "{strategy:?}, dual method: {n} allocations"
        );
        // From the (feasible) point its step leads to: the primal method.
        wdsmpc::linalg::axpy(1.0, &step, &mut w);
        let (n, _) = allocations_of_a_second_solve(&mut solver, &common::step_qp(s, &inst, &w));
        assert_eq!(solver.stats().solved, 2, "{strategy:?}");
        assert!(
            n <= OUTCOME_ALLOCATIONS,
            "{strategy:?}, primal method: {n} allocations"
        );
    }
}

/// Two runs of the interior point from the same start on the stage-wise OCP of a generated
/// network, one stopped after 4 iterations and one after 16, allocate alike: the 12 iterations
/// between allocate nothing. Both Newton systems (the full one refines its solves).
#[test]
fn interior_point_iterations_allocate_nothing() {
    let problem = common::generated_problem(8, 1);
    for (strategy, form) in [
        (Strategy::None, KktForm::Full),
        (Strategy::Idib, KktForm::Reduced),
    ] {
        let mut controller = problem.controller.clone();
        controller.solver.qp.formulation = QpFormulation::Stagewise;
        controller.solver.kkt_system = form;
        let sample = problem.scenario.sample_time_h;
        let mpc = wdsmpc::mpc::Mpc::new(&problem.network, sample, &controller, strategy).unwrap();
        let data = common::first_data(&problem, &mpc);
        let s = mpc.stagewise().expect("stage-wise form");
        let inst = s.instance(data.clone());
        let v_hold: Vec<f64> = (0..s.horizon).flat_map(|_| data.v_prev.clone()).collect();
        let x0 = inst.point_of(s, &s.map.reduce(&v_hold, &data.v_prev));
        let mut ws = s.workspace(&controller.solver.qp);
        let mut run = |cap: usize| {
            let settings = SqpSettings {
                interior_point_max_iterations: cap,
                ..controller.solver.clone()
            };
            let mut problem = StagewiseSqp {
                s,
                inst: &inst,
                ws: &mut ws,
            };
            allocations(|| {
                interior_point::solve_resumable(&mut problem, &x0, StartPoint::Hold, &settings)
            })
        };
        // The first run makes the Newton system and its analysis.
        run(4);
        let (short, (short_result, _)) = run(4);
        let (long, (long_result, unfinished)) = run(16);
        let tag = format!("{strategy} {form:?}");
        assert_eq!(short_result.info.iterations, 4, "{tag}");
        assert_eq!(long_result.info.iterations, 16, "{tag}: converged early");
        assert!(unfinished.is_some(), "{tag}");
        assert_eq!(
            long, short,
            "{tag}: allocations after 16 iterations against 4"
        );
    }
}
