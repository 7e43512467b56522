//! Who may command the station over LCM. Anyone who can reach the LCM port can send a
//! datagram, so an operator message is acted on only when:
//!
//! - its MAC verifies: HMAC-SHA256 with a pre-shared key read from a file (never from
//!   the command line), over the channel name, a NUL and the message as encoded with its
//!   `mac` all zeros;
//! - it names this process's session (a random number published in every
//!   `robot_state_t`), so a message recorded in another session is refused;
//! - its sequence number is above the sender's last accepted one (no replays);
//! - its sender is one of at most [`MAX_SENDERS`] and within its rate.
//!
//! Everything refused is counted by reason ([`Rejections`]) and never acted on.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use hmac::{Hmac, KeyInit, Mac};
use serde::Serialize;
use sha2::Sha256;

/// Bytes of an HMAC-SHA256 tag.
pub const MAC_LEN: usize = 32;
/// Senders the gate keeps state for; a further one is refused.
pub const MAX_SENDERS: usize = 8;
/// Shortest key accepted, bytes.
pub const MIN_KEY_LEN: usize = 16;
/// Joint commands per second and sender (a leader arm streams at the loop rate or less).
pub const COMMANDS_PER_S: f64 = 1000.0;
/// Events (takeover, release, marks) per second and sender.
pub const EVENTS_PER_S: f64 = 20.0;

type HmacSha256 = Hmac<Sha256>;

/// The pre-shared key.
#[derive(Clone)]
pub struct OperatorKey(Vec<u8>);

impl std::fmt::Debug for OperatorKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OperatorKey({} bytes)", self.0.len())
    }
}

impl OperatorKey {
    /// Reads the key from `path`: its bytes, a trailing newline dropped, at least
    /// [`MIN_KEY_LEN`] of them, in a file only its owner may read.
    pub fn load(path: &Path) -> Result<OperatorKey, String> {
        let shown = path.display();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let meta = std::fs::metadata(path).map_err(|e| format!("{shown}: {e}"))?;
            let mode = meta.permissions().mode();
            if mode & 0o077 != 0 {
                return Err(format!("{shown}: mode {:o} lets others read the key; chmod 600 it", mode & 0o777));
            }
        }
        let mut bytes = std::fs::read(path).map_err(|e| format!("{shown}: {e}"))?;
        while bytes.last().is_some_and(|b| *b == b'\n' || *b == b'\r') {
            bytes.pop();
        }
        if bytes.len() < MIN_KEY_LEN {
            return Err(format!("{shown}: {} bytes of key, at least {MIN_KEY_LEN} needed", bytes.len()));
        }
        Ok(OperatorKey(bytes))
    }

    /// A key from bytes (tests, tools).
    pub fn from_bytes(bytes: &[u8]) -> Result<OperatorKey, String> {
        if bytes.len() < MIN_KEY_LEN {
            return Err(format!("{} bytes of key, at least {MIN_KEY_LEN} needed", bytes.len()));
        }
        Ok(OperatorKey(bytes.to_vec()))
    }

    fn hmac(&self, channel: &str, unsigned: &[u8]) -> HmacSha256 {
        let mut m = <HmacSha256 as KeyInit>::new_from_slice(&self.0)
            .unwrap_or_else(|_| unreachable!("HMAC takes any key length"));
        m.update(channel.as_bytes());
        m.update(&[0]);
        m.update(unsigned);
        m
    }

    /// The tag of `unsigned` (the message encoded with its `mac` all zeros) on `channel`.
    pub fn sign(&self, channel: &str, unsigned: &[u8]) -> [u8; MAC_LEN] {
        self.hmac(channel, unsigned).finalize().into_bytes().into()
    }

    /// Whether `mac` is the tag of `unsigned` on `channel` (compared in constant time).
    pub fn verifies(&self, channel: &str, unsigned: &[u8], mac: &[u8; MAC_LEN]) -> bool {
        self.hmac(channel, unsigned).verify_slice(mac).is_ok()
    }
}

/// A random session number for this process (from the kernel's random source; the time
/// and process id where it cannot be read).
pub fn new_session() -> i64 {
    use std::io::Read;
    let mut b = [0u8; 8];
    let read = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b));
    if read.is_err() {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        b = (t ^ (u64::from(std::process::id()) << 32)).to_be_bytes();
    }
    // Positive, so that tools printing it as a signed number show it plainly.
    (i64::from_be_bytes(b) & i64::MAX).max(1)
}

/// Why an operator message was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejected {
    /// Not an operator message of its channel's type, or a fragment set beyond the bounds.
    Malformed,
    /// No key is configured, or the MAC does not verify.
    Unauthenticated,
    /// Signed for another session of the robot process.
    WrongSession,
    /// A sequence number not above the sender's last accepted one.
    Replayed,
    /// More senders than [`MAX_SENDERS`].
    TooManySenders,
    /// Above the sender's rate.
    RateLimited,
    /// An event kind this process does not know.
    UnknownKind,
    /// The session's input queue was full.
    Overflow,
}

impl Rejected {
    /// Every reason, in the order the counters list them.
    pub const ALL: [Rejected; 8] = [
        Rejected::Malformed,
        Rejected::Unauthenticated,
        Rejected::WrongSession,
        Rejected::Replayed,
        Rejected::TooManySenders,
        Rejected::RateLimited,
        Rejected::UnknownKind,
        Rejected::Overflow,
    ];
}

/// Counters shared between the LCM listener and the session's report.
#[derive(Debug, Default)]
pub struct Rejections {
    counts: [AtomicU64; 8],
    /// Operator messages accepted.
    pub accepted: AtomicU64,
}

impl Rejections {
    /// Counts one refusal; returns how many of that reason there have been.
    pub fn count(&self, why: Rejected) -> u64 {
        let i = Rejected::ALL.iter().position(|r| *r == why).unwrap_or(0);
        self.counts[i].fetch_add(1, Ordering::Relaxed) + 1
    }

    /// The counts by reason (reasons never seen left out).
    pub fn snapshot(&self) -> BTreeMap<Rejected, u64> {
        Rejected::ALL
            .iter()
            .zip(&self.counts)
            .map(|(r, c)| (*r, c.load(Ordering::Relaxed)))
            .filter(|(_, n)| *n > 0)
            .collect()
    }
}

/// A token bucket: `rate` per second, bursts of `burst`.
#[derive(Clone, Copy, Debug)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

impl Bucket {
    fn take(&mut self, rate: f64, burst: f64, now: Instant) -> bool {
        let refill = now.saturating_duration_since(self.at).as_secs_f64() * rate;
        self.tokens = (self.tokens + refill).min(burst);
        self.at = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct SenderState {
    last_sequence: i64,
    commands: Bucket,
    events: Bucket,
}

/// What a signed operator message claims, and its bytes to verify.
#[derive(Clone, Copy, Debug)]
pub struct Signed<'a> {
    /// The LCM channel it came on.
    pub channel: &'a str,
    /// The sender's name.
    pub sender: &'a str,
    /// The robot session it was signed for.
    pub session: i64,
    /// The sender's sequence number.
    pub sequence: i64,
    /// The message encoded with its `mac` all zeros.
    pub unsigned: &'a [u8],
    /// Its tag.
    pub mac: &'a [u8; MAC_LEN],
    /// A joint command (else an event), for the rate.
    pub command: bool,
}

/// The checks of the module doc, with the state they need (bounded: [`MAX_SENDERS`]).
#[derive(Debug)]
pub struct Gate {
    key: Option<OperatorKey>,
    session: i64,
    senders: BTreeMap<String, SenderState>,
}

impl Gate {
    /// A gate for `session`; without a key every operator message is refused.
    pub fn new(key: Option<OperatorKey>, session: i64) -> Gate {
        Gate { key, session, senders: BTreeMap::new() }
    }

    /// The session messages must be signed for.
    pub fn session(&self) -> i64 {
        self.session
    }

    /// Accepts `m` at `now`, or says why not. Nothing is remembered of a message that
    /// does not verify.
    pub fn check(&mut self, m: &Signed<'_>, now: Instant) -> Result<(), Rejected> {
        let Some(key) = &self.key else { return Err(Rejected::Unauthenticated) };
        if !key.verifies(m.channel, m.unsigned, m.mac) {
            return Err(Rejected::Unauthenticated);
        }
        if m.session != self.session {
            return Err(Rejected::WrongSession);
        }
        if !self.senders.contains_key(m.sender) && self.senders.len() >= MAX_SENDERS {
            return Err(Rejected::TooManySenders);
        }
        let fresh = Bucket { tokens: 0.0, at: now };
        let state = self.senders.entry(m.sender.to_string()).or_insert(SenderState {
            last_sequence: i64::MIN,
            commands: Bucket { tokens: COMMANDS_PER_S / 10.0, ..fresh },
            events: Bucket { tokens: EVENTS_PER_S / 2.0, ..fresh },
        });
        if m.sequence <= state.last_sequence {
            return Err(Rejected::Replayed);
        }
        let allowed = if m.command {
            state.commands.take(COMMANDS_PER_S, COMMANDS_PER_S / 10.0, now)
        } else {
            state.events.take(EVENTS_PER_S, EVENTS_PER_S / 2.0, now)
        };
        if !allowed {
            return Err(Rejected::RateLimited);
        }
        state.last_sequence = m.sequence;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn signed<'a>(key: &OperatorKey, unsigned: &'a [u8], mac: &'a mut [u8; 32], sequence: i64) -> Signed<'a> {
        *mac = key.sign("EMBODIRSI_OPERATOR", unsigned);
        Signed { channel: "EMBODIRSI_OPERATOR", sender: "pedal", session: 7, sequence, unsigned, mac, command: false }
    }

    #[test]
    fn only_a_signed_fresh_message_of_this_session_passes() {
        let key = OperatorKey::from_bytes(b"0123456789abcdef").unwrap();
        let mut gate = Gate::new(Some(key.clone()), 7);
        let now = Instant::now();
        let body = b"takeover".to_vec();
        let mut mac = [0u8; 32];
        assert_eq!(gate.check(&signed(&key, &body, &mut mac, 1), now), Ok(()));
        // Replayed, or an older one.
        assert_eq!(gate.check(&signed(&key, &body, &mut mac, 1), now), Err(Rejected::Replayed));
        // Another key, another channel, or tampered bytes: unauthenticated.
        let other = OperatorKey::from_bytes(b"fedcba9876543210").unwrap();
        assert_eq!(gate.check(&signed(&other, &body, &mut mac, 2), now), Err(Rejected::Unauthenticated));
        let mut m = signed(&key, &body, &mut mac, 2);
        m.channel = "EMBODIRSI_COMMAND";
        assert_eq!(gate.check(&m, now), Err(Rejected::Unauthenticated));
        let tampered = b"takeovex".to_vec();
        let mut m = signed(&key, &body, &mut mac, 2);
        m.unsigned = &tampered;
        assert_eq!(gate.check(&m, now), Err(Rejected::Unauthenticated));
        // Another session.
        let mut m = signed(&key, &body, &mut mac, 2);
        m.session = 8;
        assert_eq!(gate.check(&m, now), Err(Rejected::WrongSession));
        // Without a key nothing passes.
        let mut keyless = Gate::new(None, 7);
        assert_eq!(keyless.check(&signed(&key, &body, &mut mac, 3), now), Err(Rejected::Unauthenticated));
    }

    #[test]
    fn senders_are_rate_limited_and_bounded_in_number() {
        let key = OperatorKey::from_bytes(b"0123456789abcdef").unwrap();
        let mut gate = Gate::new(Some(key.clone()), 7);
        let now = Instant::now();
        let body = b"mark".to_vec();
        let mut mac = [0u8; 32];
        let passed = (1..=100).filter(|s| gate.check(&signed(&key, &body, &mut mac, *s), now).is_ok()).count();
        assert_eq!(passed, (EVENTS_PER_S / 2.0) as usize, "a burst, then the rate");
        let later = now + std::time::Duration::from_secs(1);
        assert_eq!(gate.check(&signed(&key, &body, &mut mac, 101), later), Ok(()));
        for k in 0..MAX_SENDERS {
            let name = format!("sender-{k}");
            let mut m = signed(&key, &body, &mut mac, 1);
            m.sender = &name;
            let r = gate.check(&m, later);
            // The first sender ("pedal") holds a slot already.
            assert_eq!(r.is_ok(), k + 1 < MAX_SENDERS, "{name}: {r:?}");
        }
    }

    #[test]
    fn a_key_readable_by_others_or_too_short_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("fh-lcm-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("lcm.key");
        std::fs::write(&path, "0123456789abcdef\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(OperatorKey::load(&path).unwrap_err().contains("chmod 600"));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(OperatorKey::load(&path).is_ok());
        std::fs::write(&path, "short\n").unwrap();
        assert!(OperatorKey::load(&path).unwrap_err().contains("at least 16"));
    }
}
