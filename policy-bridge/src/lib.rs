//! The one way observations leave the control process and action chunks come back.
//!
//! - [`protocol`]: observations (14-d state, three camera images, instruction,
//!   advantage condition, ids, time) and action replies (H x 14 from a start step).
//! - [`runner`]: asking for chunks early enough, on a worker thread; `shm:NAME` /
//!   `ws://HOST:PORT` policy specs.
//! - [`shm`]: the default transport, iceoryx2 request-response in shared memory.
//! - [`openpi`]: the openpi websocket protocol, client (drive a pi0 / pi0.5 served by
//!   openpi) and server (serve our policies to `openpi_client`), over msgpack-numpy
//!   ([`msgpack_numpy`]).
#![warn(missing_docs)]

pub mod bench;
pub mod error;
pub mod msgpack_numpy;
pub mod openpi;
pub mod protocol;
pub mod runner;
pub mod shm;

pub use error::BridgeError;
pub use protocol::{ActionReply, EchoPolicy, Image, ImageView, Observation, ObservationView, PROTOCOL_VERSION, Policy};
