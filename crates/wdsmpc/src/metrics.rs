//! Metrics of closed-loop runs: the realised stage cost, per-strategy summaries, and the
//! comparison of a blocked strategy against the full-degrees-of-freedom one (MAPE, NMAE, solve
//! time reduction), as defined in the spec.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::mpc::ControllerSettings;
use crate::network::Network;
use crate::sim::ClosedLoopResult;

/// Samples of the reference whose magnitude is below this are skipped by MAPE.
pub const MAPE_SKIP_BELOW: f64 = 1e-3;

/// The realised stage cost of step k:
/// `w_e l_e(k) + w_s Σ_t (h_t(k+1) − h_ref,t)² + w_Δ ‖u(k) − u(k−1)‖² + Σ_t (linear v_t + quadratic v_t²)`
/// with `v_t` the violation of tank t's safety band at k+1.
pub fn stage_cost(
    network: &Network,
    controller: &ControllerSettings,
    energy_cost_eur: f64,
    levels_next: &[f64],
    u: &[f64],
    u_prev: &[f64],
) -> f64 {
    let w = &controller.weights;
    let sp = &controller.slack_penalty;
    let mut cost = w.economic * energy_cost_eur;
    for (t, &h) in network.tanks.iter().zip(levels_next) {
        cost += w.safety * (h - t.level_ref_m).powi(2);
        let v = t.band_violation_m(h);
        cost += sp.linear * v + sp.quadratic * v * v;
    }
    let du2: f64 = u.iter().zip(u_prev).map(|(a, b)| (a - b).powi(2)).sum();
    cost + w.smoothness * du2
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TimeStats {
    pub mean: f64,
    pub median: f64,
    pub max: f64,
}

impl TimeStats {
    pub fn of(values: &[f64]) -> TimeStats {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        TimeStats {
            mean: values.iter().sum::<f64>() / n.max(1) as f64,
            median,
            max: sorted.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// One strategy's closed-loop figures (the `strategies.<name>` object of `summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct StrategySummary {
    pub steps: usize,
    pub energy_cost_eur: f64,
    pub energy_kwh: f64,
    pub total_cost: f64,
    pub solve_time_s: TimeStats,
    pub sqp_iterations_mean: f64,
    pub status_counts: BTreeMap<String, usize>,
    pub fallback_steps: usize,
    pub max_mass_balance_residual_m3h: f64,
    /// Largest violation of a hard bound (actuator flow [m³/h] or physical level [m]).
    pub max_bound_violation: f64,
    /// Largest violation of a soft safety band [m], and the steps where one was violated.
    pub max_band_violation_m: f64,
    pub band_violation_steps: usize,
    pub final_levels_m: BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mape_vs_none_pct: Option<BTreeMap<String, Option<f64>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mape_skipped_samples: Option<BTreeMap<String, usize>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nmae_vs_none_pct: Option<BTreeMap<String, Option<f64>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_reduction_vs_none: Option<f64>,
}

/// The compared variables: every input by id, then every tank level (after each step) by id.
pub fn variable_series(network: &Network, run: &ClosedLoopResult) -> Vec<(String, Vec<f64>)> {
    let mut out = Vec::new();
    for (i, a) in network.actuators.iter().enumerate() {
        out.push((
            a.id.clone(),
            run.records.iter().map(|r| r.inputs[i]).collect(),
        ));
    }
    for (t, tank) in network.tanks.iter().enumerate() {
        out.push((
            tank.id.clone(),
            run.records.iter().map(|r| r.levels_next[t]).collect(),
        ));
    }
    out
}

/// `mean(|x_ref − x| / |x_ref|) × 100` over samples with `|x_ref| ≥ MAPE_SKIP_BELOW`, and how many
/// samples were skipped; `None` when all were.
pub fn mape_pct(reference: &[f64], other: &[f64]) -> (Option<f64>, usize) {
    let mut sum = 0.0;
    let mut used = 0usize;
    for (r, x) in reference.iter().zip(other) {
        if r.abs() < MAPE_SKIP_BELOW {
            continue;
        }
        sum += (r - x).abs() / r.abs();
        used += 1;
    }
    let skipped = reference.len() - used;
    ((used > 0).then(|| 100.0 * sum / used as f64), skipped)
}

/// `mean(|x_ref − x|) / (max(x_ref) − min(x_ref)) × 100`; `None` for a constant reference.
pub fn nmae_pct(reference: &[f64], other: &[f64]) -> Option<f64> {
    let n = reference.len();
    if n == 0 {
        return None;
    }
    let mae = reference
        .iter()
        .zip(other)
        .map(|(r, x)| (r - x).abs())
        .sum::<f64>()
        / n as f64;
    let (lo, hi) = reference
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let range = hi - lo;
    (range > 1e-12).then(|| 100.0 * mae / range)
}

pub fn summarise(network: &Network, run: &ClosedLoopResult) -> StrategySummary {
    let recs = &run.records;
    let times: Vec<f64> = recs.iter().map(|r| r.solve_time_s).collect();
    let mut status_counts = BTreeMap::new();
    for r in recs {
        *status_counts
            .entry(r.outcome.label().to_string())
            .or_insert(0) += 1;
    }
    let mut max_bound_violation: f64 = 0.0;
    for r in recs {
        for (a, &u) in network.actuators.iter().zip(&r.inputs) {
            max_bound_violation = max_bound_violation
                .max(a.flow_min_m3h - u)
                .max(u - a.flow_max_m3h);
        }
        for (t, &h) in network.tanks.iter().zip(&r.levels_next) {
            max_bound_violation = max_bound_violation
                .max(t.level_min_m - h)
                .max(h - t.level_max_m);
        }
    }
    StrategySummary {
        steps: recs.len(),
        energy_cost_eur: recs.iter().map(|r| r.energy_cost_eur).sum(),
        energy_kwh: recs.iter().map(|r| r.energy_kwh).sum(),
        total_cost: recs.iter().map(|r| r.stage_cost).sum(),
        solve_time_s: TimeStats::of(&times),
        sqp_iterations_mean: recs.iter().map(|r| r.sqp_iterations as f64).sum::<f64>()
            / recs.len().max(1) as f64,
        status_counts,
        fallback_steps: recs.iter().filter(|r| r.outcome.fallback).count(),
        max_mass_balance_residual_m3h: recs
            .iter()
            .map(|r| r.mass_balance_residual_m3h)
            .fold(0.0, f64::max),
        max_bound_violation: max_bound_violation.max(0.0),
        max_band_violation_m: recs
            .iter()
            .flat_map(|r| r.band_violation.iter().copied())
            .fold(0.0, f64::max),
        band_violation_steps: recs
            .iter()
            .filter(|r| r.band_violation.iter().any(|&v| v > 1e-9))
            .count(),
        final_levels_m: network
            .tanks
            .iter()
            .zip(&run.final_levels)
            .map(|(t, &h)| (t.id.clone(), h))
            .collect(),
        mape_vs_none_pct: None,
        mape_skipped_samples: None,
        nmae_vs_none_pct: None,
        time_reduction_vs_none: None,
    }
}

/// Fills the comparison fields of `summary` (a blocked strategy) against the `none` run.
pub fn compare_against_none(
    network: &Network,
    none: &ClosedLoopResult,
    none_summary: &StrategySummary,
    run: &ClosedLoopResult,
    summary: &mut StrategySummary,
) {
    let reference = variable_series(network, none);
    let other = variable_series(network, run);
    let (mut mape, mut skipped, mut nmae) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
    for ((id, r), (_, x)) in reference.iter().zip(&other) {
        let (m, s) = mape_pct(r, x);
        mape.insert(id.clone(), m);
        skipped.insert(id.clone(), s);
        nmae.insert(id.clone(), nmae_pct(r, x));
    }
    summary.mape_vs_none_pct = Some(mape);
    summary.mape_skipped_samples = Some(skipped);
    summary.nmae_vs_none_pct = Some(nmae);
    summary.time_reduction_vs_none =
        Some(1.0 - summary.solve_time_s.mean / none_summary.solve_time_s.mean);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mape_skips_near_zero_reference_samples() {
        let (m, skipped) = mape_pct(&[2.0, 0.0, 4.0], &[1.0, 5.0, 5.0]);
        assert_eq!(skipped, 1);
        assert!((m.unwrap() - 100.0 * (0.5 + 0.25) / 2.0).abs() < 1e-12);
        assert_eq!(mape_pct(&[0.0], &[1.0]), (None, 1));
    }

    #[test]
    fn nmae_normalises_by_the_reference_range() {
        let n = nmae_pct(&[0.0, 10.0], &[1.0, 8.0]).unwrap();
        assert!((n - 100.0 * 1.5 / 10.0).abs() < 1e-12);
        assert_eq!(nmae_pct(&[3.0, 3.0], &[1.0, 2.0]), None);
    }

    #[test]
    fn median_of_even_and_odd_counts() {
        assert_eq!(TimeStats::of(&[3.0, 1.0, 2.0]).median, 2.0);
        assert_eq!(TimeStats::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
    }
}
