//! mpcsolve: solve through a solver server from the command line, one JSON line per result.
//!
//!     mpcsolve (--udp ADDR | --tcp ADDR) [--timeout-ms MS] [-n N] [--ping] [--manifest FILE] [--key FILE] [P...]
//!
//! The request is the numbers P... (the parameter vector, warm start) or, without them, a JSON
//! object on stdin: {"parameter": [...], "initial_guess": [...], "initial_lagrange_multipliers":
//! [...], "initial_penalty": q}, or with --manifest {"blocks": {"x0": [...], "circles": [[cx, cy,
//! r], ...]}, ...} for named parameters. -n N solves N times: the later solves send the same
//! parameter only (the server warm-starts). --ping pings first. --key FILE signs every request
//! with the server's key file and verifies the replies. Exit codes: 0 done, 1 no reply or
//! a socket error, 2 bad usage or request, 3 an error reply (printed as the protocol's JSON error).

use mpc_client::{read_key_file, Error, Manifest, Pong, Request, SolveResult, TcpClient, UdpClient, Values};
use serde_json::Value;
use std::io::Read;
use std::process::ExitCode;
use std::time::Duration;

const USAGE: &str =
    "usage: mpcsolve (--udp ADDR | --tcp ADDR) [--timeout-ms MS] [-n N] [--ping] [--manifest FILE] [--key FILE] [P...]";

struct Args {
    udp: Option<String>,
    tcp: Option<String>,
    timeout: Duration,
    solves: usize,
    ping: bool,
    manifest: Option<String>,
    key: Option<String>,
    values: Vec<f64>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args { udp: None, tcp: None, timeout: Duration::from_millis(1000), solves: 1, ping: false, manifest: None, key: None, values: Vec::new() };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or_else(|| format!("{} needs a value", name));
        match arg.as_str() {
            "--udp" => a.udp = Some(value("--udp")?),
            "--tcp" => a.tcp = Some(value("--tcp")?),
            "--timeout-ms" => {
                let v = value("--timeout-ms")?;
                let ms: u64 = v.parse().map_err(|_| format!("--timeout-ms: not a number of milliseconds: {}", v))?;
                if ms == 0 {
                    return Err("--timeout-ms must be at least 1".into());
                }
                a.timeout = Duration::from_millis(ms);
            }
            "-n" => {
                let v = value("-n")?;
                a.solves = v.parse().map_err(|_| format!("-n: not a count: {}", v))?;
            }
            "--ping" => a.ping = true,
            "--manifest" => a.manifest = Some(value("--manifest")?),
            "--key" => a.key = Some(value("--key")?),
            "-h" | "--help" => return Err(String::new()),
            s => a.values.push(s.parse().map_err(|_| format!("not an option or a number: {}", s))?),
        }
    }
    if a.udp.is_some() == a.tcp.is_some() {
        return Err("give exactly one of --udp ADDR and --tcp ADDR".into());
    }
    Ok(a)
}

fn f64s(v: &Value, key: &str) -> Result<Option<Vec<f64>>, String> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Array(a)) => a
            .iter()
            .enumerate()
            .map(|(i, x)| x.as_f64().ok_or_else(|| format!("{}[{}] is not a number", key, i)))
            .collect::<Result<Vec<_>, _>>()
            .map(Some),
        Some(_) => Err(format!("{} is not an array", key)),
    }
}

fn block_values(name: &str, v: &Value) -> Result<Values, String> {
    let a = v.as_array().ok_or_else(|| format!("blocks.{} is not an array", name))?;
    if a.iter().all(Value::is_array) && !a.is_empty() {
        let items = a
            .iter()
            .map(|it| f64s(&serde_json::json!({ "v": it }), "v").map(Option::unwrap_or_default))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Values::Items(items))
    } else {
        Ok(Values::Flat(f64s(&serde_json::json!({ "v": v }), "v")?.unwrap_or_default()))
    }
}

fn read_request(args: &Args, manifest: Option<&Manifest>) -> Result<Request, String> {
    if !args.values.is_empty() {
        return Ok(Request::new(args.values.clone()));
    }
    let mut text = String::new();
    std::io::stdin().read_to_string(&mut text).map_err(|e| format!("stdin: {}", e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| format!("stdin is not a JSON request: {}", e))?;
    let parameter = match (f64s(&v, "parameter")?, v.get("blocks")) {
        (Some(p), None) => p,
        (None, Some(Value::Object(blocks))) => {
            let m = manifest.ok_or("named blocks need --manifest FILE")?;
            let named = blocks
                .iter()
                .map(|(k, b)| block_values(k, b).map(|vals| (k.as_str(), vals)))
                .collect::<Result<Vec<_>, _>>()?;
            m.parameter_vector(&named).map_err(|e| e.to_string())?
        }
        _ => return Err("the request needs \"parameter\" (an array) or \"blocks\" (an object), not both".into()),
    };
    let initial_penalty = match v.get("initial_penalty") {
        None | Some(Value::Null) => None,
        Some(q) => Some(q.as_f64().ok_or("initial_penalty is not a number")?),
    };
    Ok(Request {
        parameter,
        initial_guess: f64s(&v, "initial_guess")?,
        initial_lagrange_multipliers: f64s(&v, "initial_lagrange_multipliers")?,
        initial_penalty,
    })
}

/// One JSON object, keys in the given order.
fn object(fields: Vec<(&str, Value)>) -> String {
    let body: Vec<String> = fields.into_iter().map(|(k, v)| format!("{}:{}", Value::from(k), v)).collect();
    format!("{{{}}}", body.join(","))
}

fn result_line(r: &SolveResult) -> String {
    let mut f = vec![
        ("exit_status", Value::from(r.exit_status.name())),
        ("status", Value::from(r.exit_status.code())),
        ("num_outer_iterations", Value::from(r.num_outer_iterations)),
        ("num_inner_iterations", Value::from(r.num_inner_iterations)),
        ("last_problem_norm_fpr", Value::from(r.last_problem_norm_fpr)),
        ("delta_y_norm_over_c", Value::from(r.delta_y_norm_over_c)),
        ("f2_norm", Value::from(r.f2_norm)),
        ("solve_time_ms", Value::from(r.solve_time_ms)),
        ("penalty", Value::from(r.penalty)),
        ("solution", Value::from(r.solution.clone())),
        ("lagrange_multipliers", Value::from(r.lagrange_multipliers.clone())),
        ("cost", Value::from(r.cost)),
    ];
    if let Some(nu) = r.nu {
        f.push(("nu", Value::from(nu)));
    }
    if let Some(u0) = r.u0() {
        f.push(("u0", Value::from(u0.to_vec())));
    }
    if let Some(v) = r.max_violation {
        f.push(("max_violation", Value::from(v)));
    }
    if let Some(g) = &r.group_violations {
        let m: serde_json::Map<String, Value> = g.iter().map(|(k, v)| (k.clone(), Value::from(*v))).collect();
        f.push(("group_violations", Value::Object(m)));
    }
    if let Some(c) = r.constraints_met {
        f.push(("constraints_met", Value::from(c)));
    }
    object(f)
}

fn pong_line(p: &Pong) -> String {
    object(vec![
        ("name", Value::from(p.name.as_str())),
        ("np", Value::from(p.np)),
        ("nz", Value::from(p.nz)),
        ("ny", Value::from(p.ny)),
        ("nu", Value::from(p.nu)),
    ])
}

fn fail(e: Error) -> ExitCode {
    match e {
        Error::Server { code, message } => {
            println!("{}", object(vec![("type", Value::from("Error")), ("code", Value::from(code.code())), ("message", Value::from(message))]));
            ExitCode::from(3)
        }
        Error::Input(m) => {
            eprintln!("mpcsolve: {}", m);
            ExitCode::from(2)
        }
        e => {
            eprintln!("mpcsolve: {}", e);
            ExitCode::from(1)
        }
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(m) => {
            if !m.is_empty() {
                eprintln!("mpcsolve: {}", m);
            }
            eprintln!("{}", USAGE);
            return ExitCode::from(2);
        }
    };
    let manifest = match args.manifest.as_deref().map(Manifest::from_file).transpose() {
        Ok(m) => m,
        Err(e) => return fail(e),
    };
    let req = match read_request(&args, manifest.as_ref()) {
        Ok(r) => r,
        Err(m) => {
            eprintln!("mpcsolve: {}", m);
            return ExitCode::from(2);
        }
    };
    let key = match args.key.as_deref().map(read_key_file).transpose() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("mpcsolve: {}", e);
            return ExitCode::from(2);
        }
    };
    let warm = Request::new(req.parameter.clone());
    let run = || -> Result<(), Error> {
        if let Some(addr) = &args.udp {
            let mut c = UdpClient::connect(addr.as_str(), args.timeout)?;
            if let Some(k) = key {
                c = c.with_key(k);
            }
            if let Some(m) = manifest.clone() {
                c = c.with_manifest(m);
            }
            if args.ping {
                println!("{}", pong_line(&c.ping()?));
            }
            for k in 0..args.solves {
                println!("{}", result_line(&c.solve(if k == 0 { &req } else { &warm })?));
            }
        } else if let Some(addr) = &args.tcp {
            let mut c = TcpClient::new(addr.as_str(), args.timeout)?;
            if let Some(k) = key {
                c = c.with_key(k);
            }
            if let Some(m) = manifest.clone() {
                c = c.with_manifest(m);
            }
            if args.ping {
                println!("{}", object(vec![("Pong", Value::from(c.ping(1)?))]));
            }
            for k in 0..args.solves {
                println!("{}", result_line(&c.solve(if k == 0 { &req } else { &warm })?));
            }
        }
        Ok(())
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(e),
    }
}
