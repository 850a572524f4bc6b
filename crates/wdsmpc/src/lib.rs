//! # wdsmpc: economic MPC of water distribution systems with move blocking
//!
//! At every step `k` the controller solves, over a horizon of `Np` steps,
//!
//! ```text
//! min  Σ_j  w_e ψ(k+j) Ts Σ_p P_p(q_p(k+j))            pump energy cost under the tariff ψ
//!         + w_s Σ_t (h_t(k+j+1) − h_ref,t)²            tank-level safety
//!         + w_Δ ‖u(k+j) − u(k+j−1)‖²                   actuator smoothness
//!         + Σ_t (linear ξ_t + quadratic ξ_t²)          soft safety band
//! s.t. h(k+j+1) = h(k+j) + Ts diag(1/A) (B_u u + B_d d)   tank dynamics (RK4, exact here)
//!      0 = E u(k+j) + Λ d(k+j)                          junction balance, exactly
//!      u_min ≤ u ≤ u_max,  h_min ≤ h ≤ h_max            hard bounds
//!      s_min − ξ_lo ≤ h ≤ s_max + ξ_hi,  ξ ≥ 0          soft band
//!      u(k+j) = P d(k+j) + N v(k+j), v = blocking map of z
//! ```
//!
//! with `P_p(q) = γ/1000 · q/3600 · H(q)/η(q)` the pump power. The modules follow the data:
//! [`network`] → [`scenario`] → [`model`] → [`blocking`] → [`ocp`] (condensed) or
//! [`stagewise`] (sparse, for large networks) → [`solver`] → [`mpc`] → [`sim`] → [`metrics`] →
//! [`output`]; [`config`] turns a TOML file into a validated [`Problem`].
//!
//! ```
//! use wdsmpc::{mpc::Mpc, Problem, Strategy};
//!
//! // The reference problem of the spec, and the plan an operator would get at hour 7.
//! let problem = Problem::reference();
//! let sc = &problem.scenario;
//! let mut mpc = Mpc::new(&problem.network, sc.sample_time_h, &problem.controller, Strategy::Idib)?;
//! let data = mpc.data_at(sc, 7, &sc.initial_levels_m, &sc.input_prev_m3h)?;
//! let step = mpc.step(data);
//! assert_eq!(step.outcome.label(), "converged");
//! assert_eq!(step.plan.inputs.len(), 24); // one input vector [V1, V2, P1, P2] per hour
//! # Ok::<(), wdsmpc::mpc::MpcError>(())
//! ```

pub mod blocking;
pub mod config;
pub mod epanet;
pub mod generate;
pub mod helper_thread;
pub mod linalg;
pub mod metrics;
pub mod model;
pub mod mpc;
pub mod network;
pub mod ocp;
pub mod output;
pub mod scenario;
pub mod sim;
pub mod solver;
pub mod stagewise;

pub use blocking::Strategy;
pub use config::{ConfigError, ConfigSpec, Problem};

/// A small deterministic generator for the unit tests (no test depends on which sequence).
#[cfg(test)]
pub(crate) mod test_rng {
    pub struct Lcg(pub u64);

    impl Lcg {
        /// The next value, in `[-1, 1)`.
        pub fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }

        /// The next value, in `[0, 1)`.
        pub fn unit(&mut self) -> f64 {
            0.5 * (self.next() + 1.0)
        }
    }
}
