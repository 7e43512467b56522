//! The openpi websocket protocol: our client and server with each other, openpi's own
//! client (`openpi_client`) against our server, our client against a server speaking
//! openpi's protocol, API keys, malformed frames.

use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use policy_bridge::openpi::{OpenpiClient, OpenpiServer};
use policy_bridge::protocol::CAMERAS;
use policy_bridge::{BridgeError, EchoPolicy, Image, Observation, Policy};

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
