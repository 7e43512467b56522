//! The shared-memory transport (default): iceoryx2 request-response with the payloads
//! written straight into shared memory, so an observation's images are copied once, by
//! the loop's side, and a chunk once, by the policy's side.
//!
//! Payloads are byte slices with a fixed little-endian layout (`ERSI` magic, version,
//! kind), below. A client first sends a hello: a peer of another version answers with
//! its version and the client fails with [`BridgeError::Version`]. A policy process that
//! starts late is waited for (up to the connect timeout), one that dies leaves the client
//! with [`BridgeError::Closed`] or a timeout, one that restarts is picked up by the next
//! request; resources of dead processes are cleaned up when a server starts.
//!
//! Request: `magic u32 | version u16 | kind u8 (0 infer, 1 hello) | advantage i8 (-1 none)
//! | episode u64 | step u64 | timestamp_ns u64 | state 14 x f32 | prompt_len u16 |
//! images u16 | prompt | per image: name_len u8, name, height u32, width u32, HWC RGB`.
//! Reply: `magic u32 | version u16 | status u8 (0 ok, 1 error, 2 version) | pad u8 |
//! start_step u64 | horizon u32 | text_len u32 | infer_ms f64 | H x 14 f32 | text`.

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

use crate::error::BridgeError;
use crate::protocol::{ActionReply, ImageView, Observation, ObservationView, PROTOCOL_VERSION, Policy};

const MAGIC: u32 = u32::from_le_bytes(*b"ERSI");
const REQUEST_HEADER: usize = 92;
const REPLY_HEADER: usize = 32;
const MAX_PROMPT: usize = 1024;

// The thread-safe flavour: the loop side moves its client onto a worker thread.
type Service = ipc_threadsafe::Service;

fn service_name(name: &str) -> Result<ServiceName, BridgeError> {
    format!("embodirsi/policy/{name}")
        .as_str()
        .try_into()
        .map_err(|e| BridgeError::transport(format!("service name {name:?}"), format!("{e:?}")))
}

/// Bytes of the request for `obs`.
pub fn request_len(obs: &Observation) -> usize {
    REQUEST_HEADER
        + obs.prompt.len().min(MAX_PROMPT)
        + obs.images.iter().map(|(n, i)| 1 + n.len().min(255) + 8 + i.rgb.len()).sum::<usize>()
}

struct Writer<'a> {
    buf: &'a mut [MaybeUninit<u8>],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        let end = (self.at + bytes.len()).min(self.buf.len());
        let n = end - self.at;
        // SAFETY: `buf[at..at + n]` is in bounds; u8 has no invalid bit patterns, and
        // copying into MaybeUninit<u8> initializes it.
        unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), self.buf[self.at..].as_mut_ptr().cast::<u8>(), n) };
        self.at = end;
    }
}

fn write_request(obs: &Observation, kind: u8, buf: &mut [MaybeUninit<u8>]) -> usize {
    let mut w = Writer { buf, at: 0 };
    w.put(&MAGIC.to_le_bytes());
    w.put(&(PROTOCOL_VERSION as u16).to_le_bytes());
    w.put(&[kind, obs.advantage.map_or(-1i8, |a| a as i8) as u8]);
    for v in [obs.episode, obs.step, obs.timestamp_ns] {
        w.put(&v.to_le_bytes());
    }
    for s in obs.state {
        w.put(&s.to_le_bytes());
    }
    let prompt = &obs.prompt.as_bytes()[..obs.prompt.len().min(MAX_PROMPT)];
    w.put(&(prompt.len() as u16).to_le_bytes());
    w.put(&(obs.images.len() as u16).to_le_bytes());
    w.put(prompt);
    for (name, img) in &obs.images {
        let name = &name.as_bytes()[..name.len().min(255)];
        w.put(&[name.len() as u8]);
        w.put(name);
        w.put(&(img.height as u32).to_le_bytes());
        w.put(&(img.width as u32).to_le_bytes());
        w.put(&img.rgb);
    }
    w.at
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], BridgeError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.b.len()).ok_or_else(|| {
            BridgeError::Malformed(format!("payload of {} bytes ends before byte {}", self.b.len(), self.at + n))
        })?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u16(&mut self) -> Result<u16, BridgeError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap_or_default()))
    }
    fn u32(&mut self) -> Result<u32, BridgeError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }
    fn u64(&mut self) -> Result<u64, BridgeError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }
    fn f32(&mut self) -> Result<f32, BridgeError> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }
}

fn check_magic(r: &mut Reader<'_>) -> Result<u16, BridgeError> {
    if r.u32()? != MAGIC {
        return Err(BridgeError::Malformed("not an EmbodiRSI payload (bad magic)".into()));
    }
    r.u16()
}

/// Parses a request: (kind, observation), owned.
pub fn read_request(bytes: &[u8]) -> Result<(u8, Observation), BridgeError> {
    read_request_view(bytes).map(|(k, v)| (k, v.to_owned()))
}

/// Parses a request in place: the images borrow `bytes` (the shared-memory payload).
pub fn read_request_view(bytes: &[u8]) -> Result<(u8, ObservationView<'_>), BridgeError> {
    let mut r = Reader { b: bytes, at: 0 };
    let version = check_magic(&mut r)?;
    if version != PROTOCOL_VERSION as u16 {
        return Err(BridgeError::Version { ours: PROTOCOL_VERSION, theirs: version as u32 });
    }
    let head = r.take(2)?;
    let (kind, advantage) = (head[0], head[1] as i8);
    let (episode, step, timestamp_ns) = (r.u64()?, r.u64()?, r.u64()?);
    let mut state = [0f32; 14];
    for s in &mut state {
        *s = r.f32()?;
    }
    let (prompt_len, n_images) = (r.u16()? as usize, r.u16()? as usize);
    let prompt =
        std::str::from_utf8(r.take(prompt_len)?).map_err(|_| BridgeError::Malformed("prompt is not UTF-8".into()))?;
    let mut images = Vec::with_capacity(n_images.min(8));
    for _ in 0..n_images {
        let n = r.take(1)?[0] as usize;
        let name =
            std::str::from_utf8(r.take(n)?).map_err(|_| BridgeError::Malformed("image name is not UTF-8".into()))?;
        let (h, w) = (r.u32()? as usize, r.u32()? as usize);
        let len = h
            .checked_mul(w)
            .and_then(|p| p.checked_mul(3))
            .ok_or_else(|| BridgeError::Malformed("image size overflows".into()))?;
        images.push((name, ImageView { height: h, width: w, rgb: r.take(len)? }));
    }
    let advantage = match advantage {
        -1 => None,
        0 => Some(false),
        1 => Some(true),
        v => return Err(BridgeError::Malformed(format!("advantage flag {v}"))),
    };
    Ok((kind, ObservationView { state, images, prompt, advantage, episode, step, timestamp_ns }))
}

fn reply_bytes(status: u8, start_step: u64, actions: &[[f32; 14]], infer_ms: f64, text: &str) -> Vec<u8> {
    let mut v = Vec::with_capacity(REPLY_HEADER + actions.len() * 56 + text.len());
    v.extend_from_slice(&MAGIC.to_le_bytes());
    v.extend_from_slice(&(PROTOCOL_VERSION as u16).to_le_bytes());
    v.extend_from_slice(&[status, 0]);
    v.extend_from_slice(&start_step.to_le_bytes());
    v.extend_from_slice(&(actions.len() as u32).to_le_bytes());
    v.extend_from_slice(&(text.len() as u32).to_le_bytes());
    v.extend_from_slice(&infer_ms.to_le_bytes());
    for a in actions {
        for x in a {
            v.extend_from_slice(&x.to_le_bytes());
        }
    }
    v.extend_from_slice(text.as_bytes());
    v
}

/// Parses a reply.
pub fn read_reply(bytes: &[u8]) -> Result<ActionReply, BridgeError> {
    let mut r = Reader { b: bytes, at: 0 };
    let version = check_magic(&mut r)?;
    let status = r.take(2)?[0];
    let start_step = r.u64()?;
    let (horizon, text_len) = (r.u32()? as usize, r.u32()? as usize);
    let infer_ms = f64::from_le_bytes(r.take(8)?.try_into().unwrap_or_default());
    if status == 2 || version != PROTOCOL_VERSION as u16 {
        return Err(BridgeError::Version { ours: PROTOCOL_VERSION, theirs: version as u32 });
    }
    let mut actions = Vec::with_capacity(horizon.min(control::MAX_CHUNK_LEN));
    for _ in 0..horizon {
        let mut a = [0f32; 14];
        for x in &mut a {
            *x = r.f32()?;
        }
        actions.push(a);
    }
    let text = String::from_utf8_lossy(r.take(text_len)?).into_owned();
    if status == 1 {
        return Err(BridgeError::Server(text));
    }
    Ok(ActionReply { start_step, actions, infer_ms, server_ms: None })
}

type RrClient = iceoryx2::port::client::Client<Service, [u8], (), [u8], ()>;
type RrServer = iceoryx2::port::server::Server<Service, [u8], (), [u8], ()>;

/// iceoryx2 warns on stderr about routine things (no config file, dead nodes it cleans
/// up); keep its errors only, unless `IOX2_LOG_LEVEL` says otherwise.
fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Removes what dead processes left in shared memory.
pub fn cleanup_dead_nodes() {
    let _ = Node::<Service>::list(Config::global_config(), |state| {
        if let NodeState::<Service>::Dead(view) = state {
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
}

type RrService = iceoryx2::service::port_factory::request_response::PortFactory<Service, [u8], (), [u8], ()>;

fn open_service(node: &Node<Service>, name: &str, create: bool) -> Result<RrService, BridgeError> {
    let builder = node
        .service_builder(&service_name(name)?)
        .request_response::<[u8], [u8]>()
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2);
    let context = format!("policy service {name:?}");
    if create {
        builder.open_or_create().map_err(|e| BridgeError::transport(context, format!("{e:?}")))
    } else {
        builder.open().map_err(|e| BridgeError::transport(context, format!("{e:?}")))
    }
}

/// The loop's side.
pub struct ShmClient {
    _node: Node<Service>,
    client: RrClient,
    /// Longest wait for one reply.
    pub timeout: Duration,
}

impl ShmClient {
    /// Connects to the policy server `name`, waiting up to `timeout` for it to appear,
    /// and checks its protocol version.
    pub fn connect(name: &str, timeout: Duration) -> Result<ShmClient, BridgeError> {
        quiet_logs();
        let node = NodeBuilder::new()
            .create::<Service>()
            .map_err(|e| BridgeError::transport("creating the iceoryx2 node", format!("{e:?}")))?;
        let t0 = Instant::now();
        let service = loop {
            match open_service(&node, name, false) {
                Ok(s) => break s,
                Err(_) if t0.elapsed() < timeout => std::thread::sleep(Duration::from_millis(20)),
                Err(_) => {
                    return Err(BridgeError::transport(
                        format!("connecting to policy {name:?}"),
                        "no policy server serves it (is the policy process running?)",
                    ));
                }
            }
        };
        let client = service
            .client_builder()
            .initial_max_slice_len(REQUEST_HEADER + 3 * (224 * 224 * 3 + 24) + MAX_PROMPT)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| BridgeError::transport("creating the iceoryx2 client", format!("{e:?}")))?;
        let mut c = ShmClient { _node: node, client, timeout };
        let hello = Observation {
            state: [0.0; 14],
            images: Vec::new(),
            prompt: String::new(),
            advantage: None,
            episode: 0,
            step: 0,
            timestamp_ns: 0,
        };
        let deadline = Instant::now() + timeout.saturating_sub(t0.elapsed()).max(Duration::from_millis(200));
        loop {
            match c.request(&hello, 1) {
                Ok(_) => return Ok(c),
                Err(e @ BridgeError::Version { .. }) => return Err(e),
                Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => return Err(e),
            }
        }
    }

    fn request(&mut self, obs: &Observation, kind: u8) -> Result<ActionReply, BridgeError> {
        let len = request_len(obs);
        let mut req = self
            .client
            .loan_slice_uninit(len)
            .map_err(|e| BridgeError::transport("loaning a request", format!("{e:?}")))?;
        let written = write_request(obs, kind, req.payload_mut());
        debug_assert_eq!(written, len);
        // SAFETY: write_request initialized all `len` bytes of the payload.
        let req = unsafe { req.assume_init() };
        let pending = req.send().map_err(|e| BridgeError::transport("sending the observation", format!("{e:?}")))?;
        let t0 = Instant::now();
        let mut spins = 0u32;
        loop {
            match pending.receive() {
                Ok(Some(resp)) => return read_reply(resp.payload()),
                Ok(None) => {}
                Err(e) => return Err(BridgeError::transport("receiving the reply", format!("{e:?}"))),
            }
            if !pending.is_connected() && spins > 1000 {
                // The server let go of the request: its reply, if any, is here by now.
                if let Ok(Some(resp)) = pending.receive() {
                    return read_reply(resp.payload());
                }
                return Err(BridgeError::Closed);
            }
            if t0.elapsed() > self.timeout {
                return Err(BridgeError::transport(
                    "waiting for the policy",
                    format!("no reply within {:?}", self.timeout),
                ));
            }
            spins += 1;
            if spins < 20_000 {
                std::hint::spin_loop();
            } else {
                std::thread::sleep(Duration::from_micros(50));
            }
        }
    }

    /// One inference: the chunk starts at `obs.step`.
    pub fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError> {
        let mut r = self.request(obs, 0)?;
        r.start_step = obs.step;
        r.validate()?;
        Ok(r)
    }
}

/// The policy's side.
pub struct ShmServer {
    _node: Node<Service>,
    server: RrServer,
    /// Inference requests served (hellos not counted).
    pub served: u64,
}

impl ShmServer {
    /// Serves policy `name` (cleaning up what dead processes left first).
    pub fn create(name: &str) -> Result<ShmServer, BridgeError> {
        quiet_logs();
        cleanup_dead_nodes();
        let node = NodeBuilder::new()
            .create::<Service>()
            .map_err(|e| BridgeError::transport("creating the iceoryx2 node", format!("{e:?}")))?;
        let service = open_service(&node, name, true)?;
        let server = service
            .server_builder()
            .initial_max_slice_len(REPLY_HEADER + 64 * 56 + 4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| BridgeError::transport("creating the iceoryx2 server", format!("{e:?}")))?;
        Ok(ShmServer { _node: node, server, served: 0 })
    }

    /// Answers requests until `stop`; spins for 20 ms after a request (a loop asks every
    /// 20-500 ms, and a sleeping server adds a timer wake-up to the round trip), then
    /// polls every 50 us.
    pub fn serve(&mut self, policy: &mut dyn Policy, stop: &AtomicBool) -> Result<(), BridgeError> {
        self.serve_while(policy, || !stop.load(Ordering::Relaxed))
    }

    /// As [`Self::serve`], asking `keep_going` between requests (and every 50 us idle).
    pub fn serve_while(
        &mut self,
        policy: &mut dyn Policy,
        mut keep_going: impl FnMut() -> bool,
    ) -> Result<(), BridgeError> {
        let mut last = Instant::now();
        while keep_going() {
            let req = self.server.receive().map_err(|e| BridgeError::transport("receiving", format!("{e:?}")))?;
            let Some(req) = req else {
                if last.elapsed() > Duration::from_millis(20) {
                    std::thread::sleep(Duration::from_micros(50));
                } else {
                    std::hint::spin_loop();
                }
                continue;
            };
            last = Instant::now();
            let bytes = match read_request_view(req.payload()) {
                Ok((1, _)) => reply_bytes(0, 0, &[], 0.0, ""),
                Ok((_, obs)) => {
                    self.served += 1;
                    let t = Instant::now();
                    match policy.infer(&obs) {
                        Ok(actions) => reply_bytes(0, obs.step, &actions, t.elapsed().as_secs_f64() * 1e3, ""),
                        Err(e) => reply_bytes(1, obs.step, &[], 0.0, &e),
                    }
                }
                Err(BridgeError::Version { .. }) => reply_bytes(2, 0, &[], 0.0, "version mismatch"),
                Err(e) => reply_bytes(1, 0, &[], 0.0, &e.to_string()),
            };
            let mut resp = req
                .loan_slice_uninit(bytes.len())
                .map_err(|e| BridgeError::transport("loaning a reply", format!("{e:?}")))?;
            let mut w = Writer { buf: resp.payload_mut(), at: 0 };
            w.put(&bytes);
            // SAFETY: every byte of the reply was written just above.
            let resp = unsafe { resp.assume_init() };
            resp.send().map_err(|e| BridgeError::transport("sending the reply", format!("{e:?}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs() -> Observation {
        Observation {
            state: std::array::from_fn(|j| j as f32),
            images: vec![("cam_high".into(), crate::protocol::Image { height: 2, width: 3, rgb: (0..18).collect() })],
            prompt: "pick".into(),
            advantage: Some(false),
            episode: 7,
            step: 9,
            timestamp_ns: 11,
        }
    }

    #[test]
    fn requests_and_replies_round_trip_and_versions_are_checked() {
        let o = obs();
        let mut buf = vec![MaybeUninit::new(0u8); request_len(&o)];
        assert_eq!(write_request(&o, 0, &mut buf), buf.len());
        let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
        assert_eq!(read_request(&bytes).unwrap(), (0, o.clone()));
        let mut other = bytes.clone();
        other[4] = 9; // version 9
        assert!(matches!(read_request(&other), Err(BridgeError::Version { ours: 1, theirs: 9 })));
        assert!(matches!(read_request(&bytes[..50]), Err(BridgeError::Malformed(_))));
        let reply = reply_bytes(0, 9, &[[1.0; 14], [2.0; 14]], 0.5, "");
        let r = read_reply(&reply).unwrap();
        assert_eq!((r.start_step, r.actions.len(), r.infer_ms), (9, 2, 0.5));
        assert!(matches!(read_reply(&reply_bytes(2, 0, &[], 0.0, "v")), Err(BridgeError::Version { .. })));
        assert!(matches!(read_reply(&reply_bytes(1, 0, &[], 0.0, "boom")), Err(BridgeError::Server(t)) if t == "boom"));
    }

    proptest::proptest! {
        #[test]
        fn fuzzed_payloads_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300)) {
            let _ = read_request(&bytes);
            let _ = read_reply(&bytes);
            let mut b = bytes.clone();
            if b.len() >= 6 {
                b[..4].copy_from_slice(&MAGIC.to_le_bytes());
                b[4..6].copy_from_slice(&1u16.to_le_bytes());
            }
            let _ = read_request(&b);
            let _ = read_reply(&b);
        }
    }
}
