//! The threaded session of the robot process: the loop on the calling (real-time)
//! thread, everything else on a worker that talks to it through the loop's queues.

use std::sync::atomic::{AtomicBool, Ordering};

use super::peripherals::{Peripherals, apply_command, fault_stop, start_trial};
use super::{AppliedCommand, MAX_LOGGED_COMMANDS, SessionParts, SessionReport, Tally, WaypointScript};
use crate::operator::OperatorCommand;
use control::{ClientPorts, ControlInput, JointVector, Pacer, Robot, Source, TickRecord};

/// The non-real-time side of a threaded session: operator input in, chunks out, every
/// record and event to the peripherals and the tally.
struct SessionWorker<'s, 'p, 'q> {
    script: &'s WaypointScript,
    peripherals: Peripherals<'p>,
    client: &'s mut ClientPorts<'q>,
    start: JointVector,
    step_s: f64,
    period_ns: u64,
    report: SessionReport,
    tally: Tally,
    next_chunk_step: u64,
    /// The latest tick's time and source: where operator commands apply.
    last: (u64, Source),
    /// The latest tick record's tick.
    last_tick: u64,
    /// When the worker last asked the loop for a sensor-fault stop (monotonic ns).
    sensor_fault_sent_ns: u64,
    /// The terminal's status line, when on.
    status_line: Option<StatusLine>,
}

/// A status line on stderr every `every_ns` of loop time.
pub struct StatusLine {
    every_ns: u64,
    next_ns: u64,
}

impl StatusLine {
    /// A line every `seconds` (none for 0).
    pub fn every(seconds: f64) -> Option<StatusLine> {
        (seconds > 0.0).then_some(StatusLine { every_ns: (seconds * 1e9) as u64, next_ns: 0 })
    }
}

/// The status line: who has the arms, the trial, episodes, the last mark, faults, drops.
fn status_text(
    r: &TickRecord,
    elapsed_s: f64,
    faults: control::FaultSet,
    p: &super::live::Progress,
    live_dropped: Option<u64>,
) -> String {
    let mut line = format!("status: {} | {elapsed_s:.0} s", record::episode::source_name(r.source));
    if !p.trial.is_empty() {
        line += &format!(" | trial {}", p.trial);
    }
    line +=
        &format!(" | episodes {} | last mark: {}", p.episodes, if p.last_mark.is_empty() { "-" } else { &p.last_mark });
    line += &format!(" | faults {faults} | records dropped {}", r.records_dropped);
    if let Some(d) = live_dropped {
        line += &format!(" | live dropped {d}");
    }
    line
}

impl SessionWorker<'_, '_, '_> {
    /// Operator input from LCM and the keyboard: targets to the operator port,
    /// commands applied.
    fn operator_input(&mut self) {
        let p = &mut self.peripherals;
        let mut commands = Vec::new();
        if let Some(l) = p.lcm.as_mut() {
            while let Ok(m) = l.inputs.try_recv() {
                use crate::lcm::station::OperatorMsg;
                match m {
                    OperatorMsg::Target(position) => {
                        let target = control::OperatorTarget { time_ns: self.last.0, position };
                        let _ = self.client.operator.enqueue(target);
                    }
                    // The station admits only kinds `from_lcm` knows (and counts the rest).
                    OperatorMsg::Event(kind, detail) => commands.extend(OperatorCommand::from_lcm(kind, &detail)),
                }
            }
        }
        if let Some(k) = p.keyboard.as_ref() {
            commands.extend(k.try_iter());
        }
        for c in commands {
            if self.report.operator_commands.len() < MAX_LOGGED_COMMANDS {
                self.report.operator_commands.push(AppliedCommand { tick: self.last_tick, command: format!("{c:?}") });
            }
            apply_command(c, self.last, self.client, p, &mut self.report);
        }
    }

    /// One tick record: to the leader feed, LCM, the recorder and the tally; the next
    /// chunk when one is due.
    fn on_record(&mut self, r: &TickRecord) {
        self.last = (r.time_ns, r.source);
        self.last_tick = r.tick;
        let p = &mut self.peripherals;
        if let Some(l) = p.leader.as_mut() {
            l.on_tick(r, self.client);
        }
        if let Some(l) = p.lcm.as_mut() {
            l.on_tick(r, self.tally.faults_now(r));
        }
        if let Some(cams) = p.cameras.as_mut() {
            let now = cameras::monotonic_ns();
            if let Some(fault) = cams.check(now) {
                eprintln!("{fault}");
            }
            // The images the policy acts on are gone: stop as for stale joint feedback
            // (asked again at most every 100 ms while the policy still has the arms).
            let acting = matches!(r.source, Source::Policy | Source::Recovery);
            if acting && cams.fault().is_some() && now.saturating_sub(self.sensor_fault_sent_ns) > 100_000_000 {
                let _ = self.client.inputs.enqueue(ControlInput::SensorFault);
                self.sensor_fault_sent_ns = now;
            }
        }
        if let Some(rec) = p.recorder.as_mut() {
            rec.on_tick(r, p.cameras.as_mut());
        }
        let (campaign, evaluation, recorder) = (&p.campaign, &p.evaluation, &p.recorder);
        let marks = &self.report.operator_marks;
        let progress = || super::live::Progress {
            trial: trial_text(campaign.as_ref(), evaluation.as_ref()),
            setup: campaign.as_ref().map(|c| c.setup()).unwrap_or_default(),
            episodes: recorder.as_ref().map_or(0, |r| r.committed),
            last_mark: marks.last().cloned().unwrap_or_default(),
        };
        if let Some(l) = p.live.as_mut() {
            l.on_record(r, self.tally.faults_now(r), progress);
        }
        if let Some(line) = self.status_line.as_mut()
            && r.time_ns >= line.next_ns
        {
            line.next_ns = r.time_ns + line.every_ns;
            let live = p.live.as_ref().map(|l| l.stats().dropped);
            let elapsed_s = (r.tick + 1) as f64 * self.period_ns as f64 * 1e-9;
            eprintln!("{}", status_text(r, elapsed_s, self.tally.faults_now(r), &progress(), live));
        }
        if let Some(c) = p.campaign.as_mut() {
            c.on_record(r.time_ns, p.lcm.as_mut());
        }
        if let Some(c) = p.trials.as_mut()
            && c.on_record(r, self.client)
        {
            start_trial(r.time_ns, self.client, p, &mut self.report);
        }
        let policy_may_act = p.trials.as_ref().is_none_or(|c| c.feeds_policy());
        if let Some(policy) = p.policy.as_mut() {
            if policy_may_act {
                policy.feed(r, self.client, p.cameras.as_mut());
            }
        } else if !self.script.waypoints.is_empty()
            && r.source == Source::Policy
            && let Some(c) = self.script.next_chunk(r.policy_step, &mut self.next_chunk_step, self.step_s, &self.start)
        {
            let _ = self.client.policy_chunks.enqueue(c);
        }
        self.tally.record(&mut self.report, r, self.period_ns, self.script.goal());
    }

    fn on_event(&mut self, e: &control::TimedEvent) {
        if let Some(rec) = self.peripherals.recorder.as_mut() {
            rec.on_event(e);
        }
        if let Some(l) = self.peripherals.live.as_ref() {
            l.on_event(e);
        }
        if let control::Event::SourceChanged { to: Source::Stopped, stop_cause, .. } = e.event {
            let why = stop_cause.map_or("stopped", super::stop_cause_name);
            fault_stop(e.time_ns, &format!("{why} stop"), &mut self.peripherals);
        }
        self.tally.event(&mut self.report, e);
    }

    /// The report once the loop has stopped and everything is drained: the
    /// peripherals' figures, and the recording's last episode committed (or, between
    /// evaluation trials, discarded).
    fn finish(mut self) -> SessionReport {
        self.tally.finish(&mut self.report);
        let mut report = self.report;
        let Peripherals { policy, lcm, recorder, evaluation, cameras, campaign, live, .. } = self.peripherals;
        report.live = live.map(|l| l.stats());
        report.cameras = cameras.map(|c| c.stats());
        let evaluation_running = evaluation.as_ref().is_some_and(|e| e.running());
        report.policy = policy.map(|p| p.requester.stats().clone());
        if let Some(l) = lcm {
            report.lcm_published = Some(l.published);
            report.lcm_accepted = Some(l.rejections.accepted.load(std::sync::atomic::Ordering::Relaxed));
            report.lcm_refused = Some(l.rejections.snapshot());
        }
        report.evaluation = evaluation.map(|e| e.report());
        if let Some(mut rec) = recorder {
            let between_campaign_trials = campaign.as_ref().is_some_and(|c| !c.running());
            match report.evaluation.as_ref().map(|_| evaluation_running) {
                // Between evaluation or campaign trials: nothing to keep.
                Some(false) => rec.discard(),
                _ if between_campaign_trials => rec.discard(),
                _ => rec.end_episode(Some(None), "end of the run"),
            }
            report.episodes_recorded = Some(rec.committed);
            report.episodes_dropped = rec.dropped;
            report.recording_error = rec.error;
        }
        report
    }
}

/// The trial the status shows: a campaign's slot, or an evaluation's trial number.
fn trial_text(
    campaign: Option<&crate::campaign::Campaign>,
    evaluation: Option<&crate::operator::EvaluationLog>,
) -> String {
    if let Some(c) = campaign {
        let total = c.state().slots.len();
        return match c.current_slot() {
            Some(s) => {
                let at = c.state().next_pending().map_or(total, |i| i + 1);
                let running = if c.running() { "running" } else { "next" };
                format!("{at} of {total}: {} #{} ({running})", s.task, s.task_trial)
            }
            None => format!("campaign complete ({total} trials)"),
        };
    }
    match evaluation {
        Some(e) => format!(
            "{} {}",
            e.trials.len() + usize::from(e.running()),
            if e.running() { "(running)" } else { "scored" }
        ),
        None => String::new(),
    }
}

/// Runs the loop on this thread (call it after the real-time setup) and everything
/// else on a second one: feeding `script` as chunks, draining records and events,
/// `record` (MCAP). They share only the loop's bounded queues. `after_tick` runs on
/// the loop thread after every tick (the driver's event hand-off); it must not block.
#[allow(clippy::too_many_arguments)]
pub fn run_threaded<R: Robot, P: Pacer>(
    parts: SessionParts<'_, '_, R, P>,
    script: &WaypointScript,
    peripherals: Peripherals<'_>,
    start: JointVector,
    ticks: Option<u64>,
    stop: &AtomicBool,
    mut after_tick: impl FnMut(&mut R),
    mut record: impl FnMut(Option<&TickRecord>, Option<&control::TimedEvent>) + Send,
    status_line: Option<StatusLine>,
) -> SessionReport {
    let SessionParts { cl, client, robot, pacer } = parts;
    let loop_done = AtomicBool::new(false);
    let mut late_ticks = 0;
    let mut ran = 0;
    // With a trial cycle the arms first go to the start pose and the policy starts at "next".
    if (!script.waypoints.is_empty() || peripherals.policy.is_some()) && peripherals.trials.is_none() {
        let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    }
    let mut worker = SessionWorker {
        script,
        peripherals,
        client,
        start,
        step_s: cl.settings().chunk_step_ns as f64 * 1e-9,
        period_ns: cl.settings().period_ns,
        report: SessionReport::default(),
        tally: Tally::default(),
        next_chunk_step: 0,
        last: (0, Source::Hold),
        last_tick: 0,
        sensor_fault_sent_ns: 0,
        status_line,
    };
    let mut report = std::thread::scope(|s| {
        let loop_done = &loop_done;
        let worker = s.spawn(move || {
            let mut idle = false;
            loop {
                let finished = loop_done.load(Ordering::Acquire);
                let mut any = false;
                worker.operator_input();
                while let Some(r) = worker.client.records.dequeue() {
                    any = true;
                    worker.on_record(&r);
                    record(Some(&r), None);
                }
                while let Some(e) = worker.client.events.dequeue() {
                    any = true;
                    worker.on_event(&e);
                    record(None, Some(&e));
                }
                if finished && !any {
                    // One more pass after the loop ended drains what it left.
                    if idle {
                        break;
                    }
                    idle = true;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            worker.finish()
        });
        while !stop.load(Ordering::Relaxed) && ticks.is_none_or(|n| ran < n) {
            let t = pacer.wait_next();
            if t.skipped > 0 {
                late_ticks += 1;
            }
            cl.tick(robot, &t);
            after_tick(robot);
            ran += 1;
        }
        loop_done.store(true, Ordering::Release);
        worker.join().unwrap_or_default()
    });
    report.late_ticks = late_ticks;
    report
}
