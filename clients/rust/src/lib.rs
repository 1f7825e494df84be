//! Client of a generated MPC solver's server, written from `docs/PROTOCOL.md`.
//!
//! Two protocols, one solver: [`TcpClient`] speaks the OpEn-compatible JSON protocol (one request
//! per connection), [`UdpClient`] the compact binary one (one datagram per request and reply).
//! Both return a [`SolveResult`] with OpEn's field names; an error reply becomes
//! [`Error::Server`] with the protocol's [`ErrorCode`]; no reply in time becomes
//! [`Error::Timeout`]. A solver's `manifest.json` ([`Manifest`]) packs named parameter blocks.
//! Against a server started with `--key FILE`, give both clients the key (`with_key`, from
//! [`read_key_file`]): requests are signed and replies verified (docs/PROTOCOL.md section 6).
//!
//! ```no_run
//! use mpc_client::{Manifest, Request, UdpClient, Values};
//! use std::time::Duration;
//!
//! let manifest = Manifest::from_file("generated/uav_nav/manifest.json")?;
//! let mut udp = UdpClient::connect("127.0.0.1:8334", Duration::from_millis(100))?.with_manifest(manifest);
//! let r = udp.solve_named(&[
//!     ("x0", Values::from(vec![0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
//!     ("xref", Values::from(vec![3.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
//!     ("circles", Values::from(vec![vec![1.5, 0.1, 0.7]])),
//! ])?;
//! println!("{} u0 = {:?}", r.exit_status.name(), r.u0());
//! let again = udp.solve(&Request::new(udp.parameter_vector(&[("x0", Values::from(vec![0.0; 8]))])?))?;
//! # let _ = again;
//! # Ok::<(), mpc_client::Error>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod auth;
mod error;
mod manifest;
pub mod protocol;
mod tcp;
mod udp;

pub use auth::read_key_file;
pub use error::{Error, ErrorCode, Result};
pub use manifest::{Block, BlockKind, Manifest, Values};
pub use protocol::{ExitStatus, Pong, Request, SolveResult};
pub use tcp::{TcpClient, MAX_REPLY_BYTES};
pub use udp::UdpClient;

/// The example of README.md, compiled by `cargo test`.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeExample;
