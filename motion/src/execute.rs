//! `V_exec` of eq. accept: a timed program executed in the twin through the real
//! control loop in lockstep (500 Hz ticks, the program's 50 Hz targets sent as 50-step
//! action chunks re-planned every 25 steps, as a policy would send them), with the
//! execution-time checks of the paper: the object-gripper relation after the grasp,
//! the transport at designated waypoints (mid-transport and pre-place), and the settled
//! object against the re-grounded place pose and the task's success predicate.
//!
//! A program with a perturbation ([`crate::perturb`]) sends its targets plus the
//! offsets; observers that record labels subtract [`TimedProgram::offset_at`].
//!
//! Demonstrations drive the loop's policy port (the expert plays the policy's part);
//! the episode's data source says it is a demonstration.

use control::{ActionChunk, JointVector, LockstepSession, LoopChannels, LoopSettings, MAX_CHUNK_LEN, TickRecord};
use nalgebra::Isometry3;
use sim_twin::Twin;
use sim_twin::scene::{Relation, TaskSpec};
use sim_twin::success::{self, SuccessReport};

use crate::sequencer::{Segment, TimedProgram};
use crate::validate::{Rejection, Validator};

/// Largest drift of the object in the hand from the planned grasp after the lift, m
/// (a bottle held at mid height pivots a few cm between the pads as it comes off the
/// table; a missed or slipping grasp leaves it on the table, far more).
pub const MAX_GRASP_DRIFT_M: f64 = 0.04;
/// Largest drift at the transport checkpoints, m: a long object turned upright pivots
/// a little between the pads; more than this is a slip on its way out of the hand.
pub const MAX_TRANSPORT_DRIFT_M: f64 = 0.05;
/// Largest distance of the settled object from the re-grounded place pose (plan view), m.
pub const MAX_PLACE_ERROR_M: f64 = 0.05;

/// Farthest any object may have moved by the end of a detour (at the grasp), m: a
/// detour ([`crate::perturb`]) that pushes an object makes a demonstration whose clean
/// labels no longer match the scene its cameras saw. Above the 4-6 mm a clean approach
/// nudges S3-1's bottle by.
pub const MAX_DETOUR_DISTURBANCE_M: f64 = 0.008;

/// Extra 50 Hz steps of holding still, at most, for the object to come to rest (2 s).
pub const SETTLE_EXTRA_STEPS: usize = 100;

/// What an execution did.
#[derive(Clone, Debug, PartialEq)]
pub struct ExecReport {
    /// Control ticks run.
    pub ticks: u64,
    /// Ticks on which the limiter changed the command.
    pub limited_ticks: u64,
    /// The success predicate at the end.
    pub success: SuccessReport,
    /// The loop's events (source changes, rejections), in order.
    pub events: Vec<control::TimedEvent>,
}

/// Something watching every tick (a recorder): the twin after the tick, its record, and
/// the 50 Hz step it belongs to.
pub trait TickObserver {
    /// Called after every tick; an error stops the execution.
    fn observe(&mut self, twin: &Twin, record: &TickRecord, step: usize) -> Result<(), ObserverError>;
}

/// An observer's error (the recorder's I/O errors).
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

impl TickObserver for () {
    fn observe(&mut self, _: &Twin, _: &TickRecord, _: usize) -> Result<(), ObserverError> {
        Ok(())
    }
}

/// Why an execution stopped early for reasons other than a validator.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// An execution-time check failed.
    #[error(transparent)]
    Rejected(#[from] Rejection),
    /// The observer failed (the recorder could not write).
    #[error("recording: {0}")]
    Observer(ObserverError),
    /// The twin refused the loop (a bug, not the demonstration's fault).
    #[error("the twin: {0}")]
    Twin(String),
}

fn in_hand_drift(twin: &Twin, program: &TimedProgram, source: usize) -> f64 {
    let q = sim_twin::Station::arm_joints(&twin.measured_state().position, program.arm);
    let tool: Isometry3<f64> = twin.station().mount(program.arm) * twin.station().model.forward_kinematics(&q, 0.0).tcp;
    let planned = tool * program.tcp_in_object.inverse();
    (twin.object_pose(source).translation.vector - planned.translation.vector).norm()
}

/// The loop driving one program: its chunks go to the policy port (the expert plays
/// the policy's part), every tick goes to the observer.
struct Execution<'p, 'q> {
    session: LockstepSession<'q>,
    program: &'p TimedProgram,
    /// The program's last target, held past its end.
    last: JointVector,
    events: Vec<control::TimedEvent>,
    limited: u64,
}

impl Execution<'_, '_> {
    /// One 50 Hz step: a new chunk every 25 steps (past the end, holding the last
    /// target), then the step's ticks, each drained and shown to the observer.
    fn run_step(&mut self, twin: &mut Twin, step: usize, observer: &mut dyn TickObserver) -> Result<(), ExecError> {
        if step.is_multiple_of(25) {
            let (program, last) = (self.program, self.last);
            let targets: [JointVector; MAX_CHUNK_LEN] = std::array::from_fn(|i| {
                let clean = program.steps.get(step + i).copied().unwrap_or(last);
                let offset = program.offset_at(step + i);
                JointVector(std::array::from_fn(|j| clean[j] + offset[j]))
            });
            let chunk = ActionChunk { start_step: step as u64, len: MAX_CHUNK_LEN as u16, targets };
            let _ = self.session.client.policy_chunks.enqueue(chunk);
        }
        let (events, limited) = (&mut self.events, &mut self.limited);
        self.session.step(twin, |twin, record, client| {
            if record.flags.contains(control::TickFlags::LIMITED) {
                *limited += 1;
            }
            while client.records.dequeue().is_some() {}
            while let Some(e) = client.events.dequeue() {
                events.push(e);
            }
            observer.observe(twin, record, step).map_err(ExecError::Observer)?;
            Ok::<_, ExecError>(true)
        })?;
        Ok(())
    }
}

/// A detour is checked where it has faded out (the grasp): no object may have moved
/// more than [`MAX_DETOUR_DISTURBANCE_M`] from `poses_at_start`.
fn check_detour(twin: &Twin, poses_at_start: &[Isometry3<f64>]) -> Result<(), Rejection> {
    for (i, start) in poses_at_start.iter().enumerate() {
        let moved = (twin.object_pose(i).translation.vector - start.translation.vector).norm();
        if moved > MAX_DETOUR_DISTURBANCE_M {
            let name = &twin.scene().spec.objects[i].name;
            return Err(Rejection::new(
                Validator::Exec,
                format!("detour: the perturbed reach moved the {name} {moved:.3} m before the grasp"),
            ));
        }
    }
    Ok(())
}

/// After the lift: the object rose with the hand, the fingers still touch it, and it
/// sits near the planned grasp.
fn check_lift(twin: &Twin, program: &TimedProgram, source: usize, start_z: f64) -> Result<(), Rejection> {
    let rise = twin.object_pose(source).translation.z - start_z;
    let wanted = 0.5 * program.lift_m;
    let touching = twin.fingers_touch(program.arm, source);
    if rise < wanted || !touching {
        let why = if touching {
            format!("grasp: the object rose {rise:.3} m with the lift (at least {wanted:.3} m wanted)")
        } else {
            format!("grasp: the object rose {rise:.3} m with the lift and the fingers no longer touch it")
        };
        return Err(Rejection::new(Validator::Exec, why));
    }
    let drift = in_hand_drift(twin, program, source);
    if drift > MAX_GRASP_DRIFT_M {
        return Err(Rejection::new(
            Validator::Exec,
            format!("grasp: the object sits {drift:.3} m off the planned grasp"),
        ));
    }
    Ok(())
}

/// At a transport checkpoint (`at`): still in the hand, near the grasp.
fn check_transport(twin: &Twin, program: &TimedProgram, source: usize, at: &str) -> Result<(), Rejection> {
    let drift = in_hand_drift(twin, program, source);
    if drift > MAX_TRANSPORT_DRIFT_M || !twin.fingers_touch(program.arm, source) {
        return Err(Rejection::new(
            Validator::Exec,
            format!("transport: at {at} the object is {drift:.3} m off the grasp"),
        ));
    }
    Ok(())
}

/// The settled scene: the task's success predicate, and for a place on top the
/// object near the re-grounded place pose.
fn check_settled(
    twin: &Twin,
    program: &TimedProgram,
    task: &TaskSpec,
    source: usize,
) -> Result<SuccessReport, Rejection> {
    let report = success::check(twin, task);
    if !report.success {
        return Err(Rejection::new(Validator::Exec, format!("settled: {}", report.reason)));
    }
    let settled = twin.object_pose(source).translation.vector;
    let want = program.place_pose.translation.vector;
    let off = (settled.xy() - want.xy()).norm();
    // Upright inserts tip over inside the container; their place error is not planar.
    if task.relation == Relation::OnTopOf && off > MAX_PLACE_ERROR_M {
        return Err(Rejection::new(Validator::Exec, format!("settled {off:.3} m from the re-grounded place pose")));
    }
    Ok(report)
}

/// Runs `program` for `task` (source object `source`) on `twin` from its current state.
/// Every tick goes to `observer`. Execution checks reject with [`Validator::Exec`].
pub fn execute(
    twin: &mut Twin,
    settings: &LoopSettings,
    program: &TimedProgram,
    task: &TaskSpec,
    source: usize,
    observer: &mut dyn TickObserver,
) -> Result<ExecReport, ExecError> {
    let Some(&last) = program.steps.last() else { return Err(ExecError::Twin("an empty program".into())) };
    let mut channels = Box::new(LoopChannels::new());
    let (session, _) =
        LockstepSession::start(twin, settings.clone(), &mut channels).map_err(|e| ExecError::Twin(e.to_string()))?;
    let mut run = Execution { session, program, last, events: Vec::new(), limited: 0 };
    run.session.start_policy();
    let start_z = twin.object_pose(source).translation.z;
    let n = program.steps.len();
    let lifted_at = program.segment(Segment::Lift).map(|p| p.steps.1);
    let detour_end = program.perturbation.iter().rposition(|v| v.0.iter().any(|x| *x != 0.0)).map(|s| s + 1);
    let poses_at_start: Vec<_> = match detour_end {
        Some(_) => (0..twin.scene().spec.objects.len()).map(|i| twin.object_pose(i)).collect(),
        None => Vec::new(),
    };
    let transport = program.segment(Segment::Transport).map(|p| ((p.steps.0 + p.steps.1) / 2, p.steps.1));
    for step in 0..n {
        run.run_step(twin, step, observer)?;
        if Some(step) == detour_end {
            check_detour(twin, &poses_at_start)?;
        }
        if Some(step) == lifted_at {
            check_lift(twin, program, source, start_z)?;
        }
        if let Some((mid, end)) = transport
            && (step == mid || step == end)
        {
            check_transport(twin, program, source, if step == mid { "mid-transport" } else { "pre-place" })?;
        }
    }
    // Let the object come to rest (it may rock after the release) before judging:
    // hold the last target up to SETTLE_EXTRA_STEPS more steps.
    let rest = twin.scene().spec.success.rest_speed;
    for extra in 0..SETTLE_EXTRA_STEPS {
        if twin.object_velocity(source).norm() <= rest {
            break;
        }
        run.run_step(twin, n + extra, observer)?;
    }
    let report = check_settled(twin, program, task, source)?;
    let ticks = run.session.ticks();
    Ok(ExecReport { ticks, limited_ticks: run.limited, success: report, events: run.events })
}
