use wdsmpc::{mpc::Mpc, Problem, Strategy};
fn main() {
    let problem = Problem::reference();
    let s = match std::env::args().nth(1).as_deref() { Some("idib") => Strategy::Idib, _ => Strategy::None };
    let mut mpc = Mpc::new(&problem.network, 1.0, &problem.controller, s).unwrap();
    let sc = &problem.scenario;
    let data = mpc.data_at(sc, 0, &sc.initial_levels_m, &sc.input_prev_m3h).unwrap();
    let st = mpc.step(data);
    println!("{:?} obj {} starts {:?}", st.outcome, st.plan.objective, st.result.info.starts);
}
