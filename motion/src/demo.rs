//! Validated expert demonstrations (paper sec. 3.2): per subtask a stored program made
//! once on the nominal scene; per attempt a reset, the program re-grounded and planned
//! sequentially from the measured joint state, the three planning validators, one
//! repair (a fresh program on the measured scene, with the task's arm or else the
//! other) if one says no, and execution in the twin (optionally with the reach
//! perturbed, [`DemoGenerator::with_perturbation`]). Kept only if all four validators of
//! eq. accept pass.
//!
//! An attempt depends only on its scene, task, seed and reset ranges, so attempts run
//! in any order on any number of threads with the same results, and an accepted one
//! can be replayed bit for bit (with a recorder watching) from its timed program.

use std::collections::BTreeMap;

use control::{Arm, JointLimits, LoopSettings};
use sim_twin::model::ArmModel;
use sim_twin::reset_sampler::{ResetRange, ResetSample};
use sim_twin::{Scene, Station, Twin};

use crate::authoring;
use crate::collision::CollisionWorld;
use crate::execute::{self, ExecError, ExecReport, TickObserver};
use crate::perturb::ReachPerturbation;
use crate::program::{Program, ProgramError};
use crate::sequencer::{Sequencer, TimedProgram};
use crate::tasks::{self, CompiledTask};
use crate::validate::{self, GeometricReviewer, Rejection, RouteReview, RouteReviewer, Validator};

/// The seed of attempt `k` of task `task` (the twin's reset seeds live with its sampler).
pub use sim_twin::reset_sampler::attempt_seed;

/// Fresh programs (grasps) a repair tries.
pub const REPAIR_PROGRAMS: usize = 4;

/// How far, m, the arm that holds during a correction must be from the object: nearer,
/// it stands aside first ([`DemoGenerator::plan_correction`]).
pub const HOLD_CLEAR_M: f64 = 0.01;

/// Why a generator could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The twin could not be built.
    #[error("the twin: {0}")]
    Twin(#[from] sim_twin::TwinError),
    /// A task could not be compiled.
    #[error(transparent)]
    Compile(#[from] tasks::CompileError),
    /// No such task in the scene.
    #[error("no task {0:?} in the scene (tasks: {1})")]
    UnknownTask(String, String),
}

/// One attempt's result.
#[derive(Clone, Debug)]
pub struct Attempt {
    /// Task id.
    pub task: String,
    /// Seed of the reset (and of the planner).
    pub seed: u64,
    /// The reset draw.
    pub reset: ResetSample,
    /// True when the stored program failed a planning validator and a fresh one was made.
    pub repaired: bool,
    /// What the stored program's validation said when it was repaired or rejected.
    pub stored_rejection: Option<Rejection>,
    /// The timed program that ran (or was rejected).
    pub program: Option<TimedProgram>,
    /// `Ok` with the execution report when accepted; the rejection otherwise.
    pub outcome: Result<ExecReport, Rejection>,
    /// Planning time, s (CPU of this attempt's thread).
    pub planning_s: f64,
    /// Execution time, s.
    pub execution_s: f64,
}

impl Attempt {
    /// True when kept.
    pub fn accepted(&self) -> bool {
        self.outcome.is_ok()
    }
}

/// Generates demonstrations of a scene's subtasks.
pub struct DemoGenerator {
    scene: Scene,
    station: Station,
    settings: LoopSettings,
    model: ArmModel,
    tasks: Vec<CompiledTask>,
    programs: Vec<Result<Program, ProgramError>>,
    reviewer: Box<dyn RouteReviewer>,
    /// Whether an attempt whose stored program fails on its reset is repaired.
    repair_attempts: bool,
    /// The detour an attempt's reach executes with, if any (labels stay clean).
    perturbation: Option<ReachPerturbation>,
}

/// Reset ranges that pin every group of `scene` at its nominal pose.
pub fn nominal_ranges(scene: &Scene) -> BTreeMap<String, ResetRange> {
    scene
        .spec
        .reset_groups
        .iter()
        .map(|g| (g.name.clone(), ResetRange { x: [0.0, 0.0], y: [0.0, 0.0], yaw: [0.0, 0.0] }))
        .collect()
}

impl DemoGenerator {
    /// Compiles the scene's tasks and makes each one's program on the nominal scene.
    /// A task without a program still has attempts (each makes a fresh one).
    pub fn new(scene: Scene, station: Station, settings: LoopSettings) -> Result<DemoGenerator, DemoError> {
        Self::for_task(scene, station, settings, None)
    }

    /// As [`DemoGenerator::new`], making the stored program of task `only` alone (the
    /// others then have none, and their attempts fail planning): quicker to set up.
    pub fn for_task(
        scene: Scene,
        station: Station,
        settings: LoopSettings,
        only: Option<&str>,
    ) -> Result<DemoGenerator, DemoError> {
        let nominal = Twin::with_ranges(scene.clone(), station.clone(), 0, &nominal_ranges(&scene))?;
        let model = authoring::planning_model(&station.model, &settings.limits);
        let tasks = tasks::compile(&nominal)?;
        if let Some(id) = only
            && !tasks.iter().any(|t| t.id.eq_ignore_ascii_case(id))
        {
            return Err(DemoError::UnknownTask(
                id.into(),
                tasks.iter().map(|t| t.id.as_str()).collect::<Vec<_>>().join(", "),
            ));
        }
        let programs = tasks.iter().map(|t| Err(ProgramError::NotMade(t.id.clone()))).collect();
        let mut generator = DemoGenerator {
            scene,
            station,
            settings,
            model,
            tasks,
            programs,
            reviewer: Box::new(GeometricReviewer::default()),
            repair_attempts: true,
            perturbation: None,
        };
        let world = CollisionWorld::from_twin(&nominal);
        for index in 0..generator.tasks.len() {
            if only.is_some_and(|id| !generator.tasks[index].id.eq_ignore_ascii_case(id)) {
                continue;
            }
            let (task, made) = generator.nominal_program(&nominal, &world, index)?;
            generator.tasks[index] = task;
            generator.programs[index] = made;
        }
        Ok(generator)
    }

    /// The stored program of task `index` and the task with the arm that does it. The
    /// arm that reaches above both ends may still miss the place pose: then the other
    /// arm does the task if it can; the other arm at the nominal approach heights goes
    /// before this arm at lowered ones. A program is stored only if it also passes
    /// execution on the nominal scene (the fourth validator: a grasp that plans but
    /// does not hold is no program to re-ground); when none does, the first that
    /// planned is kept (attempts then validate it on their resets, and repair). The
    /// error said is this arm's with every approach.
    fn nominal_program(
        &self,
        nominal: &Twin,
        world: &CollisionWorld,
        index: usize,
    ) -> Result<(CompiledTask, Result<Program, ProgramError>), DemoError> {
        let own = self.tasks[index].clone();
        let mut other = own.clone();
        other.arm = own.arm.other();
        let mut own_error = None;
        let mut first_planned = None;
        for approach in authoring::Approach::ALL {
            for (k, candidate) in [&own, &other].into_iter().enumerate() {
                match authoring::make_program(nominal, &self.model, world, candidate, &[approach]) {
                    Ok(p) => {
                        if self.executes_on_nominal(index, &p)? {
                            return Ok((candidate.clone(), Ok(p)));
                        }
                        first_planned.get_or_insert((candidate.clone(), p));
                    }
                    Err(e) if k == 0 => own_error = Some(e),
                    Err(_) => {}
                }
            }
        }
        Ok(match first_planned {
            Some((task, p)) => (task, Ok(p)),
            None => (own, Err(own_error.unwrap_or_else(|| ProgramError::NotMade(self.tasks[index].id.clone())))),
        })
    }

    /// True when `program` of task `index` passes every validator, execution included,
    /// on the nominal scene.
    fn executes_on_nominal(&self, index: usize, program: &Program) -> Result<bool, DemoError> {
        let mut twin = self.twin(0, &nominal_ranges(&self.scene))?;
        Ok(self.plan_checked(&twin, program, 0).is_ok_and(|timed| self.run(&mut twin, index, &timed, &mut ()).is_ok()))
    }

    /// Rejects an attempt whose stored program fails on its reset instead of repairing
    /// it, so that every demonstration keeps the stored program's arm and grasp (one mode
    /// for a regressor to learn; on S3-1 the repairs beyond +1 cm of the bottle's reset
    /// take another grasp or the left arm), at the price of the resets only a repair
    /// covers. Corrections ([`Self::plan_correction`]) still repair.
    pub fn without_repair(mut self) -> Self {
        self.repair_attempts = false;
        self
    }

    /// Executes every attempt's reach with a DART-style detour drawn from its seed
    /// ([`crate::perturb`]): the program's targets stay the labels, the arm runs off
    /// them and back, and the attempt is validated as it ran. Stored programs and
    /// corrections are never perturbed.
    pub fn with_perturbation(mut self, perturbation: ReachPerturbation) -> Self {
        self.perturbation = (perturbation.sigma_rad > 0.0).then_some(perturbation);
        self
    }

    /// Uses another route reviewer (`V_view`).
    pub fn with_reviewer(mut self, reviewer: Box<dyn RouteReviewer>) -> Self {
        self.reviewer = reviewer;
        self
    }

    /// The compiled tasks.
    pub fn tasks(&self) -> &[CompiledTask] {
        &self.tasks
    }

    /// The stored program of task `index`, or why there is none.
    pub fn program(&self, index: usize) -> &Result<Program, ProgramError> {
        &self.programs[index]
    }

    /// The index of task `id`.
    pub fn task_index(&self, id: &str) -> Result<usize, DemoError> {
        self.tasks.iter().position(|t| t.id.eq_ignore_ascii_case(id)).ok_or_else(|| {
            DemoError::UnknownTask(id.into(), self.tasks.iter().map(|t| t.id.as_str()).collect::<Vec<_>>().join(", "))
        })
    }

    /// The loop settings executions use.
    pub fn settings(&self) -> &LoopSettings {
        &self.settings
    }

    /// A fresh twin reset with `seed` inside `ranges` (the scene's where not given).
    pub fn twin(&self, seed: u64, ranges: &BTreeMap<String, ResetRange>) -> Result<Twin, sim_twin::TwinError> {
        Twin::with_ranges(self.scene.clone(), self.station.clone(), seed, ranges)
    }

    /// Plans and checks `program` on `twin` as it is: sequencing, `V_mesh`, `V_view`, `V_motion`.
    fn plan_checked(&self, twin: &Twin, program: &Program, seed: u64) -> Result<TimedProgram, Rejection> {
        let world = CollisionWorld::from_twin(twin);
        self.plan_checked_in(twin, &world, Sequencer::start_pose(twin, program.arm), program, seed)
    }

    /// [`Self::plan_checked`] in `world`, the other arm holding `home`'s entries for it
    /// (where `world` has it).
    fn plan_checked_in(
        &self,
        twin: &Twin,
        world: &CollisionWorld,
        home: control::JointVector,
        program: &Program,
        seed: u64,
    ) -> Result<TimedProgram, Rejection> {
        let arm = program.arm;
        let q_now = Station::arm_joints(&twin.measured_state().position, arm);
        let sequencer = Sequencer { model: &self.model, world, mount: *twin.station().mount(arm), home, seed };
        let timed = sequencer
            .sequence(twin, program, &q_now)
            .map_err(|e| Rejection::new(Validator::Planning, e.to_string()))?;
        let task = &program.task;
        validate::swept_object(twin, world, &timed, task.source, task.target)?;
        let poses = validate::carried_poses(twin, &timed);
        let review = RouteReview { poses: &poses, start: twin.object_pose(task.source), place: timed.place_pose };
        self.reviewer.review(&review).map_err(|why| Rejection::new(Validator::View, why))?;
        let limits: &JointLimits = &self.settings.limits;
        validate::motion(world, &timed, limits, &twin.scene().spec.objects[task.source].name)?;
        Ok(timed)
    }

    /// Collaborative Error Correction's planning (paper sec. 3.3.2) on `twin` paused where
    /// a policy left it: the stored program re-grounded to the objects' current poses
    /// (eq. recovery_grasp: every grasp waypoint follows `T_o^cur (T_o^0)^-1`) and
    /// sequenced from the current joint state, then fresh grasp candidates in their
    /// deterministic screening order; the first that passes the planning, mesh, view and
    /// motion validators wins. The twin is borrowed immutably: probing never advances the
    /// simulation. Returns the plan and how many candidates were probed.
    ///
    /// With `stand_aside`, the arm that would hold stands aside first when it is within
    /// [`HOLD_CLEAR_M`] of the source, and as the last resort when no plan passes with it
    /// held ([`Self::plan_standing_aside`]).
    pub fn plan_correction(
        &self,
        twin: &Twin,
        index: usize,
        seed: u64,
        stand_aside: bool,
    ) -> Result<(TimedProgram, usize), Rejection> {
        let task = &self.tasks[index];
        let probed = 1;
        // An arm in touch with the object would hold it back while the other grasps it,
        // which no validator models: that arm does not hold, it stands aside.
        // Built only when standing aside is on: off, every arm may hold.
        let world = stand_aside.then(|| CollisionWorld::from_twin(twin));
        let measured = twin.measured_state().position;
        let source_name = &twin.scene().spec.objects[task.source].name;
        let may_hold = |arm: Arm| {
            world.as_ref().is_none_or(|world| {
                let q = Station::arm_joints(&measured, arm);
                world.clearance_to(arm, &q, measured[arm.offset() + 6].clamp(0.0, 1.0), source_name) > HOLD_CLEAR_M
            })
        };
        let stored = self.programs[index].as_ref().map_err(|e| Rejection::new(Validator::Planning, e.to_string()));
        let first = stored.and_then(|p| {
            if may_hold(p.arm.other()) {
                self.plan_checked(twin, p, seed)
            } else {
                Err(Rejection::new(
                    Validator::Planning,
                    format!("the {:?} arm touches the {source_name}", p.arm.other()),
                ))
            }
        });
        let Err(rejection) = first else { return first.map(|t| (t, probed)) };
        let arms: Vec<Arm> = [task.arm, task.arm.other()].into_iter().filter(|a| may_hold(a.other())).collect();
        let (fresh, tried, fresh_rejection) = self.repair(twin, task, &arms, seed);
        if let Some(timed) = fresh {
            return Ok((timed, probed + tried));
        }
        // Say how the fresh grasps failed too: for an object the policy knocked over
        // the stored grasp cannot be the whole story.
        let mut detail = rejection.detail.clone();
        if let Some(fresh) = fresh_rejection {
            detail += &format!("; fresh grasps failed too, the last: {fresh}");
        }
        if !stand_aside {
            return Err(Rejection::new(rejection.validator, detail));
        }
        match self.plan_standing_aside(twin, index, seed) {
            (Some(timed), aside_tried, _) => Ok((timed, probed + tried + aside_tried)),
            (None, _, Some(aside)) => Err(Rejection::new(
                rejection.validator,
                format!("{detail}; with the other arm moved home first: {aside}"),
            )),
            (None, _, None) => Err(Rejection::new(rejection.validator, detail)),
        }
    }

    /// A correction's last resort: the arm that would hold stands aside first. For each
    /// arm that could do task `index` (the task's, then the other), when the other one
    /// stands away from its home (a policy left it reaching), a planned motion takes that
    /// one up out of contact and home ([`Sequencer::stand_aside`]); then the stored
    /// program (the task's arm only) and fresh ones are planned in the world where it
    /// stands at home, open. The first that passes, the motion aside prepended
    /// ([`TimedProgram::after_standing_aside`]); how many were probed; the last failure.
    fn plan_standing_aside(
        &self,
        twin: &Twin,
        index: usize,
        seed: u64,
    ) -> (Option<TimedProgram>, usize, Option<Rejection>) {
        let task = &self.tasks[index];
        let world_now = CollisionWorld::from_twin(twin);
        let station = twin.station();
        let measured = twin.measured_state().position;
        let mut probed = 0;
        let mut last = None;
        for arm in [task.arm, task.arm.other()] {
            let aside_arm = arm.other();
            // The arm that will move holds still where it is while the other steps aside.
            let mut hold = twin.targets();
            let o = arm.offset();
            hold.0[o..o + 6].copy_from_slice(&Station::arm_joints(&measured, arm));
            let sequencer =
                Sequencer { model: &self.model, world: &world_now, mount: *station.mount(aside_arm), home: hold, seed };
            let q_home = Station::arm_joints(&station.home, aside_arm);
            let q_aside = Station::arm_joints(&measured, aside_arm);
            let aside = match sequencer.stand_aside(aside_arm, &q_aside, &q_home) {
                Ok(Some(aside)) => aside,
                Ok(None) => continue,
                Err(e) => {
                    last = Some(Rejection::new(Validator::Planning, format!("{aside_arm:?} arm aside: {e}")));
                    continue;
                }
            };
            let world = world_now.with_arm_at(aside_arm, &q_home, 1.0);
            let mut home = station.home;
            home[aside_arm.offset() + 6] = 1.0;
            let moving = CompiledTask { arm, ..task.clone() };
            let mut candidates: Vec<Program> = Vec::new();
            if let Ok(stored) = &self.programs[index]
                && stored.arm == arm
            {
                candidates.push(stored.clone());
            }
            match authoring::make_programs(twin, &self.model, &world, &moving, REPAIR_PROGRAMS) {
                Ok(fresh) => candidates.extend(fresh),
                Err(e) => last = Some(Rejection::new(Validator::Planning, format!("{arm:?} arm: {e}"))),
            }
            for p in &candidates {
                probed += 1;
                match self.plan_checked_in(twin, &world, home, p, seed) {
                    Ok(timed) => return (Some(timed.after_standing_aside(aside)), probed, None),
                    Err(e) => last = Some(Rejection::new(e.validator, format!("{arm:?} arm: {}", e.detail))),
                }
            }
        }
        (None, probed, last)
    }

    /// Fresh programs (other grasps) of `task` on `twin` as it is, revalidated: up to
    /// [`REPAIR_PROGRAMS`] with each of `arms` in turn (the task's, then the other: a
    /// reset can put the source beyond the task arm's reach, not the other's). The first that
    /// passes the planning validators, how many were probed, and the last failure (the
    /// other arm's, when neither made a program: "no grasp passed screening (...)").
    fn repair(
        &self,
        twin: &Twin,
        task: &CompiledTask,
        arms: &[Arm],
        seed: u64,
    ) -> (Option<TimedProgram>, usize, Option<Rejection>) {
        let world = CollisionWorld::from_twin(twin);
        let mut probed = 0;
        let mut last = None;
        for &arm in arms {
            let task = CompiledTask { arm, ..task.clone() };
            let fresh = match authoring::make_programs(twin, &self.model, &world, &task, REPAIR_PROGRAMS) {
                Ok(fresh) => fresh,
                Err(e) => {
                    last = Some(Rejection::new(Validator::Planning, format!("{arm:?} arm: {e}")));
                    continue;
                }
            };
            for p in &fresh {
                probed += 1;
                match self.plan_checked(twin, p, seed) {
                    Ok(timed) => return (Some(timed), probed, None),
                    Err(e) => last = Some(Rejection::new(e.validator, format!("{arm:?} arm: {}", e.detail))),
                }
            }
        }
        (None, probed, last)
    }

    /// One attempt at task `index` with reset `seed` inside `ranges`.
    pub fn attempt(
        &self,
        index: usize,
        seed: u64,
        ranges: &BTreeMap<String, ResetRange>,
    ) -> Result<Attempt, DemoError> {
        let task = &self.tasks[index];
        let mut twin = self.twin(seed, ranges)?;
        let reset = twin.reset_sample().clone();
        let t0 = std::time::Instant::now();
        let mut repaired = false;
        let nominal = self.programs[index].as_ref().map_err(|e| Rejection::new(Validator::Planning, e.to_string()));
        let mut planned = nominal.and_then(|p| self.plan_checked(&twin, p, seed));
        let stored_rejection = planned.as_ref().err().cloned();
        if planned.is_err() && self.repair_attempts {
            // Repair: fresh programs on the measured scene, revalidated; the first that
            // passes wins, else the stored program's rejection stands.
            if let (Some(timed), ..) = self.repair(&twin, task, &[task.arm, task.arm.other()], seed) {
                planned = Ok(timed);
                repaired = true;
            }
        }
        let planning_s = t0.elapsed().as_secs_f64();
        let t1 = std::time::Instant::now();
        let (program, outcome) = match planned {
            Err(rejection) => (None, Err(rejection)),
            Ok(mut timed) => {
                if let Some(p) = &self.perturbation {
                    timed.perturbation = p.offsets(&timed, seed);
                }
                let outcome = self.run(&mut twin, index, &timed, &mut ());
                (Some(timed), outcome)
            }
        };
        Ok(Attempt {
            task: task.id.clone(),
            seed,
            reset,
            repaired,
            stored_rejection,
            program,
            outcome,
            planning_s,
            execution_s: t1.elapsed().as_secs_f64(),
        })
    }

    fn run(
        &self,
        twin: &mut Twin,
        index: usize,
        timed: &TimedProgram,
        observer: &mut dyn TickObserver,
    ) -> Result<ExecReport, Rejection> {
        let (spec, source) = self.task_spec(index);
        match execute::execute(twin, &self.settings, timed, spec, source, observer) {
            Ok(r) => Ok(r),
            Err(ExecError::Rejected(r)) => Err(r),
            Err(e) => Err(Rejection::new(Validator::Exec, e.to_string())),
        }
    }

    /// The scene's definition of task `index` and its source object.
    fn task_spec(&self, index: usize) -> (&sim_twin::scene::TaskSpec, usize) {
        let task = &self.tasks[index];
        // Compiled from these tasks, so it is there; by index, as `compile` keeps the order.
        (&self.scene.spec.tasks[index], task.source)
    }

    /// Replays an accepted attempt bit for bit with `observer` watching every tick.
    pub fn replay(
        &self,
        attempt: &Attempt,
        ranges: &BTreeMap<String, ResetRange>,
        observer: &mut dyn TickObserver,
    ) -> Result<(Twin, Result<ExecReport, ExecError>), DemoError> {
        let index = self.task_index(&attempt.task)?;
        let mut twin = self.twin(attempt.seed, ranges)?;
        let Some(timed) = attempt.program.as_ref() else {
            let r = Rejection::new(Validator::Planning, "the attempt has no program to replay");
            return Ok((twin, Err(ExecError::Rejected(r))));
        };
        let (spec, source) = self.task_spec(index);
        let result = execute::execute(&mut twin, &self.settings, timed, spec, source, observer);
        Ok((twin, result))
    }
}
