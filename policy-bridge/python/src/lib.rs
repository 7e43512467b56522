//! The `embodirsi` Python package: a Python callable served as a policy over the
//! bridge's shared-memory transport, and a client for it (numpy in, numpy out).
//!
//! ```python
//! import numpy as np, embodirsi
//!
//! def policy(obs):            # obs: state (14,) float32, images {name: (H, W, 3) uint8},
//!     return np.tile(obs["state"], (50, 1))   # prompt, step, episode, advantage
//!
//! embodirsi.serve("my-policy", policy)        # until Ctrl-C
//! ```
//!
//! The loop (`embodirsi sim --policy shm:my-policy`, `firmware-host run`) or
//! `embodirsi.Client("my-policy")` sends observations. Images reach Python as numpy
//! arrays copied once out of shared memory (an array must not outlive the request's
//! shared memory, so a view would be unsafe); actions are read from the returned array
//! without a copy when it is C-contiguous float32.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use numpy::prelude::*;
use numpy::{PyArray1, PyReadonlyArray2, PyReadonlyArrayDyn};
use policy_bridge::shm::{ShmClient, ShmServer};
use policy_bridge::{BridgeError, Image, Observation, ObservationView, Policy};
use pyo3::exceptions::{PyConnectionError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn to_py(e: BridgeError) -> PyErr {
    match e {
        BridgeError::Malformed(_) | BridgeError::BadReply(_) => PyValueError::new_err(e.to_string()),
        BridgeError::Transport { .. } | BridgeError::Closed | BridgeError::Version { .. } => {
            PyConnectionError::new_err(e.to_string())
        }
        BridgeError::Server(_) => PyRuntimeError::new_err(e.to_string()),
    }
}

/// A Python callable as a [`Policy`].
struct PyPolicy<'a> {
    callable: Py<PyAny>,
    /// A Python exception that stopped serving (re-raised by `serve`).
    failure: Option<PyErr>,
    /// Inferences answered.
    answered: &'a AtomicU64,
}

fn observation_dict<'py>(py: Python<'py>, obs: &ObservationView<'_>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("state", PyArray1::from_slice(py, &obs.state))?;
    let images = PyDict::new(py);
    for (name, img) in &obs.images {
        let a = PyArray1::from_slice(py, img.rgb).reshape([img.height, img.width, 3])?;
        images.set_item(*name, a)?;
    }
    d.set_item("images", images)?;
    d.set_item("prompt", obs.prompt)?;
    d.set_item("step", obs.step)?;
    d.set_item("episode", obs.episode)?;
    d.set_item("advantage", obs.advantage)?;
    d.set_item("timestamp_ns", obs.timestamp_ns)?;
    Ok(d)
}

fn actions_from(py: Python<'_>, value: Bound<'_, PyAny>) -> PyResult<Vec<[f32; 14]>> {
    let np = py.import("numpy")?;
    let arr = np.call_method1("ascontiguousarray", (value, "float32"))?;
    let arr: PyReadonlyArray2<'_, f32> =
        arr.extract().map_err(|_| PyValueError::new_err("actions must be a 2-d array (H, 14)"))?;
    let shape = arr.shape();
    if shape[1] != 14 {
        return Err(PyValueError::new_err(format!("actions of shape {shape:?}, expected (H, 14)")));
    }
    let flat = arr.as_slice().map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(flat.chunks_exact(14).map(|c| std::array::from_fn(|j| c[j])).collect())
}

impl Policy for PyPolicy<'_> {
    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        self.answered.fetch_add(1, Ordering::Relaxed);
        Python::attach(|py| {
            let out = observation_dict(py, obs)
                .and_then(|d| self.callable.bind(py).call1((d,)))
                .and_then(|r| actions_from(py, r));
            out.map_err(|e| {
                let text = e.to_string();
                if e.is_instance_of::<pyo3::exceptions::PyKeyboardInterrupt>(py) {
                    self.failure = Some(e);
                }
                text
            })
        })
    }
}

/// Serves `policy` (a callable: observation dict -> (H, 14) array) as policy `name`
/// over shared memory until Ctrl-C, or after `max_requests` inferences. An exception in
/// the callable is sent to the client as a server error and serving goes on. Returns
/// the inferences served.
#[pyfunction]
#[pyo3(signature = (name, policy, *, max_requests = None))]
fn serve(py: Python<'_>, name: &str, policy: Py<PyAny>, max_requests: Option<u64>) -> PyResult<u64> {
    let mut server = ShmServer::create(name).map_err(to_py)?;
    let answered = AtomicU64::new(0);
    let mut p = PyPolicy { callable: policy, failure: None, answered: &answered };
    let mut last_check = Instant::now();
    let mut interrupted: Option<PyErr> = None;
    let result = py.detach(|| {
        server.serve_while(&mut p, || {
            if max_requests.is_some_and(|m| answered.load(Ordering::Relaxed) >= m) {
                return false;
            }
            // Ctrl-C: Python notes the signal; look every 100 ms.
            if last_check.elapsed() > Duration::from_millis(100) {
                last_check = Instant::now();
                if let Err(e) = Python::attach(|py| py.check_signals()) {
                    interrupted = Some(e);
                    return false;
                }
            }
            true
        })
    });
    result.map_err(to_py)?;
    if let Some(e) = interrupted.or(p.failure) {
        return Err(e);
    }
    Ok(server.served)
}

/// A Python callable as a [`Policy`] the websocket server's workers share.
struct SharedPyPolicy {
    callable: Py<PyAny>,
    answered: Arc<AtomicU64>,
}

impl Policy for SharedPyPolicy {
    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        self.answered.fetch_add(1, Ordering::Relaxed);
        Python::attach(|py| {
            observation_dict(py, obs)
                .and_then(|d| self.callable.bind(py).call1((d,)))
                .and_then(|r| actions_from(py, r))
                .map_err(|e| e.to_string())
        })
    }
}

/// Serves `policy` (the callable `serve` takes) over the openpi websocket protocol on
/// `addr` (`HOST:PORT`; loopback unless on purpose) until Ctrl-C, or after
/// `max_requests` inferences: what `embodirsi eval --policy ws://...` and the
/// supervisor's `policy_server` speak, so a model of any Python library (a LeRobot
/// policy: `embodirsi.lerobot`) is evaluated and rolled out with corrections as an
/// openpi server is. Clients must send `Authorization: Api-Key <api_key>` when one is
/// given. An exception in the callable reaches the client as a server error. Returns the
/// inferences served.
#[pyfunction]
#[pyo3(signature = (addr, policy, *, max_requests = None, api_key = None))]
fn serve_websocket(
    py: Python<'_>,
    addr: &str,
    policy: Py<PyAny>,
    max_requests: Option<u64>,
    api_key: Option<String>,
) -> PyResult<u64> {
    let server = policy_bridge::openpi::OpenpiServer::bind(addr, api_key).map_err(to_py)?;
    let answered = Arc::new(AtomicU64::new(0));
    let shared: Arc<Mutex<dyn Policy>> =
        Arc::new(Mutex::new(SharedPyPolicy { callable: policy, answered: answered.clone() }));
    let stop = Arc::new(AtomicBool::new(false));
    let serving = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("openpi-accept".into())
            .spawn(move || server.serve(shared, stop))
            .map_err(|e| PyRuntimeError::new_err(format!("starting the server thread: {e}")))?
    };
    let interrupted = py.detach(|| {
        loop {
            std::thread::sleep(Duration::from_millis(50));
            if max_requests.is_some_and(|m| answered.load(Ordering::Relaxed) >= m) || serving.is_finished() {
                return None;
            }
            // Ctrl-C: Python notes the signal.
            if let Err(e) = Python::attach(|py| py.check_signals()) {
                return Some(e);
            }
        }
    });
    stop.store(true, Ordering::Relaxed);
    let _ = py.detach(|| serving.join());
    match interrupted {
        Some(e) => Err(e),
        None => Ok(answered.load(Ordering::Relaxed)),
    }
}

/// A client of a policy served over shared memory (what the loop does, from Python).
#[pyclass]
struct Client {
    inner: Mutex<ShmClient>,
}

#[pymethods]
impl Client {
    /// Connects to policy `name`, waiting up to `timeout_s` for it to appear.
    #[new]
    #[pyo3(signature = (name, timeout_s = 10.0))]
    fn new(py: Python<'_>, name: &str, timeout_s: f64) -> PyResult<Client> {
        let t = Duration::from_secs_f64(timeout_s.max(0.0));
        let c = py.detach(|| ShmClient::connect(name, t)).map_err(to_py)?;
        Ok(Client { inner: Mutex::new(c) })
    }

    /// One inference: `state` (14,), `images` {name: (H, W, 3) uint8}; returns
    /// {"actions": (H, 14) float32, "start_step": int, "infer_ms": float}.
    #[pyo3(signature = (state, images, prompt = String::new(), step = 0, episode = 0, advantage = None))]
    #[allow(clippy::too_many_arguments)]
    fn infer<'py>(
        &self,
        py: Python<'py>,
        state: Bound<'py, PyAny>,
        images: Bound<'py, PyDict>,
        prompt: String,
        step: u64,
        episode: u64,
        advantage: Option<bool>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let np = py.import("numpy")?;
        let s = np.call_method1("ascontiguousarray", (state, "float32"))?;
        let s: PyReadonlyArrayDyn<'_, f32> = s.extract()?;
        let s = s.as_slice().map_err(|e| PyValueError::new_err(e.to_string()))?;
        if s.len() != 14 {
            return Err(PyValueError::new_err(format!("state has {} values, expected 14", s.len())));
        }
        let mut imgs = Vec::new();
        for (k, v) in images.iter() {
            let name: String = k.extract()?;
            let a = np.call_method1("ascontiguousarray", (v, "uint8"))?;
            let a: PyReadonlyArrayDyn<'_, u8> = a.extract()?;
            let shape = a.shape().to_vec();
            if shape.len() != 3 || shape[2] != 3 {
                return Err(PyValueError::new_err(format!("image {name}: shape {shape:?}, expected (H, W, 3)")));
            }
            let rgb = a.as_slice().map_err(|e| PyValueError::new_err(e.to_string()))?.to_vec();
            imgs.push((name, Image { height: shape[0], width: shape[1], rgb }));
        }
        let obs = Observation {
            state: std::array::from_fn(|j| s[j]),
            images: imgs,
            prompt,
            advantage,
            episode,
            step,
            timestamp_ns: 0,
        };
        let reply = {
            let mut guard = self.inner.lock().map_err(|_| PyRuntimeError::new_err("client poisoned"))?;
            let c: &mut ShmClient = &mut guard;
            py.detach(|| c.infer(&obs)).map_err(to_py)?
        };
        let flat: Vec<f32> = reply.actions.iter().flatten().copied().collect();
        let out = PyDict::new(py);
        out.set_item("actions", PyArray1::from_vec(py, flat).reshape([reply.actions.len(), 14])?)?;
        out.set_item("start_step", reply.start_step)?;
        out.set_item("infer_ms", reply.infer_ms)?;
        Ok(out)
    }
}

/// The native part of the Python package (`embodirsi._embodirsi`; `embodirsi`
/// re-exports it beside its pure-Python modules, such as `embodirsi.ray`).
#[pymodule]
#[pyo3(name = "_embodirsi")]
fn embodirsi(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(serve, m)?)?;
    m.add_function(wrap_pyfunction!(serve_websocket, m)?)?;
    m.add_class::<Client>()?;
    m.add("PROTOCOL_VERSION", policy_bridge::PROTOCOL_VERSION)?;
    Ok(())
}
