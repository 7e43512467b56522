//! `embodirsi workflow ...` (the supervisor's operations for people without an agent)
//! and `embodirsi supervise` (the same over MCP, for an agent).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use supervisor::{Event, SkillStatus, Supervisor, WorkflowSpec};

use super::emit;

#[derive(clap::Subcommand, Debug)]
pub enum WorkflowCmd {
    /// Makes a run folder for a workflow: from a `workflow.toml` (--spec), or the default
    /// budgets for a scene (--scene), written to the folder's workflow.toml. Refused when
    /// the folder holds another workflow.
    Init(InitArgs),
    /// Where every skill to the boundary stands (valid, running, pending, failed,
    /// invalid, with why), its artifacts validated now; one JSON line last.
    Plan(RunArgs),
    /// Runs the workflow to the boundary: the earliest skill that is not valid first (a
    /// repair keeps the valid ones before it); reattaches to jobs a previous supervisor
    /// left running. Exits non-zero when a skill fails.
    Run(RunArgs),
    /// Every job of the run, with its state and exit code; one JSON line last.
    Jobs(DirArgs),
    /// The end of a job's log.
    Log(LogArgs),
    /// Cancels a running job (SIGTERM to its processes).
    Cancel(JobArgs),
    /// The wrapper a job runs under (started by the supervisor, not by hand).
    #[command(hide = true)]
    JobExec(JobExecArgs),
    /// An external trainer's `train` job (started by the supervisor): the training
    /// command, then the probe of the checkpoint it wrote.
    #[command(hide = true)]
    ExternalTrain(ExternalTrainArgs),
}

#[derive(clap::Args, Debug)]
pub struct ExternalTrainArgs {
    /// The checkpoint folder the trainer writes.
    #[arg(long)]
    pub(crate) checkpoint: PathBuf,
    /// Where the probe's record goes.
    #[arg(long)]
    pub(crate) record: PathBuf,
    /// The probe observation's instruction.
    #[arg(long)]
    pub(crate) prompt: String,
    /// The policy server that serves the checkpoint, as a JSON argv with `{checkpoint}`
    /// and `{port}`; without it the checkpoint is loaded as the built-in policy.
    #[arg(long)]
    pub(crate) server: Option<String>,
    /// The training command.
    #[arg(last = true, required = true, num_args = 1..)]
    pub(crate) argv: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct DirArgs {
    /// The run folder (its supervisor.db holds the workflow and the jobs).
    #[arg(long)]
    pub(crate) run: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct InitArgs {
    #[command(flatten)]
    pub(crate) dir: DirArgs,
    /// A workflow.toml (scene, task, seed, rounds, and the [scene_check], [motion],
    /// [train], [eval] and [round] tables; `supervisor::spec` documents every field).
    #[arg(long, value_name = "FILE", conflicts_with = "scene")]
    pub(crate) spec: Option<PathBuf>,
    /// A scene (s1, s2, s3 or a scene TOML file), with the default budgets.
    #[arg(long, required_unless_present = "spec")]
    pub(crate) scene: Option<String>,
    /// With --scene: only this subtask.
    #[arg(long, requires = "scene")]
    pub(crate) task: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub(crate) dir: DirArgs,
    /// The last skill to run: scene, config, grasp, capture, motion, train or eval of R0; rK/KIND of round K of
    /// the RSI loop (rollouts, attribute, motion, data, value, annotate, train, eval; e.g.
    /// r1/eval); static/rK/KIND of the static baseline's (motion, data, value, annotate,
    /// train, eval); or compare. A run covers R0, the boundary's arm up to it and what it
    /// reads. Default: the workflow's goal (compare after rounds, R0's eval without).
    #[arg(long)]
    pub(crate) to: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct JobArgs {
    #[command(flatten)]
    pub(crate) dir: DirArgs,
    /// The job's id (`workflow jobs` lists them).
    #[arg(long)]
    pub(crate) job: i64,
}

#[derive(clap::Args, Debug)]
pub struct LogArgs {
    #[command(flatten)]
    pub(crate) job: JobArgs,
    /// At most this many bytes from the end.
    #[arg(long, default_value_t = 16_384)]
    pub(crate) max_bytes: usize,
}

#[derive(clap::Args, Debug)]
pub struct JobExecArgs {
    /// The job's folder.
    #[arg(long)]
    pub(crate) job_dir: PathBuf,
    /// A policy server to start first, as a JSON argv.
    #[arg(long)]
    pub(crate) server: Option<String>,
    /// The skill's command.
    #[arg(last = true, required = true, num_args = 1..)]
    pub(crate) argv: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct SuperviseArgs {
    #[command(flatten)]
    pub(crate) dir: DirArgs,
    /// Serve streamable HTTP at this loopback address (`http://ADDR/mcp`; port 0 picks a
    /// free one, printed on stderr) instead of stdio; needs --token-file.
    #[arg(long, value_name = "ADDR", requires = "token_file")]
    pub(crate) http: Option<std::net::SocketAddr>,
    /// The bearer token every HTTP request must carry (`Authorization: Bearer ...`): a
    /// file of one line that only its owner may read.
    #[arg(long, value_name = "FILE")]
    pub(crate) token_file: Option<PathBuf>,
}

fn program() -> Result<PathBuf> {
    std::env::current_exe().context("the path of this program (the skills' jobs run it)")
}

fn table(plan: &[SkillStatus]) -> String {
    let w = plan.iter().map(|r| r.skill.name().len() + 1).max().unwrap_or(0).max(13);
    let mut out = format!("{:<w$}{:<10}{:>6}  detail\n", "skill", "status", "job");
    for row in plan {
        let job = row.job.map(|j| j.to_string()).unwrap_or_else(|| "-".into());
        let status =
            serde_json::to_value(row.status).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
        out += &format!("{:<w$}{:<10}{:>6}  {}\n", row.skill.name(), status, job, row.detail.as_deref().unwrap_or(""));
    }
    out
}

pub(crate) fn describe(event: &Event) -> String {
    match event {
        Event::Started(j) => {
            format!("job {} ({}) started; log: {}", j.id, j.skill, supervisor::job::log_path(&j.dir).display())
        }
        Event::Ended(j) => format!(
            "job {} ({}) {:?}{}",
            j.id,
            j.skill,
            j.state,
            j.detail.as_ref().map(|d| format!(": {d}")).unwrap_or_default()
        ),
        Event::Reconciled(j, what) => format!("job {} ({}) {what}", j.id, j.skill),
    }
}

/// `--to`, checked against the workflow; its goal when absent.
fn boundary(sup: &Supervisor, args: &RunArgs) -> Result<supervisor::SkillId> {
    Ok(match &args.to {
        Some(name) => sup.skill(name).context("--to")?,
        None => sup.goal(),
    })
}

fn open(run: &Path) -> Result<Supervisor> {
    let (sup, events) = Supervisor::open(run, &program()?)?;
    for e in &events {
        eprintln!("{}", describe(e));
    }
    Ok(sup)
}

/// A job's `--server`: a JSON argv.
fn server_argv(json: Option<&str>) -> Result<Option<Vec<String>>> {
    json.map(|j| serde_json::from_str(j).context("--server: a JSON argv")).transpose()
}

pub fn workflow(which: &WorkflowCmd) -> Result<bool> {
    match which {
        WorkflowCmd::Init(args) => {
            let spec = match (&args.spec, &args.scene) {
                (Some(file), _) => {
                    let text = std::fs::read_to_string(file).with_context(|| format!("--spec {}", file.display()))?;
                    WorkflowSpec::from_toml(&text, file)?
                }
                (None, Some(scene)) => WorkflowSpec { task: args.task.clone(), ..WorkflowSpec::new(scene) },
                (None, None) => bail!("--spec or --scene is needed"),
            };
            let (sup, _) = Supervisor::create(&args.dir.run, &spec, &program()?)?;
            emit(table(&sup.plan(sup.goal())?).trim_end());
            emit(&format!("workflow: {}", args.dir.run.join(supervisor::engine::WORKFLOW_FILE).display()));
            Ok(true)
        }
        WorkflowCmd::Plan(args) => {
            let sup = open(&args.dir.run)?;
            let plan = sup.plan(boundary(&sup, args)?)?;
            emit(table(&plan).trim_end());
            emit(&serde_json::to_string(&plan)?);
            Ok(true)
        }
        WorkflowCmd::Run(args) => {
            let mut sup = open(&args.dir.run)?;
            let boundary = boundary(&sup, args)?;
            let plan = sup.run_to(boundary, &mut |e| eprintln!("{}", describe(e)))?;
            let compare = supervisor::SkillId::COMPARE.dir(&args.dir.run).join("report.md");
            if plan.iter().any(|r| r.skill == supervisor::SkillId::COMPARE) {
                let md = std::fs::read_to_string(&compare).with_context(|| format!("{}", compare.display()))?;
                eprintln!("{}\nthe rounds compared: {}", md.trim_end(), compare.display());
            }
            emit(table(&plan).trim_end());
            emit(&serde_json::to_string(&plan)?);
            Ok(true)
        }
        WorkflowCmd::Jobs(args) => {
            let jobs = open(&args.run)?.jobs()?;
            for j in &jobs {
                let code = j.exit_code.map(|c| c.to_string()).unwrap_or_else(|| "-".into());
                emit(&format!(
                    "{:>4}  {:<17} {:<10} exit {code:<4} {}",
                    j.id,
                    j.skill.name(),
                    format!("{:?}", j.state),
                    j.detail.as_deref().unwrap_or("")
                ));
            }
            emit(&serde_json::to_string(&jobs)?);
            Ok(true)
        }
        WorkflowCmd::Log(args) => {
            let job = open(&args.job.dir.run)?.job(args.job.job)?;
            print!("{}", supervisor::job::log_tail(&job.dir, args.max_bytes)?);
            Ok(true)
        }
        WorkflowCmd::Cancel(args) => {
            let job = open(&args.dir.run)?.cancel(args.job)?;
            emit(&format!("job {} ({}): {:?}", job.id, job.skill, job.state));
            Ok(true)
        }
        WorkflowCmd::JobExec(args) => {
            let server = server_argv(args.server.as_deref())?;
            let code = supervisor::job::exec(&args.job_dir, &args.argv, server.as_deref())?;
            Ok(code == 0)
        }
        WorkflowCmd::ExternalTrain(args) => {
            let server = server_argv(args.server.as_deref())?;
            // As a job's own policy server: `{embodirsi}` is this program.
            let exe = program()?.display().to_string();
            let server = server.map(|argv| {
                argv.into_iter()
                    .map(|a| if a == supervisor::skill::PROGRAM { exe.clone() } else { a })
                    .collect::<Vec<_>>()
            });
            let code = supervisor::probe::train_then_probe(
                &args.argv,
                &args.checkpoint,
                &args.record,
                server.as_deref(),
                &args.prompt,
            )?;
            // The job's exit status is the trainer's (a timeout's 124 stays 124).
            if code != 0 {
                std::process::exit(code);
            }
            Ok(true)
        }
    }
}

pub fn supervise(args: &SuperviseArgs) -> Result<bool> {
    std::fs::create_dir_all(&args.dir.run).with_context(|| format!("--run {}", args.dir.run.display()))?;
    let server = supervisor::mcp::SupervisorServer::new(&args.dir.run, &program()?);
    match (args.http, &args.token_file) {
        (Some(addr), Some(token)) => supervisor::mcp::http::serve(server, addr, token)?,
        (None, None) => server.serve_stdio()?,
        (None, Some(_)) => bail!("--token-file is for --http"),
        (Some(_), None) => bail!("--http needs --token-file"),
    }
    Ok(true)
}
