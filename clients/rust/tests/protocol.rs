//! The client against docs/PROTOCOL.md: its hex test vectors (read from the document), the
//! solve reply's optional trailer, JSON replies with and without the optional fields, fake servers
//! on loopback (stale replies, timeouts, error replies) and manifest packing.

use mpc_client::protocol::{self, decode_pong, decode_run_reply, decode_solve_reply, encode_ping, encode_run, encode_solve};
use mpc_client::{Error, ErrorCode, ExitStatus, Manifest, Request, TcpClient, UdpClient, Values};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::path::PathBuf;
use std::thread;
use std::time::{Duration, Instant};

/// The `<!-- vector: NAME -->` hex blocks of docs/PROTOCOL.md section 3.7.
fn vectors() -> HashMap<String, Vec<u8>> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/PROTOCOL.md");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {}", path.display(), e));
    let mut out = HashMap::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("<!-- vector: ") {
        rest = &rest[i + 13..];
        let name = rest[..rest.find(" -->").expect("vector name")].to_string();
        let start = rest.find("```text\n").expect("hex block") + 8;
        let end = start + rest[start..].find("```").expect("end of hex block");
        let mut data = Vec::new();
        for line in rest[start..end].lines().filter(|l| !l.trim().is_empty()) {
            let (off, hex) = line.split_once(':').expect("offset");
            assert_eq!(usize::from_str_radix(off.trim(), 16).unwrap(), data.len(), "vector {}: offset {}", name, off);
            data.extend(hex.split_whitespace().map(|h| u8::from_str_radix(h, 16).unwrap()));
        }
        out.insert(name, data);
        rest = &rest[end..];
    }
    for want in ["ping", "pong", "solve-request", "solve-reply", "solve-request-wrong-count", "error-reply", "error-reply-version"] {
        assert!(out.contains_key(want), "docs/PROTOCOL.md has no vector {}", want);
    }
    out
}

#[test]
fn encoders_give_the_documents_bytes() {
    let v = vectors();
    assert_eq!(encode_ping(42), v["ping"]);
    let req = Request::new(vec![1.0, -2.0, 0.5]).initial_guess(vec![0.0; 4]).initial_penalty(100.0);
    assert_eq!(encode_solve(7, &req).unwrap(), v["solve-request"]);
    assert_eq!(encode_solve(9, &Request::new(vec![1.0, 2.0])).unwrap(), v["solve-request-wrong-count"]);
    // multipliers set flag bit 1 and follow the initial guess
    let b = encode_solve(3, &Request::new(vec![1.0]).initial_lagrange_multipliers(vec![0.25])).unwrap();
    assert_eq!((b.len(), u16::from_le_bytes([b[6], b[7]])), (56, 0x0002));
    assert_eq!(&b[24..28], &1u32.to_le_bytes());
    assert_eq!(&b[48..56], &0.25f64.to_le_bytes());
}

#[test]
fn decoders_read_the_documents_replies() {
    let v = vectors();
    let p = decode_pong(&v["pong"]).unwrap();
    assert_eq!((p.request_id, p.np, p.nz, p.ny, p.nu, p.name.as_str()), (42, 3, 4, 1, 2, "fake"));
    let r = decode_solve_reply(&v["solve-reply"], None).unwrap();
    assert_eq!(r.request_id, Some(7));
    assert_eq!(r.exit_status, ExitStatus::Converged);
    assert_eq!((r.num_outer_iterations, r.num_inner_iterations, r.nu), (1, 3, Some(2)));
    assert_eq!((r.last_problem_norm_fpr, r.delta_y_norm_over_c, r.f2_norm), (1e-6, 0.0, 0.0));
    assert_eq!((r.cost, r.penalty, r.solve_time_ms), (6.25, 100.0, 0.25));
    assert_eq!(r.solution, vec![1.0, -2.0, 0.5, -1.0]);
    assert_eq!(r.u0(), Some(&[1.0, -2.0][..]));
    assert_eq!(r.lagrange_multipliers, vec![0.5]);
    // the document's reply carries the violation trailer: one group, met, no violation
    assert_eq!(
        (r.max_violation, r.group_violations.clone(), r.constraints_met),
        (Some(0.0), Some(vec![("0".to_string(), 0.0)]), Some(true))
    );
    // a reply without the trailer (ending after the multipliers) still decodes, without the fields
    assert_eq!((r.stationarity, r.complementarity), (Some(0.0625), Some(0.125)));
    let bare = &v["solve-reply"][..v["solve-reply"].len() - 40];
    let r = decode_solve_reply(bare, None).unwrap();
    assert_eq!((r.max_violation, r.group_violations, r.constraints_met), (None, None, None));
    match decode_solve_reply(&v["error-reply"], None) {
        Err(Error::Server { code, message }) => {
            assert_eq!(code, ErrorCode::ParameterCount);
            assert_eq!(message, "wrong number of parameters: provided 2, expected 3");
        }
        other => panic!("error reply: {:?}", other),
    }
    match decode_pong(&v["error-reply-version"]) {
        Err(Error::Server { code, message }) => {
            assert_eq!((code, code.code()), (ErrorCode::UnsupportedVersion, 1001));
            assert_eq!(message, "unsupported protocol version 2 (this server speaks 1)");
        }
        other => panic!("version error reply: {:?}", other),
    }
    assert_eq!(protocol::reply_request_id(&v["error-reply"]).unwrap(), 9);
}

#[test]
fn malformed_replies_are_protocol_errors() {
    let v = vectors();
    let reply = &v["solve-reply"];
    for bad in [&reply[..reply.len() - 1], &reply[..87], &reply[..10]] {
        assert!(matches!(decode_solve_reply(bad, None), Err(Error::Protocol(_))), "{} bytes", bad.len());
    }
    let mut magic = reply.clone();
    magic[0] = b'X';
    assert!(matches!(decode_solve_reply(&magic, None), Err(Error::Protocol(_))));
    let mut status = reply.clone();
    status[16] = 9;
    assert!(matches!(decode_solve_reply(&status, None), Err(Error::Protocol(m)) if m.contains("unknown status 9")));
    status[16] = 8;
    assert_eq!(decode_solve_reply(&status, None).unwrap().exit_status, ExitStatus::NotConvergedDiverged);
    assert!(matches!(decode_pong(reply), Err(Error::Protocol(_))));
    assert!(matches!(decode_solve_reply(&v["pong"], None), Err(Error::Protocol(_))));
    // a trailer that is too short, or whose group count does not match the length
    let mut short = reply.clone();
    short.extend_from_slice(&[0u8; 8]);
    assert!(matches!(decode_solve_reply(&short, None), Err(Error::Protocol(_))));
    let mut wrong = with_trailer(reply, 1, &[0.5, 0.25]);
    wrong[reply.len()] = 3;
    assert!(matches!(decode_solve_reply(&wrong, None), Err(Error::Protocol(_))));
}

/// The solve reply with the trailer: u32 ngroups, u32 flags, f64 max_violation, f64
/// stationarity (1e-7), f64 complementarity (2e-7), f64[ngroups].
fn with_trailer(reply: &[u8], flags: u32, groups: &[f64]) -> Vec<u8> {
    let mut b = reply.to_vec();
    b.extend_from_slice(&(groups.len() as u32).to_le_bytes());
    b.extend_from_slice(&flags.to_le_bytes());
    let max = groups.iter().cloned().fold(0.0, f64::max);
    b.extend_from_slice(&max.to_le_bytes());
    b.extend_from_slice(&1e-7f64.to_le_bytes());
    b.extend_from_slice(&2e-7f64.to_le_bytes());
    for g in groups {
        b.extend_from_slice(&g.to_le_bytes());
    }
    b
}

#[test]
fn solve_reply_trailer_is_decoded_when_present() {
    let v = vectors();
    let full = &v["solve-reply"];
    let reply = &full[..full.len() - 40]; // the reply up to its multipliers
    let b = with_trailer(reply, 0, &[0.5, 0.25]);
    assert_eq!(b.len(), 120 + 8 * (4 + 1 + 2));
    let names = vec!["obstacles".to_string(), "rate".to_string()];
    let r = decode_solve_reply(&b, Some(&names)).unwrap();
    assert_eq!(r.solution, vec![1.0, -2.0, 0.5, -1.0]);
    assert_eq!(r.lagrange_multipliers, vec![0.5]);
    assert_eq!((r.max_violation, r.constraints_met), (Some(0.5), Some(false)));
    assert_eq!((r.stationarity, r.complementarity), (Some(1e-7), Some(2e-7)));
    assert_eq!(r.group_violations, Some(vec![("obstacles".to_string(), 0.5), ("rate".to_string(), 0.25)]));
    // without names (or with another count) the groups are named by index
    let r = decode_solve_reply(&with_trailer(reply, 1, &[0.0]), Some(&names)).unwrap();
    assert_eq!((r.max_violation, r.constraints_met), (Some(0.0), Some(true)));
    assert_eq!(r.group_violations, Some(vec![("0".to_string(), 0.0)]));
    let r = decode_solve_reply(&with_trailer(reply, 1, &[]), None).unwrap();
    assert_eq!((r.group_violations, r.constraints_met), (Some(vec![]), Some(true)));
}

const DOC_REPLY: &str = r#"{"exit_status":"Converged","num_outer_iterations":1,"num_inner_iterations":2,"last_problem_norm_fpr":9.9999999999999995e-07,"delta_y_norm_over_c":0,"f2_norm":0,"solve_time_ms":0.25,"penalty":10,"solution":[1,2,3,3],"lagrange_multipliers":[0.5],"cost":23}"#;

#[test]
fn json_requests_and_replies() {
    let req = Request::new(vec![1.0, 2.0, 0.1]);
    assert_eq!(
        encode_run(&req).unwrap(),
        r#"{"Run":{"parameter":[1.0,2.0,0.1],"initial_guess":null,"initial_lagrange_multipliers":null,"initial_penalty":null}}"#
    );
    let full = req.clone().initial_guess(vec![0.1 + 0.2, -1e-300]).initial_lagrange_multipliers(vec![]).initial_penalty(1e3);
    let text = encode_run(&full).unwrap();
    let back: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back["Run"]["initial_guess"][0].as_f64(), Some(0.1 + 0.2)); // the same double
    assert_eq!(back["Run"]["initial_guess"][1].as_f64(), Some(-1e-300));
    assert_eq!(back["Run"]["initial_penalty"].as_f64(), Some(1000.0));
    assert!(matches!(encode_run(&Request::new(vec![1.0, f64::NAN])), Err(Error::Input(m)) if m.contains("parameter[1]")));
    assert!(matches!(encode_run(&req.clone().initial_penalty(f64::INFINITY)), Err(Error::Input(_))));

    let r = decode_run_reply(DOC_REPLY, Some(2), None).unwrap();
    assert_eq!(r.exit_status, ExitStatus::Converged);
    assert_eq!((r.last_problem_norm_fpr, r.cost, r.penalty), (1e-6, 23.0, 10.0));
    assert_eq!((r.u0(), r.request_id), (Some(&[1.0, 2.0][..]), None));
    assert_eq!((r.max_violation, r.group_violations.clone(), r.constraints_met), (None, None, None));
    assert_eq!(decode_run_reply(DOC_REPLY, None, None).unwrap().u0(), None);
    // the fields after "cost"
    let ext = DOC_REPLY.replace(
        r#""cost":23}"#,
        r#""cost":23,"max_violation":0.125,"group_violations":{"rate":0.0625,"obstacles":0.125},"constraints_met":false}"#,
    );
    let groups = vec!["rate".to_string(), "obstacles".to_string()];
    let r = decode_run_reply(&ext, Some(2), Some(&groups)).unwrap();
    assert_eq!((r.max_violation, r.constraints_met), (Some(0.125), Some(false)));
    assert_eq!(r.group_violations, Some(vec![("rate".to_string(), 0.0625), ("obstacles".to_string(), 0.125)]));
    let err = r#"{"type":"Error","code":3003,"message":"wrong number of parameters: provided 2, expected 3"}"#;
    assert!(matches!(decode_run_reply(err, None, None), Err(Error::Server { code: ErrorCode::ParameterCount, .. })));
    for bad in ["", "{", r#"{"exit_status":"Done"}"#, &DOC_REPLY.replace("\"cost\":23", "\"cost\":\"x\"")] {
        assert!(matches!(decode_run_reply(bad, None, None), Err(Error::Protocol(_))), "{}", bad);
    }
}

#[test]
fn error_codes_round_trip() {
    for c in [1000, 1001, 1600, 1700, 1800, 2000, 3003, 3004, 4242] {
        assert_eq!(ErrorCode::from_u32(c).code(), c);
    }
    assert_eq!(ErrorCode::from_u32(4242), ErrorCode::Other(4242));
    assert_eq!(ErrorCode::from_u32(1600), ErrorCode::InitialGuessDimensions);
    for s in 0..9 {
        let st = ExitStatus::from_code(s).unwrap();
        assert_eq!((st.code(), ExitStatus::from_name(st.name())), (s, Some(st)));
    }
    assert_eq!(ExitStatus::from_code(6), Some(ExitStatus::GuardFallback)); // the safety guard's statuses
    assert_eq!(ExitStatus::from_code(7), Some(ExitStatus::NotConvergedInfeasible));
    assert_eq!(ExitStatus::from_code(8), Some(ExitStatus::NotConvergedDiverged));
    assert_eq!(ExitStatus::from_code(9), None);
    assert_eq!(ExitStatus::from_name("Done"), None);
}

/// A fake UDP server: answers the document's requests with the document's replies (request id
/// patched in), each preceded by a stale reply with another id; other datagrams get no answer.
fn fake_udp() -> (String, thread::JoinHandle<()>) {
    let v = vectors();
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let strip = |b: &[u8]| {
        let mut c = b.to_vec();
        c[8..12].copy_from_slice(&[0; 4]);
        c
    };
    let answers: Vec<(Vec<u8>, Vec<u8>)> = vec![
        (strip(&v["ping"]), v["pong"].clone()),
        (strip(&v["solve-request"]), v["solve-reply"].clone()),
        (strip(&v["solve-request-wrong-count"]), v["error-reply"].clone()),
    ];
    let h = thread::spawn(move || {
        let mut buf = [0u8; 65536];
        while let Ok((n, from)) = sock.recv_from(&mut buf) {
            let req = &buf[..n];
            if req == b"stop" {
                return;
            }
            for (want, rep) in &answers {
                if n == want.len() && strip(req) == *want {
                    let mut stale = rep.clone();
                    stale[8..12].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
                    sock.send_to(&stale, from).unwrap();
                    let mut r = rep.clone();
                    r[8..12].copy_from_slice(&req[8..12]);
                    sock.send_to(&r, from).unwrap();
                }
            }
        }
    });
    (addr, h)
}

#[test]
fn udp_client_against_a_fake_server() {
    let (addr, h) = fake_udp();
    let mut c = UdpClient::connect(addr.as_str(), Duration::from_millis(500)).unwrap();
    let p = c.ping().unwrap();
    assert_eq!((p.name.as_str(), p.np, p.nz, p.request_id), ("fake", 3, 4, 1));
    let req = Request::new(vec![1.0, -2.0, 0.5]).initial_guess(vec![0.0; 4]).initial_penalty(100.0);
    let r = c.solve(&req).unwrap();
    assert_eq!((r.cost, r.solution[3], r.request_id), (6.25, -1.0, Some(2)));
    match c.solve(&Request::new(vec![1.0, 2.0])) {
        Err(Error::Server { code: ErrorCode::ParameterCount, message }) => {
            assert_eq!(message, "wrong number of parameters: provided 2, expected 3")
        }
        other => panic!("wrong count: {:?}", other),
    }
    c.set_timeout(Duration::from_millis(50)).unwrap();
    let t0 = Instant::now();
    assert!(matches!(c.solve(&Request::new(vec![5.0])), Err(Error::Timeout(_))));
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert!(matches!(c.set_timeout(Duration::ZERO), Err(Error::Input(_))));
    UdpSocket::bind("127.0.0.1:0").unwrap().send_to(b"stop", addr.as_str()).unwrap();
    h.join().unwrap();
}

/// A fake TCP server: `n` connections, each answered by `reply(request)` after reading to EOF.
fn fake_tcp(n: usize, reply: fn(&str) -> String) -> (String, thread::JoinHandle<Vec<String>>) {
    let ln = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = ln.local_addr().unwrap().to_string();
    let h = thread::spawn(move || {
        let mut seen = Vec::new();
        for _ in 0..n {
            let (mut s, _) = ln.accept().unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut req = String::new();
            s.read_to_string(&mut req).unwrap();
            let rep = reply(&req);
            if rep != "silence" {
                s.write_all(rep.as_bytes()).unwrap();
            } else {
                thread::sleep(Duration::from_millis(300));
            }
            seen.push(req);
        }
        seen
    });
    (addr, h)
}

#[test]
fn tcp_client_against_a_fake_server() {
    let (addr, h) = fake_tcp(5, |req| {
        if req.starts_with(r#"{"Ping":"#) {
            r#"{"Pong":7}"#.to_string()
        } else if req.contains(r#""parameter":[1.0,2.0]"#) {
            r#"{"type":"Error","code":3003,"message":"wrong number of parameters: provided 2, expected 3"}"#.to_string()
        } else if req.contains(r#""parameter":[9.0]"#) {
            "silence".to_string()
        } else {
            DOC_REPLY.replace("\"Converged\"", "\"NotConvergedIterations\"")
        }
    });
    let c = TcpClient::new(addr.as_str(), Duration::from_secs(2)).unwrap();
    assert_eq!(c.ping(7).unwrap(), 7);
    let r = c.solve(&Request::new(vec![1.0, 2.0, 0.1])).unwrap();
    assert_eq!((r.exit_status, r.cost, r.solution.len()), (ExitStatus::NotConvergedIterations, 23.0, 4));
    assert!(matches!(c.solve(&Request::new(vec![1.0, 2.0])), Err(Error::Server { code: ErrorCode::ParameterCount, .. })));
    let short = TcpClient::new(addr.as_str(), Duration::from_millis(100)).unwrap();
    assert!(matches!(short.solve(&Request::new(vec![9.0])), Err(Error::Timeout(_))));
    assert!(matches!(c.solve(&Request::new(vec![f64::NAN])), Err(Error::Input(_)))); // never sent
    assert!(c.kill().is_err()); // the fake answers Kill with a solve reply
    let seen = h.join().unwrap();
    assert_eq!(
        seen[1],
        r#"{"Run":{"parameter":[1.0,2.0,0.1],"initial_guess":null,"initial_lagrange_multipliers":null,"initial_penalty":null}}"#
    );
    assert_eq!(seen[4], r#"{"Kill":1}"#);
}

const MANIFEST: &str = r#"{"name": "toy", "np": 12, "nz": 6, "nu": 2, "ny": 0, "groups": ["obstacles", "rate"],
 "parameters": [
  {"name": "x0", "offset": 0, "size": 2, "kind": "plain"},
  {"name": "xref", "offset": 2, "size": 2, "kind": "plain", "default": [1.0, 2.0]},
  {"name": "circles", "offset": 4, "size": 6, "kind": "circles", "item": 3, "count": 2, "pad": [0.0, 0.0, 0.0]},
  {"name": "segments", "offset": 10, "size": 2, "kind": "segments", "item": 2, "count": 1, "pad": [1000.0, 1000.0]}]}"#;

#[test]
fn manifest_packs_named_parameters() {
    let m = Manifest::from_json(MANIFEST).unwrap();
    assert_eq!((m.np, m.nu, m.groups.len(), m.parameters.len()), (12, 2, 2, 4));
    let p = m
        .parameter_vector(&[("x0", Values::from(vec![5.0, 6.0])), ("circles", Values::from(vec![vec![1.0, 2.0, 0.5]]))])
        .unwrap();
    assert_eq!(p, vec![5.0, 6.0, 1.0, 2.0, 1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 1000.0, 1000.0]);
    let flat = m.parameter_vector(&[("x0", Values::from(vec![0.0, 0.0])), ("circles", Values::from(vec![3.0; 6]))]).unwrap();
    assert_eq!(&flat[4..10], &[3.0; 6]);
    let err = |blocks: &[(&str, Values)]| match m.parameter_vector(blocks) {
        Err(Error::Input(msg)) => msg,
        other => panic!("{:?}", other),
    };
    assert!(err(&[]).contains("\"x0\" is missing and has no default"));
    assert!(err(&[("x0", Values::from(vec![1.0]))]).contains("x0: wrong length: provided 1, expected 2"));
    assert!(err(&[("x1", Values::from(vec![1.0]))]).contains("unknown parameter block \"x1\"; blocks: x0, xref, circles, segments"));
    assert!(err(&[("x0", Values::from(vec![0.0; 2])), ("circles", Values::from(vec![vec![0.0; 3]; 3]))]).contains("3 items but only 2 slots"));
    assert!(err(&[("x0", Values::from(vec![0.0; 2])), ("circles", Values::from(vec![vec![0.0; 2]]))]).contains("circles[0]: expected 3 numbers, got 2"));
    assert!(matches!(Manifest::from_json("{}"), Err(Error::Input(_))));
    assert!(matches!(UdpClient::connect("127.0.0.1:9", Duration::from_millis(10)).unwrap().parameter_vector(&[]), Err(Error::Input(_))));
}

/// A reply with a NaN or an Inf anywhere is refused with `Error::NotFinite` naming the field; so
/// are NaN and Infinity tokens and numbers beyond the double range in a JSON reply.
#[test]
fn non_finite_replies_are_refused() {
    let v = vectors();
    let reply = &v["solve-reply"];
    let nz = u32::from_le_bytes([reply[28], reply[29], reply[30], reply[31]]) as usize;
    let ny = u32::from_le_bytes([reply[32], reply[33], reply[34], reply[35]]) as usize;
    let t = 88 + 8 * (nz + ny);
    for (off, x, name) in [
        (64, f64::INFINITY, "cost"),
        (96, f64::NAN, "solution[1]"),
        (88 + 8 * nz, f64::NEG_INFINITY, "lagrange_multipliers[0]"),
        (t + 8, f64::NAN, "max_violation"),
        (t + 24, f64::NAN, "complementarity"),
        (t + 32, f64::INFINITY, "group_violations"),
    ] {
        let mut b = reply.clone();
        b[off..off + 8].copy_from_slice(&x.to_le_bytes());
        match decode_solve_reply(&b, None) {
            Err(Error::NotFinite(m)) => assert!(m.contains(name), "{}: {}", name, m),
            other => panic!("{}: expected NotFinite, got {:?}", name, other.map(|r| r.cost)),
        }
    }
    assert!(decode_solve_reply(reply, None).is_ok());
    let good = r#"{"exit_status":"Converged","num_outer_iterations":1,"num_inner_iterations":3,"last_problem_norm_fpr":1e-6,"delta_y_norm_over_c":0,"f2_norm":0,"solve_time_ms":0.25,"penalty":100,"solution":[1,-2,0.5,-1],"lagrange_multipliers":[0.5],"cost":6.25}"#;
    assert!(decode_run_reply(good, None, None).is_ok());
    for (from, to) in [("[1,-2", "[NaN,-2"), ("6.25", "Infinity"), ("\"f2_norm\":0", "\"f2_norm\":-Infinity"), ("6.25", "1e999")] {
        let bad = good.replacen(from, to, 1);
        assert!(matches!(decode_run_reply(&bad, None, None), Err(Error::NotFinite(_))), "{}", bad);
    }
    assert!(matches!(decode_run_reply(&good.replacen("6.25", "Nope", 1), None, None), Err(Error::Protocol(_))));
}
