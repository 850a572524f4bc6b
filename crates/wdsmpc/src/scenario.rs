//! The scenario: the time grid, demands and tariff over the simulated days, the initial state and
//! the input applied before the start.
//!
//! A step `k` covers hours `[k Ts, (k+1) Ts)`; its demand is
//! `base × pattern[k mod steps_per_day] × day_multipliers[k div steps_per_day]` and its price is
//! `tariff[k mod steps_per_day]`. Validation guarantees data for every step a controller with the
//! configured horizon will look at (`simulation_steps + horizon − 1` steps).

#[derive(Clone, Debug)]
pub struct Scenario {
    pub sample_time_h: f64,
    pub simulation_steps: usize,
    pub steps_per_day: usize,
    /// Price per step of the day [EUR/kWh].
    pub tariff_eur_per_kwh: Vec<f64>,
    pub day_multipliers: Vec<f64>,
    /// Per demand (network order): base flow [m³/h].
    pub demand_base_m3h: Vec<f64>,
    /// Per demand (network order): its pattern, one value per step of the day.
    pub demand_patterns: Vec<Vec<f64>>,
    /// Per tank (network order) [m].
    pub initial_levels_m: Vec<f64>,
    /// Per input (network order): `u(−1)` [m³/h].
    pub input_prev_m3h: Vec<f64>,
}

impl Scenario {
    /// Steps for which demand and tariff data exist.
    pub fn available_steps(&self) -> usize {
        self.day_multipliers.len() * self.steps_per_day
    }

    /// Demands of step `k` [m³/h], network order. `k < available_steps()`.
    pub fn demand_m3h(&self, k: usize) -> Vec<f64> {
        let day = self.day_multipliers[k / self.steps_per_day];
        let slot = k % self.steps_per_day;
        self.demand_base_m3h
            .iter()
            .zip(&self.demand_patterns)
            .map(|(base, pattern)| base * pattern[slot] * day)
            .collect()
    }

    /// Price of step `k` [EUR/kWh].
    pub fn tariff_eur_per_kwh(&self, k: usize) -> f64 {
        self.tariff_eur_per_kwh[k % self.steps_per_day]
    }

    /// Start of step `k` in hours.
    pub fn hour_of(&self, k: usize) -> f64 {
        k as f64 * self.sample_time_h
    }
}
