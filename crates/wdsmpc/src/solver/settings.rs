//! Settings of the SQP method and of its QP backend: plain data with defaults, read from the
//! `[controller.solver]` table of a configuration.

use serde::{Deserialize, Serialize};

/// Where an SQP solve starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartPoint {
    /// The previous step's plan shifted by one step (the previous input held when there is none).
    Warm,
    /// The previous input held over the whole horizon.
    Hold,
    /// Every actuator at the middle of its range, projected onto the junction balance.
    Midrange,
}

impl StartPoint {
    pub fn name(self) -> &'static str {
        match self {
            StartPoint::Warm => "warm",
            StartPoint::Hold => "hold",
            StartPoint::Midrange => "midrange",
        }
    }
}

/// Which QP solver solves the SQP subproblems.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum QpBackend {
    /// Clarabel's interior-point method (pure Rust), reused across iterations and steps.
    Clarabel,
    /// wdsmpc's own interior-point method on the condensed QP ([`super::dense_ipm`]): a
    /// Schur complement over the slacks and a dense factorisation on the blocked inputs.
    Dense,
    /// wdsmpc's own active-set method on the condensed QP ([`super::active_set`]), started at
    /// the SQP's current point; the dense interior-point method takes the QPs it cannot start.
    #[serde(rename = "active-set")]
    ActiveSet,
    /// On the condensed OCP: `active-set` up to [`AUTO_CONDENSED_MAX_Z`] blocked inputs and
    /// [`AUTO_ACTIVE_SET_MAX_ROWS`] rows, else `dense` up to [`AUTO_DENSE_MAX_Z`] blocked inputs,
    /// else `clarabel` (see [`QpBackend::auto_for`]); beyond [`AUTO_CONDENSED_MAX_Z`], `clarabel`
    /// on the stage-wise OCP (see [`QpFormulation::Auto`]).
    #[default]
    Auto,
}

/// Most constraint rows for which `auto` picks the active set. Its iterations grow with the
/// rows that change state and cost about one pass over them each: on the reference network it
/// beats the dense IPM at Np = 24 and 48 (480 and 960 rows: idib 0.79 and 2.7 ms per step
/// against 3.3 and 4.9) and loses at Np = 96 (1920 rows: 44 ms against 12 ms).
pub const AUTO_ACTIVE_SET_MAX_ROWS: usize = 1000;

/// Most blocked inputs for which `auto` picks the dense IPM (when the active set is not picked).
pub const AUTO_DENSE_MAX_Z: usize = 48;

impl QpBackend {
    /// The backend `auto` stands for on the condensed OCP of `n_z` blocked inputs and `n_rows`
    /// rows, in `formulation` (`lifted` is Clarabel's alone).
    pub fn auto_for(n_z: usize, n_rows: usize, formulation: QpFormulation) -> QpBackend {
        if formulation == QpFormulation::Lifted {
            QpBackend::Clarabel
        } else if n_z <= AUTO_CONDENSED_MAX_Z && n_rows <= AUTO_ACTIVE_SET_MAX_ROWS {
            QpBackend::ActiveSet
        } else if n_z <= AUTO_DENSE_MAX_Z {
            QpBackend::Dense
        } else {
            QpBackend::Clarabel
        }
    }
}

/// Largest number of blocked inputs for which `formulation = "auto"` keeps the condensed OCP
/// (solved by the active-set backend); beyond, the stage-wise one.
pub const AUTO_CONDENSED_MAX_Z: usize = 96;

/// How the QP subproblem is handed to the backend. Both forms have the same solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum QpFormulation {
    /// On the blocked inputs and slacks only: every predicted level is a dense row in the
    /// inputs (each level depends on every earlier input).
    Condensed,
    /// With the level changes as extra variables tied by the stage-wise dynamics (equality
    /// rows): a sparse, banded KKT system.
    Lifted,
    /// Nothing condensed ([`crate::stagewise`]): the blocked quantities in actuator flows, the
    /// levels and the slacks as variables, every row sparse, the junction balance as equality
    /// rows; no dense matrix of the horizon's size is formed. For large networks and long
    /// horizons; Clarabel only.
    Stagewise,
    /// The condensed OCP where the active set takes its QPs (up to [`AUTO_CONDENSED_MAX_Z`]
    /// blocked inputs and [`AUTO_ACTIVE_SET_MAX_ROWS`] rows: the reference network up to
    /// Np = 48), else the stage-wise one, solved by the interior point; with
    /// `backend = "clarabel"` always the stage-wise one, with `"dense"` or `"active-set"` never.
    /// Beyond the active set's size the condensed SQP went to the dense QP and was 10 to 16
    /// times slower than the stage-wise interior point (generated 6- and 8-tank networks, idib).
    #[default]
    Auto,
}

impl QpFormulation {
    /// Whether a controller with these settings solves the stage-wise OCP, for `n_z` blocked
    /// inputs and `n_rows` rows of the condensed OCP.
    pub fn is_stagewise(settings: &QpSettings, n_z: usize, n_rows: usize) -> bool {
        match settings.formulation {
            QpFormulation::Stagewise => true,
            QpFormulation::Condensed | QpFormulation::Lifted => false,
            QpFormulation::Auto => match settings.backend {
                QpBackend::Dense | QpBackend::ActiveSet => false,
                QpBackend::Auto => {
                    QpBackend::auto_for(n_z, n_rows, QpFormulation::Auto) != QpBackend::ActiveSet
                }
                QpBackend::Clarabel => true,
            },
        }
    }

    /// Whether the condensed OCP may be chosen for `n_z` blocked inputs (whether its row count
    /// is needed to decide).
    pub fn may_condense(settings: &QpSettings, n_z: usize) -> bool {
        !QpFormulation::is_stagewise(settings, n_z, 0)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QpSettings {
    pub backend: QpBackend,
    pub formulation: QpFormulation,
    /// Clarabel's gap and feasibility tolerances.
    pub tolerance: f64,
    pub max_iterations: u32,
    /// Clarabel's iterative refinement of each KKT solve. Off by default: on this problem class
    /// it costs about a third of the QP time and the SQP's KKT test already guards accuracy.
    pub iterative_refinement: bool,
    /// Stage-wise form: whether each QP is first solved on the previous QP's active rows.
    pub working_set: WorkingSetReuse,
}

/// Whether the stage-wise QPs are first solved on the previous QP's active rows (a few rounds of
/// the primal–dual active-set rule, one sparse factorisation each, [`super::working_set`]),
/// Clarabel taking those that do not reach a KKT point there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum WorkingSetReuse {
    /// `on` up to [`AUTO_WORKING_SET_MAX_ROWS`] constraint rows, else `off`.
    #[default]
    Auto,
    On,
    /// Every QP to Clarabel, the reference.
    Off,
}

/// Most constraint rows of the stage-wise QP for which `working_set = "auto"` is on. The
/// working set keeps a second factorisation of a KKT system as large as Clarabel's, per start:
/// on the Barcelona-size network at Np = 168 (about 109 000 rows) that took the peak memory
/// from 213 to 360 MiB while the time per step stayed within the machine's spread
/// (25.8 s against 27.6 s), and at Np = 24 (about 16 000 rows) it cut the step 2.6 to 3.3 times.
pub const AUTO_WORKING_SET_MAX_ROWS: usize = 40_000;

impl WorkingSetReuse {
    /// Whether the working set is used on a stage-wise QP of `n_rows` rows.
    pub fn enabled(self, n_rows: usize) -> bool {
        match self {
            WorkingSetReuse::Auto => n_rows <= AUTO_WORKING_SET_MAX_ROWS,
            WorkingSetReuse::On => true,
            WorkingSetReuse::Off => false,
        }
    }
}

impl Default for QpSettings {
    fn default() -> Self {
        QpSettings {
            backend: QpBackend::Auto,
            formulation: QpFormulation::Auto,
            tolerance: 1e-9,
            max_iterations: 200,
            iterative_refinement: false,
            working_set: WorkingSetReuse::Auto,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SqpSettings {
    /// Stop when the scaled KKT residual (stationarity, primal feasibility, complementarity) is
    /// below this.
    pub kkt_tolerance: f64,
    /// SQP iterations allowed per start.
    pub max_iterations: usize,
    /// Halvings of the step allowed in the line search.
    pub max_backtracks: usize,
    /// Sufficient-decrease constant of the Armijo test.
    pub armijo: f64,
    /// Added to the diagonal of the decision block of the QP Hessian.
    pub hessian_regularization: f64,
    /// Starting points tried at every solve; the best converged result is kept.
    pub starts: Vec<StartPoint>,
    /// Stage-wise form only: let the line search go beyond the full step when the objective
    /// is flatter along it than the QP model (see `solver::sqp`).
    pub extrapolation: bool,
    /// Solve every second start on a helper thread beside the others (the result is the same
    /// as one after the other; the step's wall time is about that of the slowest start) ...
    pub parallel_starts: bool,
    /// ... once the last step's solve took at least this long [ms]. The helper is started once
    /// and waits for the next step without sleeping at once (`crate::helper_thread`), so it
    /// pays on the reference network's steps of a millisecond too; on a machine busy with other
    /// work a threshold keeps short steps on one thread.
    pub parallel_min_step_ms: f64,
    /// How the stage-wise OCP is solved (the condensed one always by the SQP).
    pub method: NlpMethod,
    /// Interior-point iterations allowed per start (on the Barcelona-size network a start takes
    /// 40 to 130 at Np = 24) ...
    pub interior_point_max_iterations: usize,
    /// ... and how many more each start that reached that cap may go on for, from where it
    /// stopped, when no start of the step converged within it. A start still unconverged then
    /// goes to the SQP; 0 sends them to the SQP at once. The Barcelona preset's cold plan at
    /// Np = 168 needs 271 iterations; the SQP took over 15 minutes there.
    pub interior_point_extra_iterations: usize,
    /// How the interior-point method solves its Newton systems.
    pub kkt_system: KktForm,
    /// Whether the interior-point method adds centrality correctors (Gondzio) to its steps:
    /// one more solve on the iteration's factorisation each, where the step is cut short.
    /// `auto`: on the full Newton system, whose solves cost little next to its factorisation;
    /// off on the reduced one, whose solves pass over every row.
    pub centrality_correctors: Switch,
    /// Whether, near its end (the barrier within ten times its floor), the interior-point
    /// method tries the Hessian with all of the pumps' curvature, kept where the factorisation
    /// shows the step convex. `auto`: on the reduced Newton system; on the full one Barcelona's
    /// exact Hessians were refused at every try.
    pub exact_curvature: Switch,
    pub qp: QpSettings,
}

/// A choice the solver makes itself (`auto`, as each setting documents), or one the
/// configuration forces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Switch {
    #[default]
    Auto,
    On,
    Off,
}

impl Switch {
    /// Whether it is on, `auto` resolved to `auto_means`.
    pub fn resolve(self, auto_means: bool) -> bool {
        match self {
            Switch::Auto => auto_means,
            Switch::On => true,
            Switch::Off => false,
        }
    }
}

/// The interior-point method's Newton system on the stage-wise OCP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum KktForm {
    /// `reduced` where blocking leaves at most half as many blocks as steps, else `full`:
    /// without blocking the reduced system couples every step of two actuators feeding the
    /// same tank, and the full one, banded in time, factors faster.
    #[default]
    Auto,
    /// The levels, band slacks and inequality rows eliminated exactly, a system in the blocked
    /// inputs and the junction balance left to factor (`stagewise::reduced_kkt`).
    Reduced,
    /// The reference: the whole system, one column per variable and per row
    /// ([`super::sparse_kkt::SparseKkt`]).
    Full,
}

/// The method for the stage-wise OCP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NlpMethod {
    /// `interior-point` on the stage-wise OCP.
    #[default]
    Auto,
    /// Sequential quadratic programming ([`super::sqp`]), the reference: one QP per iteration.
    Sqp,
    /// The primal–dual interior-point method on the nonlinear OCP ([`super::interior_point`]),
    /// one factorisation per iteration; when no start of a step converges, they go to the SQP.
    InteriorPoint,
}

impl NlpMethod {
    /// Whether the stage-wise OCP is solved by the interior-point method first.
    pub fn interior_point(self) -> bool {
        match self {
            NlpMethod::Auto | NlpMethod::InteriorPoint => true,
            NlpMethod::Sqp => false,
        }
    }
}

impl KktForm {
    /// The form used for `n_blocks` blocks over `horizon` steps.
    pub fn resolve(self, n_blocks: usize, horizon: usize) -> KktForm {
        match self {
            KktForm::Auto if 2 * n_blocks <= horizon => KktForm::Reduced,
            KktForm::Auto => KktForm::Full,
            form => form,
        }
    }
}

impl Default for SqpSettings {
    fn default() -> Self {
        SqpSettings {
            kkt_tolerance: 1e-6,
            extrapolation: true,
            parallel_starts: true,
            parallel_min_step_ms: 0.0,
            method: NlpMethod::Auto,
            interior_point_max_iterations: 200,
            interior_point_extra_iterations: 300,
            kkt_system: KktForm::Auto,
            centrality_correctors: Switch::Auto,
            exact_curvature: Switch::Auto,
            max_iterations: 50,
            max_backtracks: 30,
            armijo: 1e-4,
            hessian_regularization: 1e-8,
            starts: vec![StartPoint::Warm, StartPoint::Hold],
            qp: QpSettings::default(),
        }
    }
}

impl SqpSettings {
    /// Checks every field; the error names the field, its value and what is accepted.
    pub fn validate(&self) -> Result<(), (String, String, String)> {
        let bad = |f: &str, v: String, e: &str| Err((f.to_string(), v, e.to_string()));
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.kkt_tolerance) || self.kkt_tolerance >= 1.0 {
            return bad(
                "kkt_tolerance",
                self.kkt_tolerance.to_string(),
                "a finite number in (0, 1)",
            );
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "0".into(), "an integer >= 1");
        }
        if self.interior_point_max_iterations == 0 {
            return bad(
                "interior_point_max_iterations",
                "0".into(),
                "an integer >= 1",
            );
        }
        if !(self.parallel_min_step_ms.is_finite() && self.parallel_min_step_ms >= 0.0) {
            return bad(
                "parallel_min_step_ms",
                self.parallel_min_step_ms.to_string(),
                "a finite number >= 0",
            );
        }
        if !(self.armijo.is_finite() && self.armijo > 0.0 && self.armijo < 0.5) {
            return bad("armijo", self.armijo.to_string(), "a number in (0, 0.5)");
        }
        if !(self.hessian_regularization.is_finite() && self.hessian_regularization >= 0.0) {
            return bad(
                "hessian_regularization",
                self.hessian_regularization.to_string(),
                "a finite number >= 0",
            );
        }
        if self.starts.is_empty() {
            return bad(
                "starts",
                "[]".into(),
                "at least one of \"warm\", \"hold\", \"midrange\"",
            );
        }
        for (i, s) in self.starts.iter().enumerate() {
            if self.starts[..i].contains(s) {
                return bad(
                    "starts",
                    format!(
                        "{:?}",
                        self.starts.iter().map(|s| s.name()).collect::<Vec<_>>()
                    ),
                    "each starting point at most once",
                );
            }
        }
        if !positive(self.qp.tolerance) || self.qp.tolerance >= 1e-3 {
            return bad(
                "qp.tolerance",
                self.qp.tolerance.to_string(),
                "a finite number in (0, 1e-3)",
            );
        }
        if self.qp.max_iterations == 0 {
            return bad("qp.max_iterations", "0".into(), "an integer >= 1");
        }
        let condensed_only = match self.qp.backend {
            QpBackend::Dense => Some("dense"),
            QpBackend::ActiveSet => Some("active-set"),
            QpBackend::Clarabel | QpBackend::Auto => None,
        };
        if let (QpFormulation::Stagewise, Some(name)) = (self.qp.formulation, condensed_only) {
            return bad(
                "qp.backend",
                format!("\"{name}\" with qp.formulation = \"stagewise\""),
                "\"clarabel\" or \"auto\" (the dense and active-set backends solve the \
                 condensed QP only)",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_picks_the_backend_by_size() {
        let auto = |n_z, rows| QpBackend::auto_for(n_z, rows, QpFormulation::Auto);
        // The reference network at Np = 24: idib (18 blocked inputs) and none (72), 480 rows.
        assert_eq!(auto(18, 480), QpBackend::ActiveSet);
        assert_eq!(auto(72, 480), QpBackend::ActiveSet);
        // Np = 96: too many rows for the active set.
        assert_eq!(auto(18, 1920), QpBackend::Dense);
        assert_eq!(auto(72, 1920), QpBackend::Clarabel);
        assert_eq!(auto(AUTO_CONDENSED_MAX_Z + 1, 10), QpBackend::Clarabel);
        assert_eq!(
            QpBackend::auto_for(18, 480, QpFormulation::Lifted),
            QpBackend::Clarabel
        );
    }

    #[test]
    fn auto_picks_the_formulation_by_backend_and_size() {
        let with = |backend, formulation| QpSettings {
            backend,
            formulation,
            ..QpSettings::default()
        };
        let auto = with(QpBackend::Auto, QpFormulation::Auto);
        // The reference network at Np = 24 (480 rows): 18 (blocked) and 72 (none) inputs stay
        // condensed; at Np = 96 (1920 rows) and beyond the active set's size, stage-wise.
        assert!(!QpFormulation::is_stagewise(&auto, 18, 480));
        assert!(!QpFormulation::is_stagewise(
            &auto,
            AUTO_CONDENSED_MAX_Z,
            480
        ));
        assert!(QpFormulation::is_stagewise(&auto, 18, 1920));
        assert!(QpFormulation::is_stagewise(
            &auto,
            AUTO_CONDENSED_MAX_Z + 1,
            480
        ));
        assert!(QpFormulation::may_condense(&auto, 18));
        assert!(!QpFormulation::may_condense(
            &auto,
            AUTO_CONDENSED_MAX_Z + 1
        ));
        let clarabel = with(QpBackend::Clarabel, QpFormulation::Auto);
        assert!(QpFormulation::is_stagewise(&clarabel, 18, 480));
        let dense = with(QpBackend::Dense, QpFormulation::Auto);
        assert!(!QpFormulation::is_stagewise(&dense, 10_000, 100_000));
        for f in [QpFormulation::Lifted, QpFormulation::Condensed] {
            assert!(!QpFormulation::is_stagewise(
                &with(QpBackend::Auto, f),
                10_000,
                100_000
            ));
        }
        assert!(QpFormulation::is_stagewise(
            &with(QpBackend::Auto, QpFormulation::Stagewise),
            1,
            1
        ));
    }

    #[test]
    fn stagewise_with_the_dense_backend_is_rejected_naming_the_field() {
        let mut s = SqpSettings::default();
        s.qp.backend = QpBackend::Dense;
        s.qp.formulation = QpFormulation::Stagewise;
        let (field, value, expected) = s.validate().unwrap_err();
        assert_eq!(field, "qp.backend");
        assert!(
            value.contains("dense") && value.contains("stagewise"),
            "{value}"
        );
        assert!(expected.contains("clarabel"), "{expected}");
        s.qp.backend = QpBackend::Clarabel;
        assert!(s.validate().is_ok());
    }
}
