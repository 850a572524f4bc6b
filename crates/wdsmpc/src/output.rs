//! Output files of a run: one CSV per strategy (a row per closed-loop step), `summary.json`
//! (the comparison), and the JSON of a single plan.
//!
//! Files are written to a temporary name and renamed into place, so a file that exists is
//! complete.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io;
use std::path::Path;

use serde::Serialize;

use crate::config::Problem;
use crate::metrics::StrategySummary;
use crate::mpc::MpcStep;
use crate::network::Network;
use crate::sim::ClosedLoopResult;

/// Writes `contents` to `path` atomically (temporary file in the same folder, then rename).
pub fn write_atomic(path: &Path, contents: &[u8]) -> io::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let tmp = path.with_file_name(format!(".{name}.partial"));
    std::fs::write(&tmp, contents)?;
    std::fs::rename(&tmp, path)
}

/// The CSV of one closed-loop run.
pub fn strategy_csv(network: &Network, run: &ClosedLoopResult) -> String {
    let mut out = String::new();
    let mut header = vec!["step".to_string(), "hour".to_string()];
    header.extend(network.tanks.iter().map(|t| format!("h_{}", t.id)));
    header.extend(network.tanks.iter().map(|t| format!("h_end_{}", t.id)));
    header.extend(network.actuators.iter().map(|a| format!("q_{}", a.id)));
    header.extend(network.demands.iter().map(|d| format!("d_{}", d.id)));
    header.extend(
        [
            "tariff",
            "energy_kwh",
            "energy_cost_eur",
            "stage_cost",
            "solve_time_s",
            "sqp_iterations",
            "qp_iterations",
            "qp_rescues",
            "kkt_residual",
            "mass_balance_residual_m3h",
            "status",
        ]
        .map(String::from),
    );
    out.push_str(&header.join(","));
    out.push('\n');
    for r in &run.records {
        let mut fields: Vec<String> = vec![r.step.to_string(), r.hour.to_string()];
        fields.extend(r.levels.iter().map(|v| v.to_string()));
        fields.extend(r.levels_next.iter().map(|v| v.to_string()));
        fields.extend(r.inputs.iter().map(|v| v.to_string()));
        fields.extend(r.demands.iter().map(|v| v.to_string()));
        fields.extend([
            r.tariff.to_string(),
            r.energy_kwh.to_string(),
            r.energy_cost_eur.to_string(),
            r.stage_cost.to_string(),
            r.solve_time_s.to_string(),
            r.sqp_iterations.to_string(),
            r.qp_iterations.to_string(),
            r.qp_rescues.to_string(),
            r.kkt_residual.to_string(),
            r.mass_balance_residual_m3h.to_string(),
            r.outcome.label().to_string(),
        ]);
        let _ = writeln!(out, "{}", fields.join(","));
    }
    out
}

/// A fallback step, for `summary.json`.
#[derive(Serialize)]
struct FallbackNote<'a> {
    step: usize,
    reason: &'a str,
}

#[derive(Serialize)]
struct StrategyEntry<'a> {
    #[serde(flatten)]
    summary: &'a StrategySummary,
    fallbacks: Vec<FallbackNote<'a>>,
}

/// `summary.json`: the problem in brief and, under `strategies.<name>`, each run's summary.
pub fn summary_json(
    problem: &Problem,
    runs: &[(ClosedLoopResult, StrategySummary)],
) -> serde_json::Value {
    let c = &problem.controller;
    let strategies: BTreeMap<&str, StrategyEntry> = runs
        .iter()
        .map(|(run, summary)| {
            let fallbacks = run
                .records
                .iter()
                .filter_map(|r| {
                    r.outcome.reason.as_deref().map(|reason| FallbackNote {
                        step: r.step,
                        reason,
                    })
                })
                .collect();
            (run.strategy.name(), StrategyEntry { summary, fallbacks })
        })
        .collect();
    serde_json::json!({
        "wdsmpc_version": env!("CARGO_PKG_VERSION"),
        "problem": {
            "network": problem.network.name,
            "tanks": problem.network.tanks.iter().map(|t| &t.id).collect::<Vec<_>>(),
            "inputs": problem.network.actuators.iter().map(|a| &a.id).collect::<Vec<_>>(),
            "demands": problem.network.demands.iter().map(|d| &d.id).collect::<Vec<_>>(),
            "sample_time_h": problem.scenario.sample_time_h,
            "simulation_steps": problem.scenario.simulation_steps,
            "horizon": c.horizon,
            "block_lengths": c.block_lengths,
            "kkt_tolerance": c.solver.kkt_tolerance,
            "starts": c.solver.starts.iter().map(|s| s.name()).collect::<Vec<_>>(),
        },
        "strategies": strategies,
    })
}

/// Writes `DIR/<strategy>.csv` for every run and `DIR/summary.json`.
pub fn write_run_files(
    dir: &Path,
    problem: &Problem,
    runs: &[(ClosedLoopResult, StrategySummary)],
) -> io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut written = Vec::new();
    for (run, _) in runs {
        let path = dir.join(format!("{}.csv", run.strategy.name()));
        write_atomic(&path, strategy_csv(&problem.network, run).as_bytes())?;
        written.push(path);
    }
    let path = dir.join("summary.json");
    let json =
        serde_json::to_string_pretty(&summary_json(problem, runs)).expect("summary serialises");
    write_atomic(&path, json.as_bytes())?;
    written.push(path);
    Ok(written)
}

fn keyed<'a>(ids: impl Iterator<Item = &'a String>, values: &[f64]) -> BTreeMap<String, f64> {
    ids.cloned().zip(values.iter().copied()).collect()
}

/// The JSON of one plan, as `wdsmpc plan` prints it.
pub fn plan_json(
    problem: &Problem,
    strategy: crate::Strategy,
    step: &MpcStep,
) -> serde_json::Value {
    let net = &problem.network;
    let plan = &step.plan;
    let ts = problem.scenario.sample_time_h;
    let steps: Vec<serde_json::Value> = (0..plan.inputs.len())
        .map(|j| {
            serde_json::json!({
                "step": plan.start_step + j,
                "hour": (plan.start_step + j) as f64 * ts,
                "inputs_m3h": keyed(net.actuators.iter().map(|a| &a.id), &plan.inputs[j]),
                "levels_after_m": keyed(net.tanks.iter().map(|t| &t.id), &plan.levels[j]),
                "demands_m3h": keyed(net.demands.iter().map(|d| &d.id), &plan.demands[j]),
                "tariff_eur_per_kwh": plan.tariff[j],
            })
        })
        .collect();
    let info = &step.result.info;
    serde_json::json!({
        "strategy": strategy.name(),
        "start_step": plan.start_step,
        "hour": plan.start_step as f64 * ts,
        "status": step.outcome.label(),
        "sqp_status": step.result.status.name(),
        "fallback_reason": step.outcome.reason,
        "iterations": info.iterations,
        "qp_iterations": info.qp_iterations,
        "qp_rescues": info.qp_rescues,
        "sqp_fallbacks": info.sqp_fallbacks,
        "interior_point_continuations": info.interior_point_continuations,
        "kkt_residual": plan.kkt.max(),
        "kkt": plan.kkt,
        "objective": plan.objective,
        "objective_parts": plan.parts,
        "solve_time_s": info.solve_time_s,
        "starts": info.starts,
        "apply_now_m3h": keyed(net.actuators.iter().map(|a| &a.id), &step.input),
        "steps": steps,
    })
}
