//! The binary's `generate`, `bench-suite` and `compare --jobs`, run in temporary folders.

mod common;
use common::{text, wdsmpc};

#[test]
fn generate_is_deterministic_and_its_output_validates() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["generate", "--tanks", "5", "--seed", "3", "--out", "g.toml"];
    let a = wdsmpc(dir.path(), &args);
    assert!(a.status.success(), "{}", text(&a.stderr));
    let first = std::fs::read_to_string(dir.path().join("g.toml")).unwrap();
    assert!(wdsmpc(dir.path(), &args).status.success());
    let second = std::fs::read_to_string(dir.path().join("g.toml")).unwrap();
    assert_eq!(first, second);
    let to_stdout = wdsmpc(dir.path(), &["generate", "--tanks", "5", "--seed", "3"]);
    assert_eq!(text(&to_stdout.stdout), first);
    let other = wdsmpc(dir.path(), &["generate", "--tanks", "5", "--seed", "4"]);
    assert_ne!(text(&other.stdout), first);
    let v = wdsmpc(dir.path(), &["--config", "g.toml", "validate"]);
    assert!(v.status.success(), "{}", text(&v.stderr));
    assert!(
        text(&v.stdout).contains("with 5 tanks"),
        "{}",
        text(&v.stdout)
    );
}

#[test]
fn the_barcelona_preset_validates_with_its_counts() {
    let dir = tempfile::tempdir().unwrap();
    let g = wdsmpc(
        dir.path(),
        &["generate", "--preset", "barcelona", "--out", "b.toml"],
    );
    assert!(g.status.success(), "{}", text(&g.stderr));
    let v = wdsmpc(dir.path(), &["--config", "b.toml", "validate"]);
    assert!(v.status.success(), "{}", text(&v.stderr));
    assert!(
        text(&v.stdout).contains("63 tanks, 61 pumps, 53 valves, 17 junctions, 88 demands"),
        "{}",
        text(&v.stdout)
    );
}

#[test]
fn generate_rejects_impossible_counts_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let out = wdsmpc(dir.path(), &["generate", "--tanks", "4", "--pumps", "0"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("pumps = 0"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bench_suite_measures_cases_in_child_processes_and_writes_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = wdsmpc(
        dir.path(),
        &[
            "bench-suite",
            "--cases",
            "reference/np24/idib,tanks2/np48/ib",
            "--steps",
            "3",
            "--budget-s",
            "60",
            "--out",
            "b.json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    assert!(table.contains("reference"), "{table}");
    assert!(table.contains("Issue 4 targets"), "{table}");
    assert!(table.contains("Machine probe"), "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("b.json")).unwrap()).unwrap();
    let cases = json["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 2);
    for c in cases {
        assert_eq!(c["state"], "complete", "{c}");
        assert_eq!(c["steps_done"], 3);
        assert_eq!(c["step_ms"].as_array().unwrap().len(), 3);
        assert!(c["median_ms"].as_f64().unwrap() > 0.0);
        assert!(c["max_ms"].as_f64().unwrap() >= c["median_ms"].as_f64().unwrap());
        // VmHWM of the child: at least the size of a running binary.
        assert!(c["peak_rss_mib"].as_f64().unwrap() > 1.0, "{c}");
        // The probes before and after the case: their fixed matrix factored (else null).
        for probe in ["machine_probe_ms", "machine_probe_after_ms"] {
            assert!(c[probe].as_f64().is_some_and(|p| p > 0.0), "{c}");
        }
        // The starts' iterations add up to the steps' (the mean over the 3 steps), the slowest
        // start's are between the largest start's total and all of them, and every step kept
        // one start's plan (step 0 has a single start: without a plan the warm start is the
        // hold start).
        let by_start = c["iterations_by_start"].as_object().unwrap();
        assert!(by_start.contains_key("warm"), "{c}");
        let per_start: Vec<f64> = by_start.values().map(|v| v.as_f64().unwrap()).collect();
        let all: f64 = per_start.iter().sum();
        let mean = c["sqp_iterations_mean"].as_f64().unwrap();
        assert!((all - 3.0 * mean).abs() < 1e-9, "{c}");
        let slowest = c["slowest_start_iterations"].as_f64().unwrap();
        assert!(slowest <= all && slowest >= per_start.iter().copied().fold(0.0, f64::max));
        let kept: f64 = c["steps_kept_by_start"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v.as_f64().unwrap())
            .sum();
        assert_eq!(kept, 3.0, "{c}");
    }
    assert_eq!(cases[1]["horizon"], 48);
    assert_eq!(
        cases[1]["block_lengths"],
        serde_json::json!([2, 4, 6, 8, 10, 18])
    );
    assert_eq!(cases[1]["tanks"], 2);
}

/// `bench-suite` on the one case `tanks8/np24/ib` for `steps` steps within `budget_s`: its row
/// of the JSON and the printed tables.
fn suite_on_one_case(steps: &str, budget_s: &str) -> (serde_json::Value, String) {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "bench-suite",
        "--cases",
        "tanks8/np24/ib",
        "--steps",
        steps,
        "--budget-s",
        budget_s,
        "--out",
        "b.json",
    ];
    let out = wdsmpc(dir.path(), &args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("b.json")).unwrap()).unwrap();
    (json["cases"][0].clone(), text(&out.stdout))
}

#[test]
fn bench_suite_cuts_a_case_short_at_its_budget_and_says_so() {
    // 2000 closed-loop steps of an 8-tank network cannot fit in one second.
    let (c, stdout) = suite_on_one_case("2000", "1");
    let state = c["state"].as_str().unwrap();
    assert!(
        state == "cut short (budget)" || state == "killed (budget)",
        "{c}"
    );
    assert!(c["steps_done"].as_u64().unwrap() < 2000);
    assert!(stdout.contains(state), "{stdout}");
}

/// A case whose first step alone spends the budget still runs one warm step, so that its
/// median (and a target cell's figure) exists; then it stops at the budget.
#[test]
fn bench_suite_runs_one_warm_step_past_a_spent_budget() {
    let (c, _) = suite_on_one_case("50", "0.000001");
    assert_eq!(c["state"], "cut short (budget)", "{c}");
    assert_eq!(c["steps_done"], 2, "{c}");
    assert!(c["median_ms"].as_f64().is_some_and(|m| m > 0.0), "{c}");
}

#[test]
fn bench_suite_rejects_an_unknown_case() {
    let dir = tempfile::tempdir().unwrap();
    let out = wdsmpc(dir.path(), &["bench-suite", "--cases", "paris/np24/idib"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("paris"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bench_suite_rejects_an_invalid_configuration_before_running_a_case() {
    let dir = tempfile::tempdir().unwrap();
    let reference = wdsmpc(dir.path(), &["default-config"]);
    let bad = text(&reference.stdout).replace("sample_time_h = 1.0", "sample_time_h = -1.0");
    assert!(bad.contains("sample_time_h = -1.0"));
    std::fs::write(dir.path().join("bad.toml"), bad).unwrap();
    let out = wdsmpc(
        dir.path(),
        &[
            "--config",
            "bad.toml",
            "bench-suite",
            "--cases",
            "reference/np24/idib",
            "--out",
            "s.json",
        ],
    );
    assert!(!out.status.success());
    let err = text(&out.stderr);
    for part in ["bad.toml", "reference/np24/idib", "sample_time_h", "-1"] {
        assert!(err.contains(part), "{part} not in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    // No case ran, and no result file claims otherwise.
    assert!(!err.contains("[1/1]"), "{err}");
    assert!(!dir.path().join("s.json").exists());
    // Generated networks do not read the configuration: a selection of them alone still runs.
    let generated_only = wdsmpc(
        dir.path(),
        &[
            "--config",
            "bad.toml",
            "bench-suite",
            "--cases",
            "tanks8/np24/idib",
            "--list",
        ],
    );
    assert!(
        generated_only.status.success(),
        "{}",
        text(&generated_only.stderr)
    );
    assert_eq!(text(&generated_only.stdout).trim(), "tanks8/np24/idib");
}

#[test]
fn bench_suite_rejects_a_memory_cap_of_zero_and_a_loop_too_long_to_hold() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            ["--mem-cap-mib", "0"],
            "--mem-cap-mib 0: a number of MiB, at least 1",
        ),
        (
            ["--steps", "100000000000"],
            "--steps 100000000000: at most 100000",
        ),
    ];
    for (option, message) in cases {
        let mut args = vec!["bench-suite", "--cases", "reference/np24/idib", "--list"];
        args.extend(option);
        let out = wdsmpc(dir.path(), &args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = text(&out.stderr);
        assert!(err.contains(message), "{message} not in: {err}");
    }
}

/// Drops the columns and fields that are timings, which differ from run to run.
fn without_timings_csv(csv: &str) -> Vec<Vec<String>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| header[i] != "solve_time_s")
        .collect();
    std::iter::once(header.join(","))
        .chain(lines.map(str::to_string))
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| cells[i].to_string()).collect()
        })
        .collect()
}

fn strip_times(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.remove("solve_time_s");
            m.remove("time_reduction_vs_none");
            m.values_mut().for_each(strip_times);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_times),
        _ => {}
    }
}

#[test]
fn compare_gives_the_same_results_on_one_thread_and_on_two() {
    let dir = tempfile::tempdir().unwrap();
    let config = wdsmpc::config::DEFAULT_CONFIG_TOML
        .replace("simulation_hours = 72", "simulation_hours = 12");
    assert_ne!(config, wdsmpc::config::DEFAULT_CONFIG_TOML);
    std::fs::write(dir.path().join("short.toml"), config).unwrap();
    for (jobs, out) in [("1", "seq"), ("2", "par")] {
        let o = wdsmpc(
            dir.path(),
            &[
                "--config",
                "short.toml",
                "compare",
                "--jobs",
                jobs,
                "--out",
                out,
            ],
        );
        assert!(o.status.success(), "{}", text(&o.stderr));
    }
    for s in ["none", "ib", "dib", "idib"] {
        let read =
            |d: &str| std::fs::read_to_string(dir.path().join(d).join(format!("{s}.csv"))).unwrap();
        let (a, b) = (read("seq"), read("par"));
        assert_eq!(a.lines().count(), 13, "{s}: 12 steps and a header");
        assert_eq!(without_timings_csv(&a), without_timings_csv(&b), "{s}");
    }
    let summary = |d: &str| -> serde_json::Value {
        let mut v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(d).join("summary.json")).unwrap(),
        )
        .unwrap();
        strip_times(&mut v);
        v
    };
    assert_eq!(summary("seq"), summary("par"));
}
