//! The stage-wise OCP (`wdsmpc::stagewise`: flows, levels and slacks as variables, sparse rows)
//! is the condensed OCP (`wdsmpc::ocp`: blocked null-space coordinates) written differently:
//! at the point of any reduced input `z` both give the same inputs, levels, objective and
//! gradient (pulled back through `b = N z` and the level map), and the SQP on either form reaches
//! the same plan where the plan is unique (the convex variant of the reference problem, random
//! states, every strategy) and the same closed-loop cost on a generated network.

mod common;

use proptest::prelude::*;
use wdsmpc::mpc::Mpc;
use wdsmpc::ocp::OcpData;
use wdsmpc::solver::{NlpMethod, QpFormulation};
use wdsmpc::{Problem, Strategy};

fn controller(problem: &Problem, strategy: Strategy, formulation: QpFormulation) -> Mpc {
    common::controller(problem, strategy, |qp| qp.formulation = formulation)
}

fn data_at(problem: &Problem, mpc: &Mpc, hour: usize, fill: &[f64], prev: &[f64]) -> OcpData {
    let (levels, u_prev) = common::random_state(problem, fill, prev);
    mpc.data_at(&problem.scenario, hour, &levels, &u_prev)
        .unwrap()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

/// Both forms at the point of `z`: inputs, levels, objective and the chain rule of the gradient.
fn check_same_point(problem: &Problem, strategy: Strategy, data: &OcpData, z_seed: f64) {
    let condensed = controller(problem, strategy, QpFormulation::Lifted);
    let stagewise = controller(problem, strategy, QpFormulation::Stagewise);
    let c = condensed.condensed().unwrap();
    let s = stagewise.stagewise().unwrap();
    let (ci, si) = (c.instance(data.clone()), s.instance(data.clone()));
    let z: Vec<f64> = (0..c.n_z)
        .map(|i| 20.0 * ((i as f64 + 1.0) * z_seed).sin())
        .collect();
    let w = ci.with_optimal_slacks(c, &z);
    let x = si.point_of(s, &z);
    let tag = format!("{strategy}, seed {z_seed}");

    // The point satisfies the stage-wise equality rows (balance and dynamics).
    let ax = s.constraints.mul(&x);
    for (r, (ax, b)) in ax.iter().zip(&si.b).take(s.n_equalities).enumerate() {
        assert!(
            (ax - b).abs() <= 1e-9 * (1.0 + b.abs()),
            "{tag}: equality row {r}: {ax} vs {b}"
        );
    }
    assert!(
        max_abs_diff(&ci.inputs(c, &w), &si.inputs(s, &x)) < 1e-9,
        "{tag}: inputs"
    );
    let levels = ci.levels(c, &w);
    assert!(
        max_abs_diff(&levels, &si.simulated_levels(s, &x)) < 1e-9,
        "{tag}: levels"
    );
    let (fc, fs) = (ci.objective(c, &w), si.objective_parts(s, &x).total());
    assert!(
        (fc - fs).abs() <= 1e-10 * (1.0 + fc.abs()),
        "{tag}: objective {fc} vs {fs}"
    );
    assert_eq!(si.reduced_inputs(s, &x).len(), z.len());
    assert!(
        max_abs_diff(&si.reduced_inputs(s, &x), &z) < 1e-9,
        "{tag}: z back"
    );

    // Chain rule: ∂f/∂z = (I ⊗ Nᵀ) ∂f/∂b + Ghᵀ ∂f/∂y; the slack entries are the same.
    let (gc, gs) = (ci.gradient(c, &w), si.gradient(s, &x));
    let (nu, nv, nt) = (c.n_inputs, c.n_free, c.n_tanks);
    let mut pulled = vec![0.0; c.n_z];
    for i in 0..c.map.n_blocks() {
        let zi = c.balance.n.tmul_vec(&gs[i * nu..(i + 1) * nu]);
        pulled[i * nv..(i + 1) * nv].copy_from_slice(&zi);
    }
    let gy: Vec<f64> = (0..c.horizon * nt)
        .map(|r| gs[s.y_col(r / nt, r % nt)])
        .collect();
    let through_levels = c.gh.tmul_vec(&gy);
    for (p, l) in pulled.iter_mut().zip(&through_levels) {
        *p += l;
    }
    let scale = 1.0 + gc.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        max_abs_diff(&pulled, &gc[..c.n_z]) < 1e-9 * scale,
        "{tag}: gradient in z"
    );
    for j in 0..c.horizon {
        for t in 0..nt {
            for side in 0..2 {
                let (a, b) = (gc[c.slack_index(side, j, t)], gs[s.slack_col(side, j, t)]);
                assert!(
                    (a - b).abs() < 1e-12 * (1.0 + a.abs()),
                    "{tag}: slack gradient"
                );
            }
        }
    }
}

#[test]
fn both_forms_agree_at_the_point_of_any_reduced_input() {
    let problem = Problem::reference();
    let small = common::generated_problem(4, 3);
    for strategy in Strategy::ALL {
        for (k, seed) in [(0usize, 0.37), (11, 1.3)] {
            let mpc = controller(&problem, strategy, QpFormulation::Lifted);
            let data = data_at(&problem, &mpc, k, &[0.3, 0.8], &[0.1, 0.5, 0.9, 0.2]);
            check_same_point(&problem, strategy, &data, seed);
        }
        let mpc = controller(&small, strategy, QpFormulation::Lifted);
        let fill = vec![0.5; small.network.tanks.len()];
        let prev = vec![0.3; small.network.actuators.len()];
        let data = data_at(&small, &mpc, 5, &fill, &prev);
        check_same_point(&small, strategy, &data, 0.71);
    }
}

proptest! {
    #![proptest_config(common::proptest_config(16))]

    /// On the convex variant the OCP has one minimiser: both forms must find it, the condensed
    /// one by the SQP and the stage-wise one by the interior-point method (`auto`: with the
    /// reduced Newton system for the blocked strategies, the full one without blocking). The KKT
    /// tolerance is tight (1e-9): the SQP with its exact Hessian overshoots any tolerance, and
    /// at the default 1e-6 the interior-point method stops up to ~1.5e-7 above the minimum in
    /// objective (measured), as its stop test allows.
    #[test]
    fn both_forms_reach_the_same_plan_on_the_convex_variant(
        strategy in prop::sample::select(Strategy::ALL.to_vec()),
        hour in 0usize..48,
        fill in prop::collection::vec(0.0f64..1.0, 2),
        prev in prop::collection::vec(0.0f64..1.0, 4),
    ) {
        let mut problem = common::convex_problem();
        problem.controller.solver.kkt_tolerance = 1e-9;
        let plans: Vec<_> = [QpFormulation::Lifted, QpFormulation::Stagewise]
            .into_iter()
            .map(|formulation| {
                let mut mpc = controller(&problem, strategy, formulation);
                let data = data_at(&problem, &mpc, hour, &fill, &prev);
                let step = mpc.step(data);
                prop_assert_eq!(step.outcome.label(), "converged", "{:?}", formulation);
                Ok(step.plan)
            })
            .collect::<Result<_, _>>()?;
        let (a, b) = (&plans[0], &plans[1]);
        let rel = (a.objective - b.objective).abs() / (1.0 + a.objective.abs());
        prop_assert!(rel < 1e-8, "objectives {} vs {} (rel {:e})", a.objective, b.objective, rel);
        for (ua, ub) in a.inputs.iter().zip(&b.inputs) {
            // m³/h, ranges up to 320: 1e-6 relative to the largest bound.
            prop_assert!(max_abs_diff(ua, ub) < 3.2e-4, "inputs {:?} vs {:?}", ua, ub);
        }
    }
}

/// At the default KKT tolerance (1e-6) the two forms, whose QP Hessians are convexified
/// differently, stop at points up to ~5e-6 apart in closed-loop cost (idib, measured); at 1e-8
/// they agree to ~2e-8 (none 1e-9), so the difference is the stopping test, not the form.
#[test]
fn both_forms_give_the_same_closed_loop_on_a_generated_network() {
    let mut problem = common::generated_problem(4, 3);
    problem.controller.solver.kkt_tolerance = 1e-8;
    problem.controller.solver.qp.tolerance = 1e-11;
    // The SQP on both forms (the interior-point method solves the stage-wise form alone).
    problem.controller.solver.method = NlpMethod::Sqp;
    for strategy in [Strategy::None, Strategy::Idib] {
        let costs: Vec<f64> = [QpFormulation::Lifted, QpFormulation::Stagewise]
            .into_iter()
            .map(|f| common::closed_loop_cost(&problem, controller(&problem, strategy, f), 8))
            .collect();
        let rel = (costs[0] - costs[1]).abs() / costs[0].abs();
        assert!(rel < 1e-6, "{strategy}: {costs:?} (rel {rel:e})");
    }
}

/// Where the convexified Hessian drops negative pump curvature the SQP converges linearly, each
/// step a fixed fraction of the last; the extrapolating line search cuts that short. Measured on
/// a generated 8-tank network over 4 closed-loop steps: without it one step ends at the
/// iteration limit.
#[test]
fn extrapolation_cuts_the_sqp_iterations_on_a_generated_network() {
    let mut problem = common::generated_problem(8, 1);
    problem.scenario.simulation_steps = 4;
    let run = |extrapolation: bool| {
        let mut controller = problem.controller.clone();
        controller.solver.extrapolation = extrapolation;
        controller.solver.qp.formulation = QpFormulation::Stagewise;
        controller.solver.method = NlpMethod::Sqp;
        let sample = problem.scenario.sample_time_h;
        let mpc = Mpc::new(&problem.network, sample, &controller, Strategy::None).unwrap();
        let run = wdsmpc::sim::run_closed_loop_with(&problem, mpc, |_| {}).unwrap();
        let converged = run.records.iter().all(|r| r.outcome.label() == "converged");
        let iterations: usize = run.records.iter().map(|r| r.sqp_iterations).sum();
        (iterations, converged)
    };
    let (with, without) = (run(true), run(false));
    assert!(with.1, "every step converges with extrapolation");
    assert!(
        (with.0 as f64) < 0.8 * without.0 as f64,
        "SQP iterations with {with:?} vs without {without:?}"
    );
}

/// The starts on the helper thread (at every step: `parallel_min_step_ms = 0`) give exactly the
/// plan of one after the other, in every form (the condensed one with the active set).
#[test]
fn parallel_starts_give_the_same_closed_loop() {
    let mut problem = common::generated_problem(8, 1);
    problem.scenario.simulation_steps = 3;
    let forms = [
        QpFormulation::Stagewise,
        QpFormulation::Lifted,
        QpFormulation::Condensed,
    ];
    for formulation in forms {
        let records = |parallel: bool| {
            let mut controller = problem.controller.clone();
            controller.solver.parallel_starts = parallel;
            controller.solver.parallel_min_step_ms = 0.0;
            controller.solver.qp.formulation = formulation;
            let sample = problem.scenario.sample_time_h;
            let mpc = Mpc::new(&problem.network, sample, &controller, Strategy::Idib).unwrap();
            let run = wdsmpc::sim::run_closed_loop_with(&problem, mpc, |_| {}).unwrap();
            run.records
                .iter()
                .map(|r| (r.inputs.clone(), r.stage_cost, r.sqp_iterations))
                .collect::<Vec<_>>()
        };
        assert_eq!(records(true), records(false), "{formulation:?}");
    }
}
