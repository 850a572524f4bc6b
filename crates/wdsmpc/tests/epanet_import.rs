//! `epanet::import` on the four example networks and on small synthetic files: what was
//! imported and lumped against the file, unit conversions and curve fits against hand
//! computations, the configuration validates (also from its TOML text), and a short closed
//! loop runs on it.

use std::f64::consts::PI;

use wdsmpc::epanet::import::{
    EfficiencySource, HeadCurveKind, Imported, PumpFit, WarningKind, DEFAULT_TARIFF_EUR_PER_KWH,
};
use wdsmpc::epanet::{import, ImportError, ImportSettings, InpFile};
use wdsmpc::model::JunctionBalance;
use wdsmpc::{sim, Problem, Strategy};

const GPM: f64 = 3.785411784e-3 * 60.0;
const FT: f64 = 0.3048;

fn load(name: &str) -> InpFile {
    let path = format!(
        "{}/tests/data/epanet/{name}.inp",
        env!("CARGO_MANIFEST_DIR")
    );
    InpFile::parse(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn imported(name: &str) -> Imported {
    import(&load(name), &ImportSettings::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-12)
}

fn fit<'a>(im: &'a Imported, pump: &str) -> &'a PumpFit {
    im.report.pump_fits.iter().find(|f| f.pump == pump).unwrap()
}

fn warnings(im: &Imported, kind: WarningKind) -> Vec<&str> {
    im.report
        .warnings
        .iter()
        .filter(|w| w.kind == kind)
        .map(|w| w.message.as_str())
        .collect()
}

/// Largest deviation of `abc` from `curve` on the 101-point grid over `[lo, hi]`.
fn max_dev(abc: [f64; 3], lo: f64, hi: f64, curve: impl Fn(f64) -> f64) -> f64 {
    (0..=100)
        .map(|i| {
            let q = lo + (hi - lo) * i as f64 / 100.0;
            ((abc[0] * q + abc[1]) * q + abc[2] - curve(q)).abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn every_network_validates_and_its_toml_loads() {
    for name in ["Net1", "Net3", "Anytown", "Richmond_skeleton"] {
        let im = imported(name);
        Problem::try_from(im.spec.clone()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let p = Problem::from_toml(&im.toml).unwrap_or_else(|e| panic!("{name} TOML: {e}"));
        // Ids of tanks and pumps are EPANET's.
        let inp = load(name);
        for t in &inp.tanks {
            assert!(
                p.network.tanks.iter().any(|x| x.id == t.id),
                "{name}: tank {}",
                t.id
            );
        }
        for pu in &inp.pumps {
            assert!(
                p.network.actuators.iter().any(|a| a.id == pu.id),
                "{name}: pump {}",
                pu.id
            );
        }
        // Every junction is somewhere, exactly once.
        let members: usize = im
            .report
            .aggregated_nodes
            .iter()
            .map(|a| a.members.len())
            .sum();
        assert_eq!(members, inp.junctions.len(), "{name}");
        assert_eq!(
            im.report.node_map.len(),
            inp.junctions.len() + inp.reservoirs.len() + inp.tanks.len()
        );
        assert!(!warnings(&im, WarningKind::Pressure).is_empty(), "{name}");
    }
}

#[test]
fn net1_one_point_curve_units_and_lumping_by_hand() {
    let im = imported("Net1");
    let r = &im.report;
    assert_eq!(r.aggregated_nodes.len(), 1);
    let agg = &r.aggregated_nodes[0];
    assert_eq!(agg.id, "agg:10");
    assert_eq!(agg.members.len(), 9);
    assert!(r.node_map.iter().all(|(k, v)| match k.as_str() {
        "9" => v == "9",
        "2" => v == "2",
        _ => v == "agg:10",
    }));
    // Tank 2: diameter 50.5 ft, levels 100 / 150 / 120 ft.
    let t = &im.spec.network.tanks[0];
    assert!(close(t.area_m2, PI / 4.0 * (50.5 * FT).powi(2), 1e-12));
    assert!(close(t.level_min_m, 100.0 * FT, 1e-12));
    assert!(close(t.level_max_m, 150.0 * FT, 1e-12));
    assert!(close(
        im.spec.scenario.initial_levels_m["2"],
        120.0 * FT,
        1e-12
    ));
    // Safety band: 10 % of the 50 ft range in from each end.
    assert!(close(t.safety_min_m, 105.0 * FT, 1e-12));
    assert!(close(t.safety_max_m, 145.0 * FT, 1e-12));
    // Pump 9, one point (1500 gpm, 250 ft): H = 4/3 h1 − h1/(3 q1²) q², up to where the head
    // is 10 % of the shutoff head: q = 2 q1 √0.9.
    let (q1, h1) = (1500.0 * GPM, 250.0 * FT);
    let f = fit(&im, "9");
    assert_eq!(f.kind, HeadCurveKind::OnePoint);
    assert!(
        close(f.head_abc[2], 4.0 / 3.0 * h1, 1e-4),
        "{:?}",
        f.head_abc
    );
    assert!(close(f.head_abc[0], -h1 / (3.0 * q1 * q1), 1e-3));
    assert!(f.head_abc[1].abs() * q1 < 1e-3 * h1);
    assert!(f.head_max_error_m < 1e-2);
    assert!(close(f.flow_max_m3h, 2.0 * q1 * 0.9f64.sqrt(), 1e-4));
    assert_eq!(f.flow_min_m3h, 0.0);
    assert_eq!(f.efficiency_abc, [0.0, 0.0, 0.75]);
    assert_eq!(f.efficiency_source, EfficiencySource::Global(75.0));
    // Demand: 1100 gpm in all; pattern 1 has 2 h steps and mean 1.
    let d = &im.spec.network.demands[0];
    assert!(close(d.base_m3h, 1100.0 * GPM, 1e-12));
    let p = &im.spec.scenario.patterns[&d.pattern];
    assert_eq!(p.len(), 24);
    for (k, want) in [(0, 1.0), (1, 1.0), (2, 1.2), (3, 1.2), (6, 1.6), (19, 0.4)] {
        assert!(close(p[k], want, 1e-12), "pattern[{k}] = {}", p[k]);
    }
    // Tank link: pipe 110, 18 in, at 3 m/s, but no more than the pump's range plus peak demand.
    let l = &r.tank_links[0];
    assert_eq!((l.id.as_str(), l.neighbour.as_str()), ("tank:2", "agg:10"));
    let pipe_cap = 3.0 * PI / 4.0 * (18.0 * 0.0254f64).powi(2) * 3600.0;
    let through = f.flow_max_m3h + 1100.0 * GPM * 1.6;
    assert!(close(l.capacity_m3h, pipe_cap.min(through), 1e-9));
    // No price in the file: the default tariff, start 0:00.
    assert_eq!(
        im.spec.scenario.tariff_eur_per_kwh,
        DEFAULT_TARIFF_EUR_PER_KWH.to_vec()
    );
    assert_eq!(warnings(&im, WarningKind::Tariff).len(), 1);
    assert_eq!(warnings(&im, WarningKind::Control).len(), 2);
    assert_eq!(im.spec.scenario.simulation_hours, 24.0);
}

#[test]
fn net3_three_point_curves_reservoir_group_and_closed_bypass() {
    let im = imported("Net3");
    let r = &im.report;
    assert_eq!(r.node_map["60"], "River");
    assert_eq!(r.node_map["10"], "agg:10");
    let main = r
        .aggregated_nodes
        .iter()
        .find(|a| a.id == "agg:10")
        .unwrap();
    assert_eq!(main.members.len(), 91);
    let pumps = &im.spec.network.pumps;
    let p10 = pumps.iter().find(|p| p.id == "10").unwrap();
    let p335 = pumps.iter().find(|p| p.id == "335").unwrap();
    assert_eq!((p10.from.as_str(), p10.to.as_str()), ("Lake", "agg:10"));
    assert_eq!((p335.from.as_str(), p335.to.as_str()), ("River", "agg:10"));
    assert_eq!(r.tank_links.len(), 3);
    // Pump 10: EPANET's power function through (0, 104), (2000, 92), (4000, 63) ft / gpm.
    let c = (41.0f64 / 12.0).ln() / 2f64.ln();
    let rr = 12.0 / 2000f64.powf(c);
    let head_ft = |q_gpm: f64| 104.0 - rr * q_gpm.powf(c);
    let q_max_gpm = ((104.0 - 10.4) / rr).powf(1.0 / c);
    let f = fit(&im, "10");
    assert_eq!(f.kind, HeadCurveKind::ThreePoint);
    assert!(close(f.shutoff_head_m, 104.0 * FT, 1e-9));
    assert!(close(f.flow_max_m3h, q_max_gpm * GPM, 1e-6));
    let dev = max_dev(f.head_abc, 0.0, f.flow_max_m3h, |q| head_ft(q / GPM) * FT);
    assert!(
        close(f.head_max_error_m, dev, 1e-6),
        "{} vs {dev}",
        f.head_max_error_m
    );
    assert!(dev < 0.5, "{dev}");
    // Initial statuses: pump 10 closed, 335 open at its design flow 8000 gpm.
    assert_eq!(im.spec.scenario.input_prev_m3h["10"], 0.0);
    assert!(close(
        im.spec.scenario.input_prev_m3h["335"],
        8000.0 * GPM,
        1e-12
    ));
    // Mean demand, from the file: Σ base × mean(pattern), default pattern 1.
    let inp = load("Net3");
    let mean = |id: &str| {
        let m = &inp.pattern(id).unwrap().multipliers;
        m.iter().sum::<f64>() / m.len() as f64
    };
    let want: f64 = inp
        .junctions
        .iter()
        .map(|j| j.demand * mean(j.pattern.as_deref().unwrap_or("1")))
        .sum::<f64>()
        * GPM;
    assert!(close(main.mean_demand_m3h, want, 1e-9));
    let closed = warnings(&im, WarningKind::ClosedLink);
    assert!(closed
        .iter()
        .any(|w| w.contains("330") && w.contains("controls")));
    assert_eq!(warnings(&im, WarningKind::Control).len(), 6);
}

#[test]
fn anytown_efficiency_curve_least_squares_and_shifted_tariff() {
    let im = imported("Anytown");
    let f = fit(&im, "78");
    assert_eq!(f.kind, HeadCurveKind::MultiPoint);
    assert_eq!(f.efficiency_source, EfficiencySource::Curve("E1".into()));
    assert!(!f.efficiency_floored);
    // Normal equations: the residuals at the curve's points of positive efficiency are
    // orthogonal to 1, q and q².
    let pts = [
        (2000.0, 0.50),
        (4000.0, 0.65),
        (6000.0, 0.55),
        (8000.0, 0.40),
    ];
    let e = f.efficiency_abc;
    for k in 0..3 {
        let s: f64 = pts
            .iter()
            .map(|&(q, y)| {
                let q = q * GPM;
                let r = (e[0] * q + e[1]) * q + e[2] - y;
                r * (q / 1000.0).powi(k)
            })
            .sum();
        assert!(s.abs() < 1e-9, "normal equation {k}: {s}");
    }
    // Head curve: piecewise linear through 5 points up to 8000 gpm (181 ft > 10 % of 300 ft).
    assert!(close(f.flow_max_m3h, 8000.0 * GPM, 1e-12));
    let pts_h = [
        (0.0, 300.0),
        (2000.0, 292.0),
        (4000.0, 270.0),
        (6000.0, 230.0),
        (8000.0, 181.0),
    ];
    let lin = |q: f64| {
        let q = q / GPM;
        let i = ((q / 2000.0).floor() as usize).min(3);
        let (x0, y0) = pts_h[i];
        let (x1, y1) = pts_h[i + 1];
        (y0 + (y1 - y0) * (q - x0) / (x1 - x0)) * FT
    };
    let dev = max_dev(f.head_abc, 0.0, f.flow_max_m3h, lin);
    assert!(close(f.head_max_error_m, dev, 1e-6));
    // Start clock 18:00: the first sample has the default tariff's 18-19 h price.
    let t = &im.spec.scenario.tariff_eur_per_kwh;
    assert_eq!(t[0], DEFAULT_TARIFF_EUR_PER_KWH[18]);
    assert_eq!(t[6], DEFAULT_TARIFF_EUR_PER_KWH[0]);
    let pump_w = warnings(&im, WarningKind::Pump);
    assert_eq!(pump_w.iter().filter(|w| w.contains("all zero")).count(), 3);
    // The three parallel pumps: identical fits, all from reservoir 40.
    for id in ["79", "80"] {
        assert_eq!(fit(&im, id).head_abc, f.head_abc);
    }
}

#[test]
fn richmond_lps_bypasses_inflow_and_per_pump_prices() {
    let im = imported("Richmond_skeleton");
    let r = &im.report;
    // Check valves bypassing pump stations are left out, so all 7 pumps are imported.
    assert_eq!(im.spec.network.pumps.len(), 7);
    let cv = warnings(&im, WarningKind::CheckValve);
    assert!(cv.iter().any(|w| w.contains("1033") && w.contains("3A")));
    assert!(cv
        .iter()
        .any(|w| w.contains("1677") && w.contains("2A") && w.contains("1A")));
    // Junction 777: −9.16 l/s, a constant inflow.
    let v = im
        .spec
        .network
        .valves
        .iter()
        .find(|v| v.id == "inflow:agg:777")
        .unwrap();
    assert!(close(v.flow_max_m3h, 9.16 * 3.6, 1e-12));
    assert_eq!(v.from, "src:agg:777");
    // Tank A: 23.5 m diameter, SI file.
    let a = im.spec.network.tanks.iter().find(|t| t.id == "A").unwrap();
    assert!(close(a.area_m2, PI / 4.0 * 23.5 * 23.5, 1e-12));
    assert!(close(a.level_max_m, 3.37, 1e-12));
    // Tank A is joined to three nodes: three links.
    assert_eq!(r.tank_links.iter().filter(|l| l.tank == "A").count(), 3);
    // Pump 4B: multi-point curve 1881 to 111.5 l/s (7.5 m > 10 % of 40 m).
    let f = fit(&im, "4B");
    assert!(close(f.flow_max_m3h, 111.5 * 3.6, 1e-12));
    // Tariff: the mean over the 7 pumps of price × pattern (5C has a flat price 1).
    let hour0 = (2.44 + 2.40925 + 1.0 + 2.46 + 2.41 + 2.456666667 + 2.40925) / 7.0;
    let hour7 = (11.94 + 6.7945 + 1.0 + 11.195 + 7.535 + 12.34 + 6.7945) / 7.0;
    let t = &im.spec.scenario.tariff_eur_per_kwh;
    assert!(
        close(t[0], hour0, 1e-12) && close(t[7], hour7, 1e-12),
        "{t:?}"
    );
    assert!(warnings(&im, WarningKind::Tariff)
        .iter()
        .any(|w| w.contains("mean over the pumps")));
    assert!(warnings(&im, WarningKind::Reservoir)
        .iter()
        .any(|w| w.contains("head pattern 40")));
    assert_eq!(warnings(&im, WarningKind::Control).len(), 14);
}

/// A short closed loop (2 steps, horizon 4, full degrees of freedom): every step converges,
/// meets the junction balance and respects the bounds.
#[test]
fn a_short_closed_loop_runs_on_every_network() {
    for name in ["Net1", "Net3", "Anytown", "Richmond_skeleton"] {
        let settings = ImportSettings {
            simulation_hours: Some(2.0),
            horizon: 4,
            strategy: Strategy::None,
            ..ImportSettings::default()
        };
        let im = import(&load(name), &settings).unwrap();
        let problem = Problem::try_from(im.spec).unwrap();
        let run = sim::run_closed_loop(&problem, Strategy::None, |_| {}).unwrap();
        assert_eq!(run.records.len(), 2);
        let balance = JunctionBalance::new(&problem.network);
        for rec in &run.records {
            assert_eq!(rec.outcome.label(), "converged", "{name} step {}", rec.step);
            let mut res = balance.e.mul_vec(&rec.inputs);
            for (x, y) in res.iter_mut().zip(balance.lambda.mul_vec(&rec.demands)) {
                *x += y;
            }
            assert!(res.iter().all(|v| v.abs() < 1e-6), "{name}: {res:?}");
            for (a, &u) in problem.network.actuators.iter().zip(&rec.inputs) {
                assert!(u >= a.flow_min_m3h - 1e-6 && u <= a.flow_max_m3h + 1e-6);
            }
            assert!(
                rec.energy_cost_eur.is_finite() && rec.energy_cost_eur >= 0.0,
                "{name} step {}: energy cost {} inputs {:?}",
                rec.step,
                rec.energy_cost_eur,
                rec.inputs
            );
        }
    }
}

const SMALL: &str = "\
[JUNCTIONS]
 J1  10  5
 J2  12  3
 J3  12  2
[RESERVOIRS]
 R   0
[TANKS]
 T   50  2  0.5  4  10  0  VC
[PIPES]
 P1  J1  J2  100  200  100
 P2  J2  T   100  200  100  0.5  Open
[PUMPS]
 PU  R   J1  HEAD C1
[VALVES]
 V1  J2  J3  150  FCV  20
[CURVES]
 C1  20  40
 C1  50  30
 C1  80  10
 VC  0   0
 VC  2   150
 VC  5   500
[PATTERNS]
 1   1 2
[ENERGY]
 GLOBAL PRICE 0.2
 GLOBAL PATTERN 1
[OPTIONS]
 Units CMH
[TIMES]
 Duration 24
 Pattern Timestep 12:00
[END]
";

#[test]
fn a_small_file_fcv_volume_curve_curve_above_zero_and_global_price() {
    let inp = InpFile::parse(SMALL).unwrap();
    let im = import(&inp, &ImportSettings::default()).unwrap();
    let net = &im.spec.network;
    // FCV V1 keeps its id and joins the two groups {J1, J2} and {J3}.
    let v1 = net.valves.iter().find(|v| v.id == "V1").unwrap();
    assert_eq!((v1.from.as_str(), v1.to.as_str()), ("agg:J1", "agg:J3"));
    // Volume curve: mean area over [0.5, 4] m: V(0.5) = 37.5, V(4) = 150 + 2·350/3.
    let v_lo = 37.5;
    let v_hi = 150.0 + 2.0 * 350.0 / 3.0;
    assert!(close(net.tanks[0].area_m2, (v_hi - v_lo) / 3.5, 1e-12));
    assert!(!warnings(&im, WarningKind::Tank).is_empty());
    // The curve starts at 20 m³/h: lower bound 0 by convention, said so.
    assert!(warnings(&im, WarningKind::Pump)
        .iter()
        .any(|w| w.contains("starts at 20") && w.contains("lower flow bound is 0")));
    // GLOBAL PRICE 0.2 × pattern 1 (12 h steps): 0.2 then 0.4.
    let t = &im.spec.scenario.tariff_eur_per_kwh;
    assert!(t[..12].iter().all(|&v| close(v, 0.2, 1e-12)));
    assert!(t[12..].iter().all(|&v| close(v, 0.4, 1e-12)));
    assert!(warnings(&im, WarningKind::Tariff).is_empty());
    // A minor loss on P2 is warned about.
    assert!(warnings(&im, WarningKind::MinorLoss)
        .iter()
        .any(|w| w.contains("P2")));
    // Demands: J1+J2 = 8 and J3 = 2 m³/h × pattern 1 (1 then 2): means 12 and 3.
    let d: Vec<(String, f64)> = net
        .demands
        .iter()
        .map(|d| (d.node.clone(), d.base_m3h))
        .collect();
    assert_eq!(
        d,
        vec![("agg:J1".to_string(), 12.0), ("agg:J3".to_string(), 3.0)]
    );
    // An override of the tariff wins.
    let flat = ImportSettings {
        tariff: Some(vec![0.1]),
        ..ImportSettings::default()
    };
    let im = import(&inp, &flat).unwrap();
    assert!(im
        .spec
        .scenario
        .tariff_eur_per_kwh
        .iter()
        .all(|&v| v == 0.1));
    assert!(im.report.tariff_source.contains("user"));
}

#[test]
fn what_the_flow_model_cannot_take_is_rejected_with_a_reason() {
    // A constant-power pump.
    let inp = InpFile::parse(&SMALL.replace("HEAD C1", "POWER 50")).unwrap();
    match import(&inp, &ImportSettings::default()) {
        Err(e @ ImportError::PowerPump { .. }) => {
            let m = e.to_string();
            assert!(
                m.contains("PU") && m.contains("line 13") && m.contains("HEAD curve"),
                "{m}"
            );
        }
        other => panic!("{other:?}"),
    }
    // No tank.
    let no_tank = SMALL
        .replace(" T   50  2  0.5  4  10  0  VC\n", "")
        .replace(" P2  J2  T   100  200  100  0.5  Open\n", "");
    let inp = InpFile::parse(&no_tank).unwrap();
    assert!(matches!(
        import(&inp, &ImportSettings::default()),
        Err(ImportError::NoTank)
    ));
    // A net inflow that varies (negative demand with a pattern) cannot be a fixed source.
    let inp = InpFile::parse(&SMALL.replace(" J3  12  2", " J3  12  -2")).unwrap();
    let e = import(&inp, &ImportSettings::default()).unwrap_err();
    assert!(matches!(e, ImportError::NegativeDemand { .. }), "{e}");
    assert!(e.to_string().contains("agg:J3"));
    // A demand beyond what the pump and the links can bring: J3 is fed only by FCV V1
    // (150 mm at 3 m/s: 190.85 m³/h) and its peak is 200 × 2 (pattern 1).
    let inp = InpFile::parse(&SMALL.replace(" J3  12  2", " J3  12  200")).unwrap();
    let e = import(&inp, &ImportSettings::default()).unwrap_err();
    assert!(matches!(e, ImportError::DemandExceedsSupply { .. }), "{e}");
    let m = e.to_string();
    assert!(
        m.contains("agg:J3") && m.contains("V1 ≤ 190.85") && m.contains("needs up to 400.000"),
        "{m}"
    );
    // Bad settings name the field.
    let bad = ImportSettings {
        sample_time_h: 5.0,
        ..ImportSettings::default()
    };
    let e = import(&InpFile::parse(SMALL).unwrap(), &bad).unwrap_err();
    assert!(e.to_string().contains("sample_time_h = 5"), "{e}");
}

#[test]
fn a_pump_in_parallel_with_an_open_pipe_is_left_out_with_a_warning() {
    let t = SMALL.replace(
        " PU  R   J1  HEAD C1",
        " PU  R   J1  HEAD C1\n PX  J1  J2  HEAD C1",
    );
    let im = import(&InpFile::parse(&t).unwrap(), &ImportSettings::default()).unwrap();
    assert!(im.spec.network.pumps.iter().all(|p| p.id != "PX"));
    assert!(warnings(&im, WarningKind::Pump)
        .iter()
        .any(|w| w.contains("pump PX") && w.contains("left out")));
}

/// Tank links are two-way valves: a valve may have a negative lower bound, a pump may not.
#[test]
fn a_valve_may_be_two_way_but_a_pump_may_not() {
    let text = wdsmpc::config::DEFAULT_CONFIG_TOML;
    let two_way = text.replacen(
        "flow_min_m3h = 0.0\nflow_max_m3h = 150.0",
        "flow_min_m3h = -50.0\nflow_max_m3h = 150.0",
        1,
    );
    assert_ne!(two_way, text);
    let p = Problem::from_toml(&two_way).unwrap();
    let v1 = p.network.actuators.iter().find(|a| a.id == "V1").unwrap();
    assert_eq!(v1.flow_min_m3h, -50.0);
    let pump = text.replacen(
        "flow_min_m3h = 0.0\nflow_max_m3h = 250.0",
        "flow_min_m3h = -1.0\nflow_max_m3h = 250.0",
        1,
    );
    assert_ne!(pump, text);
    let e = Problem::from_toml(&pump).unwrap_err().to_string();
    assert!(
        e.contains("network.pumps[0].flow_min_m3h") && e.contains(">= 0"),
        "{e}"
    );
}

/// [DEMANDS] replaces the [JUNCTIONS] demand of its junction; patterns are averaged over each
/// controller sample from EPANET's pattern time (PATTERN START shifts it).
#[test]
fn demands_section_replaces_and_patterns_are_averaged_per_sample() {
    let t = SMALL
        .replace(" 1   1 2", " 1   1 2\n 2   1 3 5 7")
        .replace("[ENERGY]", "[DEMANDS]\n J1  4  2\n J1  1\n[ENERGY]")
        .replace(
            "Pattern Timestep 12:00",
            "Pattern Timestep 0:30\n Pattern Start 1:00",
        );
    let inp = InpFile::parse(&t).unwrap();
    let im = import(&inp, &ImportSettings::default()).unwrap();
    let scen = &im.spec.scenario;
    let d = im
        .spec
        .network
        .demands
        .iter()
        .find(|d| d.node == "agg:J1")
        .unwrap();
    // agg:J1 = J1's [DEMANDS] (4 × pattern 2, 1 × default pattern 1) + J2's 3 × pattern 1;
    // J1's [JUNCTIONS] demand 5 is replaced. Pattern 2 (1, 3, 5, 7 by half hours) averaged
    // over an hour starting at pattern time 1:00 is always (5 + 7)/2 = 6 or (1 + 3)/2 = 2;
    // pattern 1 (1, 2) averages 1.5 over every hour.
    let series: Vec<f64> = scen.patterns[&d.pattern]
        .iter()
        .map(|p| p * d.base_m3h)
        .collect();
    for (k, v) in series.iter().enumerate() {
        let p2 = if k % 2 == 0 { 6.0 } else { 2.0 };
        let want = 4.0 * p2 + (1.0 + 3.0) * 1.5;
        assert!(close(*v, want, 1e-12), "hour {k}: {v} vs {want}");
    }
    // Periods of 2 h and 1 h divide a day: nothing to warn about.
    assert!(warnings(&im, WarningKind::Pattern).is_empty());
    // A 5-value pattern of 1 h steps does not divide a day: warned.
    let t5 = SMALL
        .replace(" 1   1 2", " 1   1 2 3 4 5")
        .replace("Pattern Timestep 12:00", "Pattern Timestep 1:00");
    let im = import(&InpFile::parse(&t5).unwrap(), &ImportSettings::default()).unwrap();
    assert!(warnings(&im, WarningKind::Pattern)
        .iter()
        .any(|w| w.contains("every 5 h")));
}
