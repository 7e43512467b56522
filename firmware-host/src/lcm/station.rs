//! The station on LCM: `firmware-host run` publishes its state and listens for operator
//! commands and events, all off the real-time thread.
//!
//! - `EMBODIRSI_STATE` (`robot_state_t`) at `state_hz`, from the loop's tick records.
//! - `EMBODIRSI_COMMAND` (`joint_command_t`): operator joint targets (a leader-arm
//!   bridge, a teleop tool); they drive the arms while the operator has taken over.
//! - `EMBODIRSI_OPERATOR` (`operator_event_t`): takeover, release, e-stop, re-arm, next,
//!   and the episode marks success / failure / re-record.
//! - `EMBODIRSI_CAMPAIGN` (`campaign_trial_t`, out): a campaign's next trial and its reset.
//!
//! Operator messages are acted on only when [`super::auth::Gate`] accepts them (signed
//! with the key of `key_file`, for this session, fresh, within the sender's rate);
//! without a key the station publishes and refuses every operator message. The group is
//! joined on `interface` only (loopback by default), and what is refused is counted.

use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use control::{JointVector, Source, TickRecord};
use serde::{Deserialize, Serialize};

use super::auth::{Gate, OperatorKey, Rejected, Rejections, Signed};
use super::types::{JointCommandMsg, OperatorEventMsg, RobotStateMsg, Signature};
use super::udpm::{DEFAULT_URL, LcmPublisher, LcmSubscriber, UdpmUrl};

/// Operator messages waiting for the session's worker (it drains them every 1 ms).
pub const INPUT_QUEUE: usize = 1024;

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
    /// A campaign's next trial (`campaign_trial_t`), published by `firmware-host campaign`.
    pub campaign_channel: String,
    /// The pre-shared key that operator messages are signed with (a file only its owner
    /// may read). Without one, operator messages are refused.
    pub key_file: Option<PathBuf>,
    /// The interface (its IPv4 address) the station joins the group and sends on.
    pub interface: Ipv4Addr,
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
            campaign_channel: "EMBODIRSI_CAMPAIGN".into(),
            key_file: None,
            interface: Ipv4Addr::LOCALHOST,
        }
    }
}

/// What an operator sent.
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorMsg {
    /// Joint targets.
    Target(JointVector),
    /// An event with its detail; its kind is one `OperatorCommand::from_lcm` knows.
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
    /// Operator input the gate accepted, for the loop's client thread.
    pub inputs: Receiver<OperatorMsg>,
    /// State messages published.
    pub published: u64,
    /// Operator messages refused, by reason, and accepted.
    pub rejections: Arc<Rejections>,
    session: i64,
    campaign_channel: String,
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

/// Asks the gate about a message with `signature`, encoded as `unsigned` with its MAC
/// zeroed, on `channel`.
fn check_signed(
    gate: &mut Gate,
    channel: &str,
    signature: &Signature,
    unsigned: &[u8],
    command: bool,
) -> Result<(), Rejected> {
    let s = signature;
    let m =
        Signed { channel, sender: &s.sender, session: s.session, sequence: s.sequence, unsigned, mac: &s.mac, command };
    gate.check(&m, Instant::now())
}

/// The operator message of datagram `data` on `channel`, if the gate accepts it.
fn admit(gate: &mut Gate, cfg: &LcmConfig, channel: &str, data: &[u8]) -> Result<OperatorMsg, Rejected> {
    if channel == cfg.command_channel {
        let c = JointCommandMsg::decode(data).map_err(|_| Rejected::Malformed)?;
        check_signed(gate, channel, &c.signature, &c.encode_unsigned(), true)?;
        Ok(OperatorMsg::Target(JointVector(c.position)))
    } else {
        let e = OperatorEventMsg::decode(data).map_err(|_| Rejected::Malformed)?;
        check_signed(gate, channel, &e.signature, &e.encode_unsigned(), false)?;
        if crate::operator::OperatorCommand::from_lcm(e.kind, &e.detail).is_none() {
            return Err(Rejected::UnknownKind);
        }
        Ok(OperatorMsg::Event(e.kind, e.detail))
    }
}

/// Counts a refusal and says so on stderr: the first few of each reason, then every
/// thousandth, so that a flood cannot fill the log.
fn refused(rejections: &Rejections, why: Rejected, channel: &str) {
    let n = rejections.count(why);
    if n <= 3 || n.is_multiple_of(1000) {
        eprintln!("lcm: refused an operator message on {channel}: {why:?} ({n} so far)");
    }
}

impl LcmStation {
    /// Opens the publisher and starts listening; `session` is the number operator
    /// messages must be signed for (published in every state message).
    pub fn start(cfg: &LcmConfig, session: i64) -> Result<LcmStation, String> {
        let url = UdpmUrl::parse(&cfg.url)?;
        let key = match &cfg.key_file {
            Some(path) => Some(OperatorKey::load(path).map_err(|e| format!("key_file: {e}"))?),
            None => None,
        };
        let publisher =
            LcmPublisher::new(&url, cfg.interface).map_err(|e| format!("LCM publisher on {}: {e}", cfg.url))?;
        let mut subscriber =
            LcmSubscriber::new(&url, cfg.interface).map_err(|e| format!("LCM subscriber on {}: {e}", cfg.url))?;
        let (tx, inputs): (SyncSender<OperatorMsg>, _) = std::sync::mpsc::sync_channel(INPUT_QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let rejections = Arc::new(Rejections::default());
        let (listen_cfg, flag, counters) = (cfg.clone(), stop.clone(), rejections.clone());
        let mut gate = Gate::new(key, session);
        let listener = std::thread::Builder::new()
            .name("lcm-listener".into())
            .spawn(move || {
                let mut malformed = 0;
                while !flag.load(Ordering::Relaxed) {
                    let got = subscriber.recv(Duration::from_millis(100));
                    // Datagrams that were no LCM message (or a fragment beyond the bounds).
                    for _ in malformed..subscriber.malformed {
                        counters.count(Rejected::Malformed);
                    }
                    malformed = subscriber.malformed;
                    let Ok(Some((ch, data))) = got else { continue };
                    if ch != listen_cfg.command_channel && ch != listen_cfg.event_channel {
                        continue;
                    }
                    match admit(&mut gate, &listen_cfg, &ch, &data) {
                        Ok(m) => match tx.try_send(m) {
                            Ok(()) => {
                                counters.accepted.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(TrySendError::Full(_)) => refused(&counters, Rejected::Overflow, &ch),
                            Err(TrySendError::Disconnected(_)) => return,
                        },
                        Err(why) => refused(&counters, why, &ch),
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
            rejections,
            session,
            campaign_channel: cfg.campaign_channel.clone(),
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
            session: self.session,
        };
        if self.publisher.publish(&self.channel, &m.encode()).is_ok() {
            self.published += 1;
        }
    }
}

impl LcmStation {
    /// This run's session (the number operator messages are signed for).
    pub fn session(&self) -> i64 {
        self.session
    }

    /// Publishes a campaign's trial on the campaign channel; false if sending failed.
    pub fn publish_campaign(&mut self, m: &super::types::CampaignTrialMsg) -> bool {
        self.publisher.publish(&self.campaign_channel, &m.encode()).is_ok()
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
