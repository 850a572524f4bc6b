use wdsmpc::{metrics, sim, Problem, Strategy};
fn main() {
    let mut problem = Problem::reference();
    let starts: Vec<String> = std::env::args().skip(1).collect();
    if !starts.is_empty() {
        problem.controller.solver.starts = starts.iter().map(|s| match s.as_str() {"warm"=>wdsmpc::solver::StartPoint::Warm,"hold"=>wdsmpc::solver::StartPoint::Hold,_=>wdsmpc::solver::StartPoint::Midrange}).collect();
    }
    for s in Strategy::ALL {
        let r = sim::run_closed_loop(&problem, s, |_| {}).unwrap();
        let m = metrics::summarise(&problem.network, &r);
        println!("{s}: energy {:.3} total {:.3} t_mean {:.2}ms med {:.2}ms it {:.1} status {:?} final {:?} bal {:.1e} viol {:.1e}",
            m.energy_cost_eur, m.total_cost, 1e3*m.solve_time_s.mean, 1e3*m.solve_time_s.median, m.sqp_iterations_mean, m.status_counts, m.final_levels_m, m.max_mass_balance_residual_m3h, m.max_bound_violation);
        println!("   band viol max {:.3} steps {}  starts won: {:?}", m.max_band_violation_m, m.band_violation_steps, {
            let mut c = std::collections::BTreeMap::new(); for rec in &r.records { *c.entry(rec.sqp_iterations).or_insert(0)+=1; } c });
        if std::env::var("TRACE").is_ok() { for rec in &r.records { println!("{} h={:?} u={:?} it={} obj={:.3}", rec.step, rec.levels_next.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>(), rec.inputs.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>(), rec.sqp_iterations, rec.plan_objective); } }
    }
}
#[allow(dead_code)]
fn detail() {}
