//! The interior-point method on the stage-wise OCP in closed loop, against the SQP: every step
//! converges on its own (no start handed to the SQP), and the plans are at least as good.

mod common;

use wdsmpc::mpc::Mpc;
use wdsmpc::sim;
use wdsmpc::solver::{NlpMethod, QpFormulation};
use wdsmpc::{Problem, Strategy};

/// Total cost, mean plan objective and SQP fallbacks of a closed loop of `steps` steps.
fn closed_loop(
    problem: &Problem,
    strategy: Strategy,
    method: NlpMethod,
    steps: usize,
) -> (f64, f64, usize) {
    let mut problem = problem.clone();
    problem.scenario.simulation_steps = steps;
    let mut controller = problem.controller.clone();
    controller.solver.qp.formulation = QpFormulation::Stagewise;
    controller.solver.method = method;
    let sample = problem.scenario.sample_time_h;
    let mpc = Mpc::new(&problem.network, sample, &controller, strategy).unwrap();
    let run = sim::run_closed_loop_with(&problem, mpc, |_| {}).unwrap();
    for r in &run.records {
        assert_eq!(
            r.outcome.label(),
            "converged",
            "{strategy} {method:?} step {}",
            r.step
        );
    }
    let cost = run.records.iter().map(|r| r.stage_cost).sum();
    let objective = run.records.iter().map(|r| r.plan_objective).sum::<f64>() / steps as f64;
    let fallbacks = run.records.iter().map(|r| r.sqp_fallbacks).sum();
    (cost, objective, fallbacks)
}

#[test]
fn the_interior_point_closed_loop_converges_and_is_not_worse_than_the_sqps() {
    for (tanks, seed) in [(4, 2), (8, 1)] {
        let problem = common::generated_problem(tanks, seed);
        for strategy in [Strategy::None, Strategy::Idib] {
            let ipm = closed_loop(&problem, strategy, NlpMethod::InteriorPoint, 6);
            let sqp = closed_loop(&problem, strategy, NlpMethod::Sqp, 6);
            let tag = format!("tanks {tanks} {strategy}: interior point {ipm:?}, SQP {sqp:?}");
            assert_eq!(ipm.2, 0, "{tag}: starts handed to the SQP");
            // Measured (cost, mean plan objective): 4 tanks none 33.9659 / 91.7310 against
            // 33.9645 / 91.7303, idib 33.79 / 95.26 against 39.31 / 98.33; 8 tanks none
            // 78.64 / 177.75 against 85.31 / 182.28, idib 79.25 / 186.95 against 85.27 / 191.51.
            // Where both find the same minimum they differ by the stop test's tolerance.
            assert!(ipm.0 <= sqp.0 * (1.0 + 1e-3), "{tag}: closed-loop cost");
            assert!(ipm.1 <= sqp.1 * (1.0 + 1e-4), "{tag}: mean plan objective");
        }
    }
}

/// A start the interior-point method does not converge from goes to the SQP, and the step
/// reports both attempts.
#[test]
fn a_start_the_interior_point_method_does_not_finish_goes_to_the_sqp() {
    let problem = common::generated_problem(4, 2);
    let mut controller = problem.controller.clone();
    controller.solver.qp.formulation = QpFormulation::Stagewise;
    controller.solver.interior_point_max_iterations = 2;
    let sample = problem.scenario.sample_time_h;
    let mut mpc = Mpc::new(&problem.network, sample, &controller, Strategy::Idib).unwrap();
    let step = common::first_step(&problem, &mut mpc);
    assert_eq!(step.outcome.label(), "converged");
    let info = &step.result.info;
    // Without a previous plan the warm start is the hold start: one start, solved twice.
    assert_eq!(info.sqp_fallbacks, 1, "{info:?}");
    let methods: Vec<_> = info
        .starts
        .iter()
        .map(|s| (s.method, s.status.name()))
        .collect();
    assert_eq!(
        methods,
        [("interior-point", "max_iterations"), ("sqp", "converged")]
    );
    assert!(
        info.iterations > 2,
        "both attempts' iterations: {}",
        info.iterations
    );
}
