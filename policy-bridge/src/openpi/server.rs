//! [`OpenpiServer`]: our policies over the openpi protocol, so that `openpi_client` talks
//! to them. A server anyone on its port can reach must hold against any client: a fixed
//! pool of connection workers (a connection beyond them is answered 503 and closed), a
//! handshake that must finish in time, an idle connection closed, a message above the
//! size limit closed with code 1009, and shutdown with clients connected within a read
//! timeout.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::protocol::frame::CloseFrame;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::{Message, WebSocket};

use super::{VERSION_KEY, from_json, parse_request, reply_value};
use crate::error::BridgeError;
use crate::msgpack_numpy::{pack, unpack};
use crate::protocol::Policy;

/// What one server admits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServerLimits {
    /// Connections served at once (the worker pool's size); more are refused with 503.
    pub max_connections: usize,
    /// Time a client has to complete the websocket handshake.
    pub handshake_timeout: Duration,
    /// A connection that sends no request for this long is closed.
    pub idle_timeout: Duration,
    /// Largest request accepted, bytes (three 224 x 224 images are 0.45 MB; four
    /// 640 x 480 ones 3.7 MB); a larger one is closed with code 1009.
    pub max_message_bytes: usize,
}

impl Default for ServerLimits {
    fn default() -> Self {
        ServerLimits {
            max_connections: 8,
            handshake_timeout: Duration::from_secs(5),
            // Between evaluation trials and during an operator takeover a client asks
            // nothing for minutes.
            idle_timeout: Duration::from_secs(600),
            max_message_bytes: 16 << 20,
        }
    }
}

/// How often a worker looks at the stop flag while it waits for a request.
const POLL: Duration = Duration::from_millis(200);

/// Serves a policy over the openpi protocol.
pub struct OpenpiServer {
    listener: TcpListener,
    api_key: Option<String>,
    limits: ServerLimits,
}

impl OpenpiServer {
    /// Binds `addr` (use `127.0.0.1:8000`; binding other interfaces exposes the policy).
    pub fn bind(addr: &str, api_key: Option<String>) -> Result<OpenpiServer, BridgeError> {
        let listener = TcpListener::bind(addr).map_err(|e| BridgeError::transport(format!("binding {addr}"), e))?;
        listener.set_nonblocking(true).map_err(|e| BridgeError::transport("listener", e))?;
        Ok(OpenpiServer { listener, api_key, limits: ServerLimits::default() })
    }

    /// The same server with other limits.
    pub fn with_limits(mut self, limits: ServerLimits) -> OpenpiServer {
        self.limits = limits;
        self
    }

    /// The bound address.
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.listener.local_addr().unwrap_or_else(|_| ([127, 0, 0, 1], 0).into())
    }

    /// Serves connections on the worker pool (the policy shared) until `stop` is set;
    /// returns once every worker has ended (within the handshake timeout or [`POLL`]).
    pub fn serve(self, policy: Arc<Mutex<dyn Policy>>, stop: Arc<AtomicBool>) {
        let n = self.limits.max_connections.max(1);
        let (tx, rx): (SyncSender<TcpStream>, Receiver<TcpStream>) = sync_channel(n);
        let rx = Arc::new(Mutex::new(rx));
        let busy = Arc::new(AtomicUsize::new(0));
        let mut workers = Vec::with_capacity(n);
        for i in 0..n {
            let (rx, policy, stop, busy) = (rx.clone(), policy.clone(), stop.clone(), busy.clone());
            let (key, limits) = (self.api_key.clone(), self.limits);
            let spawned = std::thread::Builder::new().name(format!("openpi-conn-{i}")).spawn(move || {
                loop {
                    // Only the waiting worker holds the lock; the others wait for it.
                    let next = rx.lock().map_err(|_| RecvTimeoutError::Disconnected).and_then(|r| r.recv_timeout(POLL));
                    match next {
                        Ok(stream) => {
                            let _ = serve_connection(stream, &policy, &stop, key.as_deref(), &limits);
                            busy.fetch_sub(1, Ordering::AcqRel);
                        }
                        Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => {}
                        Err(_) => return,
                    }
                }
            });
            // A worker the system would not start is a smaller pool, not a failure.
            workers.extend(spawned.ok());
        }
        let capacity = workers.len();
        while !stop.load(Ordering::Relaxed) {
            match self.listener.accept() {
                Ok((stream, _)) if capacity > 0 && busy.load(Ordering::Acquire) < capacity => {
                    busy.fetch_add(1, Ordering::AcqRel);
                    if tx.try_send(stream).is_err() {
                        busy.fetch_sub(1, Ordering::AcqRel);
                    }
                }
                Ok((stream, _)) => refuse(stream, capacity),
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
        drop(tx);
        for w in workers {
            let _ = w.join();
        }
    }
}

/// Answers a connection beyond the pool with 503 (without reading it) and closes it.
fn refuse(mut stream: TcpStream, capacity: usize) {
    let body = format!("this policy server serves {capacity} connections at once; try again later\n");
    let reply = format!(
        "HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.set_nonblocking(true);
    let _ = stream.write_all(reply.as_bytes());
}

/// Sends a close frame, then reads and drops what the peer still sends for up to a
/// second (the rest of a refused message, its own close frame): closing with unread bytes
/// would reset the connection, and the peer would see the reset instead of the reason.
fn close(ws: &mut WebSocket<TcpStream>, code: CloseCode, reason: &str) {
    let _ = ws.close(Some(CloseFrame { code, reason: reason.to_string().into() }));
    let _ = ws.flush();
    let stream = ws.get_mut();
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let deadline = Instant::now() + Duration::from_secs(1);
    let mut sink = [0u8; 16 << 10];
    while Instant::now() < deadline {
        match stream.read(&mut sink) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
}

fn serve_connection(
    stream: TcpStream,
    policy: &Arc<Mutex<dyn Policy>>,
    stop: &AtomicBool,
    api_key: Option<&str>,
    limits: &ServerLimits,
) -> Result<(), BridgeError> {
    let io = |e| BridgeError::transport("connection", e);
    stream.set_nonblocking(false).map_err(io)?;
    stream.set_nodelay(true).map_err(io)?;
    // A client that connects and sends nothing (or dribbles) loses its slot here.
    stream.set_read_timeout(Some(limits.handshake_timeout)).map_err(io)?;
    stream.set_write_timeout(Some(limits.handshake_timeout)).map_err(io)?;
    let check = |req: &Request, resp: Response| -> Result<Response, ErrorResponse> {
        let Some(key) = api_key else { return Ok(resp) };
        let given = req.headers().get("Authorization").and_then(|v| v.to_str().ok());
        if given == Some(format!("Api-Key {key}").as_str()) {
            Ok(resp)
        } else {
            let mut e = ErrorResponse::new(Some("missing or wrong API key".into()));
            *e.status_mut() = tungstenite::http::StatusCode::UNAUTHORIZED;
            Err(e)
        }
    };
    let config = WebSocketConfig::default()
        .max_message_size(Some(limits.max_message_bytes))
        .max_frame_size(Some(limits.max_message_bytes));
    let mut ws = tungstenite::accept_hdr_with_config(stream, check, Some(config))
        .map_err(|e| BridgeError::transport("handshake", e))?;
    let meta = {
        let p = policy.lock().map_err(|_| BridgeError::Closed)?;
        let mut m = p.metadata();
        if let Some(o) = m.as_object_mut() {
            o.insert(VERSION_KEY.into(), crate::PROTOCOL_VERSION.into());
        }
        m
    };
    ws.send(Message::Binary(pack(&from_json(&meta)).into())).map_err(|e| BridgeError::transport("metadata", e))?;
    // Reads time out so that `stop` and the idle time are noticed.
    let _ = ws.get_ref().set_read_timeout(Some(POLL));
    let mut last_request = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            close(&mut ws, CloseCode::Away, "the policy server is stopping");
            return Ok(());
        }
        if last_request.elapsed() > limits.idle_timeout {
            close(&mut ws, CloseCode::Normal, "idle");
            return Ok(());
        }
        let msg = match ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                continue;
            }
            Err(tungstenite::Error::Capacity(e)) => {
                let why = format!("message too big: {e} (at most {} bytes)", limits.max_message_bytes);
                close(&mut ws, CloseCode::Size, &why);
                return Ok(());
            }
            Err(_) => return Ok(()),
        };
        let bytes = match msg {
            Message::Binary(b) => b,
            Message::Close(_) => return Ok(()),
            Message::Text(_) => {
                let _ = ws.send(Message::Text("expected a binary msgpack frame".into()));
                close(&mut ws, CloseCode::Unsupported, "expected a binary msgpack frame");
                return Ok(());
            }
            _ => continue,
        };
        last_request = Instant::now();
        let t0 = Instant::now();
        let outcome = unpack(&bytes).and_then(|v| parse_request(&v)).and_then(|obs| {
            let t = Instant::now();
            let mut p = policy.lock().map_err(|_| BridgeError::Closed)?;
            let actions = p.infer(&obs.view()).map_err(BridgeError::Server)?;
            Ok((actions, t.elapsed().as_secs_f64() * 1e3))
        });
        match outcome {
            Ok((actions, infer_ms)) => {
                let reply = reply_value(&actions, infer_ms, t0.elapsed().as_secs_f64() * 1e3);
                ws.send(Message::Binary(pack(&reply).into())).map_err(|e| BridgeError::transport("reply", e))?;
            }
            Err(e) => {
                // As openpi does: the error as a text frame, then close.
                let _ = ws.send(Message::Text(e.to_string().into()));
                close(&mut ws, CloseCode::Error, "the request failed");
                return Ok(());
            }
        }
    }
}
