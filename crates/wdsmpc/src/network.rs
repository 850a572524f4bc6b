//! The network: what exists and how it connects. Nodes (reservoirs, tanks, junctions),
//! actuators (valves and pumps, each a directed flow link between two nodes) and demands.
//!
//! A `Network` is only built by validation (`config`), so every id resolves, every bound is
//! ordered and every pump curve is positive on its flow range. The incidence matrices it exposes
//! follow the input order: valves first, then pumps, each in file order.

use crate::linalg::Mat;
use crate::model::PumpCurve;

/// Where a link or demand attaches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeRef {
    Reservoir(usize),
    Tank(usize),
    Junction(usize),
}

/// A prismatic storage tank (volume = area × level).
#[derive(Clone, Debug)]
pub struct Tank {
    pub id: String,
    pub area_m2: f64,
    pub level_min_m: f64,
    pub level_max_m: f64,
    pub safety_min_m: f64,
    pub safety_max_m: f64,
    pub level_ref_m: f64,
}

impl Tank {
    /// How far `level_m` lies outside the safety band `[safety_min_m, safety_max_m]` (0 inside).
    pub fn band_violation_m(&self, level_m: f64) -> f64 {
        (self.safety_min_m - level_m)
            .max(level_m - self.safety_max_m)
            .max(0.0)
    }
}

#[derive(Clone, Debug)]
pub enum ActuatorKind {
    /// A flow-control valve: the flow is set directly.
    Valve,
    /// A variable-speed pump: the flow is set, the power follows from its curves.
    Pump(PumpCurve),
}

/// A controlled flow link `from → to` with flow in `[flow_min_m3h, flow_max_m3h]`.
#[derive(Clone, Debug)]
pub struct Actuator {
    pub id: String,
    pub kind: ActuatorKind,
    pub from: NodeRef,
    pub to: NodeRef,
    pub flow_min_m3h: f64,
    pub flow_max_m3h: f64,
}

impl Actuator {
    pub fn pump_curve(&self) -> Option<&PumpCurve> {
        match &self.kind {
            ActuatorKind::Pump(c) => Some(c),
            ActuatorKind::Valve => None,
        }
    }
}

/// A demand drawn from a tank or a junction: `base_m3h × pattern[step of day] × day multiplier`.
#[derive(Clone, Debug)]
pub struct Demand {
    pub id: String,
    pub node: NodeRef,
    pub base_m3h: f64,
    pub pattern: String,
}

#[derive(Clone, Debug)]
pub struct Network {
    pub name: String,
    pub description: String,
    pub gamma_n_per_m3: f64,
    pub reservoirs: Vec<String>,
    pub tanks: Vec<Tank>,
    pub junctions: Vec<String>,
    /// Valves first, then pumps: this is the order of the input vector `u`.
    pub actuators: Vec<Actuator>,
    pub demands: Vec<Demand>,
}

impl Network {
    pub fn n_tanks(&self) -> usize {
        self.tanks.len()
    }

    pub fn n_inputs(&self) -> usize {
        self.actuators.len()
    }

    pub fn n_demands(&self) -> usize {
        self.demands.len()
    }

    /// Indices (into the input vector) of the pumps.
    pub fn pump_indices(&self) -> Vec<usize> {
        (0..self.actuators.len())
            .filter(|&i| self.actuators[i].pump_curve().is_some())
            .collect()
    }

    pub fn input_lower(&self) -> Vec<f64> {
        self.actuators.iter().map(|a| a.flow_min_m3h).collect()
    }

    pub fn input_upper(&self) -> Vec<f64> {
        self.actuators.iter().map(|a| a.flow_max_m3h).collect()
    }

    /// Tank inflow incidence `B_u` (tanks × inputs): +1 where an actuator fills the tank,
    /// −1 where it drains it.
    pub fn tank_input_incidence(&self) -> Mat {
        self.link_incidence(self.tanks.len(), |n| match n {
            NodeRef::Tank(t) => Some(t),
            _ => None,
        })
    }

    /// Tank demand incidence `B_d` (tanks × demands): −1 where a demand is drawn from the tank.
    pub fn tank_demand_incidence(&self) -> Mat {
        self.demand_incidence(self.tanks.len(), |n| match n {
            NodeRef::Tank(t) => Some(t),
            _ => None,
        })
    }

    /// Junction balance `E` (junctions × inputs) of `0 = E u + Λ d`.
    pub fn junction_input_incidence(&self) -> Mat {
        self.link_incidence(self.junctions.len(), |n| match n {
            NodeRef::Junction(j) => Some(j),
            _ => None,
        })
    }

    /// Junction balance `Λ` (junctions × demands) of `0 = E u + Λ d`.
    pub fn junction_demand_incidence(&self) -> Mat {
        self.demand_incidence(self.junctions.len(), |n| match n {
            NodeRef::Junction(j) => Some(j),
            _ => None,
        })
    }

    fn link_incidence(&self, n_nodes: usize, pick: impl Fn(NodeRef) -> Option<usize>) -> Mat {
        let mut m = Mat::zeros(n_nodes, self.actuators.len());
        for (i, a) in self.actuators.iter().enumerate() {
            if let Some(k) = pick(a.to) {
                m[(k, i)] += 1.0;
            }
            if let Some(k) = pick(a.from) {
                m[(k, i)] -= 1.0;
            }
        }
        m
    }

    fn demand_incidence(&self, n_nodes: usize, pick: impl Fn(NodeRef) -> Option<usize>) -> Mat {
        let mut m = Mat::zeros(n_nodes, self.demands.len());
        for (i, d) in self.demands.iter().enumerate() {
            if let Some(k) = pick(d.node) {
                m[(k, i)] -= 1.0;
            }
        }
        m
    }
}
