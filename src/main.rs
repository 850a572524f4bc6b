//! `wdsmpc`: the command line over the `wdsmpc` library.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use wdsmpc::metrics::{self, StrategySummary};
use wdsmpc::mpc::Mpc;
use wdsmpc::sim::{self, ClosedLoopResult};
use wdsmpc::solver::StartPoint;
use wdsmpc::{config, output, Problem, Strategy};

/// The allocator: mimalloc rather than the system's. With a start of each MPC step on the
/// controller's helper thread, each start of a reference idib step took about a third longer
/// under glibc's allocator than when the two ran one after the other on one thread (a start
/// then allocated some 700 times per step); under mimalloc each takes as long side by side as
/// alone (`docs/performance-log.md`, under the reference network). Built without transparent
/// huge pages (`no_thp`): with them a Barcelona idib loop's peak memory went from 39 MiB
/// (glibc) to 96 MiB, without them to 50 MiB.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod cmd_bench_suite;
mod cmd_generate;
mod cmd_import;
mod cmd_report;
mod parallel_runs;

/// `print!` that ends the program quietly when stdout is closed (e.g. piped into `head`)
/// instead of panicking. Output files are always written before anything is printed.
macro_rules! out {
    ($($arg:tt)*) => {
        write_stdout(&format!($($arg)*))
    };
}

/// `println!` with the same treatment as [`out!`].
macro_rules! outln {
    ($($arg:tt)*) => {
        write_stdout(&format!("{}\n", format!($($arg)*)))
    };
}

#[cfg(feature = "epanet")]
mod cmd_hydraulics;

fn write_stdout(text: &str) {
    use std::io::Write as _;
    if let Err(e) = std::io::stdout().write_all(text.as_bytes()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
    }
}

#[derive(Parser)]
#[command(
    name = "wdsmpc",
    version,
    about = "Economic MPC with move blocking for water distribution systems",
    long_about = "Economic model predictive control of water distribution systems: pump and valve \
                  schedules against a time-varying tariff, with move blocking (ib, dib, idib) to \
                  cut the solve time. Without --config, the embedded reference problem is used."
)]
struct Cli {
    /// Configuration file (TOML); default: the embedded reference problem.
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the embedded default configuration (the reference problem) as TOML.
    DefaultConfig,
    /// Validate a configuration and print what it contains.
    Validate,
    /// Run the closed loop with one strategy and write DIR/<strategy>.csv and DIR/summary.json.
    Run {
        /// none, ib, dib or idib; default: the configuration's strategy.
        #[arg(long)]
        strategy: Option<String>,
        #[arg(long, default_value = "out", value_name = "DIR")]
        out: PathBuf,
        #[command(flatten)]
        report: cmd_report::ReportArgs,
    },
    /// Run the closed loop with several strategies, print the comparison table and write
    /// DIR/summary.json and one DIR/<strategy>.csv per strategy.
    Compare {
        /// Comma-separated strategies; `none` is added when missing (it is the reference).
        #[arg(long, default_value = "none,ib,dib,idib")]
        strategies: String,
        #[arg(long, default_value = "out", value_name = "DIR")]
        out: PathBuf,
        #[command(flatten)]
        report: cmd_report::ReportArgs,
        /// Strategies run side by side (default: 1 when each controller solves its starts on
        /// two threads, else one per core; side by side, a controller's starts share one
        /// thread). The results are the same for any value; only the measured solve times
        /// differ (1 gives undisturbed timings).
        #[arg(long, value_name = "N")]
        jobs: Option<usize>,
    },
    /// Solve the single OCP an operator would ask for now and print it as JSON.
    Plan {
        /// Hour of the scenario the plan starts at (a multiple of the sample time).
        #[arg(long)]
        hour: f64,
        /// Measured levels, e.g. T1=2.8,T2=3.2; default: the scenario's initial levels.
        #[arg(long)]
        levels: Option<String>,
        /// Inputs applied in the previous step, e.g. V1=40,V2=110,P1=90,P2=60;
        /// default: the scenario's input_prev_m3h.
        #[arg(long)]
        prev: Option<String>,
        /// none, ib, dib or idib; default: the configuration's strategy.
        #[arg(long)]
        strategy: Option<String>,
    },
    /// Time one MPC step of each strategy, warm-started in the closed loop and cold, and the
    /// cost of the extra starting points; print a table and write it as JSON.
    Bench {
        /// Comma-separated strategies.
        #[arg(long, default_value = "none,ib,dib,idib")]
        strategies: String,
        /// Closed-loop steps to time (default: the whole simulation).
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, default_value = "out/bench.json", value_name = "FILE")]
        out: PathBuf,
    },
    /// Import an EPANET .inp file as a wdsmpc configuration, with a report of what was lumped,
    /// fitted and approximated.
    Import(cmd_import::ImportArgs),
    /// Write a copy of NET.inp carrying the controller's pump and valve schedule (overriding
    /// controls and rules removed and listed), run it on EPANET and compare with the prediction.
    #[cfg(feature = "epanet")]
    ExportSchedule(cmd_hydraulics::HydraulicArgs),
    /// Closed loop with EPANET as the plant: plan on the flow model from EPANET's tank levels,
    /// set the pumps to follow the plan; compare with the network's own controls.
    #[cfg(feature = "epanet")]
    EpanetLoop(cmd_hydraulics::HydraulicArgs),
    /// Write a synthetic network configuration (valid by construction, the same for the same
    /// seed) to stdout or --out.
    Generate(cmd_generate::GenerateArgs),
    /// Measure per-step time and peak memory across strategies, horizons and network sizes,
    /// each case in a child process with a time budget; print the tables and write JSON.
    BenchSuite(cmd_bench_suite::SuiteArgs),
    /// One case of bench-suite (run by bench-suite in a child process).
    #[command(hide = true)]
    BenchCase(cmd_bench_suite::CaseArgs),
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::DefaultConfig => {
            out!("{}", config::DEFAULT_CONFIG_TOML);
            Ok(())
        }
        Command::Validate => {
            let problem = load(cli.config.as_deref())?;
            let n = &problem.network;
            outln!(
                "valid: network \"{}\" with {} tanks, {} pumps, {} valves, {} junctions, {} demands; \
                 {} steps of {} h, horizon {}, strategy {}",
                n.name,
                n.tanks.len(),
                n.pump_indices().len(),
                n.actuators.len() - n.pump_indices().len(),
                n.junctions.len(),
                n.demands.len(),
                problem.scenario.simulation_steps,
                problem.scenario.sample_time_h,
                problem.controller.horizon,
                problem.controller.strategy
            );
            Ok(())
        }
        Command::Run {
            strategy,
            out,
            report,
        } => {
            let problem = load(cli.config.as_deref())?;
            report.validate(&problem)?;
            let strategy = match strategy {
                Some(s) => Strategy::parse(&s)?,
                None => problem.controller.strategy,
            };
            let run = closed_loop(&problem, strategy)?;
            let summary = metrics::summarise(&problem.network, &run);
            let runs = vec![(run, summary)];
            write_and_print(&out, &problem, &runs, &report)
        }
        Command::Compare {
            strategies,
            out,
            report,
            jobs,
        } => {
            let problem = load(cli.config.as_deref())?;
            report.validate(&problem)?;
            let mut list = parse_strategies(&strategies)?;
            if !list.contains(&Strategy::None) {
                list.insert(0, Strategy::None);
            }
            if jobs == Some(0) {
                bail!("--jobs 0: give at least 1");
            }
            let jobs = jobs.unwrap_or_else(|| parallel_runs::default_jobs(&problem, list.len()));
            let runs = compare(&problem, &list, jobs)?;
            write_and_print(&out, &problem, &runs, &report)
        }
        Command::Plan {
            hour,
            levels,
            prev,
            strategy,
        } => {
            let problem = load(cli.config.as_deref())?;
            let strategy = match strategy {
                Some(s) => Strategy::parse(&s)?,
                None => problem.controller.strategy,
            };
            plan(&problem, strategy, hour, levels.as_deref(), prev.as_deref())
        }
        Command::Bench {
            strategies,
            steps,
            out,
        } => {
            let problem = load(cli.config.as_deref())?;
            bench(&problem, &parse_strategies(&strategies)?, steps, &out)
        }
        Command::Import(args) => cmd_import::run(args, cli.config.as_deref()),
        #[cfg(feature = "epanet")]
        Command::ExportSchedule(args) => {
            cmd_hydraulics::export_schedule(cli.config.as_deref(), &args)
        }
        #[cfg(feature = "epanet")]
        Command::EpanetLoop(args) => cmd_hydraulics::epanet_loop(cli.config.as_deref(), &args),
        Command::Generate(args) => cmd_generate::run(&args),
        Command::BenchSuite(args) => cmd_bench_suite::run(cli.config.as_deref(), &args),
        Command::BenchCase(args) => cmd_bench_suite::run_case(cli.config.as_deref(), &args),
    }
}

fn load(path: Option<&Path>) -> Result<Problem> {
    match path {
        None => Ok(Problem::reference()),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the configuration file {}", p.display()))?;
            Problem::from_toml(&text)
                .with_context(|| format!("in configuration file {}", p.display()))
        }
    }
}

fn parse_strategies(list: &str) -> Result<Vec<Strategy>> {
    let mut out = Vec::new();
    for s in list.split(',').filter(|s| !s.trim().is_empty()) {
        let s = Strategy::parse(s).context("in --strategies")?;
        if !out.contains(&s) {
            out.push(s);
        }
    }
    if out.is_empty() {
        bail!("--strategies is empty: give some of none, ib, dib, idib");
    }
    Ok(out)
}

fn closed_loop(problem: &Problem, strategy: Strategy) -> Result<ClosedLoopResult> {
    let steps = problem.scenario.simulation_steps as u64;
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::with_draw_target(Some(steps), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix:>5} [{bar:40}] {pos}/{len} steps {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(strategy.name());
    let run = sim::run_closed_loop(problem, strategy, |r| {
        bar.set_message(format!("{:.1} ms", 1e3 * r.solve_time_s));
        bar.inc(1);
    })
    .with_context(|| format!("closed loop with strategy {strategy}"))?;
    bar.finish_and_clear();
    Ok(run)
}

/// Runs every strategy (on `jobs` threads; see `parallel_runs`) and fills the comparison
/// against `none`.
fn compare(
    problem: &Problem,
    strategies: &[Strategy],
    jobs: usize,
) -> Result<Vec<(ClosedLoopResult, StrategySummary)>> {
    let mut runs: Vec<(ClosedLoopResult, StrategySummary)> =
        parallel_runs::run_strategies(problem, strategies, jobs)?
            .into_iter()
            .map(|run| {
                let summary = metrics::summarise(&problem.network, &run);
                (run, summary)
            })
            .collect();
    let none_index = runs
        .iter()
        .position(|(r, _)| r.strategy == Strategy::None)
        .expect("none is always run");
    let (none_run, none_summary) = runs[none_index].clone();
    for (run, summary) in runs.iter_mut() {
        if run.strategy != Strategy::None {
            metrics::compare_against_none(&problem.network, &none_run, &none_summary, run, summary);
        }
    }
    Ok(runs)
}

fn print_table(problem: &Problem, runs: &[(ClosedLoopResult, StrategySummary)]) {
    let net = &problem.network;
    let mut header = format!(
        "{:<8} {:>9} {:>9} {:>9} {:>6} {:>10} {:>10}",
        "strategy", "mean ms", "median ms", "reduction", "SQP it", "energy EUR", "total cost"
    );
    for t in &net.tanks {
        header.push_str(&format!(" {:>7}", format!("{} end", t.id)));
    }
    header.push_str("  MAPE vs none %");
    let vars: Vec<String> = net
        .actuators
        .iter()
        .map(|a| a.id.clone())
        .chain(net.tanks.iter().map(|t| t.id.clone()))
        .collect();
    for v in &vars {
        header.push_str(&format!(" {v:>6}"));
    }
    outln!("{header}");
    for (run, s) in runs {
        let reduction = s
            .time_reduction_vs_none
            .map_or("-".to_string(), |r| format!("{:.1}%", 100.0 * r));
        let mut line = format!(
            "{:<8} {:>9.3} {:>9.3} {:>9} {:>6.1} {:>10.3} {:>10.3}",
            run.strategy.name(),
            1e3 * s.solve_time_s.mean,
            1e3 * s.solve_time_s.median,
            reduction,
            s.sqp_iterations_mean,
            s.energy_cost_eur,
            s.total_cost
        );
        for t in &net.tanks {
            line.push_str(&format!(" {:>7.3}", s.final_levels_m[&t.id]));
        }
        line.push_str(&" ".repeat(16));
        for v in &vars {
            line.push_str(&format!(
                " {:>6}",
                percent_cell(s.mape_vs_none_pct.as_ref(), v)
            ));
        }
        outln!("{line}");
    }
    if runs.iter().any(|(_, s)| s.nmae_vs_none_pct.is_some()) {
        let mut line = format!("{:<8} {:>25}", "", "NMAE vs none % (range-normalised)");
        for v in &vars {
            line.push_str(&format!(" {v:>6}"));
        }
        outln!("{line}");
        for (run, s) in runs.iter().filter(|(_, s)| s.nmae_vs_none_pct.is_some()) {
            let mut line = format!("{:<8} {:>25}", run.strategy.name(), "");
            for v in &vars {
                line.push_str(&format!(
                    " {:>6}",
                    percent_cell(s.nmae_vs_none_pct.as_ref(), v)
                ));
            }
            outln!("{line}");
        }
    }
    for (run, s) in runs {
        let not_converged: usize = s
            .status_counts
            .iter()
            .filter(|(k, _)| k.as_str() != "converged")
            .map(|(_, v)| v)
            .sum();
        if not_converged > 0 {
            outln!(
                "warning: {}: {} of {} steps did not converge ({:?})",
                run.strategy,
                not_converged,
                s.steps,
                s.status_counts
            );
        }
        if s.band_violation_steps > 0 {
            outln!(
                "warning: {}: the safety band was violated at {} steps (at most {:.3} m)",
                run.strategy,
                s.band_violation_steps,
                s.max_band_violation_m
            );
        }
        if let Some(skipped) = &s.mape_skipped_samples {
            let skipped: Vec<String> = skipped
                .iter()
                .filter(|(_, &n)| n > 0)
                .map(|(k, n)| format!("{k}: {n}"))
                .collect();
            if !skipped.is_empty() {
                outln!(
                    "note: {}: MAPE skipped samples where |none| < {} ({})",
                    run.strategy,
                    metrics::MAPE_SKIP_BELOW,
                    skipped.join(", ")
                );
            }
        }
    }
}

/// A table cell for a per-variable percentage: `-` without a comparison, `n/a` where the metric
/// is undefined (every sample skipped, or a constant reference).
fn percent_cell(values: Option<&BTreeMap<String, Option<f64>>>, var: &str) -> String {
    match values {
        None => "-".to_string(),
        Some(m) => m
            .get(var)
            .copied()
            .flatten()
            .map_or("n/a".to_string(), |x| format!("{x:.2}")),
    }
}

/// The end of `run` and `compare`: the result files, then the report, then the table (files
/// first, so that a closed stdout loses nothing).
fn write_and_print(
    out: &Path,
    problem: &Problem,
    runs: &[(ClosedLoopResult, StrategySummary)],
    report: &cmd_report::ReportArgs,
) -> Result<()> {
    let files = output::write_run_files(out, problem, runs)
        .with_context(|| format!("writing the results to {}", out.display()))?;
    let written = report.write(out, problem, runs)?;
    print_table(problem, runs);
    print_written(&files);
    out!("{}", cmd_report::describe(&written));
    Ok(())
}

fn print_written(files: &[PathBuf]) {
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    outln!("wrote {}", names.join(", "));
}

/// Parses `ID=value,ID=value` against the known ids (in order); missing ids take `default`.
fn parse_assignments(
    flag: &str,
    text: Option<&str>,
    ids: &[&str],
    default: &[f64],
) -> Result<Vec<f64>> {
    let mut values = default.to_vec();
    let Some(text) = text else {
        return Ok(values);
    };
    for item in text.split(',').filter(|s| !s.trim().is_empty()) {
        let Some((id, value)) = item.split_once('=') else {
            bail!("{flag}: \"{item}\" is not ID=VALUE (e.g. {}=1.0)", ids[0]);
        };
        let Some(i) = ids.iter().position(|k| *k == id.trim()) else {
            bail!(
                "{flag}: unknown id \"{}\"; known: {}",
                id.trim(),
                ids.join(", ")
            );
        };
        let v: f64 = value
            .trim()
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .with_context(|| {
                format!(
                    "{flag}: {}=\"{}\" is not a finite number",
                    id.trim(),
                    value.trim()
                )
            })?;
        values[i] = v;
    }
    Ok(values)
}

fn plan(
    problem: &Problem,
    strategy: Strategy,
    hour: f64,
    levels: Option<&str>,
    prev: Option<&str>,
) -> Result<()> {
    let net = &problem.network;
    let sc = &problem.scenario;
    let step_f = hour / sc.sample_time_h;
    if !hour.is_finite() || hour < 0.0 || (step_f - step_f.round()).abs() > 1e-9 {
        bail!(
            "--hour {hour}: must be a non-negative multiple of the sample time {} h",
            sc.sample_time_h
        );
    }
    let k = step_f.round() as usize;
    let last = sc
        .available_steps()
        .saturating_sub(problem.controller.horizon);
    if k > last {
        bail!(
            "--hour {hour}: the horizon of {} steps would run past the scenario's data ({} steps); \
             the latest start is hour {}",
            problem.controller.horizon,
            sc.available_steps(),
            last as f64 * sc.sample_time_h
        );
    }
    let tank_ids: Vec<&str> = net.tanks.iter().map(|t| t.id.as_str()).collect();
    let input_ids: Vec<&str> = net.actuators.iter().map(|a| a.id.as_str()).collect();
    let h0 = parse_assignments("--levels", levels, &tank_ids, &sc.initial_levels_m)?;
    for (t, &h) in net.tanks.iter().zip(&h0) {
        if h < t.level_min_m || h > t.level_max_m {
            bail!(
                "--levels {}={h}: outside the tank's physical bounds [{}, {}] m",
                t.id,
                t.level_min_m,
                t.level_max_m
            );
        }
    }
    let u_prev = parse_assignments("--prev", prev, &input_ids, &sc.input_prev_m3h)?;
    let mut mpc = Mpc::new(net, sc.sample_time_h, &problem.controller, strategy)?;
    let data = mpc.data_at(sc, k, &h0, &u_prev)?;
    let step = mpc.step(data);
    let json = output::plan_json(problem, strategy, &step);
    outln!("{}", serde_json::to_string_pretty(&json)?);
    Ok(())
}

/// One timed case of the benchmark.
#[derive(serde::Serialize)]
struct BenchRow {
    strategy: String,
    mode: String,
    starts: Vec<&'static str>,
    steps: usize,
    median_ms: f64,
    mean_ms: f64,
    max_ms: f64,
    sqp_iterations_mean: f64,
    converged: usize,
    total_cost: f64,
}

fn bench(
    problem: &Problem,
    strategies: &[Strategy],
    steps: Option<usize>,
    out: &Path,
) -> Result<()> {
    let mut problem = problem.clone();
    if let Some(n) = steps {
        if n == 0 || n > problem.scenario.simulation_steps {
            bail!(
                "--steps {n}: must be between 1 and the simulation length {}",
                problem.scenario.simulation_steps
            );
        }
        problem.scenario.simulation_steps = n;
    }
    let configured: Vec<StartPoint> = problem.controller.solver.starts.clone();
    let mut warm_only = problem.clone();
    warm_only.controller.solver.starts = vec![StartPoint::Warm];
    let mut rows: Vec<BenchRow> = Vec::new();
    let clock = Instant::now();
    for &s in strategies {
        // Warm, in the closed loop, with the configured starts and with the warm start alone.
        for (mode, p) in [
            ("warm (closed loop)", &problem),
            ("warm only, 1 start", &warm_only),
        ] {
            let run = closed_loop(p, s)?;
            let summary = metrics::summarise(&p.network, &run);
            let times: Vec<f64> = run.records.iter().map(|r| r.solve_time_s).collect();
            let iterations: Vec<usize> = run.records.iter().map(|r| r.sqp_iterations).collect();
            let converged = run
                .records
                .iter()
                .filter(|r| r.outcome.label() == "converged")
                .count();
            rows.push(bench_row(
                s,
                mode,
                &p.controller.solver.starts,
                &times,
                &iterations,
                converged,
                summary.total_cost,
            ));
            if mode.starts_with("warm (") {
                // Cold: the same states, every step solved by a fresh controller.
                let mut mpc = Mpc::new(&p.network, p.scenario.sample_time_h, &p.controller, s)?;
                let mut cold_times = Vec::new();
                let mut cold_iters = Vec::new();
                let mut converged = 0;
                for r in &run.records {
                    mpc.reset();
                    let u_prev = if r.step == 0 {
                        p.scenario.input_prev_m3h.clone()
                    } else {
                        run.records[r.step - 1].inputs.clone()
                    };
                    let data = mpc.data_at(&p.scenario, r.step, &r.levels, &u_prev)?;
                    let st = mpc.step(data);
                    cold_times.push(st.result.info.solve_time_s);
                    cold_iters.push(st.result.info.iterations);
                    converged += usize::from(st.outcome.label() == "converged");
                }
                rows.push(bench_row(
                    s,
                    "cold (fresh controller)",
                    &configured,
                    &cold_times,
                    &cold_iters,
                    converged,
                    f64::NAN,
                ));
            }
        }
    }
    outln!(
        "{:<6} {:<24} {:<16} {:>10} {:>10} {:>10} {:>7} {:>9} {:>11}",
        "strat",
        "mode",
        "starts",
        "median ms",
        "mean ms",
        "max ms",
        "SQP it",
        "converged",
        "total cost"
    );
    for r in &rows {
        outln!(
            "{:<6} {:<24} {:<16} {:>10.3} {:>10.3} {:>10.3} {:>7.1} {:>5}/{:<3} {:>11}",
            r.strategy,
            r.mode,
            r.starts.join("+"),
            r.median_ms,
            r.mean_ms,
            r.max_ms,
            r.sqp_iterations_mean,
            r.converged,
            r.steps,
            if r.total_cost.is_finite() {
                format!("{:.3}", r.total_cost)
            } else {
                "-".into()
            }
        );
    }
    let ratios = bench_ratios(&rows);
    for (k, v) in &ratios {
        outln!("{k}: {v:.3}");
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let json = serde_json::json!({
        "wdsmpc_version": env!("CARGO_PKG_VERSION"),
        "wall_time_s": clock.elapsed().as_secs_f64(),
        "rows": rows,
        "ratios": ratios,
    });
    output::write_atomic(out, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    outln!("wrote {}", out.display());
    Ok(())
}

/// One bench row from the per-step solve times, SQP iterations and convergence of a sequence of
/// steps.
fn bench_row(
    s: Strategy,
    mode: &str,
    starts: &[StartPoint],
    times: &[f64],
    iterations: &[usize],
    converged: usize,
    total_cost: f64,
) -> BenchRow {
    let stats = metrics::TimeStats::of(times);
    BenchRow {
        strategy: s.name().into(),
        mode: mode.into(),
        starts: starts.iter().map(|x| x.name()).collect(),
        steps: times.len(),
        median_ms: 1e3 * stats.median,
        mean_ms: 1e3 * stats.mean,
        max_ms: 1e3 * stats.max,
        sqp_iterations_mean: iterations.iter().sum::<usize>() as f64
            / iterations.len().max(1) as f64,
        converged,
        total_cost,
    }
}

/// Ratios measured in this one run: each strategy's median warm step time against `none`'s,
/// and the time factor of the extra starting points.
fn bench_ratios(rows: &[BenchRow]) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let find = |s: &str, m: &str| {
        rows.iter()
            .find(|r| r.strategy == s && r.mode.starts_with(m))
    };
    if let Some(none) = find("none", "warm (") {
        for r in rows
            .iter()
            .filter(|r| r.mode.starts_with("warm (") && r.strategy != "none")
        {
            out.insert(
                format!("median time {} / none (warm, closed loop)", r.strategy),
                r.median_ms / none.median_ms,
            );
            out.insert(
                format!("mean time reduction {} vs none", r.strategy),
                1.0 - r.mean_ms / none.mean_ms,
            );
        }
    }
    for r in rows.iter().filter(|r| r.mode.starts_with("warm (")) {
        if let Some(single) = find(&r.strategy, "warm only") {
            out.insert(
                format!(
                    "multistart time factor {} (all starts / warm only)",
                    r.strategy
                ),
                r.mean_ms / single.mean_ms,
            );
            out.insert(
                format!(
                    "multistart total cost gain {} (warm only − all starts)",
                    r.strategy
                ),
                single.total_cost - r.total_cost,
            );
        }
    }
    out
}
