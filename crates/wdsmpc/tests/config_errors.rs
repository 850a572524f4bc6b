//! Every rejection of the configuration validation, one test each: the message names the field
//! and the offending value.

use wdsmpc::config::DEFAULT_CONFIG_TOML;
use wdsmpc::Problem;

/// The default configuration with `from` replaced by `to` (exactly once).
fn edited(from: &str, to: &str) -> String {
    assert_eq!(
        DEFAULT_CONFIG_TOML.matches(from).count(),
        1,
        "the edit anchor {from:?} must occur once in the default"
    );
    DEFAULT_CONFIG_TOML.replacen(from, to, 1)
}

/// Asserts that `text` is rejected with a message containing every one of `needles`.
fn rejects(text: &str, needles: &[&str]) {
    let err = Problem::from_toml(text).expect_err("the configuration must be rejected");
    let msg = err.to_string();
    for n in needles {
        assert!(msg.contains(n), "message {msg:?} lacks {n:?}");
    }
}

#[test]
fn the_default_is_valid_and_matches_the_spec() {
    let p = Problem::from_toml(DEFAULT_CONFIG_TOML).unwrap();
    assert_eq!(p.network.tanks.len(), 2);
    let ids: Vec<&str> = p.network.actuators.iter().map(|a| a.id.as_str()).collect();
    assert_eq!(ids, ["V1", "V2", "P1", "P2"]);
    assert_eq!(p.scenario.simulation_steps, 72);
    assert_eq!(
        p.controller.block_lengths.as_deref(),
        Some(&[1, 2, 3, 4, 5, 9][..])
    );
    assert_eq!(p.scenario.input_prev_m3h, vec![40.0, 110.0, 90.0, 60.0]);
    assert_eq!(p.scenario.initial_levels_m, vec![2.8, 3.2]);
    // d2 at hour 25 (day 1, slot 1): 70 × 0.35 × 1.08.
    assert!((p.scenario.demand_m3h(25)[1] - 70.0 * 0.35 * 1.08).abs() < 1e-12);
}

#[test]
fn unknown_field_is_rejected_with_its_name_and_line() {
    rejects(
        &edited("area_m2 = 150.0", "area_m2 = 150.0\ncolour = \"blue\""),
        &["colour", "line"],
    );
}

#[test]
fn duplicate_node_id_is_rejected() {
    rejects(
        &edited(
            "[[network.junctions]]\nid = \"J1\"",
            "[[network.junctions]]\nid = \"T1\"",
        ),
        &[
            "\"T1\"",
            "used twice",
            "network.junctions[0]",
            "network.tanks[0]",
        ],
    );
}

#[test]
fn duplicate_actuator_id_is_rejected() {
    rejects(
        &edited("id = \"V2\"", "id = \"V1\""),
        &["\"V1\"", "used twice", "pumps and valves"],
    );
}

#[test]
fn dangling_link_end_is_rejected() {
    rejects(
        &edited("from = \"T1\"\nto = \"T2\"", "from = \"T1\"\nto = \"T9\""),
        &["network.valves[0].to", "\"T9\"", "no node"],
    );
}

#[test]
fn dangling_demand_node_is_rejected() {
    rejects(
        &edited("node = \"T1\"", "node = \"X\""),
        &["network.demands[0].node", "\"X\""],
    );
}

#[test]
fn demand_on_a_reservoir_is_rejected() {
    rejects(
        &edited("node = \"T1\"", "node = \"R0\""),
        &["network.demands[0].node", "reservoir"],
    );
}

#[test]
fn unknown_pattern_is_rejected() {
    rejects(
        &edited("pattern = \"commercial\"", "pattern = \"industrial\""),
        &["pattern", "industrial", "residential"],
    );
}

#[test]
fn level_bounds_with_min_above_max_are_rejected() {
    rejects(
        &edited(
            "level_min_m = 0.5\nlevel_max_m = 5.0",
            "level_min_m = 5.5\nlevel_max_m = 5.0",
        ),
        &["level_min_m", "5.5 > 5", "T1"],
    );
}

#[test]
fn safety_band_with_min_above_max_is_rejected() {
    rejects(
        &edited(
            "safety_min_m = 1.0\nsafety_max_m = 4.5",
            "safety_min_m = 4.6\nsafety_max_m = 4.5",
        ),
        &["safety_min_m", "4.6 > 4.5"],
    );
}

#[test]
fn flow_bounds_with_min_above_max_are_rejected() {
    rejects(
        &edited(
            "flow_min_m3h = 0.0\nflow_max_m3h = 150.0",
            "flow_min_m3h = 160.0\nflow_max_m3h = 150.0",
        ),
        &["network.valves[0].flow_min_m3h", "160 > 150"],
    );
}

#[test]
fn non_positive_area_is_rejected() {
    rejects(
        &edited("area_m2 = 250.0", "area_m2 = 0.0"),
        &["network.tanks[1].area_m2", "T2", "= 0", "> 0"],
    );
    rejects(
        &edited("area_m2 = 250.0", "area_m2 = -3.0"),
        &["area_m2", "-3"],
    );
}

#[test]
fn head_not_positive_on_the_flow_range_is_rejected() {
    // H = 55 − 0.00032 q² is negative beyond q ≈ 414.6; extend P1's range to 450.
    rejects(
        &edited("flow_max_m3h = 250.0", "flow_max_m3h = 450.0"),
        &[
            "network.pumps[0].head_coeffs_abc",
            "P1",
            "positive on the flow range",
            "q = 450",
        ],
    );
}

#[test]
fn efficiency_not_positive_on_the_flow_range_is_rejected() {
    rejects(
        &edited(
            "efficiency_coeffs_abc = [-2e-05, 0.006, 0.3]",
            "efficiency_coeffs_abc = [-2e-05, 0.006, -0.1]",
        ),
        &[
            "network.pumps[0].efficiency_coeffs_abc",
            "efficiency curve positive",
            "q = 0",
        ],
    );
}

#[test]
fn empty_block_lengths_are_rejected() {
    rejects(
        &edited("lengths = [1, 2, 3, 4, 5, 9]", "lengths = []"),
        &["controller.blocking.lengths", "empty"],
    );
}

#[test]
fn zero_block_length_is_rejected() {
    rejects(
        &edited(
            "lengths = [1, 2, 3, 4, 5, 9]",
            "lengths = [1, 0, 5, 4, 5, 9]",
        ),
        &["controller.blocking.lengths", "length 0"],
    );
}

#[test]
fn block_lengths_not_summing_to_the_horizon_are_rejected() {
    rejects(
        &edited(
            "lengths = [1, 2, 3, 4, 5, 9]",
            "lengths = [1, 2, 3, 4, 5, 10]",
        ),
        &["controller.blocking.lengths", "sum to 25", "horizon 24"],
    );
}

#[test]
fn pattern_of_the_wrong_length_is_rejected() {
    rejects(
        &edited("commercial = [\n  0.4,", "commercial = [\n"),
        &["scenario.patterns.commercial", "23 values", "24 values"],
    );
}

#[test]
fn tariff_of_the_wrong_length_is_rejected() {
    rejects(
        &edited(
            "tariff_eur_per_kwh = [\n  0.08,",
            "tariff_eur_per_kwh = [\n",
        ),
        &["scenario.tariff_eur_per_kwh", "23 values"],
    );
}

#[test]
fn too_few_day_multipliers_are_rejected() {
    rejects(
        &edited(
            "day_multipliers = [1.0, 1.08, 0.94, 1.0]",
            "day_multipliers = [1.0, 1.08, 0.94]",
        ),
        &["scenario.day_multipliers", "3 values", "at least 4"],
    );
}

#[test]
fn nan_is_rejected() {
    rejects(
        &edited("base_m3h = 45.0", "base_m3h = nan"),
        &["network.demands[0].base_m3h", "NaN", "finite"],
    );
}

#[test]
fn infinity_is_rejected() {
    rejects(
        &edited("level_ref_m = 3.5", "level_ref_m = inf"),
        &["level_ref_m", "inf", "finite"],
    );
    rejects(
        &edited("smoothness = 0.001", "smoothness = -inf"),
        &["controller.weights.smoothness", "finite"],
    );
}

#[test]
fn infeasible_junction_balance_is_rejected_with_the_step() {
    // V2 must carry d2 + d3, up to 70·1.6·1.08 + 80·1.5·1.08 ≈ 250.6 m³/h at hour 32; cap it at 200.
    rejects(
        &edited("flow_max_m3h = 320.0", "flow_max_m3h = 200.0"),
        &["junction balance cannot be met", "step", "d2=", "J1"],
    );
}

#[test]
fn missing_initial_level_is_rejected() {
    rejects(
        &edited("T2 = 3.2\n", ""),
        &["scenario.initial_levels_m.T2", "missing"],
    );
}

#[test]
fn initial_level_outside_the_tank_is_rejected() {
    rejects(
        &edited("T2 = 3.2\n", "T2 = 7.0\n"),
        &["scenario.initial_levels_m.T2", "7", "[0.5, 6]"],
    );
}

#[test]
fn unknown_previous_input_is_rejected() {
    rejects(
        &edited("P2 = 60.0\n", "P2 = 60.0\nP3 = 1.0\n"),
        &["scenario.input_prev_m3h", "P3"],
    );
}

#[test]
fn unknown_strategy_is_rejected() {
    rejects(
        &edited("strategy = \"idib\"", "strategy = \"fast\""),
        &["fast", "strategy"],
    );
}

#[test]
fn bad_solver_setting_is_rejected() {
    rejects(
        &edited("kkt_tolerance = 1e-6", "kkt_tolerance = -1.0"),
        &["controller.solver.kkt_tolerance", "-1"],
    );
    rejects(
        &edited("starts = [\"warm\", \"hold\"]", "starts = []"),
        &["controller.solver.starts"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            "starts = [\"warm\", \"hold\"]\nparallel_min_step_ms = -1.0",
        ),
        &["controller.solver.parallel_min_step_ms", "-1", ">= 0"],
    );
    let qp = "starts = [\"warm\", \"hold\"]\n\n[controller.solver.qp]\n";
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            &format!("{qp}backend = \"dense\"\nformulation = \"stagewise\""),
        ),
        &[
            "controller.solver.qp.backend",
            "dense",
            "stagewise",
            "clarabel",
        ],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            &format!("{qp}backend = \"active-set\"\nformulation = \"stagewise\""),
        ),
        &[
            "controller.solver.qp.backend",
            "active-set",
            "stagewise",
            "clarabel",
        ],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            &format!("{qp}backend = \"activeset\""),
        ),
        &["activeset", "active-set", "dense", "clarabel"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            &format!("{qp}formulation = \"sparse\""),
        ),
        &["sparse", "stagewise", "auto"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            &format!("{qp}working_set = \"yes\""),
        ),
        &["working_set", "yes", "auto", "on", "off"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            "starts = [\"warm\", \"hold\"]\nmethod = \"newton\"",
        ),
        &["method", "newton", "sqp", "interior-point", "auto"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            "starts = [\"warm\", \"hold\"]\ninterior_point_max_iterations = 0",
        ),
        &["interior_point_max_iterations", "0", ">= 1"],
    );
    rejects(
        &edited(
            "starts = [\"warm\", \"hold\"]",
            "starts = [\"warm\", \"hold\"]\ninterior_point_extra_iterations = -5",
        ),
        &["interior_point_extra_iterations", "-5"],
    );
}

#[test]
fn sample_time_that_does_not_divide_a_day_is_rejected() {
    rejects(
        &edited("sample_time_h = 1.0", "sample_time_h = 0.7"),
        &["scenario.sample_time_h", "0.7", "divides 24"],
    );
}

#[test]
fn uniform_blocking_is_accepted_and_expanded() {
    let p = Problem::from_toml(&edited("lengths = [1, 2, 3, 4, 5, 9]", "uniform = 6")).unwrap();
    assert_eq!(p.controller.block_lengths, Some(vec![4; 6]));
}
