//! The OpEn-compatible JSON protocol over TCP (docs/PROTOCOL.md section 2): one request per connection.

use crate::auth::{self, Session, KEY_BYTES};
use crate::error::{Error, Result};
use crate::manifest::{Manifest, Values};
use crate::protocol::{self, Request, SolveResult};
use serde_json::Value;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A client of a solver server's TCP port.
///
/// Each call connects, sends one JSON document, half-closes its side and reads the reply until
/// the server closes; connecting, sending and receiving together must finish within `timeout`.
#[derive(Debug, Clone)]
pub struct TcpClient {
    server: SocketAddr,
    timeout: Duration,
    max_reply: usize,
    manifest: Option<Manifest>,
    session: Option<Arc<Mutex<Session>>>,
}

/// The default bound on a reply's size (the flagship's replies are about 20 kB).
pub const MAX_REPLY_BYTES: usize = 16 << 20;

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

impl TcpClient {
    /// A client of the server at `addr` (for example `"127.0.0.1:8333"`).
    pub fn new<A: ToSocketAddrs>(addr: A, timeout: Duration) -> Result<TcpClient> {
        if timeout.is_zero() {
            return Err(Error::Input("the timeout must be longer than 0".into()));
        }
        let server = addr
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| Error::Input("the address resolves to nothing".into()))?;
        Ok(TcpClient { server, timeout, max_reply: MAX_REPLY_BYTES, manifest: None, session: None })
    }

    /// The same client refusing replies longer than `n` bytes (default `MAX_REPLY_BYTES`), which
    /// it stops reading there.
    pub fn with_max_reply_bytes(mut self, n: usize) -> TcpClient {
        self.max_reply = n.max(1);
        self
    }

    /// The same client signing every request with the server's key (its `--key` file, read with
    /// [`crate::read_key_file`]); a reply without a valid tag for the request is refused.
    pub fn with_key(mut self, key: [u8; KEY_BYTES]) -> TcpClient {
        self.session = Some(Arc::new(Mutex::new(Session::new(key))));
        self
    }

    /// Send one request document, signed with a key, and return the reply's text (with a key:
    /// verified, its authentication members removed; a signed 1004 for a new server epoch is
    /// answered by signing again, once).
    fn call(&self, json: &str) -> Result<String> {
        let Some(session) = &self.session else {
            return self.request(json);
        };
        let mut text = self.call_once(session, json)?;
        if auth::is_json_epoch_refusal(&text) {
            text = self.call_once(session, json)?;
        }
        Ok(text)
    }

    fn call_once(&self, session: &Mutex<Session>, json: &str) -> Result<String> {
        let (key, t) = {
            let mut s = session.lock().unwrap_or_else(|e| e.into_inner());
            (s.key, s.next())
        };
        let raw = self.request(&auth::sign_json(&key, json, t)?)?;
        if raw.is_empty() {
            return Ok(raw); // Kill: no reply
        }
        match auth::verify_json(&key, &raw) {
            Some((got, plain)) if got.client == t.client && got.counter == t.counter => {
                session.lock().unwrap_or_else(|e| e.into_inner()).epoch = got.epoch;
                Ok(plain)
            }
            _ => {
                // not the server's answer; an error reply among them is said, not believed
                let claim = serde_json::from_str::<Value>(&raw).ok().and_then(|d| match protocol::check_json_error(&d) {
                    Err(Error::Server { code, message }) => Some((code, message)),
                    _ => None,
                });
                Err(Error::Authentication { claim })
            }
        }
    }

    /// The same client with a solver's manifest: named parameters, `nu` for `u0()`, group order.
    pub fn with_manifest(mut self, manifest: Manifest) -> TcpClient {
        self.manifest = Some(manifest);
        self
    }

    /// The server's address.
    pub fn server(&self) -> SocketAddr {
        self.server
    }

    /// Send one request document and return the reply's text ("" when the server sent nothing).
    pub fn request(&self, json: &str) -> Result<String> {
        let deadline = Instant::now() + self.timeout;
        let left = || {
            let d = deadline.saturating_duration_since(Instant::now());
            if d.is_zero() {
                Err(Error::Timeout(self.timeout))
            } else {
                Ok(d)
            }
        };
        let wrap = |e: std::io::Error| if is_timeout(&e) { Error::Timeout(self.timeout) } else { Error::Io(e) };
        let mut s = TcpStream::connect_timeout(&self.server, left()?).map_err(wrap)?;
        s.set_nodelay(true)?;
        s.set_write_timeout(Some(left()?))?;
        s.write_all(json.as_bytes()).map_err(wrap)?;
        s.shutdown(Shutdown::Write)?;
        let mut out = Vec::new();
        let mut buf = [0u8; 65536];
        loop {
            s.set_read_timeout(Some(left()?))?;
            match s.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    out.extend_from_slice(&buf[..n]);
                    if out.len() > self.max_reply {
                        return Err(Error::Protocol(format!("reply longer than {} bytes, refused", self.max_reply)));
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(wrap(e)),
            }
        }
        String::from_utf8(out).map_err(|_| Error::Protocol("reply is not UTF-8".into()))
    }

    /// Ping: the server echoes `n`.
    pub fn ping(&self, n: i32) -> Result<i32> {
        let text = self.call(&format!("{{\"Ping\":{}}}", n))?;
        let d: Value = protocol::parse_json_reply(&text)?;
        protocol::check_json_error(&d)?;
        d.get("Pong")
            .and_then(Value::as_i64)
            .and_then(|v| i32::try_from(v).ok())
            .filter(|&v| v == n)
            .ok_or_else(|| Error::Protocol(format!("expected {{\"Pong\": {}}}, got {}", n, text)))
    }

    /// Ask the server to exit (refused by a server started with --no-kill).
    pub fn kill(&self) -> Result<()> {
        let text = self.call("{\"Kill\":1}")?;
        if text.is_empty() {
            return Ok(());
        }
        let d: Value = protocol::parse_json_reply(&text)?;
        protocol::check_json_error(&d)?;
        Err(Error::Protocol(format!("unexpected reply to Kill: {}", text)))
    }

    /// Solve; without an initial guess the server warm-starts from its previous solution.
    pub fn solve(&self, req: &Request) -> Result<SolveResult> {
        let text = self.call(&protocol::encode_run(req)?)?;
        if text.is_empty() {
            return Err(Error::Protocol("the server closed the connection without a reply".into()));
        }
        let m = self.manifest.as_ref();
        protocol::decode_run_reply(&text, m.map(|m| m.nu), m.map(|m| m.groups.as_slice()))
    }

    /// Solve with p packed from named blocks by the manifest (warm start).
    pub fn solve_named(&self, blocks: &[(&str, Values)]) -> Result<SolveResult> {
        let p = self.parameter_vector(blocks)?;
        self.solve(&Request::new(p))
    }

    /// p from named blocks by the manifest.
    pub fn parameter_vector(&self, blocks: &[(&str, Values)]) -> Result<Vec<f64>> {
        match &self.manifest {
            Some(m) => m.parameter_vector(blocks),
            None => Err(Error::Input("named parameters need the solver's manifest (with_manifest)".into())),
        }
    }
}
