//! MPC steps of the closed loop, in two kinds of benchmark:
//!
//! - `warm_steps_1_to_N/...`: the warm-started steps `1..=N` of the closed loop, each from the
//!   plan before it, as in `wdsmpc run`. Only the controller's steps (forecast and solve, as
//!   `wdsmpc bench-suite` times them) are timed, not its construction, the cold step 0 or
//!   the plant between steps. The time is that of the `N` steps, and the throughput line
//!   gives steps per second (its inverse is the mean warm step).
//!   Every strategy on the reference network over its first day, `none` and `idib` on the
//!   Barcelona-size preset (`GenerateSettings::barcelona(1)`) over three hours.
//! - `closed_loop_N_steps/...`: whole short closed loops from the scenario's start, controller
//!   construction and the cold first step included; every strategy on the reference network,
//!   `ib` and `idib` on a generated 8-tank network (`GenerateSettings::scaled(8, 1)`).
//!
//! Run with `cargo bench -p wdsmpc` (`cargo bench -p wdsmpc -- warm_steps` runs a part);
//! `wdsmpc bench-suite` gives per-step medians and maxima, peak memory and the scaling cases.

use std::time::{Duration, Instant};

use criterion::measurement::WallTime;
use criterion::{
    criterion_group, criterion_main, BenchmarkGroup, Criterion, SamplingMode, Throughput,
};
use wdsmpc::generate::{generate, GenerateSettings};
use wdsmpc::model::TankDynamics;
use wdsmpc::mpc::Mpc;
use wdsmpc::{sim, Problem, Strategy};

/// A group of benchmarks that each time `steps` MPC steps: ten samples of a few iterations
/// each (a step takes up to a second), the throughput in steps.
fn step_group<'a>(c: &'a mut Criterion, name: &str, steps: usize) -> BenchmarkGroup<'a, WallTime> {
    let mut group = c.benchmark_group(name);
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(5));
    group.throughput(Throughput::Elements(steps as u64));
    group
}

/// The warm steps `1..=warm` of the closed loop, each warm-started from the plan before it, as
/// in `wdsmpc run`: only the controller's steps (forecast and solve) are timed, not its
/// construction, the cold step 0 or the plant between steps.
fn bench_warm_steps(
    c: &mut Criterion,
    name: &str,
    problem: &Problem,
    warm: usize,
    strategies: &[Strategy],
) {
    let mut problem = problem.clone();
    problem.scenario.simulation_steps = warm + 1;
    let mut group = step_group(c, name, warm);
    for &s in strategies {
        group.bench_function(s.name(), |b| {
            b.iter_custom(|iterations| {
                (0..iterations)
                    .map(|_| timed_warm_steps(&problem, s, warm))
                    .sum()
            })
        });
    }
    group.finish();
}

/// One closed loop of `warm + 1` steps: the time of its steps after the first.
fn timed_warm_steps(problem: &Problem, strategy: Strategy, warm: usize) -> Duration {
    let (network, sc) = (&problem.network, &problem.scenario);
    let mut mpc = Mpc::new(network, sc.sample_time_h, &problem.controller, strategy)
        .expect("a valid problem");
    let plant = TankDynamics::new(network, sc.sample_time_h);
    let (mut levels, mut u_prev) = (sc.initial_levels_m.clone(), sc.input_prev_m3h.clone());
    let mut timed = Duration::ZERO;
    for k in 0..=warm {
        // The controller's whole step, as `wdsmpc bench-suite` times it: the forecast and the
        // OCP's data, then the solve from every start.
        let clock = Instant::now();
        let data = mpc
            .data_at(sc, k, &levels, &u_prev)
            .expect("the scenario covers the step");
        let demands = data.demands[0].clone();
        let step = mpc.step(data);
        if k > 0 {
            timed += clock.elapsed();
        }
        levels = plant.rk4_step(&levels, &step.input, &demands);
        u_prev = std::hint::black_box(step.input);
    }
    timed
}

fn bench_closed_loop(
    c: &mut Criterion,
    name: &str,
    problem: &Problem,
    steps: usize,
    strategies: &[Strategy],
) {
    let mut problem = problem.clone();
    problem.scenario.simulation_steps = steps;
    let mut group = step_group(c, name, steps);
    let sc = &problem.scenario;
    for &s in strategies {
        group.bench_function(s.name(), |b| {
            b.iter(|| {
                let mpc = Mpc::new(&problem.network, sc.sample_time_h, &problem.controller, s)
                    .expect("a valid problem");
                let run = sim::run_closed_loop_with(&problem, mpc, |_| {}).expect("the loop runs");
                std::hint::black_box(run.final_levels)
            })
        });
    }
    group.finish();
}

fn reference(c: &mut Criterion) {
    let problem = Problem::reference();
    bench_closed_loop(
        c,
        "closed_loop_4_steps/reference",
        &problem,
        4,
        &Strategy::ALL,
    );
}

fn generated(c: &mut Criterion) {
    let spec = generate(&GenerateSettings::scaled(8, 1)).expect("valid settings");
    let problem = Problem::try_from(spec).expect("a generated network is valid");
    bench_closed_loop(
        c,
        "closed_loop_2_steps/generated_8_tanks",
        &problem,
        2,
        &[Strategy::Ib, Strategy::Idib],
    );
}

fn warm_steps(c: &mut Criterion) {
    bench_warm_steps(
        c,
        "warm_steps_1_to_23/reference",
        &Problem::reference(),
        23,
        &Strategy::ALL,
    );
    let spec = generate(&GenerateSettings::barcelona(1)).expect("valid settings");
    let problem = Problem::try_from(spec).expect("a generated network is valid");
    bench_warm_steps(
        c,
        "warm_steps_1_to_3/barcelona",
        &problem,
        3,
        &[Strategy::None, Strategy::Idib],
    );
}

criterion_group!(benches, warm_steps, reference, generated);
criterion_main!(benches);
