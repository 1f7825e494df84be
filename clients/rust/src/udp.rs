//! The UDP binary protocol (docs/PROTOCOL.md section 3): one datagram per request and per reply.

use crate::auth::{self, Session, KEY_BYTES};
use crate::error::{Error, Result};
use crate::manifest::{Manifest, Values};
use crate::protocol::layout::AT_AUTH;
use crate::protocol::{self, Pong, Request, SolveResult};
use std::io::ErrorKind;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

/// Bytes of the receive buffer: any datagram, so that none is cut short.
const RECEIVE_BYTES: usize = 65536;

/// A client of a solver server's UDP port.
///
/// Every request carries a fresh request id; replies with another id (late answers to requests
/// that timed out) are dropped. A request without a matching reply within `timeout` fails with
/// `Error::Timeout`; it is not resent (a solve changes the server's warm start).
#[derive(Debug)]
pub struct UdpClient {
    socket: UdpSocket,
    server: SocketAddr,
    timeout: Duration,
    next_id: u32,
    manifest: Option<Manifest>,
    session: Option<Session>,
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

impl UdpClient {
    /// A client of the server at `addr` (for example `"127.0.0.1:8334"`), waiting `timeout` per reply.
    pub fn connect<A: ToSocketAddrs>(addr: A, timeout: Duration) -> Result<UdpClient> {
        if timeout.is_zero() {
            return Err(Error::Input("the timeout must be longer than 0".into()));
        }
        let server = addr
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| Error::Input("the address resolves to nothing".into()))?;
        let local: SocketAddr = if server.is_ipv4() { "0.0.0.0:0".parse().unwrap() } else { "[::]:0".parse().unwrap() };
        let socket = UdpSocket::bind(local)?;
        socket.connect(server)?;
        Ok(UdpClient { socket, server, timeout, next_id: 1, manifest: None, session: None })
    }

    /// The same client signing every request with the server's key (its `--key` file, read with
    /// [`crate::read_key_file`]); a reply without a valid tag for the request is not believed.
    pub fn with_key(mut self, key: [u8; KEY_BYTES]) -> UdpClient {
        self.session = Some(Session::new(key));
        self
    }

    /// The same client with a solver's manifest: named parameters, group names.
    pub fn with_manifest(mut self, manifest: Manifest) -> UdpClient {
        self.manifest = Some(manifest);
        self
    }

    /// The server's address.
    pub fn server(&self) -> SocketAddr {
        self.server
    }

    /// The reply timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Change the reply timeout (longer than 0).
    pub fn set_timeout(&mut self, timeout: Duration) -> Result<()> {
        if timeout.is_zero() {
            return Err(Error::Input("the timeout must be longer than 0".into()));
        }
        self.timeout = timeout;
        Ok(())
    }

    fn fresh_id(&mut self) -> u32 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// Send one datagram (signed, with a key) and wait for the reply with the same request id
    /// (with a key: a valid tag for this request, its trailer dropped). A signed 1004 (a new
    /// server epoch) is answered by signing again for it, once.
    fn exchange(&mut self, msg: &[u8], id: u32) -> Result<Vec<u8>> {
        let Some(mut session) = self.session.take() else {
            return self.exchange_once(msg, id, None);
        };
        let mut r = self.exchange_once(msg, id, Some(&mut session));
        if let Ok(plain) = &r {
            if auth::is_epoch_refusal(plain) {
                r = self.exchange_once(msg, id, Some(&mut session));
            }
        }
        self.session = Some(session);
        r
    }

    fn exchange_once(&mut self, msg: &[u8], id: u32, mut session: Option<&mut Session>) -> Result<Vec<u8>> {
        let sent = match session.as_deref_mut() {
            Some(s) => {
                let t = s.next();
                self.socket.send(&auth::sign_datagram(&s.key, msg, t))?;
                Some(t)
            }
            None => {
                self.socket.send(msg)?;
                None
            }
        };
        let deadline = Instant::now() + self.timeout;
        let mut buf = vec![0u8; RECEIVE_BYTES];
        // an unauthenticated error reply (with a key): not believed, said at the deadline
        let mut claim: Option<(crate::ErrorCode, String)> = None;
        let late = |claim: Option<(crate::ErrorCode, String)>| match claim {
            Some(c) => Error::Authentication { claim: Some(c) },
            None => Error::Timeout(self.timeout),
        };
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(late(claim));
            }
            self.socket.set_read_timeout(Some(left))?;
            let n = match self.socket.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if is_timeout(&e) => return Err(late(claim)),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(Error::Io(e)),
            };
            match protocol::reply_request_id(&buf[..n]) {
                Ok(rid) if rid == id => {}
                _ => continue, // a late reply to an earlier request, or not ours
            }
            match (session.as_deref_mut(), sent) {
                (Some(s), Some(t)) => match auth::verify_datagram(&s.key, &buf[..n]) {
                    Some((got, plain)) if got.client == t.client && got.counter == t.counter => {
                        s.epoch = got.epoch;
                        return Ok(plain);
                    }
                    _ => {
                        // without a valid tag for this request: not believed
                        if buf[AT_AUTH] == 0 {
                            if let Err(Error::Server { code, message }) = protocol::check_error(&buf[..n]) {
                                claim = Some((code, message));
                            }
                        }
                        continue;
                    }
                },
                _ => return Ok(buf[..n].to_vec()),
            }
        }
    }

    /// Ping: the solver's dimensions and name.
    pub fn ping(&mut self) -> Result<Pong> {
        let id = self.fresh_id();
        let r = self.exchange(&protocol::encode_ping(id), id)?;
        protocol::decode_pong(&r)
    }

    /// Solve; without an initial guess the server warm-starts from its previous solution.
    pub fn solve(&mut self, req: &Request) -> Result<SolveResult> {
        let id = self.fresh_id();
        let msg = protocol::encode_solve(id, req)?;
        let r = self.exchange(&msg, id)?;
        protocol::decode_solve_reply(&r, self.manifest.as_ref().map(|m| m.groups.as_slice()))
    }

    /// Solve with p packed from named blocks by the manifest (warm start).
    pub fn solve_named(&mut self, blocks: &[(&str, Values)]) -> Result<SolveResult> {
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
