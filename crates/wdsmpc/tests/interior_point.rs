//! The interior-point method on the stage-wise OCP in closed loop, against the SQP: every step
//! converges on its own (no start handed to the SQP), and the plans are at least as good.

mod common;

use wdsmpc::mpc::Mpc;
use wdsmpc::sim::{self, StepRecord};
use wdsmpc::solver::{KktForm, NlpMethod, QpFormulation, SqpSettings, Switch};
use wdsmpc::{Problem, Strategy};

/// Tank levels this close (m) count as the same state: the two methods' stop tests leave the
/// loops that find the same minima 1e-4 m apart or less after 6 steps, those that do not 0.01 m
/// or more.
const SAME_LEVEL_M: f64 = 1e-3;

/// A closed loop of `steps` stage-wise steps with the nonlinear method `method`: its total cost,
/// the SQP fallbacks, and each step's tank levels at its start with its plan's objective.
struct MethodLoop {
    cost: f64,
    fallbacks: usize,
    steps: Vec<(Vec<f64>, f64)>,
}

fn closed_loop(
    problem: &Problem,
    strategy: Strategy,
    method: NlpMethod,
    steps: usize,
) -> MethodLoop {
    let records = converged_loop(problem, strategy, steps, |s| s.method = method);
    MethodLoop {
        cost: records.iter().map(|r| r.stage_cost).sum(),
        fallbacks: records.iter().map(|r| r.sqp_fallbacks).sum(),
        steps: records
            .iter()
            .map(|r| (r.levels.clone(), r.plan_objective))
            .collect(),
    }
}

/// The records of a closed loop of `steps` stage-wise steps with the solver settings `adjust`
/// leaves, each step checked to have converged.
fn converged_loop(
    problem: &Problem,
    strategy: Strategy,
    steps: usize,
    adjust: impl Fn(&mut SqpSettings),
) -> Vec<StepRecord> {
    let mut problem = problem.clone();
    problem.scenario.simulation_steps = steps;
    let mut controller = problem.controller.clone();
    controller.solver.qp.formulation = QpFormulation::Stagewise;
    adjust(&mut controller.solver);
    let method = controller.solver.method;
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
    run.records
}

/// Total cost, each step's plan objective, the SQP fallbacks and the iterations of a closed
/// loop of `steps` stage-wise steps, with the solver settings `adjust` leaves.
fn closed_loop_with(
    problem: &Problem,
    strategy: Strategy,
    steps: usize,
    adjust: impl Fn(&mut SqpSettings),
) -> (f64, Vec<f64>, usize, usize) {
    let records = converged_loop(problem, strategy, steps, adjust);
    let cost = records.iter().map(|r| r.stage_cost).sum();
    let objectives = records.iter().map(|r| r.plan_objective).collect();
    let fallbacks = records.iter().map(|r| r.sqp_fallbacks).sum();
    let iterations = records.iter().map(|r| r.sqp_iterations).sum();
    (cost, objectives, fallbacks, iterations)
}

/// Both closed loops of [`closed_loop_with`] converged every start without the SQP, and `run`'s
/// plan objectives and total cost are those of `reference` to 1e-5 of the reference's.
fn assert_same_closed_loop(
    tag: &str,
    run: &(f64, Vec<f64>, usize, usize),
    reference: &(f64, Vec<f64>, usize, usize),
) {
    assert_eq!(
        (run.2, reference.2),
        (0, 0),
        "{tag}: starts handed to the SQP"
    );
    for (got, want) in run.1.iter().zip(&reference.1) {
        assert!(
            (got - want).abs() <= 1e-5 * want.abs(),
            "{tag}: plan objectives"
        );
    }
    assert!(
        (run.0 - reference.0).abs() <= 1e-5 * reference.0.abs(),
        "{tag}: closed-loop cost"
    );
}

/// The reduced Newton system (levels, slacks and inequality rows eliminated) gives the
/// interior point the same steps as the full one to rounding, so plans and closed loop agree
/// to the stop test's tolerance (1e-6): the two stop at different points within it. Measured:
/// plan objectives up to 6.0e-6 apart (8 tanks idib, step 4), closed-loop costs up to 6.9e-6
/// (the same case); 4 tanks idib 1.3e-11. The convex variant, with one minimum, is compared
/// to 1e-8 in `tests/convex_variant.rs`.
#[test]
fn the_reduced_newton_system_gives_the_full_systems_closed_loop() {
    for (tanks, seed) in [(4, 2), (8, 1)] {
        let problem = common::generated_problem(tanks, seed);
        for (strategy, correctors) in [
            (Strategy::Ib, Switch::Off),
            (Strategy::Idib, Switch::Off),
            (Strategy::Idib, Switch::On),
        ] {
            let run = |form: KktForm| {
                closed_loop_with(&problem, strategy, 6, |s| {
                    s.method = NlpMethod::InteriorPoint;
                    s.kkt_system = form;
                    s.centrality_correctors = correctors;
                    // The exact Hessian is refused on the full system where the reduced one
                    // takes it; the comparison is of the same iteration.
                    s.exact_curvature = Switch::Off;
                })
            };
            let (reduced, full) = (run(KktForm::Reduced), run(KktForm::Full));
            let tag = format!(
                "tanks {tanks} {strategy} correctors {correctors:?}: reduced {reduced:?}, full {full:?}"
            );
            assert_same_closed_loop(&tag, &reduced, &full);
        }
    }
}

/// Near its end the interior point tries the Hessian with all of the pumps' curvature and keeps
/// it where the reduced system's factorisation shows the step convex: the closed loop ends at
/// the same plans in fewer iterations. Measured (6 steps, without and with): 8 tanks 257 and
/// 253 iterations, costs 79.246296 and 79.246248, plan objectives within 4.2e-7; 4 tanks the
/// same 231 iterations and plans (no exact step was taken there).
#[test]
fn the_exact_curvature_near_the_end_keeps_the_plans_and_saves_iterations() {
    let mut saved = 0;
    for (tanks, seed) in [(4, 2), (8, 1)] {
        let problem = common::generated_problem(tanks, seed);
        let run = |exact: Switch| {
            closed_loop_with(&problem, Strategy::Idib, 6, |s| {
                s.method = NlpMethod::InteriorPoint;
                s.kkt_system = KktForm::Reduced;
                s.exact_curvature = exact;
            })
        };
        let (without, with) = (run(Switch::Off), run(Switch::On));
        let tag = format!("tanks {tanks}: without {without:?}, with {with:?}");
        assert_same_closed_loop(&tag, &with, &without);
        assert!(with.3 <= without.3, "{tag}: iterations");
        saved += without.3 - with.3;
    }
    assert!(saved > 0, "no iteration saved");
}

/// The interior point's closed loop converges at every step without the SQP, its plans are at
/// least as good as the SQP's from the same state, and its total cost is not higher.
///
/// Plans are compared only while both loops are at the same tank levels (to [`SAME_LEVEL_M`]):
/// once the methods find different minima the loops go on from different states, and the plans'
/// objectives say nothing about the methods. Measured (total costs, interior point against SQP;
/// the largest level difference at the start of steps 1–5):
/// - 4 tanks `none`: 54.25724 against 54.25658; 1.8e-5 … 8.6e-5 m, so all 6 plans are compared
///   (objectives within 8.5e-6 relative: the stop test's tolerance);
/// - 4 tanks idib: 51.205 against 53.376; 0.017 … 0.055 m. At step 0 the interior point's plan
///   is the better, 145.57 against 147.91;
/// - 8 tanks `none`: 64.97 against 67.68, step 0 172.54 against 185.90; idib 65.17 against 68.28,
///   step 0 176.82 against 189.45; the levels then 0.18 … 0.28 m apart.
#[test]
fn the_interior_point_closed_loop_converges_and_is_not_worse_than_the_sqps() {
    for (tanks, seed) in [(4, 2), (8, 1)] {
        let problem = common::generated_problem(tanks, seed);
        for strategy in [Strategy::None, Strategy::Idib] {
            let ipm = closed_loop(&problem, strategy, NlpMethod::InteriorPoint, 6);
            let sqp = closed_loop(&problem, strategy, NlpMethod::Sqp, 6);
            let tag = format!(
                "tanks {tanks} {strategy}: costs {} (interior point) and {} (SQP)",
                ipm.cost, sqp.cost
            );
            assert_eq!(ipm.fallbacks, 0, "{tag}: starts handed to the SQP");
            let same_state = ipm
                .steps
                .iter()
                .zip(&sqp.steps)
                .take_while(|((a, _), (b, _))| {
                    a.iter().zip(b).all(|(a, b)| (a - b).abs() <= SAME_LEVEL_M)
                })
                .count();
            assert!(
                same_state >= 1,
                "{tag}: step 0 starts from the scenario's levels"
            );
            for (k, ((_, got), (_, want))) in ipm
                .steps
                .iter()
                .zip(&sqp.steps)
                .take(same_state)
                .enumerate()
            {
                // Where both find the same minimum they differ by the stop test's tolerance.
                assert!(
                    *got <= want + 1e-4 * want.abs(),
                    "{tag}: step {k}'s plan objective {got} against the SQP's {want}"
                );
            }
            assert!(
                ipm.cost <= sqp.cost * (1.0 + 1e-3),
                "{tag}: closed-loop cost"
            );
        }
    }
}

/// When no start converges with the interior-point method (and it may not go on), the starts go to
/// the SQP, and the step reports both attempts.
#[test]
fn a_start_the_interior_point_method_does_not_finish_goes_to_the_sqp() {
    let problem = common::generated_problem(4, 2);
    let mut controller = problem.controller.clone();
    controller.solver.qp.formulation = QpFormulation::Stagewise;
    controller.solver.interior_point_max_iterations = 2;
    controller.solver.interior_point_extra_iterations = 0;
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
    // The next step has a previous plan: two starts (warm and hold), neither converging in two
    // iterations, so both go to the SQP and the report lists all four attempts.
    let levels = step.plan.levels[0].clone();
    let data = mpc
        .data_at(&problem.scenario, 1, &levels, &step.input)
        .unwrap();
    let next = mpc.step(data);
    assert_eq!(next.outcome.label(), "converged");
    let info = &next.result.info;
    assert_eq!(info.sqp_fallbacks, 2, "{info:?}");
    let methods: Vec<_> = info.starts.iter().map(|s| s.method).collect();
    assert_eq!(methods, ["interior-point", "interior-point", "sqp", "sqp"]);
}

/// When no start converges within `interior_point_max_iterations`, the starts that stopped there go
/// on for `interior_point_extra_iterations` more from where they stopped: the steps' plans are
/// those of one run without the cap, to the bit, and none goes to the SQP.
#[test]
fn starts_stopped_at_the_cap_go_on_from_where_they_stopped() {
    let problem = common::generated_problem(4, 2);
    let sample = problem.scenario.sample_time_h;
    let controller_with = |cap: usize, extra: usize| {
        let mut controller = problem.controller.clone();
        controller.solver.qp.formulation = QpFormulation::Stagewise;
        controller.solver.interior_point_max_iterations = cap;
        controller.solver.interior_point_extra_iterations = extra;
        controller
    };
    for strategy in [Strategy::None, Strategy::Idib] {
        let mut capped =
            Mpc::new(&problem.network, sample, &controller_with(3, 400), strategy).unwrap();
        let mut whole =
            Mpc::new(&problem.network, sample, &controller_with(403, 0), strategy).unwrap();
        let (mut levels, mut input) = (
            problem.scenario.initial_levels_m.clone(),
            problem.scenario.input_prev_m3h.clone(),
        );
        for k in 0..3 {
            let data = capped
                .data_at(&problem.scenario, k, &levels, &input)
                .unwrap();
            let (got, want) = (capped.step(data.clone()), whole.step(data));
            let tag = format!("{strategy} step {k}");
            let info = &got.result.info;
            assert_eq!(got.outcome.label(), "converged", "{tag}: {info:?}");
            assert_eq!(info.sqp_fallbacks, 0, "{tag}: {info:?}");
            // The first step has one start (the warm start is the hold start), the others two.
            let starts = if k == 0 { 1 } else { 2 };
            assert_eq!(info.interior_point_continuations, starts, "{tag}: {info:?}");
            let attempts: Vec<_> = info
                .starts
                .iter()
                .map(|s| (s.method, s.status.name(), s.iterations))
                .collect();
            assert_eq!(attempts.len(), 2 * starts, "{tag}: {attempts:?}");
            assert!(
                attempts[..starts]
                    .iter()
                    .all(|a| *a == ("interior-point", "max_iterations", 3)),
                "{tag}: {attempts:?}"
            );
            assert_eq!(
                info.iterations, want.result.info.iterations,
                "{tag}: iterations in all"
            );
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got.result.w), bits(&want.result.w), "{tag}: the plan");
            assert_eq!(got.result.start, want.result.start, "{tag}");
            assert_eq!(bits(&got.input), bits(&want.input), "{tag}: the input");
            levels = got.plan.levels[0].clone();
            input = got.input.clone();
        }
    }
}
