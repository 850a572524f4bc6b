//! The working-set solve of the stage-wise QPs (`qp.working_set`, `solver::working_set`)
//! against Clarabel, the reference: on random states of generated networks, the QPs an SQP
//! meets after its first are solved to the same step and objective, and the closed loop costs
//! the same.

mod common;

use proptest::prelude::*;
use wdsmpc::mpc::Mpc;
use wdsmpc::solver::{NlpMethod, QpFormulation, SqpProblem, SqpSettings, WorkingSetReuse};
use wdsmpc::stagewise::StagewiseSqp;
use wdsmpc::{Problem, Strategy};

fn controller(problem: &Problem, strategy: Strategy, reuse: bool) -> Mpc {
    common::controller(problem, strategy, |qp| {
        qp.formulation = QpFormulation::Stagewise;
        qp.working_set = if reuse {
            WorkingSetReuse::On
        } else {
            WorkingSetReuse::Off
        };
    })
}

/// Three SQP-like iterations from the hold start, each QP solved twice: by a workspace that
/// reuses working sets and by one that leaves every QP to Clarabel. The iterate moves by the
/// reference's full step. Returns whether the repeated QP (the first one again) was solved on
/// its own working set.
fn compare_qp_sequence(
    problem: &Problem,
    strategy: Strategy,
    hour: usize,
    fill: &[f64],
    prev: &[f64],
) -> bool {
    let mpc = controller(problem, strategy, true);
    let (levels, u_prev) = common::random_state(problem, fill, prev);
    let data = mpc
        .data_at(&problem.scenario, hour, &levels, &u_prev)
        .unwrap();
    let s = mpc.stagewise().expect("stage-wise form");
    let inst = s.instance(data.clone());
    let settings: SqpSettings = problem.controller.solver.clone();
    let mut reference_qp = settings.qp.clone();
    reference_qp.working_set = WorkingSetReuse::Off;
    let (mut guessing, mut reference) = (s.workspace(&settings.qp), s.workspace(&reference_qp));
    let v_hold: Vec<f64> = (0..s.horizon).flat_map(|_| data.v_prev.clone()).collect();
    let mut x = inst.point_of(s, &s.map.reduce(&v_hold, &data.v_prev));
    // The QP at the start twice (the second time on the first one's working set), then at
    // the points the steps lead to.
    let points = [false, true, true, true];
    let mut repeated_solved = false;
    for (i, &advance) in points.iter().enumerate() {
        let solved_before = guessing
            .working_set_stats(s)
            .expect("working sets on")
            .solved;
        let tag = format!("{strategy}, hour {hour}, QP {i}");
        let g = StagewiseSqp {
            s,
            inst: &inst,
            ws: &mut reference,
        }
        .gradient(&x);
        let ax = s.constraints.mul(&x);
        let want = StagewiseSqp {
            s,
            inst: &inst,
            ws: &mut reference,
        }
        .qp_step(&x, &ax, &g, &settings);
        let got = StagewiseSqp {
            s,
            inst: &inst,
            ws: &mut guessing,
        }
        .qp_step(&x, &ax, &g, &settings);
        assert!(want.status.is_solved() && got.status.is_solved(), "{tag}");
        // Both meet the QP's KKT conditions to 1e-9, the working set's with exact
        // complementarity. The Hessian is nearly singular along some flows (regularisation
        // 1e-8), so the steps may differ there while the QP's value may not: the working set's
        // is never above Clarabel's (beyond rounding), and Clarabel's is within its tolerance of
        // it.
        let mut at = StagewiseSqp {
            s,
            inst: &inst,
            ws: &mut reference,
        };
        let (mw, mg) = (
            at.qp_model(&x, &g, &want.x, &settings),
            at.qp_model(&x, &g, &got.x, &settings),
        );
        // Clarabel's gap tolerance is relative to the QP's value in `x`, of the order of the
        // objective itself, not to the model's value of the step.
        let scale = 1.0 + at.objective(&x).abs();
        assert!(
            mg <= mw + 1e-9 * scale,
            "{tag}: QP value {mg} above Clarabel's {mw}"
        );
        assert!(
            mw - mg <= 1e-7 * scale,
            "{tag}: QP value {mg} vs Clarabel's {mw}"
        );
        let trial = |d: &[f64]| -> Vec<f64> { x.iter().zip(d).map(|(x, d)| x + d).collect() };
        let problem_at = at;
        let kkt = problem_at.kkt_residuals(&trial(&got.x), &got.y);
        assert!(
            kkt.primal <= 1e-9,
            "{tag}: the working-set step is infeasible ({:e})",
            kkt.primal
        );
        if i == 1 {
            repeated_solved = guessing.working_set_stats(s).expect("on").solved > solved_before;
        }
        if advance && i + 1 < points.len() {
            x = trial(&want.x);
        }
    }
    assert!(reference.working_set_stats(s).is_none());
    repeated_solved
}

proptest! {
    #![proptest_config(common::proptest_config(24))]

    #[test]
    fn the_working_set_gives_clarabels_step(
        strategy in prop::sample::select(Strategy::ALL.to_vec()),
        seed in 1u64..4,
        hour in 0usize..48,
        fill in prop::collection::vec(0.05f64..0.95, 4),
        prev in prop::collection::vec(0.0f64..1.0, 16),
    ) {
        let problem = common::generated_problem(4, seed);
        let nu = problem.network.actuators.len();
        prop_assume!(prev.len() >= nu);
        compare_qp_sequence(&problem, strategy, hour, &fill, &prev[..nu]);
    }
}

/// The same QP again, on the working set of Clarabel's solution, is solved there in most
/// cases. Not in all: where active rows depend on one another (parallel input rows under the
/// blocking) the split of their multipliers is not unique, the equality-constrained QP's may
/// have negative entries where Clarabel's has none, and the rule then leaves the optimum; those
/// QPs go to Clarabel. Measured on this grid: 44 of 48.
#[test]
fn the_repeated_qp_is_mostly_solved_on_its_working_set() {
    let (mut solved, mut total) = (0, 0);
    for seed in 1..4u64 {
        let problem = common::generated_problem(4, seed);
        let nu = problem.network.actuators.len();
        let nt = problem.network.tanks.len();
        for strategy in Strategy::ALL {
            for (k, hour) in [3usize, 14, 27, 40].into_iter().enumerate() {
                let f = |i: usize, salt: usize| {
                    (0.5 + 0.45 * ((i * 7 + k * 3 + salt) as f64).sin()).clamp(0.05, 0.95)
                };
                let fill: Vec<f64> = (0..nt).map(|i| f(i, 1)).collect();
                let prev: Vec<f64> = (0..nu).map(|i| f(i, 5)).collect();
                total += 1;
                solved += usize::from(compare_qp_sequence(&problem, strategy, hour, &fill, &prev));
            }
        }
    }
    assert!(
        4 * solved >= 3 * total,
        "repeated QPs solved on the working set: {solved}/{total}"
    );
}

/// The closed loop with working sets costs what it costs with Clarabel alone (at a tight KKT
/// tolerance, so that the stopping test does not choose between nearby points), and most of
/// its QPs are solved on a working set.
#[test]
fn the_closed_loop_is_the_same_with_and_without_working_sets() {
    let mut problem = common::generated_problem(8, 1);
    problem.controller.solver.kkt_tolerance = 1e-8;
    // The working set serves the SQP's QPs.
    problem.controller.solver.method = NlpMethod::Sqp;
    for strategy in [Strategy::None, Strategy::Idib] {
        let costs: Vec<f64> = [true, false]
            .into_iter()
            .map(|reuse| {
                common::closed_loop_cost(&problem, controller(&problem, strategy, reuse), 6)
            })
            .collect();
        let rel = (costs[0] - costs[1]).abs() / costs[1].abs();
        assert!(rel < 1e-6, "{strategy}: {costs:?} (rel {rel:e})");
    }
    let mut mpc = controller(&problem, Strategy::Idib, true);
    let step = common::first_step(&problem, &mut mpc);
    assert_eq!(step.outcome.label(), "converged");
    let stats = mpc.working_set_stats().unwrap();
    assert!(
        stats.solved >= 1 && stats.solved * 2 >= stats.attempted,
        "working-set solves {stats:?}"
    );
}
