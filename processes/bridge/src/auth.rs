//! Signed operator commands over zenoh.
//!
//! A station sends `deftgrip/<cell>/_bridge/ctl` a [`Request`]: the verb, the confirmation,
//! the station's wall-clock time, a nonce and an HMAC-SHA256 under the cell's key of all of
//! them and the cell's name ([`signed_text`]). The bridge accepts it only when remote commands
//! are on, the MAC is right (compared in constant time), the time is within `ctl_window_s` of
//! its own clock and the nonce was not seen within that window ([`Guard`]); then it hands the
//! command to the supervisor, whose answer goes back as the [`Reply`]. A request for another
//! cell, replayed, late or unsigned is refused, and the bridge logs the refusal.
//!
//! The key is at least 16 bytes, from the graph (`ctl_key`) or from a file only its owner may
//! read (`ctl_key_file`; [`read_key_file`] refuses one the group or others can read).

use std::collections::VecDeque;
use std::path::Path;

use hmac::{Hmac, Mac};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The shortest key, bytes.
pub const MIN_KEY: usize = 16;
/// The longest request a bridge reads, bytes.
pub const MAX_REQUEST_BYTES: usize = 1024;

type HmacSha256 = Hmac<Sha256>;

/// The verbs a station may send, as `deftgrip ctl` names them.
pub const VERBS: &[&str] = &[
    "status",
    "pause",
    "resume",
    "place",
    "stop",
    "release-power",
];

/// A signed command.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Request {
    /// One of [`VERBS`].
    pub verb: String,
    /// `release-power --confirm`.
    pub confirm: bool,
    /// The station's wall-clock time, milliseconds since the Unix epoch.
    pub ts_ms: u64,
    /// Chosen by the station, new for every request (hex).
    pub nonce: String,
    /// HMAC-SHA256 of [`signed_text`] under the cell's key, hex.
    pub mac: String,
}

/// The answer to a [`Request`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reply {
    /// Accepted by the supervisor.
    pub accepted: bool,
    /// Who answered: `supervisor`, or `bridge` when the bridge refused the request itself.
    pub by: String,
    /// What was done, or why not.
    pub text: String,
}

/// What the MAC covers.
pub fn signed_text(cell: &str, verb: &str, confirm: bool, ts_ms: u64, nonce: &str) -> String {
    format!("deftgrip-ctl v1\n{cell}\n{verb}\n{confirm}\n{ts_ms}\n{nonce}")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) || s.len() > 128 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

fn mac_of(key: &[u8]) -> HmacSha256 {
    HmacSha256::new_from_slice(key).expect("HMAC takes a key of any length")
}

/// A nonce no other request of this station uses: a hash of the pid, the clocks and a
/// counter (it needs to be unique, not secret).
pub fn nonce() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNT: AtomicU64 = AtomicU64::new(0);
    let mut h = Sha256::new();
    h.update(std::process::id().to_le_bytes());
    h.update(COUNT.fetch_add(1, Ordering::Relaxed).to_le_bytes());
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    h.update(now.as_nanos().to_le_bytes());
    h.update(format!("{:?}", std::time::Instant::now()).as_bytes());
    hex(&h.finalize()[..16])
}

/// The wall-clock time, milliseconds since the Unix epoch.
pub fn wall_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// A request for `verb` to `cell`, signed with `key` at wall-clock time `ts_ms`.
pub fn sign(key: &[u8], cell: &str, verb: &str, confirm: bool, ts_ms: u64) -> Request {
    let nonce = nonce();
    let mut m = mac_of(key);
    m.update(signed_text(cell, verb, confirm, ts_ms, &nonce).as_bytes());
    Request {
        verb: verb.to_string(),
        confirm,
        ts_ms,
        nonce,
        mac: hex(&m.finalize().into_bytes()),
    }
}

/// `Ok` when `key` may be a command key.
pub fn check_key(key: &[u8]) -> Result<(), String> {
    if key.len() < MIN_KEY {
        return Err(format!(
            "the key has {} bytes; use at least {MIN_KEY} (e.g. `head -c 32 /dev/urandom | \
             base64 > cell.key && chmod 600 cell.key`)",
            key.len()
        ));
    }
    Ok(())
}

/// The key in the first line of `path`, which only its owner may read or write.
pub fn read_key_file(path: &Path) -> Result<Vec<u8>, String> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if !meta.is_file() {
        return Err(format!("{} is not a file", path.display()));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(format!(
            "{} has mode {mode:03o}: others than its owner may read it; `chmod 600 {}`",
            path.display(),
            path.display()
        ));
    }
    if meta.len() > 4096 {
        return Err(format!(
            "{} has {} bytes; a key file holds one line",
            path.display(),
            meta.len()
        ));
    }
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let key = text.lines().next().unwrap_or("").trim().as_bytes().to_vec();
    check_key(&key).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(key)
}

/// The bridge's side: checks requests for one cell.
#[derive(Debug)]
pub struct Guard {
    key: Vec<u8>,
    cell: String,
    window_ms: u64,
    /// Nonces accepted within the window, oldest first, with their times.
    seen: VecDeque<(u64, String)>,
}

/// Most nonces a guard remembers; a station sending more than this within one window is
/// refused until older ones expire.
const MAX_SEEN: usize = 4096;

impl Guard {
    /// A guard for `cell` under `key`, accepting requests within `window_s` of its clock.
    pub fn new(key: Vec<u8>, cell: &str, window_s: u64) -> Guard {
        Guard {
            key,
            cell: cell.to_string(),
            window_ms: window_s * 1000,
            seen: VecDeque::new(),
        }
    }

    /// Reads and checks a request at wall-clock time `now_ms`; the error says why it is
    /// refused.
    pub fn check(&mut self, payload: &[u8], now_ms: u64) -> Result<Request, String> {
        if payload.len() > MAX_REQUEST_BYTES {
            return Err(format!(
                "the request has {} bytes, more than {MAX_REQUEST_BYTES}",
                payload.len()
            ));
        }
        let r: Request = serde_json::from_slice(payload)
            .map_err(|e| format!("the request is not a signed command: {e}"))?;
        if !VERBS.contains(&r.verb.as_str()) {
            return Err(format!(
                "unknown verb \"{}\"; known: {}",
                r.verb,
                VERBS.join(", ")
            ));
        }
        let Some(mac) = unhex(&r.mac) else {
            return Err("the MAC is not hex".into());
        };
        let mut m = mac_of(&self.key);
        m.update(signed_text(&self.cell, &r.verb, r.confirm, r.ts_ms, &r.nonce).as_bytes());
        if m.verify_slice(&mac).is_err() {
            return Err(format!(
                "the signature does not match cell \"{}\"'s key",
                self.cell
            ));
        }
        if r.ts_ms.abs_diff(now_ms) > self.window_ms {
            return Err(format!(
                "signed {:.1} s from this cell's clock, more than the {} s allowed (are both \
                 clocks set?)",
                r.ts_ms.abs_diff(now_ms) as f64 / 1000.0,
                self.window_ms / 1000
            ));
        }
        while self
            .seen
            .front()
            .is_some_and(|(t, _)| t.abs_diff(now_ms) > 2 * self.window_ms)
        {
            self.seen.pop_front();
        }
        if self.seen.iter().any(|(_, n)| *n == r.nonce) {
            return Err("this request was seen before (a replay)".into());
        }
        if self.seen.len() >= MAX_SEEN {
            return Err(format!(
                "more than {MAX_SEEN} commands within {} s",
                self.window_ms / 1000
            ));
        }
        self.seen.push_back((now_ms, r.nonce.clone()));
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &[u8] = b"0123456789abcdef0123";

    fn payload(r: &Request) -> Vec<u8> {
        serde_json::to_vec(r).unwrap()
    }

    #[test]
    fn a_signed_request_is_accepted_once() {
        let mut g = Guard::new(KEY.to_vec(), "cell-a", 30);
        let r = sign(KEY, "cell-a", "pause", false, 1_000_000);
        assert_eq!(g.check(&payload(&r), 1_000_500).unwrap(), r);
        let e = g.check(&payload(&r), 1_000_600).unwrap_err();
        assert!(e.contains("replay"), "{e}");
        let again = sign(KEY, "cell-a", "pause", false, 1_000_000);
        assert_ne!(again.nonce, r.nonce);
        assert!(g.check(&payload(&again), 1_000_600).is_ok());
    }

    #[test]
    fn a_wrong_key_cell_verb_or_time_is_refused() {
        let mut g = Guard::new(KEY.to_vec(), "cell-a", 30);
        let e = g
            .check(
                &payload(&sign(b"another key of 16+", "cell-a", "pause", false, 5)),
                5,
            )
            .unwrap_err();
        assert!(e.contains("signature"), "{e}");
        let e = g
            .check(&payload(&sign(KEY, "cell-b", "pause", false, 5)), 5)
            .unwrap_err();
        assert!(e.contains("signature"), "{e}");
        let mut changed = sign(KEY, "cell-a", "pause", false, 5);
        changed.verb = "resume".into();
        assert!(g.check(&payload(&changed), 5).is_err());
        let mut confirmed = sign(KEY, "cell-a", "release-power", false, 5);
        confirmed.confirm = true;
        assert!(g.check(&payload(&confirmed), 5).is_err());
        let e = g
            .check(&payload(&sign(KEY, "cell-a", "pause", false, 0)), 31_001)
            .unwrap_err();
        assert!(e.contains("31.0 s"), "{e}");
        let e = g
            .check(&payload(&sign(KEY, "cell-a", "dance", false, 5)), 5)
            .unwrap_err();
        assert!(e.contains("unknown verb"), "{e}");
        assert!(g.check(b"pause", 5).is_err());
        assert!(g.check(&vec![b'x'; MAX_REQUEST_BYTES + 1], 5).is_err());
        let mut unsigned = sign(KEY, "cell-a", "pause", false, 5);
        unsigned.mac = String::new();
        assert!(g.check(&payload(&unsigned), 5).is_err());
    }

    #[test]
    fn a_key_file_others_may_read_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cell.key");
        std::fs::write(&path, "0123456789abcdef-key\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = read_key_file(&path).unwrap_err();
        assert!(e.contains("mode 644") && e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_key_file(&path).unwrap(), b"0123456789abcdef-key");
        std::fs::write(&path, "short\n").unwrap();
        assert!(read_key_file(&path).unwrap_err().contains("at least 16"));
    }
}
