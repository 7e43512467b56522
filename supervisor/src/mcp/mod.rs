//! The MCP server (the official Rust SDK, `rmcp`) over one run folder, on stdio or
//! streamable HTTP ([`http`]: loopback, bearer token): an agent makes the
//! workflow, plans it to a boundary, starts it, watches and cancels its jobs, reads their
//! logs and the artifacts, and repairs what went invalid. Tools answer at once; `start`
//! runs the workflow on a thread of the server, and `wait` blocks (with progress
//! notifications, one per job started or ended) until it is done, it fails, or a timeout.
//! Logs and artifacts are resources (`file://` URIs).
//!
//! Errors are typed: a bad field is `invalid_params` with `data.field` naming it, an
//! unknown job or resource `resource_not_found`; nothing already produced is touched.

pub mod http;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rmcp::handler::server::common::{FromContextPart, schema_for_type};
use rmcp::handler::server::router::tool::ToolRouter;
use rmcp::handler::server::tool::ToolCallContext;
use rmcp::handler::server::wrapper::Json;
use rmcp::model::{
    ListResourcesResult, PaginatedRequestParams, ProgressNotificationParam, ReadResourceRequestParams,
    ReadResourceResponse, ReadResourceResult, RequestMetaObject, Resource, ResourceContents, ServerCapabilities,
    ServerConfig,
};
use rmcp::service::{RequestContext, RoleServer};
use rmcp::{ErrorData, Peer, ServerHandler, ServiceExt, tool, tool_handler, tool_router};
use serde::{Deserialize, Serialize};

use crate::engine::{SkillStatus, Supervisor};
use crate::error::Error;
use crate::skill::SkillId;
use crate::spec::WorkflowSpec;
use crate::store::JobRecord;

/// The outcome of a workflow run the server started.
type Outcome = Result<Vec<SkillStatus>, String>;

/// The server: one run folder, the program the jobs run, and the workflow run in
/// progress (at most one).
#[derive(Clone)]
pub struct SupervisorServer {
    run: PathBuf,
    program: PathBuf,
    driver: Arc<Mutex<Driver>>,
    tool_router: ToolRouter<Self>,
}

#[derive(Default)]
struct Driver {
    thread: Option<JoinHandle<Outcome>>,
    boundary: Option<SkillId>,
    last: Option<Outcome>,
}

/// A tool's arguments, deserialized so that a malformed call's error names the field
/// (`data.field`, as the tools' own errors do) instead of only what was wrong.
pub struct Args<T>(pub T);

impl<S, T: serde::de::DeserializeOwned> FromContextPart<ToolCallContext<'_, S>> for Args<T> {
    fn from_context_part(context: &mut ToolCallContext<'_, S>) -> Result<Self, ErrorData> {
        let arguments = serde_json::Value::Object(context.arguments.take().unwrap_or_default());
        serde_path_to_error::deserialize(arguments).map(Args).map_err(|e| {
            let field = e.path().to_string();
            ErrorData::invalid_params(format!("{field}: {}", e.inner()), Some(serde_json::json!({ "field": field })))
        })
    }
}

fn to_mcp(e: Error) -> ErrorData {
    let data = |field: &str| Some(serde_json::json!({ "field": field }));
    match &e {
        Error::InvalidSpec { field, .. } => ErrorData::invalid_params(e.to_string(), data(&format!("spec.{field}"))),
        Error::UnknownSkill { .. } => ErrorData::invalid_params(e.to_string(), data("boundary")),
        Error::UnknownJob(_) => ErrorData::resource_not_found(e.to_string(), data("id")),
        Error::NoWorkflow(_) | Error::OtherWorkflow { .. } => ErrorData::invalid_params(e.to_string(), data("spec")),
        _ => ErrorData::internal_error(e.to_string(), None),
    }
}

/// `init`'s arguments.
#[derive(Debug, Deserialize, schemars::JsonSchema)]
pub struct InitArgs {
    /// The workflow: scene, subtask, budgets and backends (`workflow.toml`'s fields).
    pub spec: WorkflowSpec,
}

/// Arguments naming a boundary skill.
#[derive(Debug, Deserialize, schemars::JsonSchema)]
pub struct BoundaryArgs {
    /// The last skill to run: `scene`, `config`, `grasp`, `capture`, `motion`, `train` or
    /// `eval` of R0; `rK/KIND` of
    /// round K of the RSI loop (`r1/rollouts`, `r1/attribute`, `r1/motion`, `r1/data`,
    /// `r1/value`, `r1/annotate`, `r1/train`, `r1/eval`); `static/rK/KIND` of the static
    /// baseline's (`static/r1/motion` ... `static/r1/eval`); or `compare`. Default: the
    /// workflow's goal (`compare` after rounds, R0's `eval` without).
    #[serde(default)]
    pub boundary: Option<String>,
}

/// Arguments naming a job.
#[derive(Debug, Deserialize, schemars::JsonSchema)]
pub struct JobArgs {
    /// The job's id.
    pub id: i64,
}

/// `log`'s arguments.
#[derive(Debug, Deserialize, schemars::JsonSchema)]
pub struct LogArgs {
    /// The job's id.
    pub id: i64,
    /// At most this many bytes from the end (default 16384).
    pub max_bytes: Option<usize>,
}

/// `wait`'s arguments.
#[derive(Debug, Deserialize, schemars::JsonSchema)]
pub struct WaitArgs {
    /// Give up waiting (the run goes on) after this many seconds (default 600).
    pub timeout_s: Option<f64>,
}

/// A plan: where every skill to the boundary stands.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub struct PlanReply {
    /// The skills, in dependency order.
    pub skills: Vec<SkillStatus>,
    /// True while the server runs the workflow.
    pub running: bool,
}

/// The jobs.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub struct JobsReply {
    /// Every job, in start order.
    pub jobs: Vec<JobRecord>,
}

/// How a run the server started ended, or that it goes on.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub struct WaitReply {
    /// `done`, `failed`, `running` (the timeout passed) or `idle` (nothing was started).
    pub state: String,
    /// The plan at the end, when done.
    pub skills: Option<Vec<SkillStatus>>,
    /// Why it failed.
    pub error: Option<String>,
}

impl SupervisorServer {
    /// A server for the run folder `run`; the jobs run `program` (the `embodirsi` binary).
    pub fn new(run: &Path, program: &Path) -> Self {
        Self { run: run.into(), program: program.into(), driver: Arc::default(), tool_router: Self::tool_router() }
    }

    /// Serves over stdin / stdout until the client closes them.
    pub fn serve_stdio(self) -> anyhow::Result<()> {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async move {
            let service = self.serve(rmcp::transport::stdio()).await?;
            service.waiting().await?;
            anyhow::Ok(())
        })
    }

    fn open(&self) -> Result<Supervisor, ErrorData> {
        // While the server runs the workflow, its driver owns the jobs; a tool only reads.
        if self.is_running() {
            return Supervisor::attach(&self.run, &self.program).map_err(to_mcp);
        }
        Supervisor::open(&self.run, &self.program).map(|(s, _)| s).map_err(to_mcp)
    }

    /// The boundary a call names, checked against the workflow (its goal by default).
    fn boundary(&self, args: &BoundaryArgs) -> Result<SkillId, ErrorData> {
        let sup = Supervisor::attach(&self.run, &self.program).map_err(to_mcp)?;
        match &args.boundary {
            Some(name) => sup.skill(name).map_err(to_mcp),
            None => Ok(sup.goal()),
        }
    }

    fn is_running(&self) -> bool {
        let mut d = self.driver.lock().unwrap_or_else(|p| p.into_inner());
        if d.thread.as_ref().is_some_and(|t| t.is_finished()) {
            let outcome = d.thread.take().map(|t| t.join().unwrap_or_else(|_| Err("the run panicked".into())));
            d.last = outcome;
        }
        d.thread.is_some()
    }

    fn plan_reply(&self, boundary: SkillId) -> Result<PlanReply, ErrorData> {
        let skills = self.open()?.plan(boundary).map_err(to_mcp)?;
        Ok(PlanReply { skills, running: self.is_running() })
    }

    fn start_driver(&self, boundary: SkillId) -> Result<PlanReply, ErrorData> {
        let reply = self.plan_reply(boundary)?;
        if reply.running {
            return Ok(reply);
        }
        let (run, program) = (self.run.clone(), self.program.clone());
        let thread = std::thread::spawn(move || -> Outcome {
            let (mut sup, _) = Supervisor::open(&run, &program).map_err(|e| e.to_string())?;
            sup.run_to(boundary, &mut |_| {}).map_err(|e| e.to_string())
        });
        let mut d = self.driver.lock().unwrap_or_else(|p| p.into_inner());
        d.thread = Some(thread);
        d.boundary = Some(boundary);
        d.last = None;
        Ok(PlanReply { skills: reply.skills, running: true })
    }
}

#[tool_router]
impl SupervisorServer {
    /// Makes the run folder's workflow (or confirms it holds this one).
    #[tool(
        description = "Make the run folder's workflow from a spec (scene, subtask, budgets, backends); refused, naming the field, when the spec is invalid or the folder holds another workflow",
        input_schema = schema_for_type::<InitArgs>()
    )]
    async fn init(&self, Args(args): Args<InitArgs>) -> Result<Json<PlanReply>, ErrorData> {
        let (sup, _) = Supervisor::create(&self.run, &args.spec, &self.program).map_err(to_mcp)?;
        let goal = sup.goal();
        drop(sup);
        self.plan_reply(goal).map(Json)
    }

    /// Where every skill to the boundary stands.
    #[tool(
        description = "Plan the workflow to a boundary skill: each skill's status (valid, running, pending, failed, invalid) with why, validated against the artifacts now",
        input_schema = schema_for_type::<BoundaryArgs>()
    )]
    async fn plan(&self, Args(args): Args<BoundaryArgs>) -> Result<Json<PlanReply>, ErrorData> {
        self.plan_reply(self.boundary(&args)?).map(Json)
    }

    /// Starts running to the boundary.
    #[tool(
        description = "Start running the workflow to a boundary skill in the background: the earliest skill that is not valid runs first, valid ones are kept",
        input_schema = schema_for_type::<BoundaryArgs>()
    )]
    async fn start(&self, Args(args): Args<BoundaryArgs>) -> Result<Json<PlanReply>, ErrorData> {
        self.start_driver(self.boundary(&args)?).map(Json)
    }

    /// Repairs: the same as start, named for what it does after a validator failed.
    #[tool(
        description = "Repair the workflow to a boundary: redo the earliest skill whose artifact fails its validator and every skill that reads it, keeping the other valid ones",
        input_schema = schema_for_type::<BoundaryArgs>()
    )]
    async fn repair(&self, Args(args): Args<BoundaryArgs>) -> Result<Json<PlanReply>, ErrorData> {
        self.start_driver(self.boundary(&args)?).map(Json)
    }

    /// Waits for the run the server started.
    #[tool(
        description = "Wait for the run started with start or repair to finish (progress notifications as jobs start and end); returns done, failed or, after timeout_s, running",
        input_schema = schema_for_type::<WaitArgs>()
    )]
    async fn wait(
        &self,
        Args(args): Args<WaitArgs>,
        meta: RequestMetaObject,
        client: Peer<RoleServer>,
    ) -> Result<Json<WaitReply>, ErrorData> {
        let timeout = Duration::from_secs_f64(args.timeout_s.unwrap_or(600.0).clamp(0.0, 86_400.0));
        let start = Instant::now();
        let token = meta.get_progress_token();
        let mut seen = 0usize;
        loop {
            let running = self.is_running();
            if let Some(token) = &token {
                let events = self.open().ok().and_then(|s| s.events().ok()).unwrap_or_default();
                for (_, job, message) in events.iter().skip(seen) {
                    let text = format!("job {}: {message}", job.unwrap_or_default());
                    let _ = client
                        .notify_progress(ProgressNotificationParam::new(token.clone(), seen as f64).with_message(text))
                        .await;
                    seen += 1;
                }
            }
            if !running {
                let d = self.driver.lock().unwrap_or_else(|p| p.into_inner());
                return Ok(Json(match &d.last {
                    None => WaitReply { state: "idle".into(), skills: None, error: None },
                    Some(Ok(plan)) => WaitReply { state: "done".into(), skills: Some(plan.clone()), error: None },
                    Some(Err(e)) => WaitReply { state: "failed".into(), skills: None, error: Some(e.clone()) },
                }));
            }
            if start.elapsed() >= timeout {
                return Ok(Json(WaitReply { state: "running".into(), skills: None, error: None }));
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }

    /// Every job.
    #[tool(
        description = "List every job of the run: skill, argv, state, exit code, the upstream jobs it read, why it failed"
    )]
    async fn jobs(&self) -> Result<Json<JobsReply>, ErrorData> {
        Ok(Json(JobsReply { jobs: self.open()?.jobs().map_err(to_mcp)? }))
    }

    /// One job.
    #[tool(description = "Inspect one job by id", input_schema = schema_for_type::<JobArgs>())]
    async fn job(&self, Args(args): Args<JobArgs>) -> Result<Json<JobRecord>, ErrorData> {
        self.open()?.job(args.id).map(Json).map_err(to_mcp)
    }

    /// Cancels a job.
    #[tool(
        description = "Cancel a running job (SIGTERM to its processes, SIGKILL to what is left after 5 s); its outputs are kept and redone on the next run",
        input_schema = schema_for_type::<JobArgs>()
    )]
    async fn cancel(&self, Args(args): Args<JobArgs>) -> Result<Json<JobRecord>, ErrorData> {
        let mut sup = self.open()?;
        // Waiting for the job to end blocks; the server's other tools and notifications do not.
        let ended = tokio::task::spawn_blocking(move || sup.cancel(args.id))
            .await
            .map_err(|e| ErrorData::internal_error(format!("cancel: {e}"), None))?;
        ended.map(Json).map_err(to_mcp)
    }

    /// A job's log.
    #[tool(description = "Read the end of a job's log (stdout and stderr)", input_schema = schema_for_type::<LogArgs>())]
    async fn log(&self, Args(args): Args<LogArgs>) -> Result<String, ErrorData> {
        let job = self.open()?.job(args.id).map_err(to_mcp)?;
        crate::job::log_tail(&job.dir, args.max_bytes.unwrap_or(16_384).min(1 << 20)).map_err(to_mcp)
    }
}

/// The resources: each job's log and each skill's outputs that exist.
fn resources(sup: &Supervisor) -> Vec<(String, PathBuf, &'static str)> {
    let mut out = Vec::new();
    for job in sup.jobs().unwrap_or_default() {
        let log = crate::job::log_path(&job.dir);
        if log.exists() {
            out.push((format!("log of job {} ({})", job.id, job.skill), log, "text/plain"));
        }
    }
    for skill in sup.skills() {
        for o in &skill.outputs {
            let file = match o.artifact {
                crate::artifact::Artifact::Dataset { .. } | crate::artifact::Artifact::Accumulated { .. } => {
                    o.path.join("meta").join("info.json")
                }
                crate::artifact::Artifact::Rollouts { .. } => o.path.join("summary.json"),
                crate::artifact::Artifact::Capture { .. } => o.path.join("cameras.json"),
                crate::artifact::Artifact::Checkpoint { .. } => o.path.join("policy.json"),
                _ => o.path.clone(),
            };
            if file.is_file() {
                out.push((format!("{} output: {}", skill.id, o.artifact.type_name()), file, "application/json"));
            }
        }
    }
    out
}

fn uri(path: &Path) -> String {
    format!("file://{}", path.display())
}

#[tool_handler(router = self.tool_router)]
impl ServerHandler for SupervisorServer {
    fn get_info(&self) -> ServerConfig {
        ServerConfig::new(ServerCapabilities::builder().enable_tools().enable_resources().build()).with_instructions(
            "The EmbodiRSI supervisor of one run folder: init a workflow, plan it to a boundary \
             (scene, motion, train, eval), start it, wait, inspect jobs and their logs, repair.",
        )
    }

    async fn list_resources(
        &self,
        _request: Option<PaginatedRequestParams>,
        _context: RequestContext<RoleServer>,
    ) -> Result<ListResourcesResult, ErrorData> {
        let sup = self.open()?;
        let items = resources(&sup)
            .into_iter()
            .map(|(name, path, mime)| Resource::new(uri(&path), name).with_mime_type(mime))
            .collect();
        Ok(ListResourcesResult::with_all_items(items))
    }

    async fn read_resource(
        &self,
        request: ReadResourceRequestParams,
        _context: RequestContext<RoleServer>,
    ) -> Result<ReadResourceResponse, ErrorData> {
        let sup = self.open()?;
        // Only the resources listed are served: a client cannot read other files by URI.
        let Some((_, path, _)) = resources(&sup).into_iter().find(|(_, p, _)| uri(p) == request.uri) else {
            return Err(ErrorData::resource_not_found(
                format!("{} is not a resource of this run", request.uri),
                Some(serde_json::json!({ "field": "uri" })),
            ));
        };
        let text = std::fs::read_to_string(&path).map_err(|e| to_mcp(Error::io(&path, e)))?;
        Ok(ReadResourceResult::new(vec![ResourceContents::text(text, request.uri)]).into())
    }
}
