//! The full default comparison (72 h, every strategy): every step converges, the junction
//! balance holds to 1e-9, every hard bound is respected, and the run's records are consistent
//! with an independent re-simulation of the applied inputs. Also: a QP backend that always fails
//! makes the controller fall back, and the loop completes.

use wdsmpc::linalg::Mat;
use wdsmpc::metrics;
use wdsmpc::model::{JunctionBalance, TankDynamics};
use wdsmpc::mpc::Mpc;
use wdsmpc::sim::{self, ClosedLoopResult};
use wdsmpc::solver::qp::{QpOutcome, QpSolver, QpStatus};
use wdsmpc::{Problem, Strategy};

fn check_invariants(problem: &Problem, run: &ClosedLoopResult) {
    let net = &problem.network;
    let balance = JunctionBalance::new(net);
    let plant = TankDynamics::new(net, problem.scenario.sample_time_h);
    let mut h = problem.scenario.initial_levels_m.clone();
    assert_eq!(run.records.len(), 72);
    for r in &run.records {
        let tag = format!("{} step {}", run.strategy, r.step);
        // Balance, recomputed here from E and Λ.
        let mut res = balance.e.mul_vec(&r.inputs);
        for (x, y) in res.iter_mut().zip(balance.lambda.mul_vec(&r.demands)) {
            *x += y;
        }
        assert!(
            res.iter().all(|v| v.abs() <= 1e-9),
            "{tag}: balance residual {res:?}"
        );
        // Hard bounds.
        for (a, &u) in net.actuators.iter().zip(&r.inputs) {
            assert!(
                u >= a.flow_min_m3h - 1e-7 && u <= a.flow_max_m3h + 1e-7,
                "{tag}: {} = {u}",
                a.id
            );
        }
        // Levels re-simulated by hand (volume balance of each tank).
        for (a, b) in r.levels.iter().zip(&h) {
            assert!(
                (a - b).abs() < 1e-12,
                "{tag}: recorded start levels {:?} vs {h:?}",
                r.levels
            );
        }
        let mut next = r.levels.clone();
        for (t, tank) in net.tanks.iter().enumerate() {
            let mut q = 0.0;
            for (a, &u) in net.actuators.iter().zip(&r.inputs) {
                if a.to == wdsmpc::network::NodeRef::Tank(t) {
                    q += u;
                }
                if a.from == wdsmpc::network::NodeRef::Tank(t) {
                    q -= u;
                }
            }
            for (d, &v) in net.demands.iter().zip(&r.demands) {
                if d.node == wdsmpc::network::NodeRef::Tank(t) {
                    q -= v;
                }
            }
            next[t] += q / tank.area_m2 * problem.scenario.sample_time_h;
            assert!(
                next[t] >= tank.level_min_m - 1e-7 && next[t] <= tank.level_max_m + 1e-7,
                "{tag}: level {} = {}",
                tank.id,
                next[t]
            );
        }
        for (a, b) in next.iter().zip(&r.levels_next) {
            assert!(
                (a - b).abs() < 1e-9,
                "{tag}: levels {next:?} vs {:?}",
                r.levels_next
            );
        }
        let rk4 = plant.rk4_step(&r.levels, &r.inputs, &r.demands);
        for (a, b) in rk4.iter().zip(&r.levels_next) {
            assert!((a - b).abs() < 1e-12);
        }
        h = r.levels_next.clone();
    }
}

#[test]
fn default_comparison_converges_everywhere_and_respects_balance_and_bounds() {
    let problem = Problem::reference();
    let mut runs = Vec::new();
    for s in Strategy::ALL {
        let run = sim::run_closed_loop(&problem, s, |_| {}).unwrap();
        check_invariants(&problem, &run);
        let summary = metrics::summarise(&problem.network, &run);
        assert_eq!(
            summary.status_counts.get("converged"),
            Some(&72),
            "{s}: {:?}",
            summary.status_counts
        );
        assert_eq!(summary.fallback_steps, 0);
        assert!(summary.max_mass_balance_residual_m3h <= 1e-9);
        assert!(
            summary.max_bound_violation <= 1e-7,
            "{s}: {}",
            summary.max_bound_violation
        );
        assert!(run
            .records
            .iter()
            .all(|r| r.kkt_residual <= problem.controller.solver.kkt_tolerance));
        // Energy cost recomputed from the pump curves.
        let mut energy = 0.0;
        for r in &run.records {
            for (a, &q) in problem.network.actuators.iter().zip(&r.inputs) {
                if let Some(c) = a.pump_curve() {
                    let kw = 9810.0 / 1000.0 * q / 3600.0 * c.head_m(q) / c.efficiency(q);
                    energy += kw * r.tariff;
                }
            }
        }
        assert!(
            (energy - summary.energy_cost_eur).abs() < 1e-9 * energy,
            "{s}"
        );
        runs.push((run, summary));
    }
    let (none_run, none_summary) = runs[0].clone();
    for (run, summary) in runs.iter_mut().skip(1) {
        metrics::compare_against_none(&problem.network, &none_run, &none_summary, run, summary);
        let mape = summary.mape_vs_none_pct.as_ref().unwrap();
        assert_eq!(mape.len(), 6);
        for id in ["T1", "T2", "V2"] {
            assert!(mape[id].unwrap().is_finite());
        }
        // V2 carries d2 + d3 under every strategy: identical trajectories.
        assert!(mape["V2"].unwrap() < 1e-9);
    }
}

/// A backend that fails every solve, standing in for a numerical breakdown.
struct FailingQp;

impl QpSolver for FailingQp {
    fn solve(&mut self, h: &Mat, h_diag: &[f64], _q: &[f64], _b: &[f64]) -> QpOutcome {
        QpOutcome {
            status: QpStatus::Failed("injected failure".into()),
            x: vec![0.0; h.rows() + h_diag.len()],
            y: Vec::new(),
            iterations: 0,
            rescued: false,
        }
    }
}

#[test]
fn a_failing_solver_falls_back_and_the_loop_goes_on() {
    let mut problem = Problem::reference();
    problem.scenario.simulation_steps = 12;
    let mut mpc = Mpc::new(&problem.network, 1.0, &problem.controller, Strategy::Idib).unwrap();
    mpc.set_qp_solver(|| Box::new(FailingQp));
    let run = sim::run_closed_loop_with(&problem, mpc, |_| {}).unwrap();
    assert_eq!(run.records.len(), 12);
    let balance = JunctionBalance::new(&problem.network);
    for r in &run.records {
        assert!(r.outcome.fallback);
        assert_eq!(r.outcome.label(), "fallback");
        assert!(r
            .outcome
            .reason
            .as_deref()
            .unwrap()
            .contains("injected failure"));
        assert!(balance.residual(&r.inputs, &r.demands) <= 1e-9);
        for (a, &u) in problem.network.actuators.iter().zip(&r.inputs) {
            assert!(u >= a.flow_min_m3h - 1e-7 && u <= a.flow_max_m3h + 1e-7);
        }
    }
    let summary = metrics::summarise(&problem.network, &run);
    assert_eq!(summary.fallback_steps, 12);
    assert_eq!(summary.status_counts.get("fallback"), Some(&12));
}
