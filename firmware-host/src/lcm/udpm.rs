//! The LCM UDP multicast transport (`udpm://239.255.76.67:7667?ttl=0`, LCM's default):
//! a message up to 64 kB travels in one datagram (`LC02` header: magic, sequence number,
//! then the NUL-terminated channel and the payload), a larger one in fragments (`LC03`:
//! magic, sequence number, payload size, fragment offset, fragment number, fragment
//! count; the channel in fragment 0). No maintained pure-Rust LCM transport exists, so
//! this one is ours. It runs outside the real-time thread.

use std::collections::HashMap;
use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};

const MAGIC_SHORT: u32 = 0x4c43_3032; // "LC02"
const MAGIC_LONG: u32 = 0x4c43_3033; // "LC03"
/// Largest short message (header, channel and payload), bytes.
pub const SHORT_MESSAGE_MAX: usize = 65_499;
/// Payload bytes per fragment.
pub const FRAGMENT_PAYLOAD: usize = 65_423;
/// LCM's default URL.
pub const DEFAULT_URL: &str = "udpm://239.255.76.67:7667?ttl=0";
/// Largest fragmented message reassembled, bytes: the station's messages are a few
/// hundred bytes, so this leaves room without letting a peer claim gigabytes.
pub const MAX_MESSAGE: usize = 1 << 20;
/// Fragmented messages being reassembled at once; a first fragment beyond them is dropped.
pub const MAX_PARTIALS: usize = 16;

/// A parsed `udpm://GROUP:PORT?ttl=N` URL.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UdpmUrl {
    /// Multicast group.
    pub group: Ipv4Addr,
    /// Port.
    pub port: u16,
    /// Multicast TTL (0: this host only).
    pub ttl: u32,
}

impl UdpmUrl {
    /// Parses an LCM URL.
    pub fn parse(url: &str) -> Result<UdpmUrl, String> {
        let rest = url.strip_prefix("udpm://").ok_or_else(|| format!("{url:?}: only udpm:// URLs"))?;
        let (addr, query) = rest.split_once('?').unwrap_or((rest, ""));
        let (group, port) = addr.split_once(':').unwrap_or((addr, "7667"));
        let group: Ipv4Addr = group.parse().map_err(|_| format!("{url:?}: bad group {group:?}"))?;
        if !group.is_multicast() {
            return Err(format!("{url:?}: {group} is not a multicast address"));
        }
        let port: u16 = port.parse().map_err(|_| format!("{url:?}: bad port {port:?}"))?;
        let mut ttl = 0;
        for kv in query.split('&').filter(|s| !s.is_empty()) {
            match kv.split_once('=') {
                Some(("ttl", v)) => ttl = v.parse().map_err(|_| format!("{url:?}: bad ttl {v:?}"))?,
                Some((k, _)) if ["recv_buf_size", "transmit_only"].contains(&k) => {}
                _ => return Err(format!("{url:?}: unknown option {kv:?}")),
            }
        }
        Ok(UdpmUrl { group, port, ttl })
    }
}

/// Publishes LCM messages.
pub struct LcmPublisher {
    socket: UdpSocket,
    dest: SocketAddr,
    seq: u32,
}

impl LcmPublisher {
    /// A publisher to `url`, sending on the interface whose address is `interface`.
    pub fn new(url: &UdpmUrl, interface: Ipv4Addr) -> io::Result<LcmPublisher> {
        use socket2::{Domain, Protocol, Socket, Type};
        let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
        s.set_multicast_if_v4(&interface)?;
        s.bind(&SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0).into())?;
        let socket: UdpSocket = s.into();
        socket.set_multicast_ttl_v4(url.ttl)?;
        socket.set_multicast_loop_v4(true)?;
        Ok(LcmPublisher { socket, dest: SocketAddrV4::new(url.group, url.port).into(), seq: 0 })
    }

    /// Publishes `payload` on `channel` (fragmenting above 64 kB).
    pub fn publish(&mut self, channel: &str, payload: &[u8]) -> io::Result<()> {
        if channel.len() > 63 || channel.contains('\0') {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, "LCM channel names are at most 63 bytes"));
        }
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        if 8 + channel.len() + 1 + payload.len() <= SHORT_MESSAGE_MAX {
            let mut d = Vec::with_capacity(9 + channel.len() + payload.len());
            d.extend_from_slice(&MAGIC_SHORT.to_be_bytes());
            d.extend_from_slice(&seq.to_be_bytes());
            d.extend_from_slice(channel.as_bytes());
            d.push(0);
            d.extend_from_slice(payload);
            self.socket.send_to(&d, self.dest)?;
            return Ok(());
        }
        let first = FRAGMENT_PAYLOAD - channel.len() - 1;
        let n = 1 + (payload.len() - first).div_ceil(FRAGMENT_PAYLOAD);
        if n > u16::MAX as usize || payload.len() > u32::MAX as usize {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, "LCM message too large"));
        }
        let mut offset = 0;
        for k in 0..n {
            let take = if k == 0 { first } else { FRAGMENT_PAYLOAD }.min(payload.len() - offset);
            let mut d = Vec::with_capacity(20 + 64 + take);
            d.extend_from_slice(&MAGIC_LONG.to_be_bytes());
            d.extend_from_slice(&seq.to_be_bytes());
            d.extend_from_slice(&(payload.len() as u32).to_be_bytes());
            d.extend_from_slice(&(offset as u32).to_be_bytes());
            d.extend_from_slice(&(k as u16).to_be_bytes());
            d.extend_from_slice(&(n as u16).to_be_bytes());
            if k == 0 {
                d.extend_from_slice(channel.as_bytes());
                d.push(0);
            }
            d.extend_from_slice(&payload[offset..offset + take]);
            self.socket.send_to(&d, self.dest)?;
            offset += take;
        }
        Ok(())
    }
}

struct Partial {
    channel: Option<String>,
    data: Vec<u8>,
    /// Which fragments came (a repeated one counts once).
    seen: Vec<bool>,
    received: u16,
    total: u16,
    started: Instant,
}

/// Reassembles LCM datagrams into messages (no socket: the subscriber feeds it).
#[derive(Default)]
pub struct Reassembler {
    partial: HashMap<(SocketAddr, u32), Partial>,
    /// Datagrams that were not LCM messages.
    pub malformed: u64,
}

/// Receives LCM messages (every channel; filter by name).
pub struct LcmSubscriber {
    socket: UdpSocket,
    reassembler: Reassembler,
    /// One datagram's room, allocated once.
    buf: Vec<u8>,
    /// Datagrams that were not LCM messages.
    pub malformed: u64,
}

fn be32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

impl LcmSubscriber {
    /// Joins the group of `url` on the interface whose address is `interface` (the port
    /// may be shared with other LCM processes). The socket is bound to the group, not to
    /// every address, so datagrams sent to the port unicast never reach it.
    pub fn new(url: &UdpmUrl, interface: Ipv4Addr) -> io::Result<LcmSubscriber> {
        use socket2::{Domain, Protocol, Socket, Type};
        let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
        s.set_reuse_address(true)?;
        s.set_reuse_port(true)?;
        s.bind(&SocketAddrV4::new(url.group, url.port).into())?;
        s.join_multicast_v4(&url.group, &interface)?;
        s.set_recv_buffer_size(2 << 20)?;
        Ok(LcmSubscriber { socket: s.into(), reassembler: Reassembler::default(), buf: vec![0; 65_536], malformed: 0 })
    }

    /// The next complete message (channel, payload), waiting up to `timeout`.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<(String, Vec<u8>)>> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.socket.set_read_timeout(Some(left))?;
            let (n, from) = match self.socket.recv_from(&mut self.buf) {
                Ok(r) => r,
                Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => return Ok(None),
                Err(e) => return Err(e),
            };
            let m = self.reassembler.feed(&self.buf[..n], from);
            self.malformed = self.reassembler.malformed;
            if let Some(m) = m {
                return Ok(Some(m));
            }
        }
    }
}

impl Reassembler {
    /// Messages waiting for fragments (at most [`MAX_PARTIALS`]).
    pub fn pending(&self) -> usize {
        self.partial.len()
    }

    /// Files one datagram from `from`; returns a message when one is complete. Malformed
    /// datagrams are counted in `malformed` and dropped.
    pub fn feed(&mut self, d: &[u8], from: SocketAddr) -> Option<(String, Vec<u8>)> {
        if d.len() < 8 {
            self.malformed += 1;
            return None;
        }
        let channel_end = |b: &[u8]| b.iter().position(|c| *c == 0);
        match be32(d) {
            MAGIC_SHORT => match channel_end(&d[8..]) {
                Some(end) => Some((String::from_utf8_lossy(&d[8..8 + end]).into_owned(), d[9 + end..].to_vec())),
                None => {
                    self.malformed += 1;
                    None
                }
            },
            MAGIC_LONG if d.len() >= 20 => {
                let seq = be32(&d[4..]);
                let (size, offset) = (be32(&d[8..]) as usize, be32(&d[12..]) as usize);
                let (k, n) = (u16::from_be_bytes([d[16], d[17]]), u16::from_be_bytes([d[18], d[19]]));
                // Forget messages whose fragments stopped coming.
                self.partial.retain(|_, p| p.started.elapsed() < Duration::from_secs(2));
                let key = (from, seq);
                // Sizes from the peer are checked before anything is allocated.
                let new = !self.partial.contains_key(&key);
                let most = size.div_ceil(FRAGMENT_PAYLOAD - 64) + 1;
                if size == 0
                    || size > MAX_MESSAGE
                    || n == 0
                    || k >= n
                    || usize::from(n) > most
                    || (new && self.partial.len() >= MAX_PARTIALS)
                {
                    self.malformed += 1;
                    return None;
                }
                let p = self.partial.entry(key).or_insert_with(|| Partial {
                    channel: None,
                    data: vec![0; size],
                    seen: vec![false; usize::from(n)],
                    received: 0,
                    total: n,
                    started: Instant::now(),
                });
                let mut body = &d[20..];
                if k == 0 {
                    let Some(end) = channel_end(body) else {
                        self.malformed += 1;
                        self.partial.remove(&key);
                        return None;
                    };
                    p.channel = Some(String::from_utf8_lossy(&body[..end]).into_owned());
                    body = &body[end + 1..];
                }
                if offset.checked_add(body.len()).is_none_or(|end| end > p.data.len()) || p.total != n {
                    self.malformed += 1;
                    self.partial.remove(&(from, seq));
                    return None;
                }
                p.data[offset..offset + body.len()].copy_from_slice(body);
                if !std::mem::replace(&mut p.seen[usize::from(k)], true) {
                    p.received += 1;
                }
                if p.received == p.total {
                    let p = self.partial.remove(&(from, seq))?;
                    return Some((p.channel?, p.data));
                }
                None
            }
            _ => {
                self.malformed += 1;
                None
            }
        }
    }
}
