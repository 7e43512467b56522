//! The openpi websocket protocol: our client and server with each other, openpi's own
//! client (`openpi_client`) against our server, our client against a server speaking
//! openpi's protocol, API keys, malformed frames.

use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use policy_bridge::openpi::{OpenpiClient, OpenpiServer, ServerLimits};
use policy_bridge::protocol::CAMERAS;
use policy_bridge::{BridgeError, EchoPolicy, Image, Observation, ObservationView, Policy};

fn obs(step: u64) -> Observation {
    let image = |seed: u8| Image {
        height: 480,
        width: 640,
        rgb: (0..480 * 640 * 3).map(|k| ((k / 3) as u8).wrapping_add(seed)).collect(),
    };
    Observation {
        state: std::array::from_fn(|j| j as f32 * 0.1 - 0.7),
        images: CAMERAS.iter().enumerate().map(|(i, c)| (c.to_string(), image(i as u8))).collect(),
        prompt: "Put the pencil case in the metal box.".into(),
        advantage: Some(true),
        episode: 3,
        step,
        timestamp_ns: 1,
    }
}

fn serve(key: Option<&str>) -> (std::net::SocketAddr, Arc<AtomicBool>) {
    let server = OpenpiServer::bind("127.0.0.1:0", key.map(str::to_string)).unwrap();
    let addr = server.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let policy: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(EchoPolicy { horizon: 50 }));
    let s = stop.clone();
    std::thread::spawn(move || server.serve(policy, s));
    (addr, stop)
}

#[test]
fn our_client_and_server_round_trip_a_chunk() {
    let (addr, stop) = serve(None);
    let mut c = OpenpiClient::connect(&format!("ws://{addr}"), None, Duration::from_secs(5)).unwrap();
    assert_eq!(c.metadata()["embodirsi_protocol"], 1);
    for step in [0, 25, 50] {
        let o = obs(step);
        let r = c.infer(&o).unwrap();
        assert_eq!((r.start_step, r.actions.len()), (step, 50));
        assert_eq!(r.actions[49], o.state);
        let chunk = r.to_chunk().unwrap();
        assert_eq!(chunk.start_step, step);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
}

/// Answers with the height and width of the first image it was sent, and says in its
/// metadata whether it resizes images itself.
struct SizeReporter {
    resizes: bool,
}

impl Policy for SizeReporter {
    fn metadata(&self) -> serde_json::Value {
        match self.resizes {
            true => serde_json::json!({ (policy_bridge::openpi::RESIZES_IMAGES_KEY): true }),
            false => serde_json::json!({}),
        }
    }

    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        let (_, image) = obs.images.first().ok_or("no image")?;
        let mut action = [0.0; 14];
        (action[0], action[1]) = (image.height as f32, image.width as f32);
        Ok(vec![action; 2])
    }
}

#[test]
fn images_go_as_taken_to_a_server_that_resizes_them_and_at_224_to_any_other() {
    for resizes in [false, true] {
        let server = OpenpiServer::bind("127.0.0.1:0", None).unwrap();
        let addr = server.local_addr();
        let stop = Arc::new(AtomicBool::new(false));
        let policy: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(SizeReporter { resizes }));
        let s = stop.clone();
        std::thread::spawn(move || server.serve(policy, s));
        let mut c = OpenpiClient::connect(&format!("ws://{addr}"), None, Duration::from_secs(5)).unwrap();
        let r = c.infer(&obs(0)).unwrap();
        let want = if resizes { [480.0, 640.0] } else { [224.0, 224.0] };
        assert_eq!(r.actions[0][..2], want, "resizes_images: {resizes}");
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

#[test]
fn openpis_own_client_talks_to_our_server() {
    let (addr, stop) = serve(None);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/openpi_client_check.py");
    let out = Command::new(testkit::python::openpi_python()).arg(script).arg(addr.port().to_string()).output().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

struct PyServer {
    child: std::process::Child,
    port: u16,
}

impl Drop for PyServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn py_server(key: Option<&str>) -> PyServer {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/openpi_server.py");
    let mut cmd = Command::new(testkit::python::openpi_python());
    cmd.arg(script).stdout(Stdio::piped()).stderr(Stdio::inherit());
    if let Some(k) = key {
        cmd.arg(k);
    }
    let mut child = cmd.spawn().unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    PyServer { port: line.trim().parse().unwrap(), child }
}

#[test]
fn our_client_drives_a_server_speaking_openpis_protocol() {
    let server = py_server(Some("secret"));
    let url = format!("ws://127.0.0.1:{}", server.port);
    let mut c = OpenpiClient::connect(&url, Some("secret"), Duration::from_secs(10)).unwrap();
    assert_eq!(c.metadata()["reset_pose"][1], -1.5);
    let o = obs(100);
    let r = c.infer(&o).unwrap();
    assert_eq!((r.start_step, r.actions.len()), (100, 50));
    assert!((r.actions[10][0] - (o.state[0] + 0.01)).abs() < 1e-6);
    // The images arrived resized with padding to 224 (CHW): their mean came back.
    assert!(r.actions[0][13] > 0.0 && r.actions[0][13] < 1.0);
    assert_eq!((r.infer_ms, r.server_ms), (1.5, Some(2.0)));
    // A server error arrives as a text frame: a typed error carrying the traceback.
    let mut failing = obs(0);
    failing.prompt = "fail".into();
    match c.infer(&failing) {
        Err(BridgeError::Server(text)) => assert!(text.contains("failed on purpose"), "{text}"),
        other => panic!("expected a server error, got {other:?}"),
    }
    // A wrong API key is refused.
    assert!(
        OpenpiClient::connect(&url, Some("wrong"), Duration::from_secs(10)).and_then(|mut c| c.infer(&obs(0))).is_err()
    );
}

#[test]
fn our_server_checks_the_api_key_and_rejects_malformed_frames() {
    let (addr, stop) = serve(Some("k"));
    let url = format!("ws://{addr}");
    assert!(OpenpiClient::connect(&url, None, Duration::from_secs(5)).is_err());
    assert!(OpenpiClient::connect(&url, Some("k"), Duration::from_secs(5)).is_ok());
    // Garbage in a binary frame: a text error frame names the problem, then close.
    let mut req = tungstenite::client::IntoClientRequest::into_client_request(url.as_str()).unwrap();
    req.headers_mut().insert("Authorization", "Api-Key k".parse().unwrap());
    let stream = std::net::TcpStream::connect(addr).unwrap();
    let (mut ws, _) = tungstenite::client::client(req, stream).unwrap();
    let _metadata = ws.read().unwrap();
    ws.send(tungstenite::Message::Binary(vec![0xc1, 0x00, 0x12].into())).unwrap();
    match ws.read().unwrap() {
        tungstenite::Message::Text(t) => assert!(t.contains("malformed message"), "{t}"),
        other => panic!("expected a text error frame, got {other:?}"),
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
}

/// A server that answers every observation with pings only: the client gives up at its
/// timeout (before, each ping reset the socket's read timeout and it waited forever).
#[test]
fn the_client_honours_its_timeout_against_a_server_that_only_pings() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let mut ws = tungstenite::accept(stream).unwrap();
        ws.send(tungstenite::Message::Binary(policy_bridge::msgpack_numpy::pack(&rmpv::Value::Map(Vec::new())).into()))
            .unwrap();
        let _observation = ws.read().unwrap();
        let end = std::time::Instant::now() + Duration::from_secs(3);
        while std::time::Instant::now() < end {
            if ws.send(tungstenite::Message::Ping(Vec::new().into())).is_err() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    let mut c = OpenpiClient::connect(&format!("ws://{addr}"), None, Duration::from_millis(400)).unwrap();
    let t0 = std::time::Instant::now();
    let e = c.infer(&obs(0)).unwrap_err();
    let waited = t0.elapsed();
    assert!(waited < Duration::from_millis(1500), "waited {waited:?} for a reply that never came: {e}");
    assert!(e.to_string().contains("no reply within 0.400 s"), "{e}");
    drop(c);
    let _ = server.join();
}

proptest::proptest! {
    #[test]
    fn fuzzed_requests_and_replies_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..512)) {
        if let Ok(v) = policy_bridge::msgpack_numpy::unpack(&bytes) {
            let _ = policy_bridge::openpi::parse_request(&v);
            let _ = policy_bridge::openpi::parse_reply(&v, 0);
        }
    }
}

#[test]
fn a_rust_policy_process_serves_the_openpi_protocol() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_embodirsi-policy"))
        .args(["--ws", "127.0.0.1:0", "--horizon", "30"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("serving ").unwrap().to_string();
    let result = OpenpiClient::connect(&url, None, Duration::from_secs(5)).and_then(|mut c| c.infer(&obs(4)));
    let _ = child.kill();
    let _ = child.wait();
    let r = result.unwrap();
    assert_eq!((r.start_step, r.actions.len()), (4, 30));
}

/// A server with `limits`, its address, its stop flag and its thread.
fn serve_limited(limits: ServerLimits) -> (std::net::SocketAddr, Arc<AtomicBool>, std::thread::JoinHandle<()>) {
    let server = OpenpiServer::bind("127.0.0.1:0", None).unwrap().with_limits(limits);
    let addr = server.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let policy: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(EchoPolicy { horizon: 50 }));
    let s = stop.clone();
    (addr, stop, std::thread::spawn(move || server.serve(policy, s)))
}

fn threads_of_this_process() -> usize {
    std::fs::read_dir("/proc/self/task").unwrap().count()
}

/// Connections beyond the pool are refused with 503 and served once a slot is free; a
/// client that connects and never shakes hands loses its slot at the handshake timeout;
/// thousands of connect-and-close leave the server serving with its threads bounded.
#[test]
fn the_server_serves_a_bounded_pool_and_frees_stalled_slots() {
    let limits =
        ServerLimits { max_connections: 2, handshake_timeout: Duration::from_millis(300), ..ServerLimits::default() };
    let (addr, stop, thread) = serve_limited(limits);
    let url = format!("ws://{addr}");
    let a = OpenpiClient::connect(&url, None, Duration::from_secs(5)).unwrap();
    let b = OpenpiClient::connect(&url, None, Duration::from_secs(5)).unwrap();
    let third = OpenpiClient::connect(&url, None, Duration::from_secs(5)).map(|_| ()).unwrap_err();
    assert!(third.to_string().contains("503"), "{third}");
    drop(a);
    std::thread::sleep(Duration::from_millis(400));
    let mut c = OpenpiClient::connect(&url, None, Duration::from_secs(5)).expect("a slot freed by a client leaving");
    assert_eq!(c.infer(&obs(0)).unwrap().actions.len(), 50);
    drop((b, c));
    std::thread::sleep(Duration::from_millis(400));
    // Two silent sockets take both slots, until the handshake timeout frees them.
    let silent = [std::net::TcpStream::connect(addr).unwrap(), std::net::TcpStream::connect(addr).unwrap()];
    std::thread::sleep(Duration::from_millis(50));
    assert!(OpenpiClient::connect(&url, None, Duration::from_secs(5)).is_err(), "the silent sockets hold the pool");
    std::thread::sleep(Duration::from_millis(500));
    assert!(OpenpiClient::connect(&url, None, Duration::from_secs(5)).is_ok(), "freed at the handshake timeout");
    drop(silent);
    // A flood of connect-and-close: no thread per socket, and the server still answers.
    let before = threads_of_this_process();
    for _ in 0..3000 {
        drop(std::net::TcpStream::connect(addr).unwrap());
    }
    assert!(
        threads_of_this_process() <= before + 2,
        "{} threads after the flood, {before} before",
        threads_of_this_process()
    );
    std::thread::sleep(Duration::from_millis(700));
    let mut d = OpenpiClient::connect(&url, None, Duration::from_secs(5)).expect("serving after the flood");
    assert_eq!(d.infer(&obs(50)).unwrap().start_step, 50);
    drop(d);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    thread.join().unwrap();
}

/// A message above the limit is closed with code 1009 (the server goes on serving), an
/// idle connection is closed, and a server stops promptly with a client connected.
#[test]
fn the_server_closes_big_and_idle_connections_and_stops_with_clients_connected() {
    let limits = ServerLimits {
        max_message_bytes: 1 << 20,
        idle_timeout: Duration::from_millis(600),
        ..ServerLimits::default()
    };
    let (addr, stop, thread) = serve_limited(limits);
    let url = format!("ws://{addr}");
    let (mut ws, _) = tungstenite::connect(url.as_str()).unwrap();
    let _metadata = ws.read().unwrap();
    ws.send(tungstenite::Message::Binary(vec![0u8; 2 << 20].into())).unwrap();
    let closed = loop {
        match ws.read() {
            Ok(tungstenite::Message::Close(frame)) => break frame,
            Ok(_) => continue,
            Err(e) => panic!("expected a close frame, got {e}"),
        }
    };
    let frame = closed.expect("a close frame with a code");
    assert_eq!(u16::from(frame.code), 1009, "{frame:?}");
    assert!(frame.reason.contains("too big"), "{frame:?}");
    // Still serving; an idle client is let go.
    let mut c = OpenpiClient::connect(&url, None, Duration::from_secs(5)).unwrap();
    assert_eq!(c.infer(&obs(0)).unwrap().actions.len(), 50);
    std::thread::sleep(Duration::from_millis(1200));
    assert!(c.infer(&obs(25)).is_err(), "closed after 0.6 s idle");
    // Stopping with a client connected (and one mid-handshake) ends the server promptly.
    let _connected = OpenpiClient::connect(&url, None, Duration::from_secs(5)).unwrap();
    let _silent = std::net::TcpStream::connect(addr).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let t0 = std::time::Instant::now();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    thread.join().unwrap();
    assert!(t0.elapsed() < Duration::from_secs(6), "stopped after {:?}", t0.elapsed());
}

/// API keys come from a file only its owner may read (one line), never a flag.
#[test]
fn api_keys_come_from_a_private_file() {
    use std::os::unix::fs::PermissionsExt;
    let d = std::env::temp_dir().join(format!("pb-api-key-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let path = d.join("key");
    std::fs::write(&path, "s3cret\n").unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
    let open = policy_bridge::openpi::api_key(Some(&path)).unwrap_err();
    assert!(open.to_string().contains("chmod 600"), "{open}");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    assert_eq!(policy_bridge::openpi::api_key(Some(&path)).unwrap().as_deref(), Some("s3cret"));
    std::fs::write(&path, "two\nlines\n").unwrap();
    assert!(policy_bridge::openpi::api_key(Some(&path)).is_err());
    assert!(policy_bridge::openpi::api_key(Some(&d.join("missing"))).is_err());
    std::fs::remove_dir_all(&d).unwrap();
}
