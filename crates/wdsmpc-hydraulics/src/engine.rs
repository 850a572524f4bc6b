//! The EPANET engine: a safe, minimal wrapper over the EPANET 2.3 toolkit (`epanet-sys`, which
//! compiles the C source into this binary).
//!
//! One [`Engine`] owns one EPANET project opened from an `.inp` file, with its report written to a
//! private temporary file (EPANET would otherwise print to standard output). Every toolkit call
//! is checked: codes ≥ 100 become an [`EngineError`] naming the call, the object and EPANET's own
//! message; codes 1–99 are EPANET's warnings (e.g. negative pressures) and are returned to the
//! caller, never turned into errors. Values are in the file's own units; [`Units`] converts.

use std::ffi::{c_char, c_int, c_long, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use epanet_sys as ffi;

/// An error from the EPANET engine.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("EPANET could not open {path}: error {code}: {message}")]
    Open {
        path: String,
        code: i32,
        message: String,
    },
    #[error("EPANET {call} failed{context}: error {code}: {message}")]
    Call {
        call: &'static str,
        context: String,
        code: i32,
        message: String,
    },
    #[error("{kind} \"{id}\" is not in the EPANET network {path}")]
    UnknownId {
        kind: &'static str,
        id: String,
        path: String,
    },
    #[error("the id {id:?} contains a NUL byte, which EPANET cannot take")]
    BadId { id: String },
}

/// EPANET's message for an error or warning code.
pub fn error_message(code: i32) -> String {
    let mut buf = [0 as c_char; 256];
    // SAFETY: the buffer is writable for the length passed.
    unsafe { ffi::EN_geterror(code, buf.as_mut_ptr(), (buf.len() - 1) as c_int) };
    // SAFETY: EN_geterror writes a NUL-terminated string within the buffer (zeroed beforehand).
    let s = unsafe { CStr::from_ptr(buf.as_ptr()) };
    let text = s.to_string_lossy().trim().to_string();
    // EPANET's messages start with their own "Error NNN: ".
    match text.split_once(": ") {
        Some((head, rest)) if head.starts_with("Error ") || head.starts_with("Warning ") => {
            rest.to_string()
        }
        _ => text,
    }
}

/// The kind of a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeKind {
    Junction,
    Reservoir,
    Tank,
}

/// The kind of a link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkKind {
    Pipe,
    CheckValvePipe,
    Pump,
    /// A valve with its EPANET type (`PRV`, `FCV`, ...).
    Valve(&'static str),
}

impl LinkKind {
    pub fn is_fcv(self) -> bool {
        self == LinkKind::Valve("FCV")
    }
}

/// The file's unit system, with conversions to the SI units of wdsmpc (m³/h, m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Units {
    /// EPANET's name of the flow unit (`GPM`, `LPS`, ...).
    pub flow_name: &'static str,
    /// One file flow unit in m³/h.
    pub m3h_per_flow: f64,
    /// One file length unit in m (0.3048 for US units, 1 for SI).
    pub m_per_length: f64,
}

impl Units {
    /// The units of EPANET flow-unit code `code` (`EN_FlowUnits`).
    pub fn of_flow_code(code: i32) -> Option<Units> {
        // US gallon 3.785411784 L; imperial gallon 4.54609 L; acre-foot 1233.48184 m³.
        let (name, m3h, us) = match code {
            0 => ("CFS", 0.028_316_846_592 * 3600.0, true),
            1 => ("GPM", 3.785_411_784e-3 * 60.0, true),
            2 => ("MGD", 3_785.411_784 / 24.0, true),
            3 => ("IMGD", 4546.09 / 24.0, true),
            4 => ("AFD", 1_233.481_837_547_52 / 24.0, true),
            5 => ("LPS", 3.6, false),
            6 => ("LPM", 0.06, false),
            7 => ("MLD", 1000.0 / 24.0, false),
            8 => ("CMH", 1.0, false),
            9 => ("CMD", 1.0 / 24.0, false),
            10 => ("CMS", 3600.0, false),
            _ => return None,
        };
        Some(Units {
            flow_name: name,
            m3h_per_flow: m3h,
            m_per_length: if us { 0.3048 } else { 1.0 },
        })
    }
}

/// A simple control of the `[CONTROLS]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct Control {
    /// 1-based index in the project.
    pub index: i32,
    /// `EN_ControlType`: 0 low level, 1 high level, 2 timer, 3 time of day.
    pub kind: i32,
    pub link: i32,
    pub setting: f64,
    /// 0 for timer controls.
    pub node: i32,
    /// Tank level, junction pressure (file units) or time [s].
    pub level: f64,
    pub enabled: bool,
}

/// A premise of a rule: `IF|AND|OR object id variable relop value`.
#[derive(Clone, Debug, PartialEq)]
pub struct Premise {
    pub logop: i32,
    pub object: i32,
    pub index: i32,
    pub variable: i32,
    pub relop: i32,
    pub status: i32,
    pub value: f64,
}

/// An action of a rule: set `link`'s status (1 open, 2 closed, 3 active; 0 when a setting is
/// given) or setting.
#[derive(Clone, Debug, PartialEq)]
pub struct Action {
    pub link: i32,
    pub status: i32,
    pub setting: f64,
}

/// A rule of the `[RULES]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct Rule {
    pub index: i32,
    pub id: String,
    pub premises: Vec<Premise>,
    pub then_actions: Vec<Action>,
    pub else_actions: Vec<Action>,
    pub priority: f64,
    pub enabled: bool,
}

/// Node properties read here (`EN_NodeProperty`).
pub mod node {
    pub const ELEVATION: i32 = 0;
    pub const DEMAND: i32 = 9;
    pub const HEAD: i32 = 10;
    pub const PRESSURE: i32 = 11;
    pub const TANK_DIAMETER: i32 = 17;
    pub const MIN_LEVEL: i32 = 20;
    pub const MAX_LEVEL: i32 = 21;
}

/// Link properties read or set here (`EN_LinkProperty`).
pub mod link {
    pub const INIT_STATUS: i32 = 4;
    pub const INIT_SETTING: i32 = 5;
    pub const FLOW: i32 = 8;
    pub const STATUS: i32 = 11;
    pub const SETTING: i32 = 12;
    pub const ENERGY: i32 = 13;
    pub const LINK_PATTERN: i32 = 15;
    pub const PUMP_STATE: i32 = 16;
    pub const PUMP_HCURVE: i32 = 19;
}

/// Time parameters (`EN_TimeParameter`).
pub mod time {
    pub const DURATION: i32 = 0;
    pub const HYD_STEP: i32 = 1;
    pub const PATTERN_STEP: i32 = 3;
    pub const PATTERN_START: i32 = 4;
    pub const REPORT_STEP: i32 = 5;
    pub const REPORT_START: i32 = 6;
}

/// One EPANET project opened from an `.inp` file.
pub struct Engine {
    ph: ffi::EN_Project,
    inp: PathBuf,
    report: PathBuf,
    hydraulics_open: bool,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine").field("inp", &self.inp).finish()
    }
}

/// Serialises EPANET's calls that tokenise text across threads: `EN_open` (see
/// [`Engine::open`]) and `EN_saveinpfile`, which reads the input file again with `strtok` to
/// copy its auxiliary sections.
static PARSER_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds [`PARSER_LOCK`] (a panic on another thread while it was held leaves no state to mend:
/// the lock guards no data).
fn parser_lock() -> std::sync::MutexGuard<'static, ()> {
    PARSER_LOCK
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
static REPORT_COUNTER: AtomicU64 = AtomicU64::new(0);

fn c_string(s: &str) -> Result<CString, EngineError> {
    CString::new(s).map_err(|_| EngineError::BadId { id: s.to_string() })
}

fn path_c_string(p: &Path) -> Result<CString, EngineError> {
    c_string(&p.to_string_lossy())
}

fn read_c_buf(buf: &[c_char]) -> String {
    let bytes: Vec<u8> = buf
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// The error lines of an EPANET report, each echoed input line with its line number in `inp`.
fn report_details(report: &Path, inp: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(report) else {
        return String::new();
    };
    let source = std::fs::read_to_string(inp).unwrap_or_default();
    let mut out: Vec<String> = Vec::new();
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    while let Some(l) = lines.next() {
        if !l.starts_with("Error") || l.starts_with("Error 200:") {
            continue;
        }
        let mut item = l.trim_end_matches(':').to_string();
        if l.ends_with(':') {
            if let Some(echo) = lines.next() {
                let n = source.lines().position(|s| s.trim() == echo);
                match n {
                    Some(n) => item.push_str(&format!(" line {}: \"{echo}\"", n + 1)),
                    None => item.push_str(&format!(" \"{echo}\"")),
                }
            }
        }
        out.push(item);
        if out.len() == 5 {
            break;
        }
    }
    out.join("; ")
}

const ID_BUF: usize = ffi::EN_SizeLimits_EN_MAXID as usize + 1;

impl Engine {
    /// Opens `inp`. A file EPANET rejects is an [`EngineError::Open`] with EPANET's message;
    /// the details (line, section) are in EPANET's report, which is quoted when it has any.
    pub fn open(inp: &Path) -> Result<Engine, EngineError> {
        let n = REPORT_COUNTER.fetch_add(1, Ordering::Relaxed);
        let report =
            std::env::temp_dir().join(format!("wdsmpc-epanet-{}-{}.rpt", std::process::id(), n));
        let inp_c = path_c_string(inp)?;
        let rpt_c = path_c_string(&report)?;
        let out_c = c_string("")?;
        let mut ph: ffi::EN_Project = std::ptr::null_mut();
        // SAFETY: `ph` is a valid out-pointer.
        let code = unsafe { ffi::EN_createproject(&mut ph) };
        if code != 0 || ph.is_null() {
            return Err(EngineError::Open {
                path: inp.display().to_string(),
                code,
                message: error_message(code),
            });
        }
        // EPANET's input parser is not reentrant (its tokeniser keeps state between calls):
        // files opened on two threads at once were seen to fail at random with "invalid option
        // value" in [TIMES] (4 of 60 runs of the test binary). One file is parsed at a time.
        let parsing = parser_lock();
        // SAFETY: the project handle is live and the strings outlive the call.
        let code = unsafe { ffi::EN_open(ph, inp_c.as_ptr(), rpt_c.as_ptr(), out_c.as_ptr()) };
        drop(parsing);
        if code >= 100 {
            // SAFETY: the handle is live; closing flushes the report, then it is freed once.
            unsafe {
                ffi::EN_close(ph);
                ffi::EN_deleteproject(ph);
            }
            let mut message = error_message(code);
            let details = report_details(&report, inp);
            if !details.is_empty() {
                message = format!("{message}; EPANET's report: {details}");
            }
            let _ = std::fs::remove_file(&report);
            return Err(EngineError::Open {
                path: inp.display().to_string(),
                code,
                message,
            });
        }
        let engine = Engine {
            ph,
            inp: inp.to_path_buf(),
            report,
            hydraulics_open: false,
        };
        Ok(engine)
    }

    /// The `.inp` file this project was opened from.
    pub fn path(&self) -> &Path {
        &self.inp
    }

    fn check(
        &self,
        code: c_int,
        call: &'static str,
        context: impl FnOnce() -> String,
    ) -> Result<i32, EngineError> {
        if code >= 100 {
            let c = context();
            Err(EngineError::Call {
                call,
                context: if c.is_empty() { c } else { format!(" ({c})") },
                code,
                message: error_message(code),
            })
        } else {
            Ok(code)
        }
    }

    fn count(&self, what: c_int) -> Result<i32, EngineError> {
        let mut n: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getcount(self.ph, what, &mut n) };
        self.check(code, "EN_getcount", String::new)?;
        Ok(n)
    }

    pub fn node_count(&self) -> Result<i32, EngineError> {
        self.count(ffi::EN_CountType_EN_NODECOUNT as c_int)
    }

    pub fn link_count(&self) -> Result<i32, EngineError> {
        self.count(ffi::EN_CountType_EN_LINKCOUNT as c_int)
    }

    pub fn pattern_count(&self) -> Result<i32, EngineError> {
        self.count(ffi::EN_CountType_EN_PATCOUNT as c_int)
    }

    pub fn control_count(&self) -> Result<i32, EngineError> {
        self.count(ffi::EN_CountType_EN_CONTROLCOUNT as c_int)
    }

    pub fn rule_count(&self) -> Result<i32, EngineError> {
        self.count(ffi::EN_CountType_EN_RULECOUNT as c_int)
    }

    /// The file's units.
    pub fn units(&self) -> Result<Units, EngineError> {
        let mut code_units: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getflowunits(self.ph, &mut code_units) };
        self.check(code, "EN_getflowunits", String::new)?;
        Units::of_flow_code(code_units).ok_or(EngineError::Call {
            call: "EN_getflowunits",
            context: String::new(),
            code: 0,
            message: format!("unknown flow unit code {code_units}"),
        })
    }

    /// 1-based index of node `id`.
    pub fn node_index(&self, id: &str) -> Result<i32, EngineError> {
        let c = c_string(id)?;
        let mut i: c_int = 0;
        // SAFETY: live handle, NUL-terminated id, valid out-pointer.
        let code = unsafe { ffi::EN_getnodeindex(self.ph, c.as_ptr(), &mut i) };
        if code != 0 {
            return Err(EngineError::UnknownId {
                kind: "node",
                id: id.to_string(),
                path: self.inp.display().to_string(),
            });
        }
        Ok(i)
    }

    /// 1-based index of link `id`.
    pub fn link_index(&self, id: &str) -> Result<i32, EngineError> {
        let c = c_string(id)?;
        let mut i: c_int = 0;
        // SAFETY: live handle, NUL-terminated id, valid out-pointer.
        let code = unsafe { ffi::EN_getlinkindex(self.ph, c.as_ptr(), &mut i) };
        if code != 0 {
            return Err(EngineError::UnknownId {
                kind: "link",
                id: id.to_string(),
                path: self.inp.display().to_string(),
            });
        }
        Ok(i)
    }

    pub fn node_id(&self, index: i32) -> Result<String, EngineError> {
        let mut buf = [0 as c_char; ID_BUF];
        // SAFETY: the buffer holds EN_MAXID + 1 characters, as the toolkit requires.
        let code = unsafe { ffi::EN_getnodeid(self.ph, index, buf.as_mut_ptr()) };
        self.check(code, "EN_getnodeid", || format!("node {index}"))?;
        Ok(read_c_buf(&buf))
    }

    pub fn link_id(&self, index: i32) -> Result<String, EngineError> {
        let mut buf = [0 as c_char; ID_BUF];
        // SAFETY: the buffer holds EN_MAXID + 1 characters, as the toolkit requires.
        let code = unsafe { ffi::EN_getlinkid(self.ph, index, buf.as_mut_ptr()) };
        self.check(code, "EN_getlinkid", || format!("link {index}"))?;
        Ok(read_c_buf(&buf))
    }

    pub fn node_kind(&self, index: i32) -> Result<NodeKind, EngineError> {
        let mut t: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getnodetype(self.ph, index, &mut t) };
        self.check(code, "EN_getnodetype", || format!("node {index}"))?;
        Ok(match t {
            0 => NodeKind::Junction,
            1 => NodeKind::Reservoir,
            _ => NodeKind::Tank,
        })
    }

    pub fn link_kind(&self, index: i32) -> Result<LinkKind, EngineError> {
        let mut t: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getlinktype(self.ph, index, &mut t) };
        self.check(code, "EN_getlinktype", || format!("link {index}"))?;
        Ok(match t {
            0 => LinkKind::CheckValvePipe,
            1 => LinkKind::Pipe,
            2 => LinkKind::Pump,
            3 => LinkKind::Valve("PRV"),
            4 => LinkKind::Valve("PSV"),
            5 => LinkKind::Valve("PBV"),
            6 => LinkKind::Valve("FCV"),
            7 => LinkKind::Valve("TCV"),
            8 => LinkKind::Valve("GPV"),
            _ => LinkKind::Valve("PCV"),
        })
    }

    /// Start and end nodes of a link.
    pub fn link_nodes(&self, index: i32) -> Result<(i32, i32), EngineError> {
        let (mut a, mut b): (c_int, c_int) = (0, 0);
        // SAFETY: live handle, valid out-pointers.
        let code = unsafe { ffi::EN_getlinknodes(self.ph, index, &mut a, &mut b) };
        self.check(code, "EN_getlinknodes", || format!("link {index}"))?;
        Ok((a, b))
    }

    pub fn node_value(&self, index: i32, property: i32) -> Result<f64, EngineError> {
        let mut v = 0.0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getnodevalue(self.ph, index, property, &mut v) };
        self.check(code, "EN_getnodevalue", || {
            format!("node {index}, property {property}")
        })?;
        Ok(v)
    }

    pub fn link_value(&self, index: i32, property: i32) -> Result<f64, EngineError> {
        let mut v = 0.0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getlinkvalue(self.ph, index, property, &mut v) };
        self.check(code, "EN_getlinkvalue", || {
            format!("link {index}, property {property}")
        })?;
        Ok(v)
    }

    pub fn set_link_value(
        &mut self,
        index: i32,
        property: i32,
        value: f64,
    ) -> Result<(), EngineError> {
        // SAFETY: live handle.
        let code = unsafe { ffi::EN_setlinkvalue(self.ph, index, property, value) };
        self.check(code, "EN_setlinkvalue", || {
            format!("link {index}, property {property}, value {value}")
        })?;
        Ok(())
    }

    pub fn time_param(&self, param: i32) -> Result<i64, EngineError> {
        let mut v: c_long = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_gettimeparam(self.ph, param, &mut v) };
        self.check(code, "EN_gettimeparam", || format!("parameter {param}"))?;
        Ok(v as i64)
    }

    pub fn set_time_param(&mut self, param: i32, value: i64) -> Result<(), EngineError> {
        // SAFETY: live handle.
        let code = unsafe { ffi::EN_settimeparam(self.ph, param, value as c_long) };
        self.check(code, "EN_settimeparam", || {
            format!("parameter {param}, value {value}")
        })?;
        Ok(())
    }

    /// A pump's head curve: the points (flow, head) in file units, and EPANET's pump type
    /// (`EN_PumpType`: 0 constant power, 1 power function, 2 custom, 3 none).
    pub fn pump_head_curve(&self, link: i32) -> Result<(i32, Vec<(f64, f64)>), EngineError> {
        let mut ptype: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getpumptype(self.ph, link, &mut ptype) };
        self.check(code, "EN_getpumptype", || format!("link {link}"))?;
        let curve = self.link_value(link, link::PUMP_HCURVE)? as c_int;
        if curve <= 0 {
            return Ok((ptype, Vec::new()));
        }
        let mut len: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getcurvelen(self.ph, curve, &mut len) };
        self.check(code, "EN_getcurvelen", || format!("curve {curve}"))?;
        let n = len.max(0) as usize;
        let (mut xs, mut ys) = (vec![0.0; n.max(1)], vec![0.0; n.max(1)]);
        let mut id = [0 as c_char; ID_BUF];
        let mut got: c_int = 0;
        // SAFETY: the arrays hold the curve's length as reported by EN_getcurvelen.
        let code = unsafe {
            ffi::EN_getcurve(
                self.ph,
                curve,
                id.as_mut_ptr(),
                &mut got,
                xs.as_mut_ptr(),
                ys.as_mut_ptr(),
            )
        };
        self.check(code, "EN_getcurve", || format!("curve {curve}"))?;
        let got = (got.max(0) as usize).min(n);
        Ok((ptype, xs.into_iter().zip(ys).take(got).collect()))
    }

    /// Opens the hydraulic solver.
    pub fn open_hydraulics(&mut self) -> Result<(), EngineError> {
        // SAFETY: live handle.
        let code = unsafe { ffi::EN_openH(self.ph) };
        self.check(code, "EN_openH", || self.inp.display().to_string())?;
        self.hydraulics_open = true;
        // SAFETY: live handle, solver open; 0 = no saving to the hydraulics file.
        let code = unsafe { ffi::EN_initH(self.ph, ffi::EN_InitHydOption_EN_NOSAVE as c_int) };
        self.check(code, "EN_initH", String::new)?;
        Ok(())
    }

    /// Solves the hydraulics at the current time; returns the time [s] and EPANET's warning
    /// code (0 when none).
    pub fn solve(&mut self) -> Result<(i64, i32), EngineError> {
        let mut t: c_long = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_runH(self.ph, &mut t) };
        let warning = self.check(code, "EN_runH", String::new)?;
        let t = if warning != 0 {
            // On a warning EN_runH leaves the time at 0: read the clock itself.
            self.time_param(11)?
        } else {
            t as i64
        };
        Ok((t, warning))
    }

    /// Advances to the next hydraulic event; returns the step taken [s] (0 at the end).
    pub fn advance(&mut self) -> Result<i64, EngineError> {
        let mut dt: c_long = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_nextH(self.ph, &mut dt) };
        self.check(code, "EN_nextH", String::new)?;
        Ok(dt as i64)
    }

    fn close_hydraulics(&mut self) {
        if self.hydraulics_open {
            // SAFETY: live handle with the solver open.
            unsafe { ffi::EN_closeH(self.ph) };
            self.hydraulics_open = false;
        }
    }

    /// Simple control `index` (1-based).
    pub fn control(&self, index: i32) -> Result<Control, EngineError> {
        let (mut kind, mut link, mut node): (c_int, c_int, c_int) = (0, 0, 0);
        let (mut setting, mut level) = (0.0, 0.0);
        // SAFETY: live handle, valid out-pointers.
        let code = unsafe {
            ffi::EN_getcontrol(
                self.ph,
                index,
                &mut kind,
                &mut link,
                &mut setting,
                &mut node,
                &mut level,
            )
        };
        self.check(code, "EN_getcontrol", || format!("control {index}"))?;
        let mut enabled: c_int = 1;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getcontrolenabled(self.ph, index, &mut enabled) };
        self.check(code, "EN_getcontrolenabled", || format!("control {index}"))?;
        Ok(Control {
            index,
            kind,
            link,
            setting,
            node,
            level,
            enabled: enabled != 0,
        })
    }

    pub fn delete_control(&mut self, index: i32) -> Result<(), EngineError> {
        // SAFETY: live handle.
        let code = unsafe { ffi::EN_deletecontrol(self.ph, index) };
        self.check(code, "EN_deletecontrol", || format!("control {index}"))?;
        Ok(())
    }

    /// Adds a timer control: set `link` to `setting` at `time_s` after the start.
    pub fn add_timer_control(
        &mut self,
        link: i32,
        setting: f64,
        time_s: f64,
    ) -> Result<i32, EngineError> {
        let mut index: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe {
            ffi::EN_addcontrol(
                self.ph,
                ffi::EN_ControlType_EN_TIMER as c_int,
                link,
                setting,
                0,
                time_s,
                &mut index,
            )
        };
        self.check(code, "EN_addcontrol", || {
            format!("link {link}, setting {setting}, time {time_s} s")
        })?;
        Ok(index)
    }

    /// Rule `index` (1-based).
    pub fn rule(&self, index: i32) -> Result<Rule, EngineError> {
        let (mut np, mut nt, mut ne): (c_int, c_int, c_int) = (0, 0, 0);
        let mut priority = 0.0;
        // SAFETY: live handle, valid out-pointers.
        let code =
            unsafe { ffi::EN_getrule(self.ph, index, &mut np, &mut nt, &mut ne, &mut priority) };
        self.check(code, "EN_getrule", || format!("rule {index}"))?;
        let mut id = [0 as c_char; ID_BUF];
        // SAFETY: the buffer holds EN_MAXID + 1 characters.
        let code = unsafe { ffi::EN_getruleID(self.ph, index, id.as_mut_ptr()) };
        self.check(code, "EN_getruleID", || format!("rule {index}"))?;
        let mut premises = Vec::new();
        for p in 1..=np {
            let (mut logop, mut object, mut oi, mut var, mut relop, mut status) = (
                0 as c_int, 0 as c_int, 0 as c_int, 0 as c_int, 0 as c_int, 0 as c_int,
            );
            let mut value = 0.0;
            // SAFETY: live handle, valid out-pointers.
            let code = unsafe {
                ffi::EN_getpremise(
                    self.ph,
                    index,
                    p,
                    &mut logop,
                    &mut object,
                    &mut oi,
                    &mut var,
                    &mut relop,
                    &mut status,
                    &mut value,
                )
            };
            self.check(code, "EN_getpremise", || {
                format!("rule {index}, premise {p}")
            })?;
            premises.push(Premise {
                logop,
                object,
                index: oi,
                variable: var,
                relop,
                status,
                value,
            });
        }
        let action = |then: bool, a: c_int| -> Result<Action, EngineError> {
            let (mut link, mut status) = (0 as c_int, 0 as c_int);
            let mut setting = 0.0;
            // SAFETY: live handle, valid out-pointers.
            let code = unsafe {
                if then {
                    ffi::EN_getthenaction(self.ph, index, a, &mut link, &mut status, &mut setting)
                } else {
                    ffi::EN_getelseaction(self.ph, index, a, &mut link, &mut status, &mut setting)
                }
            };
            self.check(code, "EN_get{then,else}action", || {
                format!("rule {index}, action {a}")
            })?;
            Ok(Action {
                link,
                status,
                setting,
            })
        };
        let then_actions = (1..=nt)
            .map(|a| action(true, a))
            .collect::<Result<Vec<_>, _>>()?;
        let else_actions = (1..=ne)
            .map(|a| action(false, a))
            .collect::<Result<Vec<_>, _>>()?;
        let mut enabled: c_int = 1;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getruleenabled(self.ph, index, &mut enabled) };
        self.check(code, "EN_getruleenabled", || format!("rule {index}"))?;
        Ok(Rule {
            index,
            id: read_c_buf(&id),
            premises,
            then_actions,
            else_actions,
            priority,
            enabled: enabled != 0,
        })
    }

    pub fn delete_rule(&mut self, index: i32) -> Result<(), EngineError> {
        // SAFETY: live handle.
        let code = unsafe { ffi::EN_deleterule(self.ph, index) };
        self.check(code, "EN_deleterule", || format!("rule {index}"))?;
        Ok(())
    }

    /// The multipliers of pattern `index`.
    pub fn pattern(&self, index: i32) -> Result<Vec<f64>, EngineError> {
        let mut len: c_int = 0;
        // SAFETY: live handle, valid out-pointer.
        let code = unsafe { ffi::EN_getpatternlen(self.ph, index, &mut len) };
        self.check(code, "EN_getpatternlen", || format!("pattern {index}"))?;
        (1..=len)
            .map(|p| {
                let mut v = 0.0;
                // SAFETY: live handle, valid out-pointer, period within the length.
                let code = unsafe { ffi::EN_getpatternvalue(self.ph, index, p, &mut v) };
                self.check(code, "EN_getpatternvalue", || {
                    format!("pattern {index}, period {p}")
                })?;
                Ok(v)
            })
            .collect()
    }

    pub fn pattern_id(&self, index: i32) -> Result<String, EngineError> {
        let mut buf = [0 as c_char; ID_BUF];
        // SAFETY: the buffer holds EN_MAXID + 1 characters.
        let code = unsafe { ffi::EN_getpatternid(self.ph, index, buf.as_mut_ptr()) };
        self.check(code, "EN_getpatternid", || format!("pattern {index}"))?;
        Ok(read_c_buf(&buf))
    }

    /// Replaces the multipliers of pattern `index`.
    pub fn set_pattern(&mut self, index: i32, values: &[f64]) -> Result<(), EngineError> {
        let mut v = values.to_vec();
        // SAFETY: live handle; the array holds `len` values.
        let code = unsafe { ffi::EN_setpattern(self.ph, index, v.as_mut_ptr(), v.len() as c_int) };
        self.check(code, "EN_setpattern", || {
            format!("pattern {index}, {} values", values.len())
        })?;
        Ok(())
    }

    /// Adds a pattern `id` with `values`; returns its index.
    pub fn add_pattern(&mut self, id: &str, values: &[f64]) -> Result<i32, EngineError> {
        let c = c_string(id)?;
        // SAFETY: live handle, NUL-terminated id.
        let code = unsafe { ffi::EN_addpattern(self.ph, c.as_ptr()) };
        self.check(code, "EN_addpattern", || format!("pattern \"{id}\""))?;
        let mut index: c_int = 0;
        // SAFETY: live handle, NUL-terminated id, valid out-pointer.
        let code = unsafe { ffi::EN_getpatternindex(self.ph, c.as_ptr(), &mut index) };
        self.check(code, "EN_getpatternindex", || format!("pattern \"{id}\""))?;
        self.set_pattern(index, values)?;
        Ok(index)
    }

    /// Writes the project as an `.inp` file.
    pub fn save_inp(&self, path: &Path) -> Result<(), EngineError> {
        let c = path_c_string(path)?;
        // EPANET copies the input file's auxiliary sections with `strtok`, whose state an
        // `EN_open` on another thread shares: in CI an open beside a save failed with "invalid
        // option value 1.0000" on a timer control (`AT TIME 1.0000 HOURS`) of the saved file.
        let parsing = parser_lock();
        // SAFETY: live handle, NUL-terminated path.
        let code = unsafe { ffi::EN_saveinpfile(self.ph, c.as_ptr()) };
        drop(parsing);
        self.check(code, "EN_saveinpfile", || path.display().to_string())?;
        Ok(())
    }
}

impl Drop for Engine {
    fn drop(&mut self) {
        self.close_hydraulics();
        // SAFETY: the handle is live and dropped exactly once here.
        unsafe {
            ffi::EN_close(self.ph);
            ffi::EN_deleteproject(self.ph);
        }
        let _ = std::fs::remove_file(&self.report);
    }
}
