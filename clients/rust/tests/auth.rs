//! Authentication (docs/PROTOCOL.md section 6): SHA-256 against the NIST examples, HMAC-SHA256
//! against RFC 4231, the document's signed vectors (read from the document), weak keys and key
//! files, and a keyed fake server that asks for a new epoch and sends forged replies.

use mpc_client::auth::{
    self, hmac_sha256, sha256, sign_datagram, sign_json, verify_datagram, verify_json, Trailer,
};
use mpc_client::{protocol, read_key_file, UdpClient};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::thread;
use std::time::Duration;

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{:02x}", x)).collect()
}

fn doc() -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/PROTOCOL.md");
    std::fs::read_to_string(&path).unwrap()
}

fn hex_block(name: &str) -> Vec<u8> {
    let text = doc();
    let at = text
        .find(&format!("<!-- vector: {} -->", name))
        .expect(name);
    let start = at + text[at..].find("```text\n").unwrap() + 8;
    let end = start + text[start..].find("```").unwrap();
    text[start..end]
        .lines()
        .filter(|l| !l.trim().is_empty())
        .flat_map(|l| {
            l.split_once(':')
                .unwrap()
                .1
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap())
                .collect::<Vec<_>>()
        })
        .collect()
}

fn json_block(name: &str) -> String {
    let text = doc();
    let at = text
        .find(&format!("<!-- json-vector: {} -->", name))
        .expect(name);
    let start = at + text[at..].find("```text\n").unwrap() + 8;
    let end = start + text[start..].find('\n').unwrap();
    text[start..end].to_string()
}

fn key() -> [u8; 32] {
    let mut k = [0u8; 32];
    k.iter_mut().enumerate().for_each(|(i, b)| *b = i as u8);
    k
}

const TR: Trailer = Trailer {
    client: 0x0102030405060708,
    epoch: 0x1122334455667788,
    counter: 1,
};

#[test]
fn sha256_and_hmac_against_published_vectors() {
    assert_eq!(
        hex(&sha256(&[b"abc"])),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert_eq!(
        hex(&sha256(&[b""])),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        hex(&sha256(&[
            b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"
        ])),
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
    );
    // RFC 4231 test cases 1, 2 and 6 (a key longer than a block)
    assert_eq!(
        hex(&hmac_sha256(&[0x0b; 20], b"Hi There")),
        "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"
    );
    assert_eq!(
        hex(&hmac_sha256(b"Jefe", b"what do ya want for nothing?")),
        "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
    );
    assert_eq!(
        hex(&hmac_sha256(
            &[0xaa; 131],
            b"Test Using Larger Than Block-Size Key - Hash Key First"
        )),
        "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"
    );
}

#[test]
fn signed_vectors_of_the_document() {
    let k = key();
    let ping = protocol::encode_ping(42);
    assert_eq!(sign_datagram(&k, &ping, TR), hex_block("auth-ping"));
    let (t, plain) = verify_datagram(&k, &hex_block("auth-pong")).expect("the pong verifies");
    assert_eq!((t, plain), (TR, hex_block("pong")));
    let mut bad = hex_block("auth-pong");
    bad[20] ^= 1;
    assert!(verify_datagram(&k, &bad).is_none());
    let mut other = k;
    other[0] = 1;
    assert!(verify_datagram(&other, &hex_block("auth-pong")).is_none());
    assert_eq!(
        sign_json(&k, "{\"Ping\":1}", TR).unwrap(),
        json_block("auth-json-ping")
    );
    let (t, plain) =
        verify_json(&k, &json_block("auth-json-pong")).expect("the JSON pong verifies");
    assert_eq!((t, plain.as_str()), (TR, "{\"Pong\":1}"));
    assert!(verify_json(
        &k,
        &json_block("auth-json-pong").replace("\"Pong\":1", "\"Pong\":2")
    )
    .is_none());
    assert!(verify_json(&k, "{\"Pong\":1}").is_none());
}

#[test]
fn weak_keys_and_key_files() {
    for weak in [
        "00".repeat(32),
        "ff".repeat(32),
        "ab".repeat(32),
        "0123456789abcdef".repeat(4),
    ] {
        assert!(auth::parse_key(&weak).is_err(), "{}", weak);
    }
    let good = hex(&key());
    assert_eq!(
        auth::parse_key(&format!("{}{}\n", " ".repeat(200), good)).unwrap(),
        key()
    );
    assert!(auth::parse_key(&good[..63]).is_err());
    let dir = std::env::temp_dir().join(format!("mpc_client_keys_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("k.key");
    std::fs::write(&path, format!("{}\n", good)).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_key_file(&path).unwrap(), key());
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
        let e = read_key_file(&path).unwrap_err().to_string();
        assert!(e.contains("writable") && e.contains("k.key"), "{}", e);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A keyed fake server: the first request gets a signed 1004 with epoch 77 (and a forged,
/// unsigned pong before it); the second, signed for epoch 77, gets a signed pong.
#[test]
fn udp_client_learns_the_epoch_and_ignores_forgeries() {
    let k = key();
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    let server = thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let mut epochs = Vec::new();
        for round in 0..2 {
            let (n, from) = sock.recv_from(&mut buf).unwrap();
            let (t, plain) = verify_datagram(&k, &buf[..n]).expect("a signed request");
            epochs.push(t.epoch);
            let id = u32::from_le_bytes(plain[8..12].try_into().unwrap());
            let mut pong = hex_block("pong");
            pong[8..12].copy_from_slice(&id.to_le_bytes());
            sock.send_to(&pong, from).unwrap(); // unsigned: not to be believed
            let reply = if round == 0 {
                let mut e = b"MPC1\x01\x8f\x00\x00".to_vec();
                e.extend_from_slice(&id.to_le_bytes());
                e.extend_from_slice(&[0, 0, 0, 0]);
                e.extend_from_slice(&auth::CODE_EPOCH.to_le_bytes());
                e.extend_from_slice(&9u16.to_le_bytes());
                e.extend_from_slice(&[0, 0]);
                e.extend_from_slice(b"new epoch");
                e
            } else {
                let mut p = pong.clone();
                p[36..40].copy_from_slice(b"kkkk");
                p
            };
            sock.send_to(&sign_datagram(&k, &reply, Trailer { epoch: 77, ..t }), from)
                .unwrap();
        }
        epochs
    });
    let mut c = UdpClient::connect(addr.as_str(), Duration::from_secs(2))
        .unwrap()
        .with_key(k);
    let pong = c.ping().unwrap();
    assert_eq!(pong.name, "kkkk");
    assert_eq!(server.join().unwrap(), vec![0, 77]);
}
