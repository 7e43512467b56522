//! Asking for chunks early enough: the non-real-time side of the loop keeps a policy
//! busy so that the next chunk arrives before the current one runs out.
//!
//! [`ChunkRequester`] runs the transport on a worker thread (the loop never waits on
//! it). It asks for a new chunk when the steps still covered by the last chunk fall to
//! the measured round trip plus a margin (latency-aware), and hands back each reply as
//! an [`control::ActionChunk`] that starts at the observation's step; the control
//! core's chunk scheduler switches to it at that step and cross-fades over the overlap.
//! A dead, hung or broken policy (an error, no reply, NaN or a wrong shape) simply
//! yields no chunk: the loop's watchdog holds, then stops, with its typed events.
//!
//! In lockstep simulation call the transport directly between ticks instead: the
//! simulation then waits for the policy, and episodes are deterministic whatever the
//! latency.

use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::BridgeError;
use crate::openpi::OpenpiClient;
use crate::protocol::{ActionReply, Observation};
use crate::shm::ShmClient;

/// Something that answers observations with action chunks.
pub trait PolicyTransport: Send {
    /// One inference; the reply's chunk starts at `obs.step`.
    fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError>;
}

impl PolicyTransport for ShmClient {
    fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError> {
        ShmClient::infer(self, obs)
    }
}

impl PolicyTransport for OpenpiClient {
    fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError> {
        OpenpiClient::infer(self, obs)
    }
}

/// Connects to a policy: `shm:NAME` (shared memory, the default transport) or
/// `ws://HOST:PORT` (the openpi protocol; `api_key` for `Authorization: Api-Key`).
pub fn connect(spec: &str, api_key: Option<&str>, timeout: Duration) -> Result<Box<dyn PolicyTransport>, BridgeError> {
    if let Some(name) = spec.strip_prefix("shm:") {
        let mut c = ShmClient::connect(name, timeout)?;
        c.timeout = timeout;
        Ok(Box::new(c))
    } else if spec.starts_with("ws://") {
        Ok(Box::new(OpenpiClient::connect(spec, api_key, timeout)?))
    } else {
        Err(BridgeError::transport(format!("policy {spec:?}"), "expected shm:NAME or ws://HOST:PORT"))
    }
}

/// Counters of a requester.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RequesterStats {
    /// Observations sent.
    pub requests: u64,
    /// Chunks received.
    pub chunks: u64,
    /// Failed requests (the error of the last one in `last_error`).
    pub errors: u64,
    /// Chunks that arrived after the previous one had run out.
    pub late: u64,
    /// The last error, in words.
    pub last_error: Option<String>,
    /// Smoothed round trip, ms.
    pub round_trip_ms: f64,
}

type Reply = (Result<ActionReply, BridgeError>, Duration);

/// Requests chunks on a worker thread. See the module docs.
pub struct ChunkRequester {
    requests: SyncSender<Observation>,
    replies: Receiver<Reply>,
    worker: Option<JoinHandle<()>>,
    in_flight: bool,
    /// Last policy step the accepted chunks cover.
    covered_until: Option<u64>,
    /// The reply in flight answers an observation from before [`Self::restart`].
    stale_in_flight: bool,
    step_s: f64,
    /// Extra policy steps of slack beyond the measured round trip.
    pub margin_steps: u64,
    /// Ask at fixed steps instead: every this many policy steps from the start (as
    /// `embodirsi eval --replan-steps N` and openpi's ALOHA runtime ask), whatever the
    /// round trip; a reply is used from the step it arrives.
    pub ask_every: Option<u64>,
    /// With `ask_every`: the step the next observation is due at.
    next_ask: u64,
    stats: RequesterStats,
}

impl ChunkRequester {
    /// Starts the worker; `step_s` is the policy step (0.02 s at 50 Hz).
    pub fn start(mut transport: Box<dyn PolicyTransport>, step_s: f64) -> ChunkRequester {
        let (requests, rx) = std::sync::mpsc::sync_channel::<Observation>(1);
        let (tx, replies) = std::sync::mpsc::sync_channel::<Reply>(1);
        let worker = std::thread::Builder::new()
            .name("policy-requests".into())
            .spawn(move || {
                for obs in rx {
                    let t = Instant::now();
                    let r = transport.infer(&obs);
                    if tx.send((r, t.elapsed())).is_err() {
                        return;
                    }
                }
            })
            .ok();
        ChunkRequester {
            requests,
            replies,
            worker,
            in_flight: false,
            covered_until: None,
            stale_in_flight: false,
            step_s,
            margin_steps: 5,
            ask_every: None,
            next_ask: 0,
            stats: RequesterStats::default(),
        }
    }

    /// Counters.
    pub fn stats(&self) -> &RequesterStats {
        &self.stats
    }

    /// True when an observation should be taken now, at policy step `step`: nothing is
    /// in flight and the covered steps ahead are down to the round trip plus the margin
    /// (or, with [`Self::ask_every`], the step is a due one).
    pub fn wants_observation(&self, step: u64) -> bool {
        if self.in_flight || self.worker.is_none() {
            return false;
        }
        if self.ask_every.is_some() {
            return step >= self.next_ask;
        }
        let latency_steps = (self.stats.round_trip_ms * 1e-3 / self.step_s).ceil() as u64;
        match self.covered_until {
            None => true,
            Some(until) => step + latency_steps + self.margin_steps >= until,
        }
    }

    /// For a policy started again (the next evaluation trial), whose steps count from 0
    /// once more: forgets what the chunks so far covered, so the next observation is
    /// wanted at once, and drops the reply still in flight (its steps are the old count).
    pub fn restart(&mut self) {
        self.covered_until = None;
        self.next_ask = 0;
        self.stale_in_flight = self.in_flight;
    }

    /// Sends an observation (call when [`Self::wants_observation`]).
    pub fn send(&mut self, obs: Observation) {
        let due = self.ask_every.map(|n| obs.step + n.max(1));
        if self.requests.try_send(obs).is_ok() {
            if let Some(due) = due {
                self.next_ask = due;
            }
            self.in_flight = true;
            self.stats.requests += 1;
        }
    }

    /// The next chunk, if a reply is in, as the loop executes it; `step` is the current
    /// policy step (to count late chunks). Errors are counted and returned.
    pub fn poll(&mut self, step: u64) -> Option<Result<control::ActionChunk, BridgeError>> {
        let (reply, elapsed) = match self.replies.try_recv() {
            Ok(r) => r,
            Err(TryRecvError::Empty) => return None,
            Err(TryRecvError::Disconnected) => {
                self.worker = None;
                return Some(Err(BridgeError::Closed));
            }
        };
        self.in_flight = false;
        if std::mem::take(&mut self.stale_in_flight) {
            return None;
        }
        let ms = elapsed.as_secs_f64() * 1e3;
        self.stats.round_trip_ms = if self.stats.chunks == 0 { ms } else { 0.8 * self.stats.round_trip_ms + 0.2 * ms };
        let chunk = reply.and_then(|r| r.to_chunk());
        match &chunk {
            Ok(c) => {
                self.stats.chunks += 1;
                if self.covered_until.is_some_and(|u| u < step) {
                    self.stats.late += 1;
                }
                self.covered_until = Some(c.start_step + c.len as u64 - 1);
            }
            Err(e) => {
                self.stats.errors += 1;
                self.stats.last_error = Some(e.to_string());
            }
        }
        Some(chunk)
    }
}

impl Drop for ChunkRequester {
    fn drop(&mut self) {
        // Closing the request channel ends the worker once its current call returns (a
        // hung policy's call ends at the transport's timeout); it is not waited for.
        self.worker.take();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const DOF: usize = control::DOF;

    /// Answers each observation with a 50-step chunk from its step, after `delay`.
    struct Echo(Duration);

    impl PolicyTransport for Echo {
        fn infer(&mut self, obs: &Observation) -> Result<ActionReply, BridgeError> {
            std::thread::sleep(self.0);
            Ok(ActionReply { start_step: obs.step, actions: vec![obs.state; 50], infer_ms: 0.0, server_ms: None })
        }
    }

    fn obs(step: u64) -> Observation {
        Observation {
            state: [0.1; DOF],
            images: Vec::new(),
            prompt: String::new(),
            advantage: None,
            episode: 0,
            step,
            timestamp_ns: 0,
        }
    }

    fn wait_reply(r: &mut ChunkRequester, step: u64) -> Option<Result<control::ActionChunk, BridgeError>> {
        for _ in 0..500 {
            if let Some(c) = r.poll(step) {
                return Some(c);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }

    /// Asked at fixed steps, the requester wants observations at 0, N, 2N, ... whatever
    /// the round trip.
    #[test]
    fn a_fixed_schedule_asks_every_n_steps() {
        let mut r = ChunkRequester::start(Box::new(Echo(Duration::from_millis(1))), 0.02);
        r.ask_every = Some(25);
        let mut asked = Vec::new();
        for step in 0..80 {
            if r.wants_observation(step) {
                r.send(obs(step));
                asked.push(step);
                wait_reply(&mut r, step).unwrap().unwrap();
            }
        }
        assert_eq!(asked, [0, 25, 50, 75]);
        r.restart();
        assert!(r.wants_observation(0));
    }

    /// A second trial's steps count from 0 again: after `restart` the requester asks at
    /// once, and the reply to an observation of the first trial never becomes a chunk.
    #[test]
    fn a_restarted_requester_asks_at_once_and_drops_the_old_reply() {
        let mut r = ChunkRequester::start(Box::new(Echo(Duration::from_millis(30))), 0.02);
        r.margin_steps = 25;
        assert!(r.wants_observation(0));
        r.send(obs(900));
        assert_eq!(wait_reply(&mut r, 900).unwrap().unwrap().start_step, 900);
        assert!(!r.wants_observation(0), "covered up to step 949");
        r.send(obs(930));
        r.restart();
        assert!(!r.wants_observation(0), "one request at a time");
        // The old reply arrives and is dropped.
        std::thread::sleep(Duration::from_millis(100));
        assert!(r.poll(0).is_none());
        assert!(r.wants_observation(0));
        r.send(obs(0));
        assert_eq!(wait_reply(&mut r, 0).unwrap().unwrap().start_step, 0);
        assert_eq!(r.stats().chunks, 2);
    }
}
