//! The condensed OCP's kept pump evaluations ([`PumpPoint`]): what the SQP's objective,
//! gradient and Hessian read through one kept evaluation is what each computes afresh, to the
//! bit, whichever point and instance come in which order.

mod common;

use wdsmpc::linalg::Mat;
use wdsmpc::ocp::{Convexification, GradientScratch, OcpInstance, OcpStructure, PumpPoint};
use wdsmpc::{Problem, Strategy};

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The objective, gradient and convexified Hessian at `w`, through `kept`.
fn through(kept: &mut PumpPoint, s: &OcpStructure, inst: &OcpInstance, w: &[f64]) -> Vec<u64> {
    let parts = inst.objective_parts_with(s, w, kept.at(s, inst, w));
    let mut g = Vec::new();
    let pumps = kept.at(s, inst, w);
    inst.gradient_into_with(s, w, &mut g, &mut GradientScratch::default(), pumps);
    let mut h = Mat::zeros(s.n_z, s.n_z);
    let pumps = kept.at(s, inst, w);
    let h_diag = inst.convexified_hessian_with(
        s,
        (1e-8, true),
        pumps,
        &mut h,
        &mut Convexification::default(),
    );
    let mut out = bits(&[parts.economic, parts.safety, parts.smoothness, parts.slack]);
    out.extend(bits(&g));
    out.extend(bits(h.as_slice()));
    out.extend(bits(&h_diag));
    out
}

/// The same, each computed afresh.
fn afresh(s: &OcpStructure, inst: &OcpInstance, w: &[f64]) -> Vec<u64> {
    let parts = inst.objective_parts(s, w);
    let g = inst.gradient(s, w);
    let mut h = Mat::zeros(s.n_z, s.n_z);
    let h_diag =
        inst.convexified_hessian(s, w, 1e-8, true, &mut h, &mut Convexification::default());
    let mut out = bits(&[parts.economic, parts.safety, parts.smoothness, parts.slack]);
    out.extend(bits(&g));
    out.extend(bits(h.as_slice()));
    out.extend(bits(&h_diag));
    out
}

#[test]
fn kept_pump_evaluations_are_those_of_the_point_and_instance_asked_for() {
    let problem = Problem::reference();
    let mpc = common::controller(&problem, Strategy::Idib, |_| {});
    let s = mpc.condensed().expect("the reference network is condensed");
    let sc = &problem.scenario;
    // Two steps' data, the second from another state (other demands, tariff and previous
    // input, so other flows at the same point), and two points.
    let data_a = common::first_data(&problem, &mpc);
    let (levels, u_prev) = common::random_state(&problem, &[0.3, 0.6], &[0.2, 0.4, 0.7, 0.9]);
    let data_b = mpc.data_at(sc, 7, &levels, &u_prev).unwrap();
    let (a, b) = (s.instance(data_a.clone()), s.instance(data_b));
    let w0 = common::hold_start(s, &a, &data_a);
    let mut w1 = w0.clone();
    for (i, v) in w1[..s.n_z].iter_mut().enumerate() {
        *v += 0.5 + 0.1 * i as f64;
    }
    let pump_flows = |inst: &OcpInstance| {
        let mut flows = PumpPoint::default();
        let economic = inst
            .objective_parts_with(s, &w1, flows.at(s, inst, &w1))
            .economic;
        economic.to_bits()
    };
    assert_ne!(
        pump_flows(&a),
        pump_flows(&b),
        "the instances' pumps must differ at w1"
    );
    let mut kept = PumpPoint::default();
    for (inst, w) in [
        (&a, &w0),
        (&a, &w1),
        (&b, &w1),
        (&a, &w1),
        (&a, &w0),
        (&a, &w0),
    ] {
        assert_eq!(through(&mut kept, s, inst, w), afresh(s, inst, w));
    }
}
