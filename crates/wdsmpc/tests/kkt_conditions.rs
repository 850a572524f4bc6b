//! Returned solutions satisfy the KKT conditions, checked by code independent of the solver:
//! the gradient by central finite differences of the objective, feasibility by re-simulating the
//! returned input plan with the plant's RK4 step, complementarity and dual feasibility from the
//! QP multipliers of `A w ≤ b`; for the condensed (lifted QP) and the stage-wise formulation.

use wdsmpc::model::{JunctionBalance, TankDynamics};
use wdsmpc::mpc::Mpc;
use wdsmpc::solver::QpFormulation;
use wdsmpc::{Problem, Strategy};

/// The objective of the problem as solved.
type Objective<'a> = Box<dyn Fn(&[f64]) -> f64 + 'a>;

fn fd_gradient(f: impl Fn(&[f64]) -> f64, w: &[f64]) -> Vec<f64> {
    let mut x = w.to_vec();
    (0..w.len())
        .map(|i| {
            let h = 1e-6 * (1.0 + w[i].abs());
            x[i] = w[i] + h;
            let up = f(&x);
            x[i] = w[i] - h;
            let down = f(&x);
            x[i] = w[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

#[test]
fn returned_solutions_satisfy_kkt_checked_independently() {
    let problem = Problem::reference();
    let net = &problem.network;
    let sc = &problem.scenario;
    let plant = TankDynamics::new(net, sc.sample_time_h);
    let balance = JunctionBalance::new(net);
    // Several situations: the initial state, a low T1 before the morning peak, a full T2 at noon.
    let cases: [(usize, [f64; 2], [f64; 4]); 3] = [
        (0, [2.8, 3.2], [40.0, 110.0, 90.0, 60.0]),
        (6, [1.2, 2.0], [20.0, 80.0, 150.0, 0.0]),
        (12, [4.3, 5.2], [100.0, 200.0, 0.0, 0.0]),
    ];
    for (strategy, formulation) in Strategy::ALL
        .into_iter()
        .flat_map(|s| [(s, QpFormulation::Lifted), (s, QpFormulation::Stagewise)])
    {
        for (k, h0, u_prev) in cases {
            let tag = format!("{strategy} ({formulation:?}) at step {k}");
            let mut controller = problem.controller.clone();
            controller.solver.qp.formulation = formulation;
            let mut mpc = Mpc::new(net, sc.sample_time_h, &controller, strategy).unwrap();
            let data = mpc.data_at(sc, k, &h0, &u_prev).unwrap();
            let step = mpc.step(data.clone());
            assert_eq!(step.outcome.label(), "converged", "{tag}");
            let (w, y) = (&step.result.w, &step.result.y);
            // The problem as solved: objective, rows (equalities first) and slacks.
            let np = problem.controller.horizon;
            let nt = net.tanks.len();
            let (objective, a, b, n_eq, slacks): (Objective, _, _, _, Vec<_>) =
                match (mpc.condensed(), mpc.stagewise()) {
                    (Some(s), _) => {
                        let inst = s.instance(data.clone());
                        let slacks = (0..np * nt)
                            .map(|r| {
                                (
                                    w[s.slack_index(0, r / nt, r % nt)],
                                    w[s.slack_index(1, r / nt, r % nt)],
                                )
                            })
                            .collect();
                        let b = inst.b.clone();
                        (
                            Box::new(move |x| inst.objective(s, x)),
                            &s.constraints,
                            b,
                            0,
                            slacks,
                        )
                    }
                    (None, Some(s)) => {
                        let inst = s.instance(data.clone());
                        let slacks = (0..np * nt)
                            .map(|r| {
                                (
                                    w[s.slack_col(0, r / nt, r % nt)],
                                    w[s.slack_col(1, r / nt, r % nt)],
                                )
                            })
                            .collect();
                        let b = inst.b.clone();
                        let f = move |x: &[f64]| inst.objective_parts(s, x).total();
                        (Box::new(f), &s.constraints, b, s.n_equalities, slacks)
                    }
                    (None, None) => unreachable!("one formulation is always there"),
                };

            // Stationarity: ∇f (finite differences) + Aᵀ y = 0.
            let g = fd_gradient(&objective, w);
            let aty = a.tmul(y);
            let gscale = 1.0 + g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let stat = g
                .iter()
                .zip(&aty)
                .fold(0.0f64, |m, (a, b)| m.max((a + b).abs()));
            assert!(stat / gscale < 1e-5, "{tag}: stationarity {stat:e}");

            // Equality rows hold; dual feasibility and complementarity of the inequality rows.
            let aw = a.mul(w);
            for i in 0..n_eq {
                assert!(
                    (aw[i] - b[i]).abs() < 1e-7 * (1.0 + b[i].abs()),
                    "{tag}: equality {i}"
                );
            }
            for i in n_eq..y.len() {
                assert!(y[i] >= -1e-9, "{tag}: multiplier {i} = {}", y[i]);
                let gap = b[i] - aw[i];
                assert!(
                    (y[i] * gap).abs() < 1e-6 * gscale,
                    "{tag}: complementarity row {i}"
                );
            }

            // Primal feasibility, from the plan re-simulated by the plant.
            let mut h = h0.to_vec();
            for j in 0..np {
                let u = &step.plan.inputs[j];
                let d = &data.demands[j];
                assert!(balance.residual(u, d) <= 1e-9, "{tag}: balance at {j}");
                for (a, &q) in net.actuators.iter().zip(u) {
                    assert!(
                        q >= a.flow_min_m3h - 1e-6 && q <= a.flow_max_m3h + 1e-6,
                        "{tag}: {} = {q}",
                        a.id
                    );
                }
                h = plant.rk4_step(&h, u, d);
                for (t, tank) in net.tanks.iter().enumerate() {
                    assert!(
                        (h[t] - step.plan.levels[j][t]).abs() < 1e-9,
                        "{tag}: predicted level"
                    );
                    assert!(h[t] >= tank.level_min_m - 1e-6 && h[t] <= tank.level_max_m + 1e-6);
                    let (lo, hi) = slacks[j * nt + t];
                    assert!(lo >= -1e-7 && hi >= -1e-7, "{tag}: slacks");
                    assert!(h[t] >= tank.safety_min_m - lo - 1e-6, "{tag}: band low");
                    assert!(h[t] <= tank.safety_max_m + hi + 1e-6, "{tag}: band high");
                }
            }
            // The objective reported is the objective of the returned point.
            assert!(
                (objective(w) - step.plan.objective).abs()
                    < 1e-12 * (1.0 + step.plan.objective.abs())
            );
        }
    }
}

#[test]
fn the_sqp_finds_the_better_of_two_local_minima() {
    // From the held previous input alone and from mid-range alone the SQP can end in different
    // local minima; with both starts the kept objective is the lower one.
    let problem = Problem::reference();
    let sc = &problem.scenario;
    let mut worst_gap: f64 = 0.0;
    for k in [0usize, 5, 10, 15] {
        let mut objectives = Vec::new();
        for starts in [vec!["hold"], vec!["midrange"], vec!["hold", "midrange"]] {
            let mut controller = problem.controller.clone();
            controller.solver.starts = starts
                .iter()
                .map(|s| match *s {
                    "hold" => wdsmpc::solver::StartPoint::Hold,
                    _ => wdsmpc::solver::StartPoint::Midrange,
                })
                .collect();
            let mut mpc = Mpc::new(&problem.network, 1.0, &controller, Strategy::None).unwrap();
            let data = mpc
                .data_at(sc, k, &sc.initial_levels_m, &sc.input_prev_m3h)
                .unwrap();
            let st = mpc.step(data);
            assert_eq!(st.outcome.label(), "converged");
            objectives.push(st.plan.objective);
        }
        let best_single = objectives[0].min(objectives[1]);
        assert!(
            objectives[2] <= best_single + 1e-9,
            "step {k}: {objectives:?}"
        );
        worst_gap = worst_gap.max((objectives[0] - objectives[1]).abs());
    }
    // The starts do not all land on the same point: there is something to choose between.
    assert!(
        worst_gap > 1e-3,
        "distinct minima expected, gap {worst_gap}"
    );
}
