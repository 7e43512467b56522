//! The station on LCM: `firmware-host run` publishes its state and listens for operator
//! commands and events, all off the real-time thread.
//!
//! - `EMBODIRSI_STATE` (`robot_state_t`) at `state_hz`, from the loop's tick records.
//! - `EMBODIRSI_COMMAND` (`joint_command_t`): operator joint targets (a leader-arm
//!   bridge, a teleop tool); they drive the arms while the operator has taken over.
//! - `EMBODIRSI_OPERATOR` (`operator_event_t`): takeover, release, e-stop, and the
//!   episode marks success / failure / re-record.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

use control::{JointVector, Source, TickRecord};
use serde::{Deserialize, Serialize};

use super::types::{JointCommandMsg, OperatorEventMsg, RobotStateMsg};
use super::udpm::{DEFAULT_URL, LcmPublisher, LcmSubscriber, UdpmUrl};

/// `[lcm]` of the run config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LcmConfig {
    /// Publish and listen at all.
    pub enabled: bool,
    /// LCM URL.
    pub url: String,
    /// State channel.
    pub state_channel: String,
    /// State messages per second (decimated from the loop rate).
    pub state_hz: f64,
    /// Operator joint-command channel.
    pub command_channel: String,
    /// Operator event channel.
    pub event_channel: String,
}

impl Default for LcmConfig {
    fn default() -> Self {
        LcmConfig {
            enabled: false,
            url: DEFAULT_URL.into(),
            state_channel: "EMBODIRSI_STATE".into(),
            state_hz: 100.0,
            command_channel: "EMBODIRSI_COMMAND".into(),
            event_channel: "EMBODIRSI_OPERATOR".into(),
        }
    }
}

/// What an operator sent.
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorMsg {
    /// Joint targets.
    Target(JointVector),
    /// An event (`operator_event_t.kind`) with its detail.
    Event(i8, String),
}

/// Publisher plus a listening thread.
pub struct LcmStation {
    publisher: LcmPublisher,
    channel: String,
    every_ns: u64,
    next_ns: u64,
    listener: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    /// Operator input, for the loop's client thread.
    pub inputs: Receiver<OperatorMsg>,
    /// State messages published.
    pub published: u64,
}

fn source_code(s: Source) -> i8 {
    match s {
        Source::Hold => 0,
        Source::Policy => 1,
        Source::Recovery => 2,
        Source::Operator => 3,
        Source::Stopped => 4,
    }
}

impl LcmStation {
    /// Opens the publisher and starts listening.
    pub fn start(cfg: &LcmConfig) -> Result<LcmStation, String> {
        let url = UdpmUrl::parse(&cfg.url)?;
        let publisher = LcmPublisher::new(&url).map_err(|e| format!("LCM publisher on {}: {e}", cfg.url))?;
        let mut subscriber = LcmSubscriber::new(&url).map_err(|e| format!("LCM subscriber on {}: {e}", cfg.url))?;
        let (tx, inputs): (Sender<OperatorMsg>, _) = std::sync::mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let (command, event, flag) = (cfg.command_channel.clone(), cfg.event_channel.clone(), stop.clone());
        let listener = std::thread::Builder::new()
            .name("lcm-listener".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let Ok(Some((ch, data))) = subscriber.recv(Duration::from_millis(100)) else { continue };
                    let msg = if ch == command {
                        JointCommandMsg::decode(&data).ok().map(|c| OperatorMsg::Target(JointVector(c.position)))
                    } else if ch == event {
                        OperatorEventMsg::decode(&data).ok().map(|e| OperatorMsg::Event(e.kind, e.detail))
                    } else {
                        None
                    };
                    if let Some(m) = msg
                        && tx.send(m).is_err()
                    {
                        return;
                    }
                }
            })
            .map_err(|e| format!("starting the LCM listener: {e}"))?;
        Ok(LcmStation {
            publisher,
            channel: cfg.state_channel.clone(),
            every_ns: (1e9 / cfg.state_hz.max(1.0)) as u64,
            next_ns: 0,
            listener: Some(listener),
            stop,
            inputs,
            published: 0,
        })
    }

    /// Publishes the state of `r`, with the robot's current `faults`, when the next state
    /// message is due.
    pub fn on_tick(&mut self, r: &TickRecord, faults: control::FaultSet) {
        if r.time_ns < self.next_ns {
            return;
        }
        self.next_ns = r.time_ns + self.every_ns;
        let m = RobotStateMsg {
            utime: (r.time_ns / 1000) as i64,
            tick: r.tick as i64,
            position: r.state.position.0,
            velocity: r.state.velocity.0,
            effort: r.state.effort.0,
            command: r.command.position.0,
            source: source_code(r.source),
            faults: faults.0 as i32,
            intervention: r.flags.contains(control::TickFlags::INTERVENTION),
        };
        if self.publisher.publish(&self.channel, &m.encode()).is_ok() {
            self.published += 1;
        }
    }
}

impl Drop for LcmStation {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(l) = self.listener.take() {
            let _ = l.join();
        }
    }
}
