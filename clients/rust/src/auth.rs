//! Authentication (docs/PROTOCOL.md section 6): a 32-byte key shared with the server's `--key`
//! file. Every request carries the client's id, the server's epoch, a counter and an
//! HMAC-SHA256 tag; a reply is believed only with a valid tag for the request's client id and
//! counter. The epoch is learnt from the server's signed replies (a signed 1004 asks the client
//! to sign again for it). SHA-256 (FIPS 180-4) and HMAC (RFC 2104) are written here, so the crate
//! keeps its single dependency.

use crate::error::{Error, Result};
use crate::protocol::layout::*;
use crate::protocol::{bytes_at, put, HEADER_BYTES};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

/// Bytes of a key.
pub const KEY_BYTES: usize = 32;
/// Bytes of a datagram's authentication trailer: u64 client id, u64 epoch, u64 counter, 32-byte tag.
pub const TRAILER_BYTES: usize = AT_AUTH_TAG + SIZE_AUTH_TAG;
/// Error code of a signed refusal for another server epoch: sign again for the reply's.
pub const CODE_EPOCH: u32 = 1004;
/// A key with fewer different byte values is refused as weak.
pub const KEY_MIN_DISTINCT: usize = 8;

const K: [u32; 64] = [
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
];

fn compress(h: &mut [u32; 8], block: &[u8]) {
    let mut w = [0u32; 64];
    for i in 0..16 {
        w[i] = u32::from_be_bytes([
            block[4 * i],
            block[4 * i + 1],
            block[4 * i + 2],
            block[4 * i + 3],
        ]);
    }
    for i in 16..64 {
        let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
        let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16]
            .wrapping_add(s0)
            .wrapping_add(w[i - 7])
            .wrapping_add(s1);
    }
    let mut v = *h;
    for i in 0..64 {
        let s1 = v[4].rotate_right(6) ^ v[4].rotate_right(11) ^ v[4].rotate_right(25);
        let ch = (v[4] & v[5]) ^ (!v[4] & v[6]);
        let t1 = v[7]
            .wrapping_add(s1)
            .wrapping_add(ch)
            .wrapping_add(K[i])
            .wrapping_add(w[i]);
        let s0 = v[0].rotate_right(2) ^ v[0].rotate_right(13) ^ v[0].rotate_right(22);
        let maj = (v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]);
        let t2 = s0.wrapping_add(maj);
        v = [
            t1.wrapping_add(t2),
            v[0],
            v[1],
            v[2],
            v[3].wrapping_add(t1),
            v[4],
            v[5],
            v[6],
        ];
    }
    for (a, b) in h.iter_mut().zip(v.iter()) {
        *a = a.wrapping_add(*b);
    }
}

/// SHA-256 of the concatenated parts.
pub fn sha256(parts: &[&[u8]]) -> [u8; 32] {
    let mut h: [u32; 8] = [
        0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
        0x5be0cd19,
    ];
    let mut buf = Vec::with_capacity(parts.iter().map(|p| p.len()).sum::<usize>() + 72);
    for p in parts {
        buf.extend_from_slice(p);
    }
    let bits = (buf.len() as u64).wrapping_mul(8);
    buf.push(0x80);
    while buf.len() % 64 != 56 {
        buf.push(0);
    }
    buf.extend_from_slice(&bits.to_be_bytes());
    for block in buf.chunks(64) {
        compress(&mut h, block);
    }
    let mut out = [0u8; 32];
    for (i, x) in h.iter().enumerate() {
        out[4 * i..4 * i + 4].copy_from_slice(&x.to_be_bytes());
    }
    out
}

/// HMAC-SHA256 of msg under key (RFC 2104).
pub fn hmac_sha256(key: &[u8], msg: &[u8]) -> [u8; 32] {
    let mut k = [0u8; 64];
    if key.len() > 64 {
        k[..32].copy_from_slice(&sha256(&[key]));
    } else {
        k[..key.len()].copy_from_slice(key);
    }
    let ipad: Vec<u8> = k.iter().map(|b| b ^ 0x36).collect();
    let opad: Vec<u8> = k.iter().map(|b| b ^ 0x5c).collect();
    let inner = sha256(&[&ipad, msg]);
    sha256(&[&opad, &inner])
}

/// Equal bytes, in a time that does not depend on where they differ.
fn equal(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// What a signed datagram or JSON document carries besides its tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trailer {
    /// The client's id (nonzero, chosen by the client).
    pub client: u64,
    /// The server epoch the request was signed for (in a reply: the server's current one).
    pub epoch: u64,
    /// The request's counter, 1 to 2^53.
    pub counter: u64,
}

/// `msg` with header byte 12 set and the trailer (client id, epoch, counter, tag) appended.
pub fn sign_datagram(key: &[u8; KEY_BYTES], msg: &[u8], t: Trailer) -> Vec<u8> {
    let n = msg.len();
    let mut out = vec![0u8; n + TRAILER_BYTES];
    out[..n].copy_from_slice(msg);
    if n > AT_AUTH {
        out[AT_AUTH] = 1;
    }
    put(&mut out, n + AT_AUTH_CLIENT, &t.client.to_le_bytes());
    put(&mut out, n + AT_AUTH_EPOCH, &t.epoch.to_le_bytes());
    put(&mut out, n + AT_AUTH_COUNTER, &t.counter.to_le_bytes());
    let tag = hmac_sha256(key, &out[..n + AT_AUTH_TAG]);
    put(&mut out, n + AT_AUTH_TAG, &tag);
    out
}

/// The trailer and the plain datagram (trailer dropped, byte 12 cleared) of a datagram whose
/// tag is right, else `None`.
pub fn verify_datagram(key: &[u8; KEY_BYTES], d: &[u8]) -> Option<(Trailer, Vec<u8>)> {
    if d.len() < HEADER_BYTES + TRAILER_BYTES || d[AT_AUTH] != 1 {
        return None;
    }
    let n = d.len() - TRAILER_BYTES; // the plain message's length
    if !equal(&hmac_sha256(key, &d[..n + AT_AUTH_TAG]), &d[n + AT_AUTH_TAG..]) {
        return None;
    }
    let u = |o: usize| u64::from_le_bytes(bytes_at(d, n + o));
    let t = Trailer {
        client: u(AT_AUTH_CLIENT),
        epoch: u(AT_AUTH_EPOCH),
        counter: u(AT_AUTH_COUNTER),
    };
    let mut plain = d[..n].to_vec();
    plain[AT_AUTH] = 0;
    Some((t, plain))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{:02x}", b)).collect()
}

/// The JSON object `doc` with `"client"`, `"epoch"`, `"counter"` and, last, `"tag"` (the tag over
/// the document with its 64 digits as zeros).
pub fn sign_json(key: &[u8; KEY_BYTES], doc: &str, t: Trailer) -> Result<String> {
    let doc = doc.trim();
    if !doc.ends_with('}') {
        return Err(Error::Input("only a JSON object can carry a tag".into()));
    }
    let head = format!(
        "{},\"client\":\"{:016x}\",\"epoch\":\"{:016x}\",\"counter\":{},\"tag\":\"",
        &doc[..doc.len() - 1],
        t.client,
        t.epoch,
        t.counter
    );
    let tag = hmac_sha256(key, format!("{}{}\"}}", head, "0".repeat(64)).as_bytes());
    Ok(format!("{}{}\"}}", head, hex(&tag)))
}

/// The trailer of a JSON reply whose tag is right, and the reply without its authentication
/// members, else `None`. The reply ends with `,"client":"<16>","epoch":"<16>","counter":N,"tag":"<64>"}`.
pub fn verify_json(key: &[u8; KEY_BYTES], raw: &str) -> Option<(Trailer, String)> {
    let b = raw.as_bytes();
    let n = b.len();
    if n < 140
        || !raw.ends_with("\"}")
        || !raw.is_char_boundary(n - 73)
        || &raw[n - 73..n - 66] != "\"tag\":\""
    {
        return None;
    }
    let tag = &raw[n - 66..n - 2];
    if !tag
        .bytes()
        .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
    {
        return None;
    }
    let before = &raw[..n - 74]; // ends with the counter's digits (the comma before "tag" cut)
    if b[n - 74] != b',' {
        return None;
    }
    let digits = before
        .bytes()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .count();
    if digits == 0 || digits > 16 {
        return None;
    }
    let counter_at = before.len() - digits;
    let counter: u64 = before[counter_at..].parse().ok()?;
    let head = &before[..counter_at];
    let prefix_len =
        ",\"client\":\"".len() + 16 + "\",\"epoch\":\"".len() + 16 + "\",\"counter\":".len();
    if head.len() < prefix_len + 1 || !head.is_char_boundary(head.len() - prefix_len) {
        return None;
    }
    let start = head.len() - prefix_len;
    let a = &head[start..];
    if !a.starts_with(",\"client\":\"")
        || &a[27..38] != "\",\"epoch\":\""
        || &a[54..] != "\",\"counter\":"
    {
        return None;
    }
    let client = u64::from_str_radix(&a[11..27], 16).ok()?;
    let epoch = u64::from_str_radix(&a[38..54], 16).ok()?;
    let doc = format!("{}{}\"}}", &raw[..n - 66], "0".repeat(64));
    let want = hex(&hmac_sha256(key, doc.as_bytes()));
    if !equal(want.as_bytes(), tag.as_bytes()) {
        return None;
    }
    Some((
        Trailer {
            client,
            epoch,
            counter,
        },
        format!("{}}}", &raw[..start]),
    ))
}

/// True for a trivially weak key: fewer than 8 different byte values (all zeros, ...), or its
/// second half equal to its first (a short pattern repeated).
pub fn weak_key(key: &[u8; KEY_BYTES]) -> bool {
    let mut seen = [false; 256];
    key.iter().for_each(|&b| seen[b as usize] = true);
    seen.iter().filter(|&&s| s).count() < KEY_MIN_DISTINCT || key[..16] == key[16..]
}

/// A key from 64 hex digits (whitespace around them ignored), refusing weak keys.
pub fn parse_key(text: &str) -> Result<[u8; KEY_BYTES]> {
    let t = text.trim();
    if t.len() != 2 * KEY_BYTES || !t.bytes().all(|c| c.is_ascii_hexdigit()) {
        return Err(Error::Input(format!(
            "a key is 64 hex digits (32 bytes), got {} characters",
            t.len()
        )));
    }
    let mut key = [0u8; KEY_BYTES];
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&t[2 * i..2 * i + 2], 16)
            .map_err(|_| Error::Input("not a hex digit".into()))?;
    }
    if weak_key(&key) {
        return Err(Error::Input(
            "weak key (fewer than 8 different byte values, or one half repeated)".into(),
        ));
    }
    Ok(key)
}

/// The key held in the server's `--key` file: 64 hex digits, whitespace around them ignored.
/// As the server, refuses a file writable by its group or others (Unix) and a weak key.
pub fn read_key_file<P: AsRef<Path>>(path: P) -> Result<[u8; KEY_BYTES]> {
    let path = path.as_ref();
    let name = path.display();
    let meta =
        std::fs::metadata(path).map_err(|e| Error::Input(format!("key file {}: {}", name, e)))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o022 != 0 {
            return Err(Error::Input(format!(
                "key file {} is writable by its group or others (mode {:03o}): chmod 600 it",
                name, mode
            )));
        }
    }
    if meta.len() > 4096 {
        return Err(Error::Input(format!(
            "key file {} is too long: it must hold 64 hex digits",
            name
        )));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("key file {}: {}", name, e)))?;
    parse_key(&text).map_err(|e| match e {
        Error::Input(m) => Error::Input(format!("key file {}: {}", name, m)),
        other => other,
    })
}

/// True for a plain error datagram with code 1004 (sign again for the reply's epoch).
pub(crate) fn is_epoch_refusal(plain: &[u8]) -> bool {
    plain.len() >= 24 && plain[5] == 0x8f && u32::from_le_bytes([plain[16], plain[17], plain[18], plain[19]]) == CODE_EPOCH
}

/// True for a JSON error reply with code 1004.
pub(crate) fn is_json_epoch_refusal(text: &str) -> bool {
    match serde_json::from_str::<serde_json::Value>(text) {
        Ok(d) => d.get("type").and_then(|t| t.as_str()) == Some("Error") && d.get("code").and_then(|c| c.as_u64()) == Some(u64::from(CODE_EPOCH)),
        Err(_) => false,
    }
}

/// A random nonzero client id: /dev/urandom, or else the clock and the process id, hashed.
fn random_client_id() -> u64 {
    let mut b = [0u8; 8];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
        .is_ok();
    if !ok {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let h = sha256(&[&now.to_le_bytes(), &std::process::id().to_le_bytes()]);
        b.copy_from_slice(&h[..8]);
    }
    u64::from_le_bytes(b).max(1)
}

/// A keyed client's identity: the key, a random client id, the epoch of the server's last
/// signed reply (0 before the first), and its counters 1, 2, 3, ... (consecutive, so that the
/// server's window of 64 takes requests that overtake each other).
#[derive(Clone)]
pub(crate) struct Session {
    pub key: [u8; KEY_BYTES],
    pub client: u64,
    pub epoch: u64,
    last: u64,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Session {{ client: {:016x}, epoch: {:016x}, key: .. }}",
            self.client, self.epoch
        )
    }
}

impl Session {
    pub fn new(key: [u8; KEY_BYTES]) -> Session {
        Session {
            key,
            client: random_client_id(),
            epoch: 0,
            last: 0,
        }
    }

    /// The trailer of the next request.
    pub fn next(&mut self) -> Trailer {
        self.last += 1;
        Trailer {
            client: self.client,
            epoch: self.epoch,
            counter: self.last,
        }
    }
}
