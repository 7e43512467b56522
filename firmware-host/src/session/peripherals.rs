//! What the threaded session's worker drives besides the loop: leader arms, the
//! out-of-process policy, and the operator's commands (from LCM or the keyboard).

use super::SessionReport;
use crate::operator::{EpisodeMark, EvaluationLog, OperatorCommand};
use control::{ClientPorts, ControlInput, JointVector, Source, TickRecord};

/// Leader arms read off the followers' buses (by the loop thread, handed over through a
/// bounded queue): their pose drives the arms while the operator has taken over, and
/// moving a leader more than `takeover_rad` from where it rested takes over. With
/// `align_rad` set (`handover = "wait_for_alignment"`), a takeover waits until every
/// leader joint is within that of the follower's.
pub struct LeaderFeed<'q> {
    /// Leader poses from the loop thread.
    pub poses: heapless::spsc::Consumer<'q, JointVector>,
    /// Takeover when a leader joint moves this far from its resting pose, rad (0: off).
    pub takeover_rad: f64,
    /// Wait for alignment within this, rad (`None`: ramp at once).
    pub align_rad: Option<f64>,
    latest: Option<JointVector>,
    rest: Option<JointVector>,
    pending: bool,
    announced: bool,
}

impl<'q> LeaderFeed<'q> {
    /// A feed from `poses`.
    pub fn new(poses: heapless::spsc::Consumer<'q, JointVector>, takeover_rad: f64) -> LeaderFeed<'q> {
        LeaderFeed { poses, takeover_rad, align_rad: None, latest: None, rest: None, pending: false, announced: false }
    }

    /// Asks for a takeover: at once, or once aligned.
    fn request_takeover(&mut self, client: &mut ClientPorts<'_>) {
        if self.align_rad.is_some() {
            self.pending = true;
        } else {
            let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
        }
    }

    pub(super) fn on_tick(&mut self, r: &TickRecord, client: &mut ClientPorts<'_>) {
        while let Some(p) = self.poses.dequeue() {
            self.latest = Some(p);
        }
        let Some(pose) = self.latest else { return };
        if r.source == Source::Operator {
            let _ = client.operator.enqueue(control::OperatorTarget { time_ns: r.time_ns, position: pose });
            self.rest = None;
            self.pending = false;
            return;
        }
        let arm_joints = || (0..14).filter(|j| j % 7 != 6);
        if self.pending
            && let Some(align) = self.align_rad
        {
            let apart = arm_joints().map(|j| (pose[j] - r.state.position[j]).abs()).fold(0.0, f64::max);
            if apart <= align {
                let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
                self.pending = false;
                self.announced = false;
            } else if !self.announced {
                eprintln!(
                    "takeover: waiting for the leader arms to come within {align} rad of the followers ({apart:.2} rad apart)"
                );
                self.announced = true;
            }
            return;
        }
        let rest = *self.rest.get_or_insert(pose);
        let moved = arm_joints().map(|j| (pose[j] - rest[j]).abs()).fold(0.0, f64::max);
        if self.takeover_rad > 0.0 && moved > self.takeover_rad {
            self.request_takeover(client);
        }
    }
}

/// What besides the loop a session runs, all on its worker thread.
#[derive(Default)]
pub struct Peripherals<'q> {
    /// An out-of-process policy.
    pub policy: Option<PolicySource>,
    /// LCM: state out, operator commands and events in.
    pub lcm: Option<crate::lcm::station::LcmStation>,
    /// HIL (or evaluation) episodes into a dataset.
    pub recorder: Option<crate::hil_recording::HilRecorder>,
    /// Leader arms.
    pub leader: Option<LeaderFeed<'q>>,
    /// Keyboard / foot-pedal commands.
    pub keyboard: Option<std::sync::mpsc::Receiver<OperatorCommand>>,
    /// An evaluation run's trials.
    pub evaluation: Option<EvaluationLog>,
    /// The cameras: images to the policy and into the dataset.
    pub cameras: Option<crate::vision::RobotCameras>,
    /// An evaluation's trial cycle through a start pose.
    pub trials: Option<super::trials::TrialCycle>,
    /// A campaign: which trial is next, its prompt, its state on disk.
    pub campaign: Option<crate::campaign::Campaign>,
    /// The live view.
    pub live: Option<super::live::LiveFeed>,
}

/// Applies one operator command (from LCM or the keyboard) on the worker thread.
pub(super) fn apply_command(
    command: OperatorCommand,
    (now_ns, source): (u64, Source),
    client: &mut ClientPorts<'_>,
    p: &mut Peripherals<'_>,
    report: &mut SessionReport,
) {
    let operator_has_it = source == Source::Operator || p.leader.as_ref().is_some_and(|l| l.pending);
    let command = match command {
        OperatorCommand::Toggle if operator_has_it => OperatorCommand::Release,
        OperatorCommand::Toggle => OperatorCommand::Takeover,
        c => c,
    };
    match command {
        OperatorCommand::Takeover => match p.leader.as_mut() {
            Some(l) if p.evaluation.is_none() => l.request_takeover(client),
            // In evaluation the loop refuses it (and says so in its events).
            _ => {
                let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
            }
        },
        OperatorCommand::Release => {
            if let Some(l) = p.leader.as_mut() {
                l.pending = false;
            }
            let _ = client.inputs.enqueue(ControlInput::OperatorRelease);
        }
        OperatorCommand::EStop => {
            let _ = client.inputs.enqueue(ControlInput::EStop);
        }
        OperatorCommand::Rearm => {
            let _ = client.inputs.enqueue(ControlInput::Rearm);
        }
        OperatorCommand::Next => {
            if let Some(c) = p.trials.as_mut()
                && !c.on_next()
            {
                let why = match c.phase() {
                    super::trials::Phase::Trial => "next: a trial is already running",
                    _ => "next: the trial starts once the arms are at the start pose",
                };
                report.operator_marks.push(why.into());
                return;
            }
            start_trial(now_ns, client, p, report);
        }
        OperatorCommand::Toggle => unreachable!("resolved above"),
        OperatorCommand::Mark(mark, detail) => {
            let name = match mark {
                EpisodeMark::Success => "success",
                EpisodeMark::Failure => "failure",
                EpisodeMark::ReRecord => "re-record",
            };
            let text = format!("{name} {detail}").trim().to_string();
            let in_campaign = p.campaign.as_ref().is_some_and(|c| c.running());
            if p.campaign.is_some() && !in_campaign {
                report.operator_marks.push(format!("{text}: no campaign trial is running (send next first)"));
                return;
            }
            if let Some(rec) = p.recorder.as_mut() {
                match mark {
                    EpisodeMark::Success => rec.end_episode(Some(Some(true)), &text),
                    EpisodeMark::Failure => rec.end_episode(Some(Some(false)), &text),
                    EpisodeMark::ReRecord => rec.end_episode(None, &text),
                }
            }
            if let Some(e) = p.evaluation.as_mut() {
                if !e.mark(mark, &detail, now_ns) {
                    report.operator_marks.push(format!("{text}: no trial is running (send next first)"));
                    return;
                }
                // The trial is over: hold until the operator has reset the scene (with a
                // start pose, brake and move there first).
                let _ = client.inputs.enqueue(ControlInput::EndEpisode);
                if let Some(c) = p.trials.as_mut() {
                    c.on_mark();
                }
            }
            if let Some(c) = p.campaign.as_mut() {
                c.mark(mark, &detail, now_ns);
            }
            report.operator_marks.push(text);
        }
    }
}

/// Starts the next trial (evaluation) or restarts the policy: the policy's steps count
/// from 0 again, and what was recorded while the operator reset the scene is dropped.
pub(super) fn start_trial(
    now_ns: u64,
    client: &mut ClientPorts<'_>,
    p: &mut Peripherals<'_>,
    report: &mut SessionReport,
) {
    if let Some(c) = p.campaign.as_mut() {
        if c.running() || p.evaluation.as_ref().is_some_and(|e| e.running()) {
            report.operator_marks.push("next: a trial is already running".into());
            return;
        }
        let Some((task, instruction)) = c.begin(now_ns) else {
            report.operator_marks.push("next: the campaign is complete".into());
            return;
        };
        // The prompt, the report's task and the episode's task come from the trial.
        if let Some(policy) = p.policy.as_mut() {
            policy.prompt = instruction.clone();
        }
        if let Some(e) = p.evaluation.as_mut() {
            e.task = task;
            e.scene = c.state().scene.clone();
        }
        if let Some(rec) = p.recorder.as_mut() {
            let slot = c.current_slot();
            rec.set_trial(
                &instruction,
                &c.state().scene,
                slot.map_or(0, |s| s.seed),
                slot.map(|s| s.reset.clone()).unwrap_or_default(),
            );
            rec.discard();
        }
    }
    if let Some(e) = p.evaluation.as_mut() {
        if !e.start(now_ns) {
            report.operator_marks.push("next: a trial is already running".into());
            return;
        }
        if let Some(rec) = p.recorder.as_mut() {
            rec.discard();
        }
    }
    if let Some(c) = p.trials.as_mut() {
        c.started();
    }
    if let Some(policy) = p.policy.as_mut() {
        policy.requester.restart();
    }
    // A collection campaign without a policy is the operator's alone: the arms hold
    // until they take over (a policy source with nothing to send would time out).
    let operator_only =
        p.campaign.as_ref().is_some_and(|c| c.kind() == crate::campaign::plan::Kind::Collection) && p.policy.is_none();
    if !operator_only {
        let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    }
    report.operator_marks.push("next".into());
}

/// A fault stopped the arms (`why`) at `now_ns`: a campaign trial running then is void
/// (done again once the operator has re-armed); the arms go back to the start pose.
pub(super) fn fault_stop(now_ns: u64, why: &str, p: &mut Peripherals<'_>) {
    let Some(c) = p.campaign.as_mut() else { return };
    if !c.interrupt(why, now_ns) {
        return;
    }
    if let Some(e) = p.evaluation.as_mut() {
        e.abort();
    }
    if let Some(t) = p.trials.as_mut() {
        t.on_mark();
    }
}

/// An out-of-process policy as the chunk source: observations (joint state, and the
/// cameras' images when the run has cameras) go out when the requester wants one.
pub struct PolicySource {
    /// Requests chunks on its own thread.
    pub requester: policy_bridge::runner::ChunkRequester,
    /// The instruction sent with each observation.
    pub prompt: String,
}

impl PolicySource {
    /// Sends the observation of `r` when one is due; without a usable image from every
    /// camera none is sent (the camera fault stops the arms: see the session worker).
    pub(super) fn feed(
        &mut self,
        r: &TickRecord,
        client: &mut ClientPorts<'_>,
        cameras: Option<&mut crate::vision::RobotCameras>,
    ) {
        if r.source == Source::Policy && self.requester.wants_observation(r.policy_step) {
            let images = match cameras.map(|c| c.policy_images(r.time_ns)) {
                None => Vec::new(),
                Some(Ok((images, _))) => images,
                Some(Err(_)) => return,
            };
            self.requester.send(policy_bridge::Observation {
                state: r.state.position.0.map(|x| x as f32),
                images,
                prompt: self.prompt.clone(),
                advantage: None,
                episode: 0,
                step: r.policy_step,
                timestamp_ns: r.time_ns,
            });
        }
        if let Some(Ok(chunk)) = self.requester.poll(r.policy_step) {
            let _ = client.policy_chunks.enqueue(chunk);
        }
    }
}
