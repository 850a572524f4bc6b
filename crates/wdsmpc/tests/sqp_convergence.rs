//! On the reference network every step solved from a cold start (no previous plan: the held
//! input is the only start) at the states of the closed loop converges, for every strategy.

use wdsmpc::mpc::Mpc;
use wdsmpc::sim;
use wdsmpc::{Problem, Strategy};

#[test]
fn every_cold_step_of_the_reference_converges() {
    let p = Problem::reference();
    for strategy in Strategy::ALL {
        let run = sim::run_closed_loop(&p, strategy, |_| {}).unwrap();
        let converged = |label: &str| label == "converged";
        assert!(
            run.records.iter().all(|r| converged(r.outcome.label())),
            "{strategy}: closed loop"
        );
        let sample = p.scenario.sample_time_h;
        let mut mpc = Mpc::new(&p.network, sample, &p.controller, strategy).unwrap();
        for r in &run.records {
            mpc.reset();
            let u_prev = match r.step {
                0 => p.scenario.input_prev_m3h.clone(),
                k => run.records[k - 1].inputs.clone(),
            };
            let data = mpc
                .data_at(&p.scenario, r.step, &r.levels, &u_prev)
                .unwrap();
            let st = mpc.step(data);
            assert!(
                converged(st.outcome.label()),
                "{strategy} step {} cold: {:?} ({:?})",
                r.step,
                st.result.kkt,
                st.result.info.message
            );
        }
    }
}
