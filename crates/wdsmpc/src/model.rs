//! The model: tank dynamics, the junction balance and pump power.
//!
//! Continuous dynamics `A_n dh_n/dt = Σ inflows − Σ outflows − demands`, i.e.
//! `dx/dt = diag(1/A) (B_u u + B_d d)`, discretised with RK4 over one sample with `u` and `d`
//! held. The right-hand side does not depend on `x`, so RK4 is exact here and the discrete model
//! is the affine map `x⁺ = x + Ts · diag(1/A)(B_u u + B_d d)`; [`TankDynamics::rk4_step`] computes
//! the RK4 step itself and the tests check the two agree.
//!
//! The junction balance `0 = E u + Λ d` is parametrised as `u = P d + N v` with `P = −E⁺Λ` and
//! `N` an orthonormal basis of the null space of `E`, so every `v` satisfies it exactly.

use crate::linalg::{self, Mat};
use crate::network::Network;

/// Pump head `H(q) = a q² + b q + c` [m] and efficiency `η(q) = a q² + b q + c` [-] with the
/// electric power `P(q) = γ/1000 · q/3600 · H(q)/η(q)` [kW], q in m³/h.
#[derive(Clone, Debug, PartialEq)]
pub struct PumpCurve {
    pub head_abc: [f64; 3],
    pub efficiency_abc: [f64; 3],
    pub gamma_n_per_m3: f64,
}

/// Value and first two derivatives of a scalar function at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Taylor2 {
    pub value: f64,
    pub d1: f64,
    pub d2: f64,
}

fn quadratic(abc: [f64; 3], q: f64) -> Taylor2 {
    let [a, b, c] = abc;
    Taylor2 {
        value: (a * q + b) * q + c,
        d1: 2.0 * a * q + b,
        d2: 2.0 * a,
    }
}

impl PumpCurve {
    pub fn head_m(&self, q: f64) -> f64 {
        quadratic(self.head_abc, q).value
    }

    pub fn efficiency(&self, q: f64) -> f64 {
        quadratic(self.efficiency_abc, q).value
    }

    /// Minimum of a quadratic on `[lo, hi]` (ends and the vertex if inside).
    pub fn quadratic_min_on(abc: [f64; 3], lo: f64, hi: f64) -> (f64, f64) {
        let mut best = (lo, quadratic(abc, lo).value);
        let mut consider = |q: f64| {
            let v = quadratic(abc, q).value;
            if v < best.1 {
                best = (q, v);
            }
        };
        consider(hi);
        if abc[0] != 0.0 {
            let vertex = -abc[1] / (2.0 * abc[0]);
            if vertex > lo && vertex < hi {
                consider(vertex);
            }
        }
        best
    }

    /// Power [kW] and its exact first and second derivatives in q.
    ///
    /// With `n(q) = q H(q)` and `k = γ / 3.6e6`: `P = k n/η`,
    /// `P' = k (n'η − nη')/η²`, `P'' = k [(n''η − nη'')/η² − 2η'(n'η − nη')/η³]`.
    pub fn power_kw(&self, q: f64) -> Taylor2 {
        let k = self.gamma_n_per_m3 / 3.6e6;
        let h = quadratic(self.head_abc, q);
        let e = quadratic(self.efficiency_abc, q);
        let n = q * h.value;
        let n1 = h.value + q * h.d1;
        let n2 = 2.0 * h.d1 + q * h.d2;
        let num1 = n1 * e.value - n * e.d1;
        Taylor2 {
            value: k * n / e.value,
            d1: k * num1 / (e.value * e.value),
            d2: k
                * ((n2 * e.value - n * e.d2) / (e.value * e.value)
                    - 2.0 * e.d1 * num1 / (e.value * e.value * e.value)),
        }
    }

    /// Power on the whole real line: exact on `[lo, hi]`, and outside it the second-order
    /// expansion at the nearest end with its curvature clipped at zero. The optimiser may probe
    /// flows slightly outside the bounds while it recovers feasibility; there the efficiency
    /// curve could reach zero, and this keeps the merit function finite and smooth enough.
    pub fn power_kw_extended(&self, q: f64, lo: f64, hi: f64) -> Taylor2 {
        if q >= lo && q <= hi {
            return self.power_kw(q);
        }
        let end = if q < lo { lo } else { hi };
        let t = self.power_kw(end);
        let dq = q - end;
        let c = t.d2.max(0.0);
        Taylor2 {
            value: t.value + t.d1 * dq + 0.5 * c * dq * dq,
            d1: t.d1 + c * dq,
            d2: c,
        }
    }
}

/// Discrete tank dynamics `x⁺ = x + F u + G d` with `F = Ts diag(1/A) B_u`, `G = Ts diag(1/A) B_d`.
#[derive(Clone, Debug)]
pub struct TankDynamics {
    pub sample_time_h: f64,
    pub area_m2: Vec<f64>,
    pub b_u: Mat,
    pub b_d: Mat,
    /// `Ts diag(1/A) B_u`.
    pub f_u: Mat,
    /// `Ts diag(1/A) B_d`.
    pub f_d: Mat,
}

impl TankDynamics {
    pub fn new(network: &Network, sample_time_h: f64) -> Self {
        let b_u = network.tank_input_incidence();
        let b_d = network.tank_demand_incidence();
        let area_m2: Vec<f64> = network.tanks.iter().map(|t| t.area_m2).collect();
        let scale = |m: &Mat| {
            let mut s = m.clone();
            for (t, area) in area_m2.iter().enumerate() {
                s.row_mut(t)
                    .iter_mut()
                    .for_each(|v| *v *= sample_time_h / area);
            }
            s
        };
        let (f_u, f_d) = (scale(&b_u), scale(&b_d));
        TankDynamics {
            sample_time_h,
            area_m2,
            b_u,
            b_d,
            f_u,
            f_d,
        }
    }

    /// `dx/dt` [m/h].
    pub fn derivative(&self, _x: &[f64], u: &[f64], d: &[f64]) -> Vec<f64> {
        let mut q = self.b_u.mul_vec(u);
        linalg::axpy(1.0, &self.b_d.mul_vec(d), &mut q);
        q.iter().zip(&self.area_m2).map(|(q, a)| q / a).collect()
    }

    /// One classical RK4 step over the sample time with `u` and `d` held.
    pub fn rk4_step(&self, x: &[f64], u: &[f64], d: &[f64]) -> Vec<f64> {
        let h = self.sample_time_h;
        let shifted = |k: &[f64], s: f64| -> Vec<f64> {
            x.iter().zip(k).map(|(xi, ki)| xi + s * ki).collect()
        };
        let k1 = self.derivative(x, u, d);
        let k2 = self.derivative(&shifted(&k1, h / 2.0), u, d);
        let k3 = self.derivative(&shifted(&k2, h / 2.0), u, d);
        let k4 = self.derivative(&shifted(&k3, h), u, d);
        (0..x.len())
            .map(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
            .collect()
    }

    /// The affine discrete map `x + F u + G d` (equal to [`Self::rk4_step`] for this model).
    pub fn step(&self, x: &[f64], u: &[f64], d: &[f64]) -> Vec<f64> {
        let mut next = x.to_vec();
        linalg::axpy(1.0, &self.f_u.mul_vec(u), &mut next);
        linalg::axpy(1.0, &self.f_d.mul_vec(d), &mut next);
        next
    }
}

/// The junction balance `0 = E u + Λ d` and its parametrisation `u = P d + N v`.
#[derive(Clone, Debug)]
pub struct JunctionBalance {
    pub e: Mat,
    pub lambda: Mat,
    /// `P = −E⁺Λ` (inputs × demands): the minimum-norm particular solution.
    pub p: Mat,
    /// Orthonormal basis of the null space of `E` (inputs × free directions).
    pub n: Mat,
}

impl JunctionBalance {
    pub fn new(network: &Network) -> Self {
        let e = network.junction_input_incidence();
        let lambda = network.junction_demand_incidence();
        let spaces = linalg::row_and_null_space(&e);
        let e_pinv = linalg::pseudo_inverse(&e, &spaces);
        let mut p = e_pinv.mul(&lambda);
        for i in 0..p.rows() {
            p.row_mut(i).iter_mut().for_each(|v| *v = -*v);
        }
        JunctionBalance {
            e,
            lambda,
            p,
            n: spaces.null_basis,
        }
    }

    /// Number of free directions `n_v` (inputs minus the rank of `E`).
    pub fn n_free(&self) -> usize {
        self.n.cols()
    }

    /// `u = P d + N v`.
    pub fn input(&self, d: &[f64], v: &[f64]) -> Vec<f64> {
        let mut u = self.p.mul_vec(d);
        linalg::axpy(1.0, &self.n.mul_vec(v), &mut u);
        u
    }

    /// `v = Nᵀ u` (the free coordinates of an input; exact when `u` satisfies the balance).
    pub fn free_coordinates(&self, u: &[f64]) -> Vec<f64> {
        self.n.tmul_vec(u)
    }

    /// `‖E u + Λ d‖∞` [m³/h].
    pub fn residual(&self, u: &[f64], d: &[f64]) -> f64 {
        let mut r = self.e.mul_vec(u);
        linalg::axpy(1.0, &self.lambda.mul_vec(d), &mut r);
        linalg::norm_inf(&r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p1() -> PumpCurve {
        PumpCurve {
            head_abc: [-0.00032, 0.0, 55.0],
            efficiency_abc: [-2e-05, 0.006, 0.3],
            gamma_n_per_m3: 9810.0,
        }
    }

    #[test]
    fn power_matches_a_hand_computation() {
        // q = 150: H = 55 − 0.00032·22500 = 47.8, η = 0.3 + 0.9 − 0.45 = 0.75,
        // P = 9.81 · (150/3600) · 47.8 / 0.75 = 0.40875 · 47.8 / 0.75 = 26.0510 kW.
        let p = p1().power_kw(150.0);
        assert!((p.value - 9.81 * 150.0 / 3600.0 * 47.8 / 0.75).abs() < 1e-12);
        assert!((p.value - 26.0510).abs() < 1e-9);
    }

    #[test]
    fn power_derivatives_match_finite_differences() {
        let curve = p1();
        for &q in &[0.0, 1.0, 30.0, 90.0, 150.0, 210.0, 249.0] {
            let t = curve.power_kw(q);
            let h = 1e-4;
            let (lo, hi) = (curve.power_kw(q - h), curve.power_kw(q + h));
            let d1_fd = (hi.value - lo.value) / (2.0 * h);
            let d2_fd = (hi.value - 2.0 * t.value + lo.value) / (h * h);
            let d2_from_d1 = (hi.d1 - lo.d1) / (2.0 * h);
            assert!((t.d1 - d1_fd).abs() < 1e-7 * (1.0 + t.d1.abs()), "q={q}");
            assert!((t.d2 - d2_fd).abs() < 1e-4, "q={q}: {} vs {}", t.d2, d2_fd);
            assert!((t.d2 - d2_from_d1).abs() < 1e-8, "q={q}");
        }
    }

    #[test]
    fn power_is_nonconvex_at_low_flow_and_convex_near_the_top() {
        let curve = p1();
        assert!(curve.power_kw(20.0).d2 < 0.0);
        assert!(curve.power_kw(240.0).d2 > 0.0);
    }

    #[test]
    fn extension_outside_the_range_is_continuous_with_first_derivative() {
        let curve = p1();
        let (lo, hi) = (0.0, 250.0);
        for &end in &[lo, hi] {
            let inside = curve.power_kw(end);
            let dir = if end == lo { -1.0 } else { 1.0 };
            let out = curve.power_kw_extended(end + dir * 1e-9, lo, hi);
            assert!((out.value - inside.value).abs() < 1e-8);
            assert!((out.d1 - inside.d1).abs() < 1e-8);
        }
    }

    #[test]
    fn rk4_step_equals_the_affine_discrete_model() {
        let net = crate::Problem::reference().network;
        let dynamics = TankDynamics::new(&net, 1.0);
        let (x, u, d) = ([2.8, 3.2], [40.0, 110.0, 90.0, 60.0], [30.0, 50.0, 60.0]);
        let rk4 = dynamics.rk4_step(&x, &u, &d);
        let affine = dynamics.step(&x, &u, &d);
        // By hand: T1 gains P1 − V1 − d1 = 90 − 40 − 30 = 20 m³/h over 150 m²;
        // T2 gains V1 + P2 − V2 = 40 + 60 − 110 = −10 m³/h over 250 m².
        let by_hand = [2.8 + 20.0 / 150.0, 3.2 - 10.0 / 250.0];
        for i in 0..2 {
            assert!((rk4[i] - affine[i]).abs() < 1e-14);
            assert!((rk4[i] - by_hand[i]).abs() < 1e-14);
        }
    }

    #[test]
    fn balance_parametrisation_meets_the_junction_exactly() {
        let net = crate::Problem::reference().network;
        let b = JunctionBalance::new(&net);
        assert_eq!(b.n_free(), 3);
        let d = [30.0, 50.0, 60.0];
        let u = b.input(&d, &[12.0, -4.0, 7.5]);
        // V2 = d2 + d3, the free coordinates are V1, P1, P2 themselves.
        assert_eq!(u, vec![12.0, 110.0, -4.0, 7.5]);
        assert!(b.residual(&u, &d) == 0.0);
    }

    #[test]
    fn quadratic_minimum_on_interval() {
        // η of P1 on [0, 250]: vertex at 150 is a maximum, so the minimum is at an end.
        let (q, v) = PumpCurve::quadratic_min_on([-2e-05, 0.006, 0.3], 0.0, 250.0);
        assert_eq!(q, 0.0);
        assert!((v - 0.3).abs() < 1e-15);
        // A convex quadratic with vertex inside.
        let (q, v) = PumpCurve::quadratic_min_on([1.0, -2.0, 3.0], 0.0, 5.0);
        assert!((q - 1.0).abs() < 1e-15 && (v - 2.0).abs() < 1e-15);
    }
}
