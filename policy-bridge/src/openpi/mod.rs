//! The openpi policy protocol (Physical-Intelligence/openpi `serve_policy.py`,
//! `openpi_client.WebsocketClientPolicy`): websocket, binary msgpack frames with
//! msgpack-numpy arrays, no compression. On connect the server sends its metadata; each
//! request is the ALOHA layout `{"state": (14,), "images": {cam: uint8 CHW 3xSxS},
//! "prompt": str}` and each reply `{"actions": (H, 14), "policy_timing": {"infer_ms"},
//! "server_timing": {...}}`. A server error arrives as a text frame with the traceback,
//! then the socket closes.
//!
//! [`OpenpiClient`] lets the loop drive a pi0 / pi0.5 served by openpi unchanged;
//! [`OpenpiServer`] serves our own policies so that `openpi_client` talks to them.

use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use rmpv::Value;
use tungstenite::{Message, WebSocket};

mod server;
pub use server::{OpenpiServer, ServerLimits};

use crate::error::BridgeError;
use crate::msgpack_numpy::{NdArray, get, pack, unpack};
use crate::protocol::{ActionReply, Image, Observation, resize_with_pad};

/// Metadata key with our protocol version (openpi servers do not send it; that is fine).
pub const VERSION_KEY: &str = "embodirsi_protocol";

/// Metadata key of a server that resizes images itself (`true`): the client then sends
/// them as the cameras took them, not resized to openpi's 224 px. A policy that box-filters
/// its own input (the built-in one) then sees the same pixels served as in process; an
/// upsampling to 224 and back would blur them.
pub const RESIZES_IMAGES_KEY: &str = "resizes_images";

/// Image side openpi's ALOHA policies take, px.
pub const OPENPI_IMAGE_SIZE: usize = 224;

fn str_value(s: &str) -> Value {
    Value::String(s.into())
}

/// The request openpi's ALOHA policies expect; images resized with padding to `size`
/// (`None`: as they are).
pub fn request_value(obs: &Observation, size: Option<usize>) -> Value {
    let images = obs
        .images
        .iter()
        .map(|(name, img)| {
            let img = match size {
                Some(size) => resize_with_pad(img, size),
                None => img.clone(),
            };
            let plane = img.height * img.width;
            // HWC -> CHW.
            let mut chw = vec![0u8; 3 * plane];
            for (p, px) in img.rgb.chunks_exact(3).take(plane).enumerate() {
                for c in 0..3 {
                    chw[c * plane + p] = px[c];
                }
            }
            (str_value(name), NdArray::u8(vec![3, img.height, img.width], chw).to_value())
        })
        .collect();
    let mut m = vec![
        (str_value("state"), NdArray::f32(vec![14], &obs.state).to_value()),
        (str_value("images"), Value::Map(images)),
        (str_value("prompt"), str_value(&obs.prompt)),
    ];
    if let Some(a) = obs.advantage {
        m.push((str_value("advantage"), Value::Boolean(a)));
    }
    Value::Map(m)
}

/// Reads a request (ours or any openpi ALOHA client's): images CHW or HWC uint8.
pub fn parse_request(v: &Value) -> Result<Observation, BridgeError> {
    let bad = |m: String| BridgeError::Malformed(m);
    let state = NdArray::from_value(get(v, "state").ok_or_else(|| bad("request has no `state`".into()))?)?.to_f32()?;
    if state.len() != 14 {
        return Err(bad(format!("state has {} values, expected 14", state.len())));
    }
    let mut images = Vec::new();
    if let Some(Value::Map(entries)) = get(v, "images") {
        for (k, img) in entries {
            let name = match k {
                Value::String(s) => s.as_str().unwrap_or_default().to_string(),
                Value::Binary(b) => String::from_utf8_lossy(b).into_owned(),
                _ => return Err(bad("image names must be strings".into())),
            };
            let a = NdArray::from_value(img)?;
            if a.dtype != "|u1" || a.shape.len() != 3 {
                return Err(bad(format!("image {name}: {} {:?}, expected uint8 CHW or HWC", a.dtype, a.shape)));
            }
            let image = match (a.shape[0], a.shape[2]) {
                (3, _) => {
                    let (h, w) = (a.shape[1], a.shape[2]);
                    let mut rgb = vec![0u8; 3 * h * w];
                    for p in 0..h * w {
                        for c in 0..3 {
                            rgb[3 * p + c] = a.data[c * h * w + p];
                        }
                    }
                    Image { height: h, width: w, rgb }
                }
                (_, 3) => Image { height: a.shape[0], width: a.shape[1], rgb: a.data },
                _ => return Err(bad(format!("image {name}: shape {:?} has no 3-channel axis", a.shape))),
            };
            images.push((name, image));
        }
    }
    let prompt = match get(v, "prompt") {
        Some(Value::String(s)) => s.as_str().unwrap_or_default().to_string(),
        None | Some(Value::Nil) => String::new(),
        Some(_) => return Err(bad("prompt is not a string".into())),
    };
    let mut s = [0f32; 14];
    s.copy_from_slice(&state);
    Ok(Observation {
        state: s,
        images,
        prompt,
        advantage: get(v, "advantage").and_then(Value::as_bool),
        episode: get(v, "episode").and_then(Value::as_u64).unwrap_or(0),
        step: get(v, "step").and_then(Value::as_u64).unwrap_or(0),
        timestamp_ns: get(v, "timestamp_ns").and_then(Value::as_u64).unwrap_or(0),
    })
}

/// The reply openpi servers send.
pub fn reply_value(actions: &[[f32; 14]], infer_ms: f64, server_ms: f64) -> Value {
    let flat: Vec<f32> = actions.iter().flatten().copied().collect();
    Value::Map(vec![
        (str_value("actions"), NdArray::f32(vec![actions.len(), 14], &flat).to_value()),
        (str_value("policy_timing"), Value::Map(vec![(str_value("infer_ms"), Value::F64(infer_ms))])),
        (str_value("server_timing"), Value::Map(vec![(str_value("infer_ms"), Value::F64(server_ms))])),
    ])
}

/// Reads a reply whose chunk starts at `start_step`.
pub fn parse_reply(v: &Value, start_step: u64) -> Result<ActionReply, BridgeError> {
    let a = NdArray::from_value(get(v, "actions").ok_or_else(|| BridgeError::BadReply("no `actions`".into()))?)?;
    if a.shape.len() != 2 || a.shape[1] != 14 {
        return Err(BridgeError::BadReply(format!("actions of shape {:?}, expected (H, 14)", a.shape)));
    }
    let flat = a.to_f32()?;
    let actions = flat.chunks_exact(14).map(|c| std::array::from_fn(|j| c[j])).collect();
    let ms = |outer: &str| get(v, outer).and_then(|t| get(t, "infer_ms")).and_then(Value::as_f64);
    let reply = ActionReply {
        start_step,
        actions,
        infer_ms: ms("policy_timing").unwrap_or(0.0),
        server_ms: ms("server_timing"),
    };
    reply.validate()?;
    Ok(reply)
}

/// msgpack value to JSON (binary as a byte list; non-string keys stringified).
pub fn to_json(v: &Value) -> serde_json::Value {
    use serde_json::Value as J;
    match v {
        Value::Nil => J::Null,
        Value::Boolean(b) => J::Bool(*b),
        Value::Integer(i) => i.as_i64().map(J::from).or_else(|| i.as_u64().map(J::from)).unwrap_or(J::Null),
        Value::F32(f) => J::from(*f as f64),
        Value::F64(f) => J::from(*f),
        Value::String(s) => J::String(s.as_str().unwrap_or_default().into()),
        Value::Binary(b) => J::Array(b.iter().map(|x| J::from(*x)).collect()),
        Value::Array(a) => J::Array(a.iter().map(to_json).collect()),
        Value::Map(m) => J::Object(
            m.iter()
                .map(|(k, v)| {
                    let key = match k {
                        Value::String(s) => s.as_str().unwrap_or_default().to_string(),
                        Value::Binary(b) => String::from_utf8_lossy(b).into_owned(),
                        other => other.to_string(),
                    };
                    (key, to_json(v))
                })
                .collect(),
        ),
        Value::Ext(_, _) => J::Null,
    }
}

/// JSON to a msgpack value.
pub fn from_json(j: &serde_json::Value) -> Value {
    use serde_json::Value as J;
    match j {
        J::Null => Value::Nil,
        J::Bool(b) => Value::Boolean(*b),
        J::Number(n) => n
            .as_i64()
            .map(Value::from)
            .or_else(|| n.as_u64().map(Value::from))
            .unwrap_or(Value::F64(n.as_f64().unwrap_or(0.0))),
        J::String(s) => str_value(s),
        J::Array(a) => Value::Array(a.iter().map(from_json).collect()),
        J::Object(m) => Value::Map(m.iter().map(|(k, v)| (str_value(k), from_json(v))).collect()),
    }
}

/// A connection to an openpi policy server.
pub struct OpenpiClient {
    ws: WebSocket<TcpStream>,
    metadata: serde_json::Value,
    /// The longest wait for one reply, whatever the server sends meanwhile.
    timeout: Duration,
    /// Image side sent to the server, px: openpi's [`OPENPI_IMAGE_SIZE`], or `None` (as
    /// captured) for a server whose metadata says [`RESIZES_IMAGES_KEY`].
    pub image_size: Option<usize>,
}

impl OpenpiClient {
    /// Connects to `url` (`ws://host:port`), with `Authorization: Api-Key <key>` when
    /// given, and reads the server's metadata. `timeout` bounds connecting and each reply.
    pub fn connect(url: &str, api_key: Option<&str>, timeout: Duration) -> Result<OpenpiClient, BridgeError> {
        let context = format!("connecting to {url}");
        let rest = url.strip_prefix("ws://").ok_or_else(|| BridgeError::transport(&context, "only ws:// URLs"))?;
        let hostport = rest.split('/').next().unwrap_or(rest);
        let addr = hostport
            .to_socket_addrs()
            .map_err(|e| BridgeError::transport(&context, e))?
            .next()
            .ok_or_else(|| BridgeError::transport(&context, "no address"))?;
        let stream = TcpStream::connect_timeout(&addr, timeout).map_err(|e| BridgeError::transport(&context, e))?;
        stream.set_nodelay(true).map_err(|e| BridgeError::transport(&context, e))?;
        stream.set_read_timeout(Some(timeout)).map_err(|e| BridgeError::transport(&context, e))?;
        let mut request = tungstenite::client::IntoClientRequest::into_client_request(url)
            .map_err(|e| BridgeError::transport(&context, e))?;
        if let Some(key) = api_key {
            let value = format!("Api-Key {key}").parse().map_err(|e| BridgeError::transport(&context, e))?;
            request.headers_mut().insert("Authorization", value);
        }
        let (mut ws, _) =
            tungstenite::client::client(request, stream).map_err(|e| BridgeError::transport(&context, e))?;
        let metadata = match ws.read().map_err(|e| BridgeError::transport("reading the server metadata", e))? {
            Message::Binary(b) => to_json(&unpack(&b)?),
            Message::Text(t) => return Err(BridgeError::Server(t.to_string())),
            other => return Err(BridgeError::Malformed(format!("metadata frame of kind {other:?}"))),
        };
        if let Some(theirs) = metadata.get(VERSION_KEY).and_then(|v| v.as_u64())
            && theirs != crate::PROTOCOL_VERSION as u64
        {
            return Err(BridgeError::Version { ours: crate::PROTOCOL_VERSION, theirs: theirs as u32 });
        }
        let resizes = metadata.get(RESIZES_IMAGES_KEY).and_then(|v| v.as_bool()) == Some(true);
        let image_size = if resizes { None } else { Some(OPENPI_IMAGE_SIZE) };
        Ok(OpenpiClient { ws, metadata, timeout, image_size })
    }

    /// The server's metadata.
    pub fn metadata(&self) -> &serde_json::Value {
        &self.metadata
    }

    /// One inference: the chunk starts at `obs.step`. The reply must come within the
    /// connection's timeout: pings and pongs in the meantime do not extend it.
    pub fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError> {
        let bytes = pack(&request_value(obs, self.image_size));
        self.ws
            .send(Message::Binary(bytes.into()))
            .map_err(|e| BridgeError::transport("sending the observation", e))?;
        let deadline = std::time::Instant::now() + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                let waited = format!("no reply within {:.3} s", self.timeout.as_secs_f64());
                return Err(BridgeError::transport("reading the reply", waited));
            }
            self.ws
                .get_ref()
                .set_read_timeout(Some(left))
                .map_err(|e| BridgeError::transport("reading the reply", e))?;
            match self.ws.read() {
                Ok(Message::Binary(b)) => return parse_reply(&unpack(&b)?, obs.step),
                Ok(Message::Text(t)) => return Err(BridgeError::Server(t.to_string())),
                Ok(Message::Close(_)) => return Err(BridgeError::Closed),
                Ok(_) => continue, // ping / pong
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    return Err(BridgeError::Closed);
                }
                // The socket's read timeout can end a hair before the deadline: the
                // check above then says why (tungstenite resumes a partial frame).
                Err(tungstenite::Error::Io(e))
                    if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
                {
                    continue;
                }
                Err(e) => return Err(BridgeError::transport("reading the reply", e)),
            }
        }
    }
}

/// The environment variable an API key is read from when no key file is given.
pub const API_KEY_ENV: &str = "EMBODIRSI_API_KEY";

/// The API key (`Authorization: Api-Key`) from `file` (its contents, a trailing newline
/// dropped; a file others may read is refused), else from [`API_KEY_ENV`], else none.
/// Never from the command line, where every user of the machine sees it in `ps`.
pub fn api_key(file: Option<&std::path::Path>) -> Result<Option<String>, BridgeError> {
    let Some(path) = file else {
        return Ok(std::env::var(API_KEY_ENV).ok().filter(|k| !k.is_empty()));
    };
    let context = format!("API key file {}", path.display());
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path).map_err(|e| BridgeError::transport(&context, e))?.permissions().mode();
        if mode & 0o077 != 0 {
            let why = format!("mode {:o} lets others read the key; chmod 600 it", mode & 0o777);
            return Err(BridgeError::transport(&context, why));
        }
    }
    let text = std::fs::read_to_string(path).map_err(|e| BridgeError::transport(&context, e))?;
    let key = text.trim_end_matches(['\n', '\r']);
    if key.is_empty() || key.contains(['\n', '\r']) {
        return Err(BridgeError::transport(&context, "expected one line holding the key"));
    }
    Ok(Some(key.to_string()))
}
