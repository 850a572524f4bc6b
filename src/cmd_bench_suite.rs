//! `wdsmpc bench-suite`: the measurement tables of issue 4, each case in a child process.
//!
//! A case is a network (the configuration's, `reference` by default, or a generated one), a
//! horizon and a strategy. It runs as `wdsmpc bench-case ...` (a hidden subcommand of this same
//! binary) so that its peak memory (VmHWM, read from `/proc/self/status` at its end) is its own,
//! and so that a case that exceeds its time budget or the memory cap can be stopped from outside.
//! The child runs the closed loop from the scenario's start for `--steps` steps and reports each
//! step on a line of JSON as it ends; it stops by itself between steps once the budget is spent,
//! but not before it has run [`STEPS_BEFORE_BUDGET`] steps (the cold first step and one warm
//! step, which the medians need). The parent kills it when no step has ended for
//! `1.5 × budget + 5 s` (a step that does not end), or when its resident memory passes the cap.
//! A case cut short keeps the steps it measured and says so.
//!
//! Per-step figures are wall times of the controller's whole step (forecast, OCP instance,
//! SQP from every starting point), warm-started: step 0 (no previous plan) is reported apart
//! as `first`, and the median and max are over steps 1…
//!
//! Before and after each case the parent times a fixed piece of work, the [`MachineProbe`]. On
//! a shared machine the same code's medians move by a factor of two or more within minutes; the
//! probe shows where a run's machine changed. It is no correction factor: the cases are slowed
//! by other amounts than the probe.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};

use wdsmpc::generate::{self, GenerateSettings};
use wdsmpc::model::{JunctionBalance, TankDynamics};
use wdsmpc::mpc::Mpc;
use wdsmpc::{output, ConfigSpec, Problem, Strategy};

/// The networks of the suite.
const NETWORK_SCALING_TANKS: [usize; 5] = [2, 8, 32, 63, 128];
const HORIZONS: [usize; 4] = [24, 48, 96, 168];
const BARCELONA_TANKS: usize = 63;

#[derive(Args, Debug)]
pub struct SuiteArgs {
    /// Comma-separated groups (strategies, horizon, network, all) or case ids such as
    /// barcelona/np24/idib, reference/np168/none, tanks8/np24/none.
    #[arg(long, default_value = "all")]
    cases: String,
    /// Closed-loop steps per case, from the scenario's start (step 0 is the cold start; the
    /// statistics are over the rest). A day by default: the early hours are not typical.
    #[arg(long, default_value_t = 24)]
    steps: usize,
    /// Time budget per case [s]; a case still running then is cut short and marked (after its
    /// first two steps, the cold one and a warm one, whatever they take). A step that runs
    /// for 1.5 × budget + 5 s is stopped and marked `killed (budget)`.
    #[arg(long, default_value_t = 60.0)]
    budget_s: f64,
    /// Resident memory [MiB] above which a case is stopped and marked (at least 1).
    #[arg(long, default_value_t = 4096)]
    mem_cap_mib: u64,
    /// Seed of the generated networks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the cases that would run, and exit.
    #[arg(long)]
    list: bool,
    #[arg(long, default_value = "out/bench-suite.json", value_name = "FILE")]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct CaseArgs {
    /// `reference` (the configuration) or `tanksN` (a generated network of N tanks).
    #[arg(long)]
    network: String,
    #[arg(long)]
    horizon: usize,
    #[arg(long)]
    strategy: String,
    #[arg(long)]
    steps: usize,
    #[arg(long)]
    budget_s: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// One case: which network, horizon and strategy.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Case {
    /// `reference` or the number of tanks of a generated network.
    tanks: Option<usize>,
    horizon: usize,
    strategy: Strategy,
}

impl Case {
    fn network_label(&self) -> String {
        match self.tanks {
            None => "reference".into(),
            Some(BARCELONA_TANKS) => "barcelona".into(),
            Some(t) => format!("tanks{t}"),
        }
    }

    fn network_arg(&self) -> String {
        match self.tanks {
            None => "reference".into(),
            Some(t) => format!("tanks{t}"),
        }
    }

    fn id(&self) -> String {
        format!(
            "{}/np{}/{}",
            self.network_label(),
            self.horizon,
            self.strategy
        )
    }
}

fn parse_network(text: &str) -> Result<Option<usize>> {
    match text {
        "reference" => Ok(None),
        "barcelona" => Ok(Some(BARCELONA_TANKS)),
        t => match t
            .strip_prefix("tanks")
            .and_then(|n| n.parse::<usize>().ok())
        {
            Some(n) if n >= 1 => Ok(Some(n)),
            _ => bail!("network \"{t}\": expected reference, barcelona or tanksN (N >= 1)"),
        },
    }
}

/// The cases of each group, in the order they run.
fn group(name: &str) -> Option<Vec<Case>> {
    let case = |tanks, horizon, strategy| Case {
        tanks,
        horizon,
        strategy,
    };
    let nets = [None, Some(BARCELONA_TANKS)];
    let pair = [Strategy::None, Strategy::Idib];
    match name {
        "strategies" => Some(
            nets.iter()
                .flat_map(|&n| Strategy::ALL.map(|s| case(n, 24, s)))
                .collect(),
        ),
        "horizon" => Some(
            nets.iter()
                .flat_map(|&n| {
                    HORIZONS
                        .iter()
                        .flat_map(move |&h| pair.map(|s| case(n, h, s)))
                })
                .collect(),
        ),
        "network" => Some(
            NETWORK_SCALING_TANKS
                .iter()
                .flat_map(|&t| pair.map(|s| case(Some(t), 24, s)))
                .collect(),
        ),
        _ => None,
    }
}

fn select_cases(text: &str) -> Result<Vec<Case>> {
    let mut out: Vec<Case> = Vec::new();
    let mut push = |c: Case| {
        if !out.contains(&c) {
            out.push(c);
        }
    };
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        if item == "all" {
            for g in ["strategies", "horizon", "network"] {
                group(g).into_iter().flatten().for_each(&mut push);
            }
        } else if let Some(cases) = group(item) {
            cases.into_iter().for_each(&mut push);
        } else {
            let parts: Vec<&str> = item.split('/').collect();
            let [net, np, strategy] = parts[..] else {
                bail!(
                    "--cases: \"{item}\" is neither a group (strategies, horizon, network, all) \
                     nor a case id NETWORK/npH/STRATEGY (e.g. barcelona/np24/idib)"
                );
            };
            let horizon = np
                .strip_prefix("np")
                .and_then(|h| h.parse::<usize>().ok())
                .filter(|&h| h >= 1)
                .with_context(|| format!("--cases: \"{np}\" in \"{item}\" is not npH (H >= 1)"))?;
            push(Case {
                tanks: parse_network(net).with_context(|| format!("--cases: in \"{item}\""))?,
                horizon,
                strategy: Strategy::parse(strategy)
                    .with_context(|| format!("--cases: in \"{item}\""))?,
            });
        }
    }
    if out.is_empty() {
        bail!("--cases is empty: give groups (strategies, horizon, network, all) or case ids");
    }
    Ok(out)
}

/// The problem of one case: `steps` closed-loop steps, the horizon and block lengths of the case.
fn case_problem(
    config: Option<&Path>,
    tanks: Option<usize>,
    horizon: usize,
    strategy: Strategy,
    steps: usize,
    seed: u64,
) -> Result<Problem> {
    let spec = match tanks {
        Some(t) => {
            let settings = GenerateSettings {
                horizon,
                simulation_hours: steps,
                strategy,
                ..GenerateSettings::scaled(t, seed)
            };
            generate::generate(&settings).context("generating the network")?
        }
        None => {
            let mut spec = match config {
                None => ConfigSpec::reference(),
                Some(p) => {
                    let text = std::fs::read_to_string(p).with_context(|| {
                        format!("cannot read the configuration file {}", p.display())
                    })?;
                    ConfigSpec::from_toml(&text)
                        .with_context(|| format!("in configuration file {}", p.display()))?
                }
            };
            let ts = spec.scenario.sample_time_h;
            spec.scenario.simulation_hours = steps as f64 * ts;
            spec.controller.horizon = horizon;
            spec.controller.blocking.strategy = strategy;
            spec.controller.blocking.uniform = None;
            spec.controller.blocking.lengths =
                (strategy != Strategy::None).then(|| generate::scaled_block_lengths(horizon));
            // Repeat the day multipliers when the horizon reaches past them.
            let per_day = (24.0 / ts).round().max(1.0) as usize;
            let days = (steps + horizon - 1).div_ceil(per_day);
            let m = spec.scenario.day_multipliers.clone();
            if !m.is_empty() {
                spec.scenario.day_multipliers =
                    (0..days.max(m.len())).map(|d| m[d % m.len()]).collect();
            }
            spec
        }
    };
    Problem::try_from(spec).with_context(|| match (tanks, config) {
        (None, Some(p)) => format!(
            "in configuration file {}, with the case's horizon, strategy and steps applied",
            p.display()
        ),
        _ => "the case's configuration is invalid".to_string(),
    })
}

/// What the child reports, one JSON object a line.
#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
enum Event {
    Setup {
        setup_s: f64,
        tanks: usize,
        inputs: usize,
        free_inputs: usize,
        decision_variables: usize,
        block_lengths: Option<Vec<usize>>,
    },
    Step {
        step: usize,
        step_s: f64,
        solve_s: f64,
        sqp_iterations: usize,
        /// Per start (`warm`, `hold`, ...), its iterations in this step (the interior point's
        /// and, where the step went on to the SQP, the SQP's).
        start_iterations: BTreeMap<String, usize>,
        /// The start whose plan the step kept.
        kept_start: String,
        status: String,
        band_violation_m: f64,
    },
    End {
        cut_short: bool,
        peak_rss_kib: Option<u64>,
        wall_s: f64,
    },
}

fn emit(event: &Event) {
    let line = serde_json::to_string(event).expect("events serialise");
    crate::write_stdout(&format!("{line}\n"));
}

/// `VmHWM` (or another `Vm*` line) of a process's `/proc/<pid>/status`, in KiB.
fn proc_status_kib(pid: Option<u32>, key: &str) -> Option<u64> {
    let path = match pid {
        Some(p) => format!("/proc/{p}/status"),
        None => "/proc/self/status".to_string(),
    };
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
}

/// The steps a case runs whatever its budget: the cold first step and one warm step, so that
/// a case whose first step alone takes the budget (Barcelona at Np = 168 without blocking,
/// some 70 s) still has a warm median and its target cell a figure.
const STEPS_BEFORE_BUDGET: usize = 2;

/// The longest closed loop a case runs: some eleven years of hourly steps, far beyond what a
/// benchmark needs, and small enough that the scenario's data for it fit in memory.
const MAX_STEPS: usize = 100_000;

/// `--steps` from 2 (the cold step and one warm step) to [`MAX_STEPS`].
fn check_steps(steps: usize) -> Result<()> {
    if steps < 2 {
        bail!("--steps {steps}: at least 2 (step 0 is the cold start; the statistics are over the warm steps)");
    }
    if steps > MAX_STEPS {
        bail!("--steps {steps}: at most {MAX_STEPS}");
    }
    Ok(())
}

/// The hidden `bench-case` subcommand: one case, reported on stdout as JSON lines.
pub fn run_case(config: Option<&Path>, args: &CaseArgs) -> Result<()> {
    let clock = Instant::now();
    let strategy = Strategy::parse(&args.strategy)?;
    let tanks = parse_network(&args.network)?;
    check_steps(args.steps)?;
    let problem = case_problem(config, tanks, args.horizon, strategy, args.steps, args.seed)?;
    let (net, sc) = (&problem.network, &problem.scenario);
    let mut mpc = Mpc::new(net, sc.sample_time_h, &problem.controller, strategy)?;
    emit(&Event::Setup {
        setup_s: clock.elapsed().as_secs_f64(),
        tanks: net.n_tanks(),
        inputs: net.n_inputs(),
        free_inputs: JunctionBalance::new(net).n_free(),
        decision_variables: mpc.n_variables(),
        block_lengths: problem.controller.block_lengths.clone(),
    });
    let plant = TankDynamics::new(net, sc.sample_time_h);
    let mut levels = sc.initial_levels_m.clone();
    let mut u_prev = sc.input_prev_m3h.clone();
    let mut cut_short = false;
    for k in 0..sc.simulation_steps {
        if k >= STEPS_BEFORE_BUDGET && clock.elapsed().as_secs_f64() >= args.budget_s {
            cut_short = true;
            break;
        }
        let t0 = Instant::now();
        let data = mpc.data_at(sc, k, &levels, &u_prev)?;
        let demands = data.demands[0].clone();
        let step = mpc.step(data);
        let step_s = t0.elapsed().as_secs_f64();
        let next = plant.rk4_step(&levels, &step.input, &demands);
        let mut start_iterations = BTreeMap::new();
        for report in &step.result.info.starts {
            *start_iterations
                .entry(report.start.name().to_string())
                .or_default() += report.iterations;
        }
        emit(&Event::Step {
            step: k,
            step_s,
            solve_s: step.result.info.solve_time_s,
            sqp_iterations: step.result.info.iterations,
            start_iterations,
            kept_start: step.result.start.name().to_string(),
            status: step.outcome.label().to_string(),
            band_violation_m: net
                .tanks
                .iter()
                .zip(&next)
                .map(|(t, &h)| t.band_violation_m(h))
                .fold(0.0, f64::max),
        });
        levels = next;
        u_prev = step.input;
    }
    emit(&Event::End {
        cut_short,
        peak_rss_kib: proc_status_kib(None, "VmHWM:"),
        wall_s: clock.elapsed().as_secs_f64(),
    });
    Ok(())
}

/// One measured case, as the table and the JSON show it.
#[derive(Debug, Serialize)]
struct CaseResult {
    id: String,
    network: String,
    tanks: Option<usize>,
    inputs: Option<usize>,
    free_inputs: Option<usize>,
    decision_variables: Option<usize>,
    horizon: usize,
    strategy: String,
    block_lengths: Option<Vec<usize>>,
    steps_requested: usize,
    steps_done: usize,
    /// `complete`, `cut short (budget)`, `killed (budget)`, `killed (memory cap)` or `error`.
    state: String,
    error: Option<String>,
    setup_s: Option<f64>,
    first_step_ms: Option<f64>,
    /// Over the warm steps (1…).
    median_ms: Option<f64>,
    max_ms: Option<f64>,
    median_solve_ms: Option<f64>,
    sqp_iterations_mean: Option<f64>,
    /// Per start, its iterations summed over the steps.
    iterations_by_start: BTreeMap<String, usize>,
    /// Per step the most iterations of one start, summed over the steps: what the steps wait
    /// for when the starts run side by side.
    slowest_start_iterations: usize,
    /// Per start, the steps that kept its plan.
    steps_kept_by_start: BTreeMap<String, usize>,
    status_counts: BTreeMap<String, usize>,
    max_band_violation_m: f64,
    peak_rss_mib: Option<f64>,
    wall_s: f64,
    /// [`MachineProbe`] just before the case and just after it, ms.
    machine_probe_ms: Option<f64>,
    machine_probe_after_ms: Option<f64>,
    step_ms: Vec<f64>,
}

/// The probe's matrix: a banded symmetric positive definite matrix of this order ...
const PROBE_ORDER: usize = 10_000;
/// ... with these offsets below the diagonal (a few short ones, as a horizon's stages couple
/// their neighbours, and one long one).
const PROBE_OFFSETS: [usize; 4] = [1, 2, 7, 24];
/// Timed rounds of the probe (the median is reported), each a factorisation and solves.
const PROBE_ROUNDS: usize = 7;
const PROBE_SOLVES: usize = 4;

/// A fixed piece of work, timed before and after each case: a numeric factorisation of a fixed
/// sparse matrix by the supernodal `LDLᵀ` of the interior point's Newton systems and
/// [`PROBE_SOLVES`] solves with it, as an interior-point iteration does. The same code and input
/// every time, so a change in its figure is the machine's. The matrix and its symbolic analysis
/// are made once per run.
struct MachineProbe {
    ldl: wdsmpc::solver::ldl::SupernodalLdl,
    values: Vec<f64>,
    rhs: Vec<f64>,
    x: Vec<f64>,
}

impl MachineProbe {
    /// `None` if the fixed matrix fails its analysis (it does not).
    fn new() -> Option<Self> {
        use wdsmpc::solver::ldl::{PivotRegularisation, SupernodalLdl};
        let n = PROBE_ORDER;
        let (mut colptr, mut rowval, mut values) = (vec![0], Vec::new(), Vec::new());
        for c in 0..n {
            for &offset in PROBE_OFFSETS.iter().rev() {
                if c >= offset {
                    rowval.push(c - offset);
                    values.push(-1.0 / (offset as f64 + 1.0));
                }
            }
            rowval.push(c);
            values.push(4.0);
            colptr.push(rowval.len());
        }
        // Diagonally dominant, so no pivot comes near the regularisation.
        let regularisation = PivotRegularisation {
            eps: 1e-14,
            delta: 1e-9,
        };
        let ldl = SupernodalLdl::new(&colptr, &rowval, &vec![1; n], regularisation).ok()?;
        let rhs: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64).collect();
        Some(MachineProbe {
            ldl,
            values,
            x: rhs.clone(),
            rhs,
        })
    }

    /// The median time of [`PROBE_ROUNDS`] rounds, in ms; `None` if the matrix fails to factor.
    fn time_ms(&mut self) -> Option<f64> {
        let mut rounds = Vec::with_capacity(PROBE_ROUNDS);
        for _ in 0..PROBE_ROUNDS {
            let clock = Instant::now();
            self.ldl.factor(&self.values).ok()?;
            for _ in 0..PROBE_SOLVES {
                self.x.copy_from_slice(&self.rhs);
                self.ldl.solve(&mut self.x);
            }
            rounds.push(clock.elapsed().as_secs_f64() * 1e3);
        }
        std::hint::black_box(&self.x);
        median(&rounds)
    }
}

fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn run_child(config: Option<&Path>, case: &Case, args: &SuiteArgs) -> Result<CaseResult> {
    let exe = std::env::current_exe().context("locating the wdsmpc binary")?;
    let mut cmd = Command::new(exe);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    cmd.args([
        "bench-case",
        "--network",
        &case.network_arg(),
        "--horizon",
        &case.horizon.to_string(),
        "--strategy",
        case.strategy.name(),
        "--steps",
        &args.steps.to_string(),
        "--budget-s",
        &args.budget_s.to_string(),
        "--seed",
        &args.seed.to_string(),
    ])
    .stdin(Stdio::null())
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let clock = Instant::now();
    let mut child = cmd.spawn().context("starting a bench-case child process")?;
    let pid = child.id();
    let stdout = child.stdout.take().expect("piped stdout");
    let stderr = child.stderr.take().expect("piped stderr");
    let (tx, rx) = mpsc::channel::<Event>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(ev) = serde_json::from_str::<Event>(&line) {
                if tx.send(ev).is_err() {
                    break;
                }
            }
        }
    });
    let err_reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut BufReader::new(stderr), &mut text);
        text
    });
    // The longest a step may run: the deadline counts from the start, then from each step's end.
    let step_deadline = Duration::from_secs_f64(1.5 * args.budget_s + 5.0);
    let mut last_progress = Instant::now();
    let mem_cap_kib = args.mem_cap_mib.saturating_mul(1024);
    let mut events: Vec<Event> = Vec::new();
    let mut killed: Option<&'static str> = None;
    let mut last_hwm: Option<u64> = None;
    let exit = loop {
        while let Ok(ev) = rx.try_recv() {
            if matches!(ev, Event::Step { .. }) {
                last_progress = Instant::now();
            }
            events.push(ev);
        }
        if let Some(status) = child.try_wait().context("waiting for the child")? {
            break Some(status);
        }
        last_hwm = proc_status_kib(Some(pid), "VmHWM:").or(last_hwm);
        let rss = proc_status_kib(Some(pid), "VmRSS:").unwrap_or(0);
        let reason = if rss > mem_cap_kib {
            Some("killed (memory cap)")
        } else if last_progress.elapsed() > step_deadline {
            Some("killed (budget)")
        } else {
            None
        };
        if let Some(r) = reason {
            killed = Some(r);
            // Our own child, by its handle.
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = reader.join();
    while let Ok(ev) = rx.try_recv() {
        events.push(ev);
    }
    let stderr_text = err_reader.join().unwrap_or_default();

    let mut r = CaseResult {
        id: case.id(),
        network: case.network_label(),
        tanks: None,
        inputs: None,
        free_inputs: None,
        decision_variables: None,
        horizon: case.horizon,
        strategy: case.strategy.name().into(),
        block_lengths: None,
        steps_requested: args.steps,
        steps_done: 0,
        state: "complete".into(),
        error: None,
        setup_s: None,
        first_step_ms: None,
        median_ms: None,
        max_ms: None,
        median_solve_ms: None,
        sqp_iterations_mean: None,
        iterations_by_start: BTreeMap::new(),
        slowest_start_iterations: 0,
        steps_kept_by_start: BTreeMap::new(),
        status_counts: BTreeMap::new(),
        max_band_violation_m: 0.0,
        peak_rss_mib: last_hwm.map(|k| k as f64 / 1024.0),
        wall_s: clock.elapsed().as_secs_f64(),
        machine_probe_ms: None,
        machine_probe_after_ms: None,
        step_ms: Vec::new(),
    };
    let mut warm = Vec::new();
    let mut warm_solve = Vec::new();
    let mut iterations = Vec::new();
    let mut ended = false;
    for ev in &events {
        match ev {
            Event::Setup {
                setup_s,
                tanks,
                inputs,
                free_inputs,
                decision_variables,
                block_lengths,
            } => {
                r.setup_s = Some(*setup_s);
                r.tanks = Some(*tanks);
                r.inputs = Some(*inputs);
                r.free_inputs = Some(*free_inputs);
                r.decision_variables = Some(*decision_variables);
                r.block_lengths = block_lengths.clone();
            }
            Event::Step {
                step,
                step_s,
                solve_s,
                sqp_iterations,
                start_iterations,
                kept_start,
                status,
                band_violation_m,
            } => {
                r.steps_done += 1;
                for (start, n) in start_iterations {
                    *r.iterations_by_start.entry(start.clone()).or_default() += n;
                }
                r.slowest_start_iterations += start_iterations.values().max().copied().unwrap_or(0);
                *r.steps_kept_by_start.entry(kept_start.clone()).or_default() += 1;
                r.step_ms.push(1e3 * step_s);
                if *step == 0 {
                    r.first_step_ms = Some(1e3 * step_s);
                } else {
                    warm.push(1e3 * step_s);
                    warm_solve.push(1e3 * solve_s);
                }
                iterations.push(*sqp_iterations as f64);
                *r.status_counts.entry(status.clone()).or_default() += 1;
                r.max_band_violation_m = r.max_band_violation_m.max(*band_violation_m);
            }
            Event::End {
                cut_short,
                peak_rss_kib,
                ..
            } => {
                ended = true;
                if *cut_short {
                    r.state = "cut short (budget)".into();
                }
                if let Some(k) = peak_rss_kib {
                    r.peak_rss_mib = Some(*k as f64 / 1024.0);
                }
            }
        }
    }
    if let Some(k) = killed {
        r.state = k.into();
    } else if !ended || exit.is_some_and(|s| !s.success()) {
        r.state = "error".into();
        let msg = stderr_text.trim();
        r.error = Some(if msg.is_empty() {
            format!("the child ended with {exit:?} before reporting its end")
        } else {
            msg.to_string()
        });
    }
    r.median_ms = median(&warm);
    r.max_ms = warm.iter().copied().reduce(f64::max);
    r.median_solve_ms = median(&warm_solve);
    r.sqp_iterations_mean =
        (!iterations.is_empty()).then(|| iterations.iter().sum::<f64>() / iterations.len() as f64);
    Ok(r)
}

/// The range of the probes over the run, and the case each end was measured beside.
fn probe_line(results: &[CaseResult]) -> String {
    let probed: Vec<(&str, f64)> = results
        .iter()
        .flat_map(|r| [r.machine_probe_ms, r.machine_probe_after_ms].map(|p| (r.id.as_str(), p)))
        .filter_map(|(id, p)| p.map(|p| (id, p)))
        .collect();
    let by_time = |a: &&(&str, f64), b: &&(&str, f64)| a.1.total_cmp(&b.1);
    let (Some(fastest), Some(slowest)) =
        (probed.iter().min_by(by_time), probed.iter().max_by(by_time))
    else {
        return "\nMachine probe: not measured\n".into();
    };
    let values: Vec<f64> = probed.iter().map(|p| p.1).collect();
    format!(
        "\nMachine probe (a fixed sparse LDLᵀ factorisation and {PROBE_SOLVES} solves, before and after \
         each case): median {:.2} ms, fastest {:.2} ms (beside {}), slowest {:.2} ms (beside {})\n",
        median(&values).unwrap_or(f64::NAN),
        fastest.1,
        fastest.0,
        slowest.1,
        slowest.0
    )
}

fn ms(x: Option<f64>) -> String {
    match x {
        None => "-".into(),
        Some(v) if v >= 100.0 => format!("{v:.0}"),
        Some(v) if v >= 1.0 => format!("{v:.2}"),
        Some(v) => format!("{v:.3}"),
    }
}

fn mib(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.1}"))
}

/// `steps 5/6`, with the state when the case did not complete.
fn note(r: &CaseResult) -> String {
    let mut s = String::new();
    if r.state != "complete" {
        s.push_str(&r.state);
    }
    let bad: usize = r
        .status_counts
        .iter()
        .filter(|(k, _)| k.as_str() != "converged")
        .map(|(_, v)| v)
        .sum();
    if bad > 0 {
        if !s.is_empty() {
            s.push_str("; ");
        }
        s.push_str(&format!("{bad} not converged"));
    }
    if r.steps_done == 0 && r.state.starts_with("killed") {
        s.push_str(&format!("; no step ended in {:.0} s", r.wall_s));
    }
    if let Some(e) = &r.error {
        if !s.is_empty() {
            s.push_str("; ");
        }
        s.push_str(e.lines().last().unwrap_or(""));
    }
    s
}

fn find<'a>(results: &'a [CaseResult], c: &Case) -> Option<&'a CaseResult> {
    results.iter().find(|r| r.id == c.id())
}

fn print_tables(results: &[CaseResult], selected: &[Case]) {
    let header = |title: &str| {
        crate::write_stdout(&format!("\n{title}\n"));
    };
    let row = |r: &CaseResult, extra: &str| {
        crate::write_stdout(&format!(
            "{:<10} {:>4} {:>4} {:>5} {:>6} {:<5} {:>9} {:>9} {:>9} {:>6} {:>5} {:>8} {}{}\n",
            r.network,
            r.tanks.map_or("-".into(), |v| v.to_string()),
            r.inputs.map_or("-".into(), |v| v.to_string()),
            r.horizon,
            r.decision_variables.map_or("-".into(), |v| v.to_string()),
            r.strategy,
            ms(r.median_ms),
            ms(r.max_ms),
            ms(r.first_step_ms),
            r.sqp_iterations_mean
                .map_or("-".into(), |v| format!("{v:.1}")),
            format!("{}/{}", r.steps_done, r.steps_requested),
            mib(r.peak_rss_mib),
            extra,
            note(r)
        ));
    };
    let columns = format!(
        "{:<10} {:>4} {:>4} {:>5} {:>6} {:<5} {:>9} {:>9} {:>9} {:>6} {:>5} {:>8} note\n",
        "network",
        "tank",
        "act",
        "Np",
        "vars",
        "strat",
        "median ms",
        "max ms",
        "first ms",
        "SQP it",
        "steps",
        "peak MiB"
    );
    let in_group = |g: &str| -> Vec<&CaseResult> {
        group(g)
            .unwrap_or_default()
            .iter()
            .filter(|c| selected.contains(c))
            .filter_map(|c| find(results, c))
            .collect()
    };
    for (g, title) in [
        (
            "strategies",
            "Per MPC step, warm-started in the closed loop, Np = 24",
        ),
        (
            "horizon",
            "Scaling with the horizon (block lengths scaled with it)",
        ),
        (
            "network",
            "Scaling with the network, Np = 24 (generated, Barcelona proportions)",
        ),
    ] {
        let rows = in_group(g);
        if rows.is_empty() {
            continue;
        }
        header(title);
        crate::write_stdout(&columns);
        for r in rows {
            let extra = if g == "horizon" && r.horizon != 24 {
                let base = results.iter().find(|b| {
                    b.network == r.network && b.strategy == r.strategy && b.horizon == 24
                });
                match (r.median_ms, base.and_then(|b| b.median_ms)) {
                    (Some(a), Some(b)) => format!("{:.1}x Np24; ", a / b),
                    _ => String::new(),
                }
            } else {
                String::new()
            };
            row(r, &extra);
        }
    }
    let others: Vec<&CaseResult> = results
        .iter()
        .filter(|r| {
            !["strategies", "horizon", "network"]
                .iter()
                .any(|g| group(g).unwrap_or_default().iter().any(|c| c.id() == r.id))
        })
        .collect();
    if !others.is_empty() {
        header("Other cases");
        crate::write_stdout(&columns);
        for r in others {
            row(r, "");
        }
    }
}

/// The target cells, each with the measured figure and whether it is met.
fn targets(results: &[CaseResult]) -> Vec<serde_json::Value> {
    let get = |net: Option<usize>, h: usize, s: Strategy| {
        find(
            results,
            &Case {
                tanks: net,
                horizon: h,
                strategy: s,
            },
        )
    };
    let b = Some(BARCELONA_TANKS);
    let mut out = Vec::new();
    for s in [Strategy::None, Strategy::Idib] {
        let (ref_ms, bar_ms) = if s == Strategy::None {
            (1.0, 100.0)
        } else {
            (0.2, 20.0)
        };
        for (cell, case, limit) in [
            ("reference, Np = 24, median ms", get(None, 24, s), ref_ms),
            ("Barcelona-size, Np = 24, median ms", get(b, 24, s), bar_ms),
        ] {
            out.push(target_cell(
                cell,
                s,
                case.and_then(|c| c.median_ms),
                None,
                limit,
                case,
            ));
        }
        let long = get(b, 168, s);
        let base = get(b, 24, s).and_then(|c| c.median_ms);
        out.push(target_cell(
            "Barcelona-size, Np = 168, median / its Np = 24 median",
            s,
            long.and_then(|c| c.median_ms).zip(base).map(|(a, b)| a / b),
            None,
            8.0,
            long,
        ));
        // A case stopped from outside has used at least the memory read before it was stopped.
        let stopped = |c: &&CaseResult| c.state.starts_with("killed");
        out.push(target_cell(
            "Barcelona-size, Np = 168, peak memory MiB",
            s,
            long.filter(|c| !stopped(c)).and_then(|c| c.peak_rss_mib),
            long.filter(stopped).and_then(|c| c.peak_rss_mib),
            256.0,
            long,
        ));
    }
    out
}

/// A target cell: `value` when measured; otherwise `at_least`, a lower bound, when known.
fn target_cell(
    cell: &str,
    s: Strategy,
    value: Option<f64>,
    at_least: Option<f64>,
    limit: f64,
    case: Option<&CaseResult>,
) -> serde_json::Value {
    let verdict = match (value, case) {
        (_, None) => "not run".to_string(),
        (None, Some(c)) => match at_least {
            Some(lb) if lb > limit => {
                format!("not met (at least {lb:.1} when stopped: {})", c.state)
            }
            _ => {
                let detail = match (c.steps_done, c.first_step_ms) {
                    (0, _) => format!("; no step ended in {:.0} s", c.wall_s),
                    (1, Some(first)) => {
                        format!("; only the cold first step ended, in {first:.0} ms")
                    }
                    _ => String::new(),
                };
                format!("not measured ({}{detail})", c.state)
            }
        },
        (Some(v), Some(c)) => {
            let met = if v <= limit { "met" } else { "not met" };
            if c.state == "complete" {
                met.to_string()
            } else {
                format!("{met} ({})", c.state)
            }
        }
    };
    serde_json::json!({
        "cell": cell, "strategy": s.name(), "value": value, "at_least": at_least,
        "limit": limit, "verdict": verdict,
    })
}
pub fn run(config: Option<&Path>, args: &SuiteArgs) -> Result<()> {
    check_steps(args.steps)?;
    if args.mem_cap_mib == 0 {
        bail!("--mem-cap-mib 0: a number of MiB, at least 1");
    }
    if !(args.budget_s.is_finite() && args.budget_s > 0.0) {
        bail!("--budget-s {}: a number of seconds > 0", args.budget_s);
    }
    let cases = select_cases(&args.cases)?;
    // The reference cases run the configuration: a file that cannot be read or is invalid is
    // the user's error, reported here with the file named, not as a failed row per case.
    for c in cases.iter().filter(|c| c.tanks.is_none()) {
        case_problem(config, None, c.horizon, c.strategy, args.steps, args.seed)
            .with_context(|| format!("case {}", c.id()))?;
    }
    if args.list {
        for c in &cases {
            crate::write_stdout(&format!("{}\n", c.id()));
        }
        return Ok(());
    }
    let clock = Instant::now();
    let mut results = Vec::new();
    let mut probe = MachineProbe::new();
    let mut time_probe = || probe.as_mut().and_then(MachineProbe::time_ms);
    for (i, c) in cases.iter().enumerate() {
        eprint!("[{}/{}] {} ... ", i + 1, cases.len(), c.id());
        let before = time_probe();
        let mut r = run_child(config, c, args)?;
        r.machine_probe_ms = before;
        r.machine_probe_after_ms = time_probe();
        eprintln!(
            "{} steps, median {} ms, peak {} MiB, {:.1} s{}",
            r.steps_done,
            ms(r.median_ms),
            mib(r.peak_rss_mib),
            r.wall_s,
            if r.state == "complete" {
                String::new()
            } else {
                format!(" [{}]", r.state)
            }
        );
        results.push(r);
    }
    let targets = targets(&results);
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let json = serde_json::json!({
        "wdsmpc_version": env!("CARGO_PKG_VERSION"),
        "settings": {
            "steps": args.steps,
            "budget_s": args.budget_s,
            "mem_cap_mib": args.mem_cap_mib,
            "seed": args.seed,
            "cases": args.cases,
            "config": config.map(|p| p.display().to_string()),
        },
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "load_average_at_end": std::fs::read_to_string("/proc/loadavg").ok().map(|l| l.trim().to_string()),
        "wall_time_s": clock.elapsed().as_secs_f64(),
        "cases": results,
        "targets": targets,
    });
    output::write_atomic(&args.out, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    print_tables(&results, &cases);
    crate::write_stdout(&probe_line(&results));
    crate::write_stdout("\nIssue 4 targets (medians)\n");
    for t in &targets {
        crate::write_stdout(&format!(
            "{:<56} {:<5} {:>10} (limit {}) {}\n",
            t["cell"].as_str().unwrap_or(""),
            t["strategy"].as_str().unwrap_or(""),
            t["value"]
                .as_f64()
                .map(|v| format!("{v:.3}"))
                .or_else(|| t["at_least"].as_f64().map(|v| format!(">= {v:.1}")))
                .unwrap_or_else(|| "-".into()),
            t["limit"],
            t["verdict"].as_str().unwrap_or("")
        ));
    }
    crate::write_stdout(&format!("wrote {}\n", args.out.display()));
    Ok(())
}
