//! Property tests: from random measured levels, previous inputs and hours, every strategy's plan
//! meets the junction balance to 1e-9 at every step of the horizon, respects every hard bound,
//! and its first input (kept inside the bounds against rounding) is what the controller applies.

mod common;

use proptest::prelude::*;
use wdsmpc::model::JunctionBalance;
use wdsmpc::mpc::Mpc;
use wdsmpc::{Problem, Strategy};

proptest! {
    #![proptest_config(common::proptest_config(24))]

    #[test]
    fn plans_meet_the_balance_and_the_bounds(
        strategy_index in 0usize..4,
        hour in 0usize..72,
        fill in proptest::collection::vec(0.0f64..1.0, 2),
        prev in proptest::collection::vec(0.0f64..1.0, 4),
    ) {
        let problem = Problem::reference();
        let net = &problem.network;
        let sc = &problem.scenario;
        let strategy = Strategy::ALL[strategy_index];
        // Levels anywhere in the tank (safety band possibly violated); previous inputs anywhere in range.
        let levels: Vec<f64> = net.tanks.iter().zip(&fill)
            .map(|(t, f)| t.level_min_m + 0.05 + f * (t.level_max_m - t.level_min_m - 0.1))
            .collect();
        let u_prev: Vec<f64> = net.actuators.iter().zip(&prev)
            .map(|(a, f)| a.flow_min_m3h + f * (a.flow_max_m3h - a.flow_min_m3h))
            .collect();
        let mut mpc = Mpc::new(net, sc.sample_time_h, &problem.controller, strategy).unwrap();
        let data = mpc.data_at(sc, hour, &levels, &u_prev).unwrap();
        let demands = data.demands.clone();
        let step = mpc.step(data);
        let balance = JunctionBalance::new(net);
        prop_assert!(balance.residual(&step.input, &demands[0]) <= 1e-9);
        if !step.outcome.fallback {
            // The applied input is the plan's first, kept inside the bounds against rounding.
            for ((&u, &p), a) in step.input.iter().zip(&step.plan.inputs[0]).zip(&net.actuators) {
                prop_assert_eq!(u, p.clamp(a.flow_min_m3h, a.flow_max_m3h));
                prop_assert!((u - p).abs() <= 1e-9, "{} applied {} planned {}", a.id, u, p);
            }
            for (j, u) in step.plan.inputs.iter().enumerate() {
                prop_assert!(balance.residual(u, &demands[j]) <= 1e-9, "balance at step {}", j);
                for (a, &q) in net.actuators.iter().zip(u) {
                    prop_assert!(q >= a.flow_min_m3h - 1e-6 && q <= a.flow_max_m3h + 1e-6, "{} = {}", a.id, q);
                }
            }
            for h in &step.plan.levels {
                for (t, &x) in net.tanks.iter().zip(h) {
                    prop_assert!(x >= t.level_min_m - 1e-6 && x <= t.level_max_m + 1e-6, "{} = {}", t.id, x);
                }
            }
        }
        for (a, &q) in net.actuators.iter().zip(&step.input) {
            prop_assert!(q >= a.flow_min_m3h - 1e-6 && q <= a.flow_max_m3h + 1e-6);
        }
    }
}
