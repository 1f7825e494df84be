//! Errors of the client, with the protocol's error codes (docs/PROTOCOL.md section 1).

use std::fmt;
use std::time::Duration;

/// An error code of an error reply (docs/PROTOCOL.md section 1), the same in both protocols.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// 1000: malformed JSON or datagram, wrong field, wrong type, too large, too slow.
    InvalidRequest,
    /// 1001 (UDP only): a protocol version the server does not speak.
    UnsupportedVersion,
    /// 1600: the initial guess length is not nz.
    InitialGuessDimensions,
    /// 1700: the multiplier length is not ny.
    MultiplierDimensions,
    /// 1800 (UDP only): a NaN or an Inf in the request.
    NonFiniteValue,
    /// 2000: the solver failed, or its output was not finite.
    SolverFailed,
    /// 3003: the parameter length is not np.
    ParameterCount,
    /// 3004: a parameter lies outside the range its block declares (the message names the slot).
    ParameterRange,
    /// A code this client does not know (a newer server).
    Other(u32),
}

impl ErrorCode {
    /// The code as the protocol's number.
    pub fn from_u32(code: u32) -> ErrorCode {
        match code {
            1000 => ErrorCode::InvalidRequest,
            1001 => ErrorCode::UnsupportedVersion,
            1600 => ErrorCode::InitialGuessDimensions,
            1700 => ErrorCode::MultiplierDimensions,
            1800 => ErrorCode::NonFiniteValue,
            2000 => ErrorCode::SolverFailed,
            3003 => ErrorCode::ParameterCount,
            3004 => ErrorCode::ParameterRange,
            other => ErrorCode::Other(other),
        }
    }

    /// The protocol's number of this code.
    pub fn code(self) -> u32 {
        match self {
            ErrorCode::InvalidRequest => 1000,
            ErrorCode::UnsupportedVersion => 1001,
            ErrorCode::InitialGuessDimensions => 1600,
            ErrorCode::MultiplierDimensions => 1700,
            ErrorCode::NonFiniteValue => 1800,
            ErrorCode::SolverFailed => 2000,
            ErrorCode::ParameterCount => 3003,
            ErrorCode::ParameterRange => 3004,
            ErrorCode::Other(c) => c,
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.code())
    }
}

/// Everything a call of this client can fail with.
#[derive(Debug)]
pub enum Error {
    /// The server answered with an error reply.
    Server {
        /// The protocol's error code.
        code: ErrorCode,
        /// The server's message.
        message: String,
    },
    /// No (matching) reply within the timeout.
    Timeout(Duration),
    /// A socket call failed (connection refused, unreachable, ...).
    Io(std::io::Error),
    /// A reply that does not follow docs/PROTOCOL.md (wrong length, wrong type, bad JSON, too large, ...).
    Protocol(String),
    /// A reply holding a NaN or an Inf (a NaN or Infinity token, or a number beyond the double
    /// range, in JSON): refused, since a server's replies carry finite numbers only.
    NotFinite(String),
    /// With a key: no reply with a valid tag for this request. `claim` is what an unauthenticated
    /// error reply said instead (anyone can send one, so it is not taken for the server's answer);
    /// 1003 "wrong tag" usually means the key is not the server's.
    Authentication {
        /// The code and message of the unauthenticated error reply, when one came.
        claim: Option<(ErrorCode, String)>,
    },
    /// A request the client cannot send (an unknown named block, a wrong length, a NaN for JSON, ...).
    Input(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Server { code, message } => write!(f, "server error {}: {}", code.code(), message),
            Error::Timeout(t) => write!(f, "no reply within {} ms", t.as_millis()),
            Error::Io(e) => write!(f, "socket error: {}", e),
            Error::Protocol(m) => write!(f, "malformed reply: {}", m),
            Error::NotFinite(m) => write!(f, "refused a reply holding a non-finite number: {}", m),
            Error::Authentication { claim: None } => write!(f, "no reply with a valid tag for this request"),
            Error::Authentication { claim: Some((code, message)) } => write!(
                f,
                "no reply with a valid tag for this request; an unauthenticated error reply came, not believed: {} {} (is the key the server's?)",
                code.code(),
                message
            ),
            Error::Input(m) => write!(f, "invalid request: {}", m),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Error {
        Error::Io(e)
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
