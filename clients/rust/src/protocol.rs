//! The messages of docs/PROTOCOL.md as bytes (UDP, section 3) and as JSON text (TCP, section 2).
//!
//! Pure functions without sockets, so that they can be checked against the document's hex test
//! vectors (section 3.7).

use crate::error::{Error, ErrorCode, Result};
use serde_json::Value;

/// `"MPC1"`, the first four bytes of every datagram.
pub const MAGIC: [u8; 4] = *b"MPC1";
/// The UDP protocol version this client speaks.
pub const VERSION: u8 = 1;
/// Message type of a solve request.
pub const T_SOLVE: u8 = 0x01;
/// Message type of a ping.
pub const T_PING: u8 = 0x02;
/// Message type of a solve reply.
pub const T_SOLVE_REPLY: u8 = 0x81;
/// Message type of a pong.
pub const T_PONG: u8 = 0x82;
/// Message type of an error reply.
pub const T_ERROR: u8 = 0x8f;
/// Solve-request flag: an initial guess is present (clear: warm start).
pub const F_GUESS: u16 = 0x0001;
/// Solve-request flag: initial Lagrange multipliers are present.
pub const F_MULTIPLIERS: u16 = 0x0002;
/// Solve-request flag: an initial penalty is present.
pub const F_PENALTY: u16 = 0x0004;
/// Bit 0 of the solve reply's trailer flags: the constraints are met.
pub const TRAILER_CONSTRAINTS_MET: u32 = 0x1;

/// How a solve ended (`exit_status` in JSON, the numeric `status` of a UDP reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ExitStatus {
    /// 0: stationary, and every constraint group within its tolerance.
    Converged,
    /// 1: inner or outer iteration limit reached.
    NotConvergedIterations,
    /// 2: time budget used up; best iterate returned.
    NotConvergedOutOfTime,
    /// 3: parameter or initial guess held NaN/Inf.
    NotFiniteInput,
    /// 4: cost or gradient not finite even at the safe step.
    NotConvergedNotFiniteComputation,
    /// 5: safety guard: the plan violated the guarded constraints; the previous plan, shifted, is returned.
    GuardPreviousPlan,
    /// 6: safety guard: the fallback plan (braking) violates the guarded constraints least and is returned.
    GuardFallback,
    /// 7: stationary, but a constraint cannot be met from this start.
    NotConvergedInfeasible,
    /// 8: the iterates ran off (cost or multipliers without bound).
    NotConvergedDiverged,
}

impl ExitStatus {
    const ALL: [ExitStatus; 9] = [
        ExitStatus::Converged,
        ExitStatus::NotConvergedIterations,
        ExitStatus::NotConvergedOutOfTime,
        ExitStatus::NotFiniteInput,
        ExitStatus::NotConvergedNotFiniteComputation,
        ExitStatus::GuardPreviousPlan,
        ExitStatus::GuardFallback,
        ExitStatus::NotConvergedInfeasible,
        ExitStatus::NotConvergedDiverged,
    ];

    /// The status of a UDP reply's number, if known.
    pub fn from_code(code: u32) -> Option<ExitStatus> {
        ExitStatus::ALL.get(code as usize).copied()
    }

    /// The status of a JSON reply's name, if known.
    pub fn from_name(name: &str) -> Option<ExitStatus> {
        ExitStatus::ALL.iter().copied().find(|s| s.name() == name)
    }

    /// The protocol's number.
    pub fn code(self) -> u32 {
        ExitStatus::ALL.iter().position(|s| *s == self).unwrap_or(0) as u32
    }

    /// The protocol's name (`"Converged"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            ExitStatus::Converged => "Converged",
            ExitStatus::NotConvergedIterations => "NotConvergedIterations",
            ExitStatus::NotConvergedOutOfTime => "NotConvergedOutOfTime",
            ExitStatus::NotFiniteInput => "NotFiniteInput",
            ExitStatus::NotConvergedNotFiniteComputation => "NotConvergedNotFiniteComputation",
            ExitStatus::GuardPreviousPlan => "GuardPreviousPlan",
            ExitStatus::GuardFallback => "GuardFallback",
            ExitStatus::NotConvergedInfeasible => "NotConvergedInfeasible",
            ExitStatus::NotConvergedDiverged => "NotConvergedDiverged",
        }
    }
}

/// A solve request: the parameter vector and the optional starting point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Request {
    /// p, np numbers.
    pub parameter: Vec<f64>,
    /// z0, nz numbers; `None`: the server warm-starts from its previous solution.
    pub initial_guess: Option<Vec<f64>>,
    /// y0, ny numbers.
    pub initial_lagrange_multipliers: Option<Vec<f64>>,
    /// The first penalty (finite, > 0).
    pub initial_penalty: Option<f64>,
}

impl Request {
    /// A request with the parameter only (warm start).
    pub fn new(parameter: Vec<f64>) -> Request {
        Request { parameter, ..Request::default() }
    }

    /// The same request with an initial guess.
    pub fn initial_guess(mut self, z0: Vec<f64>) -> Request {
        self.initial_guess = Some(z0);
        self
    }

    /// The same request with initial Lagrange multipliers.
    pub fn initial_lagrange_multipliers(mut self, y0: Vec<f64>) -> Request {
        self.initial_lagrange_multipliers = Some(y0);
        self
    }

    /// The same request with an initial penalty.
    pub fn initial_penalty(mut self, penalty: f64) -> Request {
        self.initial_penalty = Some(penalty);
        self
    }
}

/// The outcome of one solve, with OpEn's field names.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveResult {
    /// The UDP reply's request id (`None` over TCP).
    pub request_id: Option<u32>,
    /// How the solve ended.
    pub exit_status: ExitStatus,
    /// Penalty (outer) iterations.
    pub num_outer_iterations: u32,
    /// PANOC (inner) iterations in all.
    pub num_inner_iterations: u32,
    /// ||z - T(z)|| of the last inner problem.
    pub last_problem_norm_fpr: f64,
    /// Multiplier change over penalty (0 for the pure penalty method).
    pub delta_y_norm_over_c: f64,
    /// ||G(z)||.
    pub f2_norm: f64,
    /// Wall time of the solve on the server, in ms.
    pub solve_time_ms: f64,
    /// Penalty reached.
    pub penalty: f64,
    /// z = (u_0, ..., u_{N-1}), stage-major.
    pub solution: Vec<f64>,
    /// Multipliers ([] when ny = 0).
    pub lagrange_multipliers: Vec<f64>,
    /// J(z) without the penalty.
    pub cost: f64,
    /// Inputs per stage: from the UDP reply, or from the client's manifest over TCP.
    pub nu: Option<usize>,
    /// The largest constraint violation, when the server reports it.
    pub max_violation: Option<f64>,
    /// The violation per constraint group (name, value), when the server reports it.
    pub group_violations: Option<Vec<(String, f64)>>,
    /// Whether the constraints are met, when the server reports it.
    pub constraints_met: Option<bool>,
    /// The KKT stationarity residual, when the server reports it (0: not measured).
    pub stationarity: Option<f64>,
    /// The KKT complementarity residual, when the server reports it (0: not measured).
    pub complementarity: Option<f64>,
}

impl SolveResult {
    /// u_0, the input to apply: the first nu solution values (`None` when nu is not known).
    pub fn u0(&self) -> Option<&[f64]> {
        self.nu.and_then(|nu| self.solution.get(..nu))
    }
}

/// A UDP pong: the solver's dimensions and name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pong {
    /// The echoed request id.
    pub request_id: u32,
    /// Parameters.
    pub np: u32,
    /// Decision variables.
    pub nz: u32,
    /// Lagrange multipliers.
    pub ny: u32,
    /// Inputs per stage.
    pub nu: u32,
    /// The solver's name.
    pub name: String,
}

fn header(kind: u8, flags: u16, request_id: u32) -> Vec<u8> {
    let mut b = Vec::with_capacity(64);
    b.extend_from_slice(&MAGIC);
    b.push(VERSION);
    b.push(kind);
    b.extend_from_slice(&flags.to_le_bytes());
    b.extend_from_slice(&request_id.to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    b
}

fn count(n: usize, what: &str) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::Input(format!("{} has {} values, more than a datagram can count", what, n)))
}

/// A ping datagram (section 3.3).
pub fn encode_ping(request_id: u32) -> Vec<u8> {
    header(T_PING, 0, request_id)
}

/// A solve-request datagram (section 3.2): 40 + 8 (np + nz0 + ny0) bytes.
pub fn encode_solve(request_id: u32, req: &Request) -> Result<Vec<u8>> {
    let guess = req.initial_guess.as_deref().unwrap_or(&[]);
    let mult = req.initial_lagrange_multipliers.as_deref().unwrap_or(&[]);
    let mut flags = 0u16;
    if req.initial_guess.is_some() {
        flags |= F_GUESS;
    }
    if req.initial_lagrange_multipliers.is_some() {
        flags |= F_MULTIPLIERS;
    }
    if req.initial_penalty.is_some() {
        flags |= F_PENALTY;
    }
    let mut b = header(T_SOLVE, flags, request_id);
    b.extend_from_slice(&count(req.parameter.len(), "parameter")?.to_le_bytes());
    b.extend_from_slice(&count(guess.len(), "initial_guess")?.to_le_bytes());
    b.extend_from_slice(&count(mult.len(), "initial_lagrange_multipliers")?.to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&req.initial_penalty.unwrap_or(0.0).to_le_bytes());
    for v in req.parameter.iter().chain(guess).chain(mult) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    if b.len() > 65507 {
        return Err(Error::Input(format!("solve request of {} bytes does not fit one UDP datagram", b.len())));
    }
    Ok(b)
}

fn u16_at(b: &[u8], off: usize) -> u16 {
    u16::from_le_bytes([b[off], b[off + 1]])
}

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
}

fn f64_at(b: &[u8], off: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[off..off + 8]);
    f64::from_le_bytes(a)
}

fn f64s_at(b: &[u8], off: usize, n: usize) -> Vec<f64> {
    (0..n).map(|i| f64_at(b, off + 8 * i)).collect()
}

/// The request id of a datagram (bytes 8..12), once its header is checked.
pub fn reply_request_id(b: &[u8]) -> Result<u32> {
    if b.len() < 16 {
        return Err(Error::Protocol(format!("datagram of {} bytes, shorter than the 16-byte header", b.len())));
    }
    if b[0..4] != MAGIC {
        return Err(Error::Protocol("datagram without the magic \"MPC1\"".into()));
    }
    if b[4] != VERSION {
        return Err(Error::Protocol(format!("reply of protocol version {} (this client speaks {})", b[4], VERSION)));
    }
    Ok(u32_at(b, 8))
}

/// An error reply (section 3.6) as `Error::Server`; `Ok(())` when the datagram is not one.
pub(crate) fn check_error(b: &[u8]) -> Result<()> {
    if b[5] != T_ERROR {
        return Ok(());
    }
    if b.len() < 24 {
        return Err(Error::Protocol(format!("error reply of {} bytes, shorter than 24", b.len())));
    }
    let code = u32_at(b, 16);
    let n = u16_at(b, 20) as usize;
    if b.len() != 24 + n {
        return Err(Error::Protocol(format!("error reply of {} bytes, expected {}", b.len(), 24 + n)));
    }
    let message = String::from_utf8_lossy(&b[24..]).into_owned();
    Err(Error::Server { code: ErrorCode::from_u32(code), message })
}

/// A pong datagram (section 3.5); an error reply becomes `Error::Server`.
pub fn decode_pong(b: &[u8]) -> Result<Pong> {
    let request_id = reply_request_id(b)?;
    check_error(b)?;
    if b[5] != T_PONG || b.len() < 36 {
        return Err(Error::Protocol(format!("expected a pong, got type 0x{:02x} of {} bytes", b[5], b.len())));
    }
    let n = u16_at(b, 32) as usize;
    if b.len() != 36 + n {
        return Err(Error::Protocol(format!("pong of {} bytes, expected {}", b.len(), 36 + n)));
    }
    let name = String::from_utf8(b[36..].to_vec()).map_err(|_| Error::Protocol("solver name is not UTF-8".into()))?;
    Ok(Pong { request_id, np: u32_at(b, 16), nz: u32_at(b, 20), ny: u32_at(b, 24), nu: u32_at(b, 28), name })
}

/// A solve-reply datagram (section 3.4); an error reply becomes `Error::Server`.
///
/// A reply that ends right after the multipliers (88 + 8 (nz + ny) bytes) leaves `max_violation`,
/// `group_violations`, `constraints_met`, `stationarity` and `complementarity` as `None`. A longer
/// one carries the trailer: u32 ngroups, u32 flags (bit 0: constraints met), f64 max_violation,
/// f64 stationarity, f64 complementarity, f64[ngroups] group violations, in all
/// 120 + 8 (nz + ny + ngroups) bytes. `groups` names the group violations (the manifest's "groups"
/// order); without names (or with a different count) they are named by their index, "0", "1", ...
pub fn decode_solve_reply(b: &[u8], groups: Option<&[String]>) -> Result<SolveResult> {
    let request_id = reply_request_id(b)?;
    check_error(b)?;
    if b[5] != T_SOLVE_REPLY || b.len() < 88 {
        return Err(Error::Protocol(format!("expected a solve reply, got type 0x{:02x} of {} bytes", b[5], b.len())));
    }
    let status = u32_at(b, 16);
    let exit_status = ExitStatus::from_code(status).ok_or_else(|| Error::Protocol(format!("unknown status {}", status)))?;
    let (nz, ny, nu) = (u32_at(b, 28) as usize, u32_at(b, 32) as usize, u32_at(b, 36) as usize);
    let base = 88usize
        .checked_add(nz.checked_mul(8).unwrap_or(usize::MAX))
        .and_then(|v| v.checked_add(ny.checked_mul(8)?))
        .ok_or_else(|| Error::Protocol("counts out of range".into()))?;
    let (mut max_violation, mut constraints_met) = (None, None);
    let mut group_violations: Option<Vec<(String, f64)>> = None;
    let (mut stationarity, mut complementarity) = (None, None);
    if b.len() != base {
        if b.len() < base + 32 {
            return Err(Error::Protocol(format!("solve reply of {} bytes, expected {} (or a trailer)", b.len(), base)));
        }
        let ng = u32_at(b, base) as usize;
        if Some(b.len()) != ng.checked_mul(8).and_then(|v| v.checked_add(base + 32)) {
            return Err(Error::Protocol(format!(
                "solve reply of {} bytes, expected {} with {} groups",
                b.len(),
                base.saturating_add(32).saturating_add(ng.saturating_mul(8)),
                ng
            )));
        }
        constraints_met = Some(u32_at(b, base + 4) & TRAILER_CONSTRAINTS_MET != 0);
        max_violation = Some(f64_at(b, base + 8));
        stationarity = Some(f64_at(b, base + 16));
        complementarity = Some(f64_at(b, base + 24));
        let values = f64s_at(b, base + 32, ng);
        let names: Vec<String> = match groups {
            Some(g) if g.len() == ng => g.to_vec(),
            _ => (0..ng).map(|i| i.to_string()).collect(),
        };
        group_violations = Some(names.into_iter().zip(values).collect());
    }
    if nu > nz {
        return Err(Error::Protocol(format!("nu {} larger than nz {}", nu, nz)));
    }
    let reals = [
        ("last_problem_norm_fpr", 40),
        ("delta_y_norm_over_c", 48),
        ("f2_norm", 56),
        ("cost", 64),
        ("penalty", 72),
        ("solve_time_ms", 80),
    ];
    for (name, off) in reals {
        finite(name, f64_at(b, off))?;
    }
    all_finite("solution", &f64s_at(b, 88, nz))?;
    all_finite("lagrange_multipliers", &f64s_at(b, 88 + 8 * nz, ny))?;
    for (name, v) in [("max_violation", max_violation), ("stationarity", stationarity), ("complementarity", complementarity)] {
        if let Some(v) = v {
            finite(name, v)?;
        }
    }
    if let Some(g) = &group_violations {
        for (k, v) in g {
            finite(&format!("group_violations[{:?}]", k), *v)?;
        }
    }
    Ok(SolveResult {
        request_id: Some(request_id),
        exit_status,
        num_outer_iterations: u32_at(b, 20),
        num_inner_iterations: u32_at(b, 24),
        last_problem_norm_fpr: f64_at(b, 40),
        delta_y_norm_over_c: f64_at(b, 48),
        f2_norm: f64_at(b, 56),
        cost: f64_at(b, 64),
        penalty: f64_at(b, 72),
        solve_time_ms: f64_at(b, 80),
        solution: f64s_at(b, 88, nz),
        lagrange_multipliers: f64s_at(b, 88 + 8 * nz, ny),
        nu: Some(nu),
        max_violation,
        group_violations,
        constraints_met,
        stationarity,
        complementarity,
    })
}

/// `Error::NotFinite` naming `name` when `x` is a NaN or an Inf.
fn finite(name: &str, x: f64) -> Result<()> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(Error::NotFinite(format!("{} = {}", name, x)))
    }
}

/// `Error::NotFinite` naming the first NaN or Inf of `v` as `name[i]`.
fn all_finite(name: &str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::NotFinite(format!("{}[{}] = {}", name, i, v[i]))),
    }
}

/// A reply's text as JSON: a NaN or Infinity token, or a number beyond the double range, is
/// `Error::NotFinite`; anything else that is not JSON `Error::Protocol`.
pub fn parse_json_reply(text: &str) -> Result<Value> {
    serde_json::from_str(text).map_err(|e| {
        // serde_json reports a NaN or Infinity token at its first letter (column is 1-based)
        let at = if e.line() == 1 { text.as_bytes().get(e.column().saturating_sub(1)..) } else { None };
        let token = at.map_or(false, |r| r.starts_with(b"NaN") || r.starts_with(b"Infinity"));
        if e.to_string().starts_with("number out of range") {
            Error::NotFinite(format!("a number beyond the double range ({})", e))
        } else if token {
            Error::NotFinite(format!("a NaN or Infinity token ({})", e))
        } else {
            Error::Protocol(format!("reply is not JSON: {}", e))
        }
    })
}

fn json_array(name: &str, v: &[f64]) -> Result<String> {
    let mut s = String::with_capacity(v.len() * 24 + 2);
    s.push('[');
    for (i, x) in v.iter().enumerate() {
        if !x.is_finite() {
            return Err(Error::Input(format!("non-finite value in {}[{}] ({}); JSON cannot carry it", name, i, x)));
        }
        if i > 0 {
            s.push(',');
        }
        // serde_json prints the shortest text that parses back to the same double
        s.push_str(&Value::from(*x).to_string());
    }
    s.push(']');
    Ok(s)
}

/// A `{"Run": ...}` request (section 2), fields in the document's order; NaN and Inf are refused
/// (JSON cannot carry them).
pub fn encode_run(req: &Request) -> Result<String> {
    let opt = |name: &str, v: &Option<Vec<f64>>| -> Result<String> {
        match v {
            Some(v) => json_array(name, v),
            None => Ok("null".into()),
        }
    };
    let penalty = match req.initial_penalty {
        Some(q) if !q.is_finite() => return Err(Error::Input(format!("non-finite initial_penalty ({})", q))),
        Some(q) => Value::from(q).to_string(),
        None => "null".into(),
    };
    Ok(format!(
        "{{\"Run\":{{\"parameter\":{},\"initial_guess\":{},\"initial_lagrange_multipliers\":{},\"initial_penalty\":{}}}}}",
        json_array("parameter", &req.parameter)?,
        opt("initial_guess", &req.initial_guess)?,
        opt("initial_lagrange_multipliers", &req.initial_lagrange_multipliers)?,
        penalty
    ))
}

fn field<'a>(d: &'a Value, name: &str) -> Result<&'a Value> {
    d.get(name).ok_or_else(|| Error::Protocol(format!("reply without \"{}\"", name)))
}

fn f64_field(d: &Value, name: &str) -> Result<f64> {
    field(d, name)?.as_f64().ok_or_else(|| Error::Protocol(format!("\"{}\" is not a number", name)))
}

fn u32_field(d: &Value, name: &str) -> Result<u32> {
    field(d, name)?
        .as_u64()
        .and_then(|v| u32::try_from(v).ok())
        .ok_or_else(|| Error::Protocol(format!("\"{}\" is not a count", name)))
}

fn f64_list(d: &Value, name: &str) -> Result<Vec<f64>> {
    let a = field(d, name)?.as_array().ok_or_else(|| Error::Protocol(format!("\"{}\" is not an array", name)))?;
    a.iter()
        .map(|v| v.as_f64().ok_or_else(|| Error::Protocol(format!("\"{}\" holds a non-number", name))))
        .collect()
}

/// An error reply (`{"type":"Error",...}`) as `Error::Server`; `Ok(())` for any other reply.
pub fn check_json_error(d: &Value) -> Result<()> {
    if d.get("type").and_then(Value::as_str) != Some("Error") {
        return Ok(());
    }
    let code = d.get("code").and_then(Value::as_u64).and_then(|c| u32::try_from(c).ok());
    let code = code.ok_or_else(|| Error::Protocol("error reply without a numeric \"code\"".into()))?;
    let message = d.get("message").and_then(Value::as_str).unwrap_or("").to_string();
    Err(Error::Server { code: ErrorCode::from_u32(code), message })
}

/// A JSON solve reply (section 2) as a result; an error reply becomes `Error::Server`.
///
/// `max_violation`, `group_violations` and `constraints_met` are read when present. `groups`
/// (the manifest's order) orders the group violations; otherwise they are in name order.
pub fn decode_run_reply(text: &str, nu: Option<usize>, groups: Option<&[String]>) -> Result<SolveResult> {
    let d: Value = parse_json_reply(text)?;
    check_json_error(&d)?;
    let name = field(&d, "exit_status")?.as_str().ok_or_else(|| Error::Protocol("\"exit_status\" is not a string".into()))?;
    let exit_status = ExitStatus::from_name(name).ok_or_else(|| Error::Protocol(format!("unknown exit_status {:?}", name)))?;
    let max_violation = match d.get("max_violation") {
        None | Some(Value::Null) => None,
        Some(v) => Some(v.as_f64().ok_or_else(|| Error::Protocol("\"max_violation\" is not a number".into()))?),
    };
    let constraints_met = match d.get("constraints_met") {
        None | Some(Value::Null) => None,
        Some(v) => Some(v.as_bool().ok_or_else(|| Error::Protocol("\"constraints_met\" is not a boolean".into()))?),
    };
    let group_violations = match d.get("group_violations") {
        None | Some(Value::Null) => None,
        Some(Value::Object(m)) => {
            let mut out = Vec::with_capacity(m.len());
            for (k, v) in m {
                let x = v.as_f64().ok_or_else(|| Error::Protocol(format!("group_violations[{:?}] is not a number", k)))?;
                out.push((k.clone(), x));
            }
            if let Some(g) = groups {
                out.sort_by_key(|(k, _)| g.iter().position(|n| n == k).unwrap_or(usize::MAX));
            }
            Some(out)
        }
        Some(_) => return Err(Error::Protocol("\"group_violations\" is not an object".into())),
    };
    let optional = |name: &str| -> Result<Option<f64>> {
        match d.get(name) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => v.as_f64().map(Some).ok_or_else(|| Error::Protocol(format!("{:?} is not a number", name))),
        }
    };
    let stationarity = optional("stationarity")?;
    let complementarity = optional("complementarity")?;
    let solution = f64_list(&d, "solution")?;
    if let Some(n) = nu {
        if n > solution.len() {
            return Err(Error::Protocol(format!("nu {} larger than the solution's {} values", n, solution.len())));
        }
    }
    Ok(SolveResult {
        request_id: None,
        exit_status,
        num_outer_iterations: u32_field(&d, "num_outer_iterations")?,
        num_inner_iterations: u32_field(&d, "num_inner_iterations")?,
        last_problem_norm_fpr: f64_field(&d, "last_problem_norm_fpr")?,
        delta_y_norm_over_c: f64_field(&d, "delta_y_norm_over_c")?,
        f2_norm: f64_field(&d, "f2_norm")?,
        solve_time_ms: f64_field(&d, "solve_time_ms")?,
        penalty: f64_field(&d, "penalty")?,
        solution,
        lagrange_multipliers: f64_list(&d, "lagrange_multipliers")?,
        cost: f64_field(&d, "cost")?,
        nu,
        max_violation,
        group_violations,
        constraints_met,
        stationarity,
        complementarity,
    })
}

