//! Generated networks (`wdsmpc::generate`): the same seed gives the same file; every generated
//! file passes the configuration's own validation, for many seeds and sizes; the counts are the
//! ones asked for; every demand can be met at every step with every tank held level (checked
//! independently of the generator, by an LP per step); and a short closed loop on a small
//! generated network converges and keeps every tank in its band.

mod common;

use proptest::prelude::*;
use wdsmpc::generate::{generate, GenerateSettings};
use wdsmpc::model::JunctionBalance;
use wdsmpc::network::{Network, NodeRef};
use wdsmpc::solver::qp::project_input;
use wdsmpc::{sim, ConfigSpec, Problem, Strategy};

fn generated(settings: &GenerateSettings) -> (String, Problem) {
    let spec = generate(settings).expect("valid settings");
    let text = spec.to_toml();
    let problem = Problem::from_toml(&text).unwrap_or_else(|e| panic!("{settings:?}: {e}"));
    (text, problem)
}

/// The network with every tank turned into a junction: a steady input (every level held) at
/// demands `d` exists iff this network's junction balance is feasible within the bounds.
fn tanks_held_level(net: &Network) -> Network {
    let t = net.tanks.len();
    let remap = |n: NodeRef| match n {
        NodeRef::Tank(k) => NodeRef::Junction(k),
        NodeRef::Junction(k) => NodeRef::Junction(t + k),
        r => r,
    };
    let mut held = net.clone();
    held.junctions = net
        .tanks
        .iter()
        .map(|x| x.id.clone())
        .chain(net.junctions.iter().cloned())
        .collect();
    for a in &mut held.actuators {
        a.from = remap(a.from);
        a.to = remap(a.to);
    }
    for d in &mut held.demands {
        d.node = remap(d.node);
    }
    held
}

/// Builds, for every step, an input that meets every demand within the bounds with every tank
/// held level (the projection of the mid-range input onto that set), and checks it by hand.
///
/// The bounds are widened by `EPS_M3H`: holding every level pins the links of a subtree without
/// demand at 0, their lower bound, so the set has no interior, and Clarabel's interior-point
/// method may then end unsolved on a feasible instance (seen with the zero-objective LP
/// `balance_is_feasible` and with the projection; the proptest regression file keeps one).
fn check_steady_supply(problem: &Problem) {
    const EPS_M3H: f64 = 1e-3;
    let held = tanks_held_level(&problem.network);
    let balance = JunctionBalance::new(&held);
    let lo: Vec<f64> = held.input_lower().iter().map(|v| v - EPS_M3H).collect();
    let hi: Vec<f64> = held.input_upper().iter().map(|v| v + EPS_M3H).collect();
    let mid: Vec<f64> = lo.iter().zip(&hi).map(|(l, h)| 0.5 * (l + h)).collect();
    let sc = &problem.scenario;
    for k in 0..sc.simulation_steps + problem.controller.horizon - 1 {
        let d = sc.demand_m3h(k);
        let u = project_input(&balance, &d, &mid, &lo, &hi).unwrap_or_else(|| {
            panic!("step {k}: no input within the bounds meets the demands with every tank held")
        });
        let scale = 1.0 + d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(
            balance.residual(&u, &d) <= 1e-7 * scale,
            "step {k}: balance"
        );
        for i in 0..u.len() {
            assert!(
                u[i] >= lo[i] - 1e-6 * scale && u[i] <= hi[i] + 1e-6 * scale,
                "step {k}: input {i} = {} outside [{}, {}]",
                u[i],
                lo[i],
                hi[i]
            );
        }
    }
}

fn check_counts(problem: &Problem, s: &GenerateSettings) {
    let n = &problem.network;
    assert_eq!(n.reservoirs.len(), s.reservoirs);
    assert_eq!(n.tanks.len(), s.tanks);
    assert_eq!(n.pump_indices().len(), s.pumps);
    assert_eq!(n.actuators.len(), s.pumps + s.valves);
    assert_eq!(n.junctions.len(), s.junctions);
    assert_eq!(n.demands.len(), s.demands);
    assert_eq!(problem.controller.horizon, s.horizon);
    // Independent junction rows: one free direction per actuator beyond the junctions.
    assert_eq!(
        JunctionBalance::new(n).n_free(),
        n.actuators.len() - n.junctions.len()
    );
    // Every junction serves a demand and has one link, its inflow (see the module doc of
    // `generate`: more links would make blocked OCPs infeasible); every reservoir feeds a pump.
    for j in 0..n.junctions.len() {
        let at = NodeRef::Junction(j);
        assert!(n.demands.iter().any(|d| d.node == at));
        let links: Vec<_> = n
            .actuators
            .iter()
            .filter(|a| a.from == at || a.to == at)
            .collect();
        assert_eq!(links.len(), 1, "junction {}", n.junctions[j]);
        assert_eq!(links[0].to, at);
    }
    for r in 0..n.reservoirs.len() {
        assert!(n
            .actuators
            .iter()
            .any(|a| a.from == NodeRef::Reservoir(r) && a.pump_curve().is_some()));
    }
}

#[test]
fn the_same_seed_gives_the_same_file_and_another_seed_another() {
    let s = GenerateSettings::scaled(32, 11);
    let (a, _) = generated(&s);
    let (b, _) = generated(&s);
    assert_eq!(a, b);
    let (c, _) = generated(&GenerateSettings { seed: 12, ..s });
    assert_ne!(a, c);
    // And the file reads back into the same spec.
    let spec = ConfigSpec::from_toml(&a).unwrap();
    assert_eq!(spec.to_toml(), a);
}

/// The horizon and the simulation's length set only how many day multipliers are drawn: the
/// network, its patterns, tariff and initial state are the same, and so are the multipliers of
/// the days that two lengths share. (The suite's horizon ratios compare one network.)
#[test]
fn the_network_does_not_depend_on_the_horizon_or_the_simulation_length() {
    let base = GenerateSettings::barcelona(5);
    let specs: Vec<ConfigSpec> = [(24, 72), (48, 72), (168, 72), (24, 12), (96, 240)]
        .iter()
        .map(|&(horizon, simulation_hours)| {
            generate(&GenerateSettings {
                horizon,
                simulation_hours,
                ..base.clone()
            })
            .unwrap()
        })
        .collect();
    let network = |c: &ConfigSpec| serde_json::to_string(&c.network).unwrap();
    let first = &specs[0];
    for (k, c) in specs.iter().enumerate().skip(1) {
        assert_eq!(network(c), network(first), "settings {k}: the network");
        let (a, b) = (&c.scenario, &first.scenario);
        assert_eq!(a.patterns, b.patterns, "settings {k}");
        assert_eq!(a.tariff_eur_per_kwh, b.tariff_eur_per_kwh, "settings {k}");
        assert_eq!(a.initial_levels_m, b.initial_levels_m, "settings {k}");
        assert_eq!(a.input_prev_m3h, b.input_prev_m3h, "settings {k}");
        let shared = a.day_multipliers.len().min(b.day_multipliers.len());
        assert!(shared >= 1);
        assert_eq!(
            a.day_multipliers[..shared],
            b.day_multipliers[..shared],
            "settings {k}"
        );
    }
    // The lengths do set the number of days: 72 + 168 - 1 hours span 10 days.
    assert_eq!(specs[2].scenario.day_multipliers.len(), 10);
    assert_eq!(specs[3].scenario.day_multipliers.len(), 2);
}

#[test]
fn the_barcelona_preset_has_the_literature_counts() {
    let s = GenerateSettings::barcelona(1);
    let (_, problem) = generated(&s);
    let n = &problem.network;
    assert_eq!(n.tanks.len(), 63);
    assert_eq!(n.actuators.len(), 114);
    assert_eq!(n.demands.len(), 88);
    assert_eq!(n.junctions.len(), 17);
    check_counts(&problem, &s);
    check_steady_supply(&problem);
}

proptest! {
    #![proptest_config(common::proptest_config(48))]

    /// Counts in Barcelona's proportions, across sizes.
    #[test]
    fn scaled_networks_are_valid(seed in any::<u64>(), tanks in 1usize..48, horizon in 1usize..50) {
        let s = GenerateSettings { horizon, simulation_hours: 30, ..GenerateSettings::scaled(tanks, seed) };
        let (_, problem) = generated(&s);
        check_counts(&problem, &s);
        check_steady_supply(&problem);
    }

    /// Arbitrary counts that satisfy the generator's preconditions.
    #[test]
    fn arbitrary_counts_are_valid(
        seed in any::<u64>(),
        tanks in 1usize..30,
        res_frac in 0.0f64..1.0,
        junctions in 0usize..12,
        extra_links in 0usize..30,
        pump_frac in 0.0f64..1.0,
        extra_demands in 0usize..30,
    ) {
        let reservoirs = 1 + (res_frac * (tanks - 1) as f64) as usize;
        let links = tanks + junctions + extra_links;
        // Pumps between the reservoirs and all links but the junctions' valves.
        let max_pumps = links - junctions;
        let pumps = reservoirs + (pump_frac * (max_pumps - reservoirs) as f64) as usize;
        let s = GenerateSettings {
            reservoirs,
            tanks,
            pumps,
            valves: links - pumps,
            junctions,
            demands: junctions + extra_demands,
            ..GenerateSettings::scaled(tanks, seed)
        };
        prop_assert_eq!(s.validate(), Ok(()));
        let (_, problem) = generated(&s);
        check_counts(&problem, &s);
        check_steady_supply(&problem);
    }
}

#[test]
fn a_short_closed_loop_on_a_generated_network_keeps_the_tanks_in_band() {
    for seed in [1, 2, 3] {
        let s = GenerateSettings {
            simulation_hours: 12,
            ..GenerateSettings::scaled(4, seed)
        };
        let (_, problem) = generated(&s);
        let run = sim::run_closed_loop(&problem, Strategy::Idib, |_| {}).unwrap();
        assert_eq!(run.records.len(), 12);
        for r in &run.records {
            let tag = format!("seed {seed} step {}", r.step);
            assert_eq!(
                r.outcome.label(),
                "converged",
                "{tag}: {:?}",
                r.outcome.reason
            );
            assert!(r.mass_balance_residual_m3h <= 1e-9, "{tag}");
            for (a, &u) in problem.network.actuators.iter().zip(&r.inputs) {
                assert!(
                    u >= a.flow_min_m3h - 1e-7 && u <= a.flow_max_m3h + 1e-7,
                    "{tag}: {} = {u}",
                    a.id
                );
            }
            for (t, &h) in problem.network.tanks.iter().zip(&r.levels_next) {
                assert!(t.band_violation_m(h) <= 1e-6, "{tag}: {} at {h} m", t.id);
            }
        }
    }
}
