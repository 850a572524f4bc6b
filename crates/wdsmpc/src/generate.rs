//! Synthetic networks: a configuration built from a few counts and a seed, shaped like a real
//! transport network and valid by construction.
//!
//! # Shape
//!
//! Every tank and junction has one *primary* supply link, which makes a tree rooted at the
//! reservoirs: some tanks (the heads of pressure zones) are fed by a pump from a reservoir, the
//! others by a booster pump or a valve from an upstream tank; every junction is fed by a valve
//! from an upstream tank. The remaining actuators are *extra* links that mesh the tree between
//! tanks: second sources (a pump from a reservoir into a zone), and boosters and valves from a
//! tank to a downstream tank. Every link goes from an earlier node to a later one in the tree's
//! order, so the network has no cycle of controlled links. Demands sit on tanks and junctions
//! (every junction has at least one); each follows one of three daily patterns, under a
//! three-level tariff and a multiplier per day.
//!
//! Junctions are delivery points with exactly one link, their inflow valve, so the balance fixes
//! that valve to the junction's demand. This matters under move blocking, which acts on the free
//! coordinates `v` of `u = P d + N v`: a junction with several links would have the
//! minimum-norm `P d` spread its demand over all of them (`d / n` each), so a flow proportional to
//! the junction's daily swing would run through every one of them whatever the blocked `v` (held
//! over a block) does, out of a source tank, or into a downstream tank, that was not sized for
//! it. Seen on early versions: the blocked OCPs became infeasible (hard level bounds).
//!
//! # Sizing (the invariant)
//!
//! Each node's *peak throughput* `R` is its own peak demand (`base × max pattern × 1.08`, the
//! largest day multiplier that can be drawn) plus the peak throughput of its children in the tree.
//! Its primary link's capacity is `R` times a margin in [1.5, 2.2], every flow bound starts at 0,
//! and extra links carry 30–80 % of their target's `R`. So at every step of the scenario the
//! *steady policy* (every primary link carries exactly what its subtree draws at that step, extra
//! links are shut) meets every demand within the actuator bounds and keeps every tank's level
//! constant: the junction balance is feasible, and a controller can keep the tanks in their band.
//! Tanks store 6 to 14 hours of their mean throughput inside the band, which leaves room to shift
//! pumping to cheap hours. The junction rows of the balance are independent (each junction has a
//! primary valve no other junction touches). `u(−1)` is the steady policy at step 0.
//!
//! # Determinism
//!
//! The only source of randomness is [`SplitMix64`] seeded with the seed (the day multipliers have
//! a stream of their own, from the seed mixed with a constant); the same settings give the same
//! configuration, bit for bit, on every platform. The network (tanks, links, curves, demands,
//! patterns, tariff) does not depend on the horizon or the simulation's length: those set only
//! how many day multipliers are drawn, and day `d`'s multiplier is the same for every length.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::blocking::Strategy;
use crate::config::{
    BlockingSpec, ConfigSpec, ControllerSpec, DemandSpec, IdSpec, NetworkSpec, PumpSpec,
    ScenarioSpec, TankSpec, ValveSpec,
};
use crate::mpc::{SlackPenalty, Weights};
use crate::solver::settings::SqpSettings;

/// SplitMix64 (Steele, Lea and Flood, 2014; the seeding generator of the xoshiro family): a
/// 64-bit state advanced by a Weyl increment and scrambled by two multiply-xorshift rounds.
/// Small, fast, and statistically sound for generating test networks; not for cryptography.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`, from the top 53 bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in `0..n` (`n ≥ 1`), by Lemire's multiply-shift (bias below 2⁻⁶⁴ · n).
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n >= 1);
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// `true` with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

/// What to generate: element counts, the controller's horizon and strategy, and the seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateSettings {
    pub seed: u64,
    pub reservoirs: usize,
    pub tanks: usize,
    pub pumps: usize,
    pub valves: usize,
    pub junctions: usize,
    pub demands: usize,
    /// Controller horizon in steps of 1 h; block lengths are [`scaled_block_lengths`].
    pub horizon: usize,
    pub simulation_hours: usize,
    pub strategy: Strategy,
}

/// The size of the Barcelona drinking water network of the economic-MPC literature.
pub const BARCELONA: (usize, usize, usize, usize, usize, usize) = (9, 63, 61, 53, 17, 88);

/// The largest network `generate` accepts (tanks + junctions), to keep a typo from exhausting
/// memory.
pub const MAX_NODES: usize = 5000;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GenerateError {
    #[error("{field} = {value}: {expected}")]
    Invalid {
        field: &'static str,
        value: String,
        expected: String,
    },
}

fn invalid(
    field: &'static str,
    value: impl ToString,
    expected: impl Into<String>,
) -> GenerateError {
    GenerateError::Invalid {
        field,
        value: value.to_string(),
        expected: expected.into(),
    }
}

impl GenerateSettings {
    /// The Barcelona-size preset: 9 sources, 63 tanks, 114 actuators (61 pumps, 53 valves),
    /// 17 junctions, 88 demands; horizon 24, 72 h simulated, `idib`. (The literature gives the
    /// totals; the split of the actuators and the number of sources are this generator's choice.)
    pub fn barcelona(seed: u64) -> Self {
        let (reservoirs, tanks, pumps, valves, junctions, demands) = BARCELONA;
        GenerateSettings {
            seed,
            reservoirs,
            tanks,
            pumps,
            valves,
            junctions,
            demands,
            horizon: 24,
            simulation_hours: 72,
            strategy: Strategy::Idib,
        }
    }

    /// A network of `tanks` tanks with the other counts in Barcelona's proportions (rounded; at
    /// least one reservoir, one pump per reservoir, one demand per junction). `scaled(63, s)` is
    /// `barcelona(s)`; `scaled(2, s)` has the shape of the reference network.
    pub fn scaled(tanks: usize, seed: u64) -> Self {
        let (r, t, p, v, j, d) = BARCELONA;
        let prop = |n: usize| ((n * tanks) as f64 / t as f64).round() as usize;
        let reservoirs = prop(r).clamp(1, tanks.max(1));
        let pumps = prop(p).max(reservoirs);
        let junctions = prop(j);
        let demands = prop(d).max(junctions);
        let valves = prop(v)
            .max(junctions)
            .max((tanks + junctions).saturating_sub(pumps));
        GenerateSettings {
            tanks,
            reservoirs,
            pumps,
            valves,
            junctions,
            demands,
            ..GenerateSettings::barcelona(seed)
        }
    }

    /// Checks that a network of these counts can be built; the error names the field.
    pub fn validate(&self) -> Result<(), GenerateError> {
        if self.tanks == 0 {
            return Err(invalid("tanks", 0, "at least 1"));
        }
        if self.tanks + self.junctions > MAX_NODES {
            return Err(invalid(
                "tanks + junctions",
                self.tanks + self.junctions,
                format!("at most {MAX_NODES}"),
            ));
        }
        if self.reservoirs == 0 || self.reservoirs > self.tanks {
            return Err(invalid(
                "reservoirs",
                self.reservoirs,
                format!(
                    "between 1 and the number of tanks {} (each reservoir feeds its own zone)",
                    self.tanks
                ),
            ));
        }
        if self.pumps < self.reservoirs {
            return Err(invalid(
                "pumps",
                self.pumps,
                format!(
                    "at least the number of reservoirs {} (each feeds a zone through a pump)",
                    self.reservoirs
                ),
            ));
        }
        if self.valves < self.junctions {
            return Err(invalid(
                "valves",
                self.valves,
                format!(
                    "at least the number of junctions {} (each is fed by a valve)",
                    self.junctions
                ),
            ));
        }
        if self.pumps + self.valves < self.tanks + self.junctions {
            return Err(invalid(
                "pumps + valves",
                self.pumps + self.valves,
                format!(
                    "at least tanks + junctions = {} (every tank and junction needs a supply link)",
                    self.tanks + self.junctions
                ),
            ));
        }
        if self.demands < self.junctions {
            return Err(invalid(
                "demands",
                self.demands,
                format!(
                    "at least the number of junctions {} (each junction serves a demand)",
                    self.junctions
                ),
            ));
        }
        if self.demands > 20 * MAX_NODES {
            return Err(invalid(
                "demands",
                self.demands,
                format!("at most {}", 20 * MAX_NODES),
            ));
        }
        if self.horizon == 0 || self.horizon > 24 * 366 {
            return Err(invalid("horizon", self.horizon, "between 1 and 8784 steps"));
        }
        if self.simulation_hours == 0 || self.simulation_hours > 24 * 366 {
            return Err(invalid(
                "simulation_hours",
                self.simulation_hours,
                "between 1 and 8784 hours",
            ));
        }
        Ok(())
    }
}

/// The reference problem's block lengths `[1, 2, 3, 4, 5, 9]` (for 24 steps) scaled to `horizon`:
/// the same six blocks in the same proportions, rounded by largest remainder, each at least 1
/// (e.g. 48 → `[2, 4, 6, 8, 10, 18]`, 168 → `[7, 14, 21, 28, 35, 63]`). Below 6 steps, one block
/// per step.
pub fn scaled_block_lengths(horizon: usize) -> Vec<usize> {
    const BASE: [usize; 6] = [1, 2, 3, 4, 5, 9];
    if horizon <= BASE.len() {
        return vec![1; horizon];
    }
    let total: usize = BASE.iter().sum();
    let exact: Vec<f64> = BASE
        .iter()
        .map(|&b| (b * horizon) as f64 / total as f64)
        .collect();
    let mut lengths: Vec<usize> = exact.iter().map(|x| (x.floor() as usize).max(1)).collect();
    let mut order: Vec<usize> = (0..BASE.len()).collect();
    // Largest fractional part first; ties to the later (longer) block.
    order.sort_by(|&a, &b| {
        let (fa, fb) = (exact[a] - exact[a].floor(), exact[b] - exact[b].floor());
        fb.total_cmp(&fa).then(b.cmp(&a))
    });
    let mut i = 0;
    while lengths.iter().sum::<usize>() < horizon {
        lengths[order[i % order.len()]] += 1;
        i += 1;
    }
    while lengths.iter().sum::<usize>() > horizon {
        let longest = (0..lengths.len()).max_by_key(|&k| lengths[k]).unwrap_or(0);
        lengths[longest] -= 1;
    }
    lengths
}

/// A node of the tree: a tank or a junction, in supply order.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Item {
    Tank(usize),
    Junction(usize),
}

/// How an item's primary link reaches it.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Feed {
    /// A pump from a reservoir.
    Source(usize),
    /// A pump from an upstream tank (by position in the order).
    Booster(usize),
    /// A valve from an upstream tank (by position).
    Valve(usize),
}

const PATTERN_NAMES: [&str; 3] = ["residential", "commercial", "industrial"];

/// Daily shapes (24 hourly values) before the seeded perturbation.
fn base_pattern(name: &str, hour: usize) -> f64 {
    let h = hour as f64;
    let bump = |centre: f64, width: f64| (-(h - centre).powi(2) / (2.0 * width * width)).exp();
    match name {
        "residential" => {
            0.45 + 0.95 * bump(8.0, 1.6) + 0.85 * bump(20.0, 2.0) + 0.45 * bump(13.5, 2.5)
        }
        "commercial" => 0.35 + 1.2 * bump(12.0, 3.5),
        _ => 0.8 + 0.3 * bump(11.0, 5.0),
    }
}

/// The reference tariff's three levels by hour: off-peak at night, peak late morning and evening.
fn tariff_level(hour: usize) -> usize {
    match hour {
        0..=6 | 23 => 0,
        10..=13 | 18..=20 => 2,
        _ => 1,
    }
}

fn round_to(x: f64, decimals: i32) -> f64 {
    let s = 10f64.powi(decimals);
    (x * s).round() / s
}

/// `x` to 6 significant digits (keeps the file readable without changing a curve materially).
fn sig6(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let digits = 5 - x.abs().log10().floor() as i32;
    round_to(x, digits)
}

/// One link of the generated network, before it becomes a pump or a valve spec.
struct Link {
    from: String,
    to: String,
    max: f64,
    pump: bool,
    /// Head at zero flow [m], for pumps.
    lift_m: f64,
}

/// The range of the day multipliers (day 0's is 1).
const DAY_MULTIPLIER: (f64, f64) = (0.92, 1.08);
/// Mixed into the seed for the day multipliers' own stream (any constant apart from 0 serves).
const DAY_STREAM: u64 = 0x6461_795f_6d75_6c74;

/// Generates the configuration of `settings`. Valid by construction (see the module doc); the
/// caller may still run it through [`crate::Problem::try_from`], as `wdsmpc generate` does.
pub fn generate(settings: &GenerateSettings) -> Result<ConfigSpec, GenerateError> {
    settings.validate()?;
    let s = settings;
    let mut rng = SplitMix64::new(s.seed);
    let per_day = 24usize;

    // Scenario: patterns, tariff, day multipliers.
    let mut patterns: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for name in PATTERN_NAMES {
        let raw: Vec<f64> = (0..per_day)
            .map(|h| base_pattern(name, h) * rng.range(0.95, 1.05))
            .collect();
        let mean = raw.iter().sum::<f64>() / per_day as f64;
        patterns.insert(
            name.to_string(),
            raw.iter().map(|v| round_to(v / mean, 3)).collect(),
        );
    }
    let prices = [
        round_to(rng.range(0.07, 0.09), 4),
        round_to(rng.range(0.12, 0.16), 4),
        round_to(rng.range(0.21, 0.27), 4),
    ];
    let tariff: Vec<f64> = (0..per_day).map(|h| prices[tariff_level(h)]).collect();
    // The day multipliers come from a stream of their own, and the network is sized for the
    // largest multiplier that can be drawn: so the network does not depend on how many days the
    // horizon and the simulation cover, and day d's multiplier is the same for every length.
    let days = (s.simulation_hours + s.horizon - 1).div_ceil(per_day);
    let mut day_rng = SplitMix64::new(s.seed ^ DAY_STREAM);
    let day_multipliers: Vec<f64> = (0..days)
        .map(|d| {
            // Day d takes the stream's d-th number (day 0's is drawn and left unused).
            let drawn = round_to(day_rng.range(DAY_MULTIPLIER.0, DAY_MULTIPLIER.1), 3);
            if d == 0 {
                1.0
            } else {
                drawn
            }
        })
        .collect();
    let max_day = DAY_MULTIPLIER.1;

    // The tree order: root tanks first, then the other tanks and the junctions shuffled.
    let (t, j) = (s.tanks, s.junctions);
    let valves_for_tanks = s.valves - j;
    let pump_fed_lo = s.reservoirs.max(t.saturating_sub(valves_for_tanks));
    let pump_fed_hi = s.pumps.min(t);
    let pump_fed = ((t as f64 * s.pumps as f64 / (s.pumps + valves_for_tanks) as f64).round()
        as usize)
        .clamp(pump_fed_lo, pump_fed_hi);
    let roots = s.reservoirs.max(t.div_ceil(5)).min(pump_fed);
    let mut rest: Vec<Item> = (roots..t)
        .map(Item::Tank)
        .chain((0..j).map(Item::Junction))
        .collect();
    rng.shuffle(&mut rest);
    let order: Vec<Item> = (0..roots).map(Item::Tank).chain(rest).collect();
    // Tanks are named in supply order: T1 … are the zone heads.
    let mut tank_name = vec![String::new(); t];
    let mut junction_name = vec![String::new(); j];
    let (mut nt, mut nj) = (0, 0);
    for item in &order {
        match *item {
            Item::Tank(k) => {
                nt += 1;
                tank_name[k] = format!("T{nt}");
            }
            Item::Junction(k) => {
                nj += 1;
                junction_name[k] = format!("J{nj}");
            }
        }
    }
    let name_of = |pos: usize| match order[pos] {
        Item::Tank(k) => tank_name[k].clone(),
        Item::Junction(k) => junction_name[k].clone(),
    };

    // Primary feeds. Which non-root tanks get a booster pump (the others a valve).
    let mut non_root_tank_pos: Vec<usize> = (roots..order.len())
        .filter(|&p| matches!(order[p], Item::Tank(_)))
        .collect();
    let mut boosted = non_root_tank_pos.clone();
    rng.shuffle(&mut boosted);
    boosted.truncate(pump_fed - roots);
    non_root_tank_pos.sort_unstable();
    let tank_positions_before = |pos: usize| -> Vec<usize> {
        (0..pos)
            .filter(|&p| matches!(order[p], Item::Tank(_)))
            .collect()
    };
    let mut feed: Vec<Feed> = Vec::with_capacity(order.len());
    for (pos, item) in order.iter().enumerate() {
        let f = if pos < roots {
            // Every reservoir heads at least one zone.
            let r = if pos < s.reservoirs {
                pos
            } else {
                rng.below(s.reservoirs)
            };
            Feed::Source(r)
        } else {
            let tanks_before = tank_positions_before(pos);
            match item {
                Item::Junction(_) => Feed::Valve(tanks_before[rng.below(tanks_before.len())]),
                Item::Tank(_) if boosted.contains(&pos) => {
                    Feed::Booster(tanks_before[rng.below(tanks_before.len())])
                }
                Item::Tank(_) => Feed::Valve(tanks_before[rng.below(tanks_before.len())]),
            }
        };
        feed.push(f);
    }

    // Demands: one per junction first, then on tanks (four in five) or junctions.
    let mut demand_pos: Vec<usize> = Vec::with_capacity(s.demands);
    let junction_pos: Vec<usize> = (0..order.len())
        .filter(|&p| matches!(order[p], Item::Junction(_)))
        .collect();
    let tank_pos: Vec<usize> = (0..order.len())
        .filter(|&p| matches!(order[p], Item::Tank(_)))
        .collect();
    demand_pos.extend(junction_pos.iter().copied());
    while demand_pos.len() < s.demands {
        let on_junction = !junction_pos.is_empty() && rng.chance(0.2);
        let pool = if on_junction {
            &junction_pos
        } else {
            &tank_pos
        };
        demand_pos.push(pool[rng.below(pool.len())]);
    }
    let mut demands: Vec<DemandSpec> = Vec::with_capacity(s.demands);
    for (i, &pos) in demand_pos.iter().enumerate() {
        let pattern = PATTERN_NAMES[rng.below(PATTERN_NAMES.len())];
        demands.push(DemandSpec {
            id: format!("d{}", i + 1),
            node: name_of(pos),
            base_m3h: round_to(rng.range(5.0, 80.0), 1),
            pattern: pattern.to_string(),
        });
    }
    let peak_of = |d: &DemandSpec| {
        d.base_m3h * patterns[&d.pattern].iter().copied().fold(0.0, f64::max) * max_day
    };
    let mut own_peak = vec![0.0; order.len()];
    for (d, &pos) in demands.iter().zip(&demand_pos) {
        own_peak[pos] += peak_of(d);
    }

    // Peak throughput, children before parents (every parent comes earlier in the order).
    let parent = |f: Feed| match f {
        Feed::Source(_) => None,
        Feed::Booster(p) | Feed::Valve(p) => Some(p),
    };
    const MIN_THROUGHPUT_M3H: f64 = 5.0;
    let mut throughput = own_peak.clone();
    for pos in (0..order.len()).rev() {
        throughput[pos] = throughput[pos].max(MIN_THROUGHPUT_M3H);
        if let Some(p) = parent(feed[pos]) {
            throughput[p] += throughput[pos];
        }
    }

    // Links: primary ones first (the tree), then the extras.
    let mut links: Vec<Link> = Vec::with_capacity(s.pumps + s.valves);
    for (pos, &f) in feed.iter().enumerate() {
        let max = round_to(rng.range(1.5, 2.2) * throughput[pos], 1);
        let (from, pump, lift_m) = match f {
            Feed::Source(r) => (format!("R{}", r + 1), true, rng.range(40.0, 70.0)),
            Feed::Booster(p) => (name_of(p), true, rng.range(25.0, 50.0)),
            Feed::Valve(p) => (name_of(p), false, 0.0),
        };
        links.push(Link {
            from,
            to: name_of(pos),
            max,
            pump,
            lift_m,
        });
    }
    let primary_links = links.len();
    let later_tank = |rng: &mut SplitMix64| -> Option<usize> {
        (!non_root_tank_pos.is_empty())
            .then(|| non_root_tank_pos[rng.below(non_root_tank_pos.len())])
    };
    let extra =
        |rng: &mut SplitMix64, target: usize| round_to(rng.range(0.3, 0.8) * throughput[target], 1);
    let extra_pumps = s.pumps - pump_fed;
    let extra_valves = valves_for_tanks - (t - pump_fed);
    for _ in 0..extra_pumps {
        // A booster between tanks when there is a downstream tank, half the time; otherwise a
        // second source into a zone.
        let booster = later_tank(&mut rng).filter(|_| rng.chance(0.5));
        let link = match booster {
            Some(to) => {
                let before = tank_positions_before(to);
                let from = before[rng.below(before.len())];
                Link {
                    from: name_of(from),
                    to: name_of(to),
                    max: extra(&mut rng, to),
                    pump: true,
                    lift_m: rng.range(25.0, 50.0),
                }
            }
            None => {
                let to = tank_pos[rng.below(tank_pos.len())];
                Link {
                    from: format!("R{}", rng.below(s.reservoirs) + 1),
                    to: name_of(to),
                    max: extra(&mut rng, to),
                    pump: true,
                    lift_m: rng.range(40.0, 70.0),
                }
            }
        };
        links.push(link);
    }
    for _ in 0..extra_valves {
        // Tank → downstream tank; a gravity valve from a reservoir into a tank when there is no
        // downstream tank.
        let link = match later_tank(&mut rng) {
            Some(to) => {
                let before = tank_positions_before(to);
                let from = before[rng.below(before.len())];
                Link {
                    from: name_of(from),
                    to: name_of(to),
                    max: extra(&mut rng, to),
                    pump: false,
                    lift_m: 0.0,
                }
            }
            None => {
                let to = tank_pos[rng.below(tank_pos.len())];
                Link {
                    from: format!("R{}", rng.below(s.reservoirs) + 1),
                    to: name_of(to),
                    max: extra(&mut rng, to),
                    pump: false,
                    lift_m: 0.0,
                }
            }
        };
        links.push(link);
    }

    // Pumps and valves, named in link order within their kind.
    let mut pumps: Vec<PumpSpec> = Vec::with_capacity(s.pumps);
    let mut valves: Vec<ValveSpec> = Vec::with_capacity(s.valves);
    let mut link_id: Vec<String> = Vec::with_capacity(links.len());
    for l in &links {
        if l.pump {
            let id = format!("P{}", pumps.len() + 1);
            pumps.push(pump_spec(&mut rng, &id, l));
            link_id.push(id);
        } else {
            let id = format!("V{}", valves.len() + 1);
            valves.push(ValveSpec {
                id: id.clone(),
                from: l.from.clone(),
                to: l.to.clone(),
                flow_min_m3h: 0.0,
                flow_max_m3h: l.max,
            });
            link_id.push(id);
        }
    }

    // Tanks, in supply order.
    let mut tanks: Vec<TankSpec> = Vec::with_capacity(t);
    let mut initial_levels_m = BTreeMap::new();
    for &pos in &tank_pos {
        let level_min_m = 0.5;
        let level_max_m = round_to(rng.range(4.0, 8.0), 1);
        let safety_min_m = round_to(level_min_m + rng.range(0.4, 1.0), 2);
        let safety_max_m = round_to(level_max_m - rng.range(0.3, 0.8), 2);
        let band = safety_max_m - safety_min_m;
        let level_ref_m = round_to(safety_min_m + rng.range(0.5, 0.7) * band, 2);
        let storage_h = rng.range(6.0, 14.0);
        let area_m2 = (storage_h * throughput[pos] / 1.6 / band).round().max(20.0);
        let name = name_of(pos);
        initial_levels_m.insert(
            name.clone(),
            round_to(level_ref_m + rng.range(-0.15, 0.15) * band, 2),
        );
        tanks.push(TankSpec {
            id: name,
            area_m2,
            level_min_m,
            level_max_m,
            safety_min_m,
            safety_max_m,
            level_ref_m,
        });
    }

    // u(−1): the steady policy at step 0 (primary links carry their subtree's draw).
    let mut draw = vec![0.0; order.len()];
    for (d, &pos) in demands.iter().zip(&demand_pos) {
        draw[pos] += d.base_m3h * patterns[&d.pattern][0] * day_multipliers[0];
    }
    for pos in (0..order.len()).rev() {
        if let Some(p) = parent(feed[pos]) {
            draw[p] += draw[pos];
        }
    }
    let mut input_prev_m3h = BTreeMap::new();
    for (i, id) in link_id.iter().enumerate() {
        let q = if i < primary_links { draw[i] } else { 0.0 };
        input_prev_m3h.insert(id.clone(), q);
    }

    let horizon = s.horizon;
    let lengths = (s.strategy != Strategy::None).then(|| scaled_block_lengths(horizon));
    Ok(ConfigSpec {
        network: NetworkSpec {
            name: format!("generated-{}t-seed{}", t, s.seed),
            description: format!(
                "Generated by `wdsmpc generate` (seed {}): {} reservoirs, {} tanks, {} pumps, {} valves, \
                 {} junctions, {} demands.",
                s.seed, s.reservoirs, t, s.pumps, s.valves, j, s.demands
            ),
            gamma_n_per_m3: 9810.0,
            reservoirs: (1..=s.reservoirs)
                .map(|r| IdSpec { id: format!("R{r}") })
                .collect(),
            tanks,
            junctions: junction_pos
                .iter()
                .map(|&p| IdSpec { id: name_of(p) })
                .collect(),
            pumps,
            valves,
            demands,
        },
        scenario: ScenarioSpec {
            sample_time_h: 1.0,
            simulation_hours: s.simulation_hours as f64,
            tariff_eur_per_kwh: tariff,
            day_multipliers,
            patterns,
            initial_levels_m,
            input_prev_m3h,
        },
        controller: ControllerSpec {
            horizon,
            weights: Weights {
                economic: 1.0,
                safety: 0.02,
                smoothness: 0.001,
            },
            slack_penalty: SlackPenalty {
                linear: 100.0,
                quadratic: 1000.0,
            },
            blocking: BlockingSpec {
                strategy: s.strategy,
                lengths,
                uniform: None,
            },
            solver: SqpSettings::default(),
        },
    })
}

/// A pump on `link`: head `H(q) = c − a q²` falling to 60–80 % of the lift `c` at the top flow,
/// efficiency `η(q) = η0 + k q (2 q_bep − q)` rising from η0 ∈ [0.25, 0.35] at zero flow to its
/// best η_max ∈ [0.70, 0.85] at q_bep ∈ [0.55, 0.70] of the top flow. With `q_bep` above half the
/// range, η stays above η0 on the whole range, and below η_max < 1.
fn pump_spec(rng: &mut SplitMix64, id: &str, l: &Link) -> PumpSpec {
    let q_max = l.max;
    let c = round_to(l.lift_m, 1);
    let a = sig6(c * rng.range(0.2, 0.4) / (q_max * q_max));
    let eta0 = round_to(rng.range(0.25, 0.35), 3);
    let eta_max = rng.range(0.70, 0.85);
    let q_bep = rng.range(0.55, 0.70) * q_max;
    let k = sig6((eta_max - eta0) / (q_bep * q_bep));
    PumpSpec {
        id: id.to_string(),
        from: l.from.clone(),
        to: l.to.clone(),
        flow_min_m3h: 0.0,
        flow_max_m3h: q_max,
        head_coeffs_abc: [-a, 0.0, c],
        efficiency_coeffs_abc: [-k, sig6(2.0 * k * q_bep), eta0],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_the_published_sequence() {
        // The first outputs of SplitMix64 from seed 0 (Vigna's reference implementation).
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn below_and_unit_stay_in_range() {
        let mut r = SplitMix64::new(42);
        for n in 1..50 {
            for _ in 0..50 {
                assert!(r.below(n) < n);
                let u = r.unit();
                assert!((0.0..1.0).contains(&u));
            }
        }
    }

    #[test]
    fn block_lengths_scale_with_the_horizon() {
        assert_eq!(scaled_block_lengths(24), vec![1, 2, 3, 4, 5, 9]);
        assert_eq!(scaled_block_lengths(48), vec![2, 4, 6, 8, 10, 18]);
        assert_eq!(scaled_block_lengths(96), vec![4, 8, 12, 16, 20, 36]);
        assert_eq!(scaled_block_lengths(168), vec![7, 14, 21, 28, 35, 63]);
        assert_eq!(scaled_block_lengths(3), vec![1, 1, 1]);
        for h in 1..400 {
            let l = scaled_block_lengths(h);
            assert_eq!(l.iter().sum::<usize>(), h, "horizon {h}");
            assert!(l.iter().all(|&x| x >= 1), "horizon {h}: {l:?}");
        }
    }

    #[test]
    fn scaled_counts_match_the_presets() {
        assert_eq!(
            GenerateSettings::scaled(63, 7),
            GenerateSettings::barcelona(7)
        );
        let small = GenerateSettings::scaled(2, 1);
        let counts = (
            small.reservoirs,
            small.tanks,
            small.pumps,
            small.valves,
            small.junctions,
            small.demands,
        );
        assert_eq!(counts, (1, 2, 2, 2, 1, 3), "the reference network's shape");
        for t in [1, 2, 3, 5, 8, 32, 63, 128, 500] {
            assert_eq!(
                GenerateSettings::scaled(t, 1).validate(),
                Ok(()),
                "{t} tanks"
            );
        }
    }

    #[test]
    fn impossible_counts_are_rejected_with_the_field() {
        let base = GenerateSettings::scaled(8, 1);
        let cases = [
            (
                GenerateSettings {
                    tanks: 0,
                    ..base.clone()
                },
                "tanks",
            ),
            (
                GenerateSettings {
                    reservoirs: 0,
                    ..base.clone()
                },
                "reservoirs",
            ),
            (
                GenerateSettings {
                    pumps: 0,
                    ..base.clone()
                },
                "pumps",
            ),
            (
                GenerateSettings {
                    valves: 0,
                    ..base.clone()
                },
                "valves",
            ),
            (
                GenerateSettings {
                    pumps: 1,
                    valves: 2,
                    ..base.clone()
                },
                "pumps + valves",
            ),
            (
                GenerateSettings {
                    demands: 0,
                    ..base.clone()
                },
                "demands",
            ),
            (
                GenerateSettings {
                    horizon: 0,
                    ..base.clone()
                },
                "horizon",
            ),
        ];
        for (settings, field) in cases {
            match generate(&settings) {
                Err(GenerateError::Invalid { field: f, .. }) => assert_eq!(f, field),
                Ok(_) => panic!("{field}: accepted {settings:?}"),
            }
        }
    }
}
