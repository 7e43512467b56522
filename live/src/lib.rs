//! The operator's live view: a Foxglove WebSocket server (the official `foxglove` SDK)
//! publishing what the MCAP logs hold, with the same topics and schemas
//! ([`record::log_messages`]), plus the session's status on `/session`.
//!
//! Publishing never waits. The caller (the session's worker, never the control tick)
//! hands each message to a bounded queue and goes on; a full queue drops it and counts
//! it ([`LiveStats::dropped`]). A publisher thread encodes and logs what a client has
//! subscribed to; the SDK keeps a bounded backlog per client and drops the oldest for a
//! client that does not read, so a client that connects, stalls or disconnects changes
//! nothing in the run. The server binds loopback unless told otherwise.
//!
//! Given the station, the view also draws the arms: the station's URDF on
//! `/robot_description` (again every second, for a client that connects later) and, with
//! each joint-state message, every link's transform on `/tf` from forward kinematics
//! ([`sim_twin::Station::frame_transforms`]), computed on the publisher thread.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use control::{TickRecord, TimedEvent};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use record::log_messages::{self as messages, SessionStatus, Topic, topics};

/// Messages waiting for the publisher thread; more are dropped (counted).
pub const QUEUE: usize = 512;
/// How often the publisher looks at which cameras a client watches.
const WATCHED_EVERY: std::time::Duration = std::time::Duration::from_millis(100);
/// How often the robot description is sent again (a client that connects later gets it).
const DESCRIPTION_EVERY: std::time::Duration = std::time::Duration::from_secs(1);
/// Messages the server holds per client before it drops that client's oldest.
pub const CLIENT_BACKLOG: usize = 256;

/// Why the live view did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The server did not bind or start.
    #[error("the live view on {bind}: {message}")]
    Start {
        /// The address asked for.
        bind: SocketAddr,
        /// Why.
        message: String,
    },
}

/// What the live view did.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LiveStats {
    /// Messages handed to the publisher.
    pub queued: u64,
    /// Messages dropped because the publisher's queue was full.
    pub dropped: u64,
    /// Messages logged to the server (some client had subscribed to their topic).
    pub published: u64,
}

enum Item {
    Tick(Box<TickRecord>),
    Event(TimedEvent),
    Image { camera: String, time_ns: u64, format: &'static str, data: Vec<u8> },
    Status(Box<SessionStatus>),
    Objects { time_ns: u64, objects: Vec<(String, [f64; 3], [f64; 4])> },
    Arms { time_ns: u64, position: Box<control::JointVector> },
    Log { time_ns: u64, level: u8, name: String, message: String },
}

#[derive(Default)]
struct Counters {
    queued: AtomicU64,
    dropped: AtomicU64,
    published: AtomicU64,
    /// Whether some client has subscribed to a topic (as the publisher last looked).
    watched: std::sync::atomic::AtomicBool,
}

/// The running live view. See the crate docs.
pub struct LiveView {
    tx: Option<SyncSender<Item>>,
    counters: Arc<Counters>,
    publisher: Option<JoinHandle<()>>,
    server: Option<WebSocketServerHandle>,
    port: u16,
    /// Joint states are published at most this often, ns.
    joint_every_ns: u64,
    next_joint_ns: u64,
    /// Cameras with a channel, and those with a subscribed client, as the publisher last
    /// saw them.
    wanted: Arc<Mutex<Cameras>>,
    _runtime: tokio::runtime::Runtime,
}

/// Which cameras have a channel (`known`) and which a client watches.
#[derive(Default, PartialEq)]
struct Cameras {
    known: Vec<String>,
    watched: Vec<String>,
}

/// The fixed channels and the cameras' (made on first use).
struct Channels {
    ctx: Arc<Context>,
    fixed: BTreeMap<&'static str, Arc<RawChannel>>,
    cameras: BTreeMap<String, Arc<RawChannel>>,
}

fn raw_channel(ctx: &Arc<Context>, topic: &str, schema_name: &str, schema: &'static str) -> Option<Arc<RawChannel>> {
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(schema_name, "jsonschema", schema.as_bytes()))
        .build_raw()
        .ok()
}

impl Channels {
    fn new(ctx: Arc<Context>) -> Channels {
        let mut fixed = BTreeMap::new();
        for Topic { name, schema_name, schema } in
            [messages::JOINT_STATES, messages::EVENTS, messages::SESSION, messages::TF, messages::ROBOT_DESCRIPTION]
        {
            if let Some(c) = raw_channel(&ctx, name, schema_name, schema) {
                fixed.insert(name, c);
            }
        }
        Channels { ctx, fixed, cameras: BTreeMap::new() }
    }

    fn camera(&mut self, camera: &str) -> Option<&Arc<RawChannel>> {
        if !self.cameras.contains_key(camera) {
            let (name, schema) = messages::IMAGE_SCHEMA;
            let c = raw_channel(&self.ctx, &format!("{}{camera}", topics::CAMERA_PREFIX), name, schema)?;
            self.cameras.insert(camera.to_string(), c);
        }
        self.cameras.get(camera)
    }
}

/// Logs `value` on `channel` at `time_ns` if a client listens; true if it did.
fn publish(channel: Option<&Arc<RawChannel>>, time_ns: u64, value: impl FnOnce() -> serde_json::Value) -> bool {
    let Some(c) = channel.filter(|c| c.has_sinks()) else { return false };
    let Ok(bytes) = serde_json::to_vec(&value()) else { return false };
    c.log_with_meta(&bytes, PartialMetadata { log_time: Some(time_ns) });
    true
}

/// The station the view draws: its URDF and when it was last sent.
struct Drawing {
    station: sim_twin::Station,
    urdf: String,
    sent: Option<std::time::Instant>,
}

impl Drawing {
    /// The arms' link transforms at joint `position` (loop time `time_ns`), and the URDF
    /// when due.
    fn publish(&mut self, channels: &Channels, time_ns: u64, position: &control::JointVector) -> bool {
        if self.sent.is_none_or(|t| t.elapsed() >= DESCRIPTION_EVERY)
            && publish(channels.fixed.get(topics::ROBOT_DESCRIPTION), time_ns, || {
                messages::robot_description(&self.urdf)
            })
        {
            self.sent = Some(std::time::Instant::now());
        }
        publish(channels.fixed.get(topics::TF), time_ns, || {
            let frames = self.station.frame_transforms(position);
            messages::transforms(
                time_ns,
                frames.iter().map(|f| (f.parent.as_str(), f.child.as_str(), f.translation, f.rotation)),
            )
        })
    }
}

fn publisher(
    rx: Receiver<Item>,
    mut channels: Channels,
    counters: Arc<Counters>,
    wanted: Arc<Mutex<Cameras>>,
    mut drawing: Option<Drawing>,
) {
    let mut checked: Option<std::time::Instant> = None;
    loop {
        // Woken at least as often as it looks at the subscriptions, items or not.
        let item = match rx.recv_timeout(WATCHED_EVERY) {
            Ok(item) => Some(item),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let sent = match item {
            None => false,
            Some(item) => match item {
                Item::Tick(r) => {
                    let arms = drawing.as_mut().is_some_and(|d| d.publish(&channels, r.time_ns, &r.state.position));
                    publish(channels.fixed.get(topics::JOINT_STATES), r.time_ns, || messages::joint_states(&r)) || arms
                }
                Item::Event(e) => publish(channels.fixed.get(topics::EVENTS), e.time_ns, || messages::event(&e)),
                Item::Log { time_ns, level, name, message } => {
                    publish(channels.fixed.get(topics::EVENTS), time_ns, || {
                        messages::log(time_ns, level, &name, &message, 0)
                    })
                }
                Item::Status(s) => publish(channels.fixed.get(topics::SESSION), s.time_ns, || messages::session(&s)),
                Item::Arms { time_ns, position } => {
                    drawing.as_mut().is_some_and(|d| d.publish(&channels, time_ns, &position))
                }
                Item::Objects { time_ns, objects } => {
                    publish(channels.fixed.get(topics::TF), time_ns, || messages::objects(time_ns, &objects))
                }
                Item::Image { camera, time_ns, format, data } => {
                    publish(channels.camera(&camera), time_ns, || messages::image(&camera, time_ns, format, &data))
                }
            },
        };
        if sent {
            counters.published.fetch_add(1, Ordering::Relaxed);
        }
        // Which cameras to send: copying a frame nobody watches is wasted work upstream.
        // Subscriptions change at a person's pace: looked at ten times a second.
        if checked.is_some_and(|t| t.elapsed() < WATCHED_EVERY) {
            continue;
        }
        checked = Some(std::time::Instant::now());
        let any = channels.fixed.values().chain(channels.cameras.values()).any(|c| c.has_sinks());
        counters.watched.store(any, Ordering::Relaxed);
        let now = Cameras {
            known: channels.cameras.keys().cloned().collect(),
            watched: channels.cameras.iter().filter(|(_, c)| c.has_sinks()).map(|(n, _)| n.clone()).collect(),
        };
        if let Ok(mut w) = wanted.lock()
            && *w != now
        {
            *w = now;
        }
    }
}

impl LiveView {
    /// Starts the server on `bind` (port 0: any free one) on a runtime of its own (one
    /// thread), publishing joint states at most `joint_hz` times a second; with a
    /// `station`, its URDF and the arms' link transforms too.
    pub fn start(bind: SocketAddr, joint_hz: f64, station: Option<sim_twin::Station>) -> Result<LiveView, LiveError> {
        let fail = |message: String| LiveError::Start { bind, message };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live-view")
            .enable_all()
            .build()
            .map_err(|e| fail(format!("starting its runtime: {e}")))?;
        let ctx = Context::new();
        let server = WebSocketServer::new()
            .name("embodirsi")
            .context(&ctx)
            .bind(bind.ip().to_string(), bind.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| fail(e.to_string()))?;
        let port = server.port();
        let channels = Channels::new(ctx);
        let counters = Arc::new(Counters::default());
        let wanted = Arc::new(Mutex::new(Cameras::default()));
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let (c, w) = (counters.clone(), wanted.clone());
        let drawing = station.map(|station| Drawing { urdf: station.robot_description(), station, sent: None });
        let publisher = std::thread::Builder::new()
            .name("live-publisher".into())
            .spawn(move || publisher(rx, channels, c, w, drawing))
            .map_err(|e| fail(format!("starting its publisher: {e}")))?;
        let joint_every_ns = if joint_hz > 0.0 { (1e9 / joint_hz) as u64 } else { 0 };
        Ok(LiveView {
            tx: Some(tx),
            counters,
            publisher: Some(publisher),
            server: Some(server),
            port,
            joint_every_ns,
            next_joint_ns: 0,
            wanted,
            _runtime: runtime,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    fn send(&self, item: Item) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(item) {
            Ok(()) => self.counters.queued.fetch_add(1, Ordering::Relaxed),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed)
            }
        };
    }

    /// A tick record: joint states, decimated to the view's rate.
    pub fn tick(&mut self, r: &TickRecord) {
        if r.time_ns < self.next_joint_ns {
            return;
        }
        // On a grid from the first tick: a tick a little early or late does not skip a step.
        self.next_joint_ns = control::timing::next_on_grid(self.next_joint_ns, self.joint_every_ns, r.time_ns);
        self.send(Item::Tick(Box::new(*r)));
    }

    /// A loop event, as a `foxglove.Log` line.
    pub fn event(&self, e: &TimedEvent) {
        self.send(Item::Event(*e));
    }

    /// A log line (level: 2 info, 3 warning, 4 error) from `name`.
    pub fn log(&self, time_ns: u64, level: u8, name: &str, message: &str) {
        self.send(Item::Log { time_ns, level, name: name.into(), message: message.into() });
    }

    /// The session's status.
    pub fn status(&self, s: SessionStatus) {
        self.send(Item::Status(Box::new(SessionStatus { live_dropped: self.stats().dropped, ..s })));
    }

    /// Object poses (world frame: position m, quaternion xyzw) as frame transforms (the
    /// twin's objects).
    pub fn objects(&self, time_ns: u64, objects: Vec<(String, [f64; 3], [f64; 4])>) {
        self.send(Item::Objects { time_ns, objects });
    }

    /// The arms at joint `position` (rad; grippers normalized) without a tick record (the
    /// emulator's twin): their link transforms, when the view was given a station.
    pub fn arms(&self, time_ns: u64, position: &control::JointVector) {
        self.send(Item::Arms { time_ns, position: Box::new(*position) });
    }

    /// Whether a frame of `camera` would reach a client (it is copied only then; a
    /// camera's first frame always goes, to make its channel).
    pub fn wants_image(&self, camera: &str) -> bool {
        // A camera not seen yet has no channel to subscribe to: its first frame makes one.
        self.wanted
            .lock()
            .map_or(true, |w| !w.known.iter().any(|c| c == camera) || w.watched.iter().any(|c| c == camera))
    }

    /// An encoded camera frame (`format`: `jpeg` or `png`) of `camera` at `time_ns`.
    pub fn image(&self, camera: &str, time_ns: u64, format: &'static str, data: &[u8]) {
        self.send(Item::Image { camera: camera.into(), time_ns, format, data: data.to_vec() });
    }

    /// Waits up to `timeout` until some client has subscribed to a topic; true if one
    /// has (the publisher looks ten times a second).
    pub fn wait_for_client(&self, timeout: std::time::Duration) -> bool {
        let t0 = std::time::Instant::now();
        loop {
            if self.counters.watched.load(Ordering::Relaxed) {
                return true;
            }
            if t0.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// What it did so far.
    pub fn stats(&self) -> LiveStats {
        LiveStats {
            queued: self.counters.queued.load(Ordering::Relaxed),
            dropped: self.counters.dropped.load(Ordering::Relaxed),
            published: self.counters.published.load(Ordering::Relaxed),
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(p) = self.publisher.take() {
            let _ = p.join();
        }
        if let Some(s) = self.server.take() {
            let _ = s.stop();
        }
    }
}
